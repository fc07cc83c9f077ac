//! Mean and band over seeds.

/// Mean and band of one point over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stat {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    /// Runs (seeds) behind the point.
    pub n: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Band {
    MinMax,
    Std,
}

impl Band {
    pub(crate) fn describe(self) -> &'static str {
        match self {
            Band::MinMax => "band: min to max over seeds",
            Band::Std => "band: mean +- 1 sample std over seeds",
        }
    }
}

/// Mean, and min-max or +-std band, of the finite values; `None` when there are none.
pub(crate) fn stat(values: &[f64], band: Band) -> Option<Stat> {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let n = finite.len();
    let mean = finite.iter().sum::<f64>() / n as f64;
    let (lo, hi) = match band {
        Band::MinMax => (
            finite.iter().copied().fold(f64::INFINITY, f64::min),
            finite.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ),
        Band::Std => {
            let var = if n > 1 { finite.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
            (mean - var.sqrt(), mean + var.sqrt())
        }
    };
    Some(Stat { mean, lo, hi, n })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_are_min_max_or_sample_std_of_finite_values() {
        let v = [1.0, 2.0, f64::NAN, 3.0, 6.0];
        let mm = stat(&v, Band::MinMax).unwrap();
        assert_eq!((mm.mean, mm.lo, mm.hi, mm.n), (3.0, 1.0, 6.0, 4));
        let sd = stat(&v, Band::Std).unwrap();
        let std = (14.0_f64 / 3.0).sqrt();
        assert!((sd.lo - (3.0 - std)).abs() < 1e-12 && (sd.hi - (3.0 + std)).abs() < 1e-12);
        let one = stat(&[0.5], Band::Std).unwrap();
        assert_eq!((one.lo, one.hi), (0.5, 0.5));
        assert!(stat(&[f64::NAN, f64::INFINITY], Band::MinMax).is_none());
    }
}
