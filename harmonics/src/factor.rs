//! The atomic factors groups are built from: cyclic and dihedral groups, whose multiplication and
//! irreps have closed forms.

/// An atomic factor of a group with closed-form irreps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Factor {
    /// `C_n`, element `k` is `r^k`.
    Cyclic(usize),
    /// `D_n`, element `k + n f` is `r^k s^f`.
    Dihedral(usize),
}

impl Factor {
    pub(crate) fn order(self) -> usize {
        match self {
            Factor::Cyclic(n) => n,
            Factor::Dihedral(n) => 2 * n,
        }
    }

    pub(crate) fn compose(self, a: usize, b: usize) -> usize {
        match self {
            Factor::Cyclic(n) => (a + b) % n,
            Factor::Dihedral(n) => {
                let (ka, fa) = (a % n, a / n);
                let (kb, fb) = (b % n, b / n);
                let k = if fa == 0 { (ka + kb) % n } else { (ka + n - kb) % n };
                k + n * (fa ^ fb)
            }
        }
    }

    pub(crate) fn generators(self) -> Vec<usize> {
        match self {
            Factor::Cyclic(1) => vec![],
            Factor::Cyclic(_) => vec![1],
            Factor::Dihedral(1) => vec![1],
            Factor::Dihedral(n) => vec![1, n],
        }
    }

    pub(crate) fn name(self) -> String {
        match self {
            Factor::Cyclic(n) => format!("C{n}"),
            Factor::Dihedral(n) => format!("D{n}"),
        }
    }
}
