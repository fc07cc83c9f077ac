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

    /// The names of the generators, in [`Factor::generators`] order: `r` (the rotation) and
    /// `s` (the reflection), followed by `tag` (the factor's number in a product, or nothing).
    pub(crate) fn generator_names(self, tag: &str) -> Vec<String> {
        match self {
            Factor::Cyclic(1) => vec![],
            Factor::Cyclic(_) => vec![format!("r{tag}")],
            Factor::Dihedral(1) => vec![format!("s{tag}")],
            Factor::Dihedral(_) => vec![format!("r{tag}"), format!("s{tag}")],
        }
    }

    /// Element `x` as a word in the generators named with `tag`: `r^k` for `C<n>`, `r^k s^f` for
    /// element `k + n f` of `D<n>`; empty for the identity.
    pub(crate) fn word(self, x: usize, tag: &str) -> Vec<String> {
        let power = |k: usize| match k {
            0 => None,
            1 => Some(format!("r{tag}")),
            k => Some(format!("r{tag}^{k}")),
        };
        match self {
            Factor::Cyclic(_) => power(x).into_iter().collect(),
            Factor::Dihedral(n) => power(x % n).into_iter().chain((x >= n).then(|| format!("s{tag}"))).collect(),
        }
    }
}
