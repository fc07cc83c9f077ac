//! Dynamics harmonic analysis of data: a trajectory projected onto the isotypic subspaces of
//! the group's action, and the share of a quadratic energy in each subspace over time (paper
//! Fig. 1c). The spectral half (eigenvalues of `K` per isotypic subspace) is
//! [`crate::eval::koopman_eigenvalues`].

use dha_harmonics::IsotypicDecomposition;

use crate::data::EnergyProbe;
use crate::error::KoopmanError;

/// Energy shares per isotypic subspace over time.
#[derive(Clone, Debug, PartialEq)]
pub struct EnergyShares {
    pub energy: String,
    pub dt: f64,
    /// `(irrep id, share per frame)`; at every frame the shares sum to 1 (equal shares where
    /// the energy is zero).
    pub subspaces: Vec<(String, Vec<f64>)>,
}

/// Decomposes `0.5 |v_t|^2` of the probe's coordinates `v_t` into `0.5 |P_k v_t|^2` over the
/// isotypic subspaces `k` (orthogonal, so the parts sum to the whole).
pub fn energy_shares(probe: &EnergyProbe, dt: f64) -> Result<EnergyShares, KoopmanError> {
    let dec = IsotypicDecomposition::new(&probe.rep)?;
    let irreps = dec.irreps();
    let subspaces = dec.subspaces();
    let frames = probe.trajectory.len();
    let mut shares = vec![Vec::with_capacity(frames); subspaces.len()];
    let mut e = vec![0.0; subspaces.len()];
    for t in 0..frames {
        let v = nalgebra::DVector::from_column_slice(&probe.trajectory.state(t)[probe.range.clone()]);
        for (i, _) in subspaces.iter().enumerate() {
            e[i] = 0.5 * (dec.basis(i).transpose() * &v).norm_squared();
        }
        let total: f64 = e.iter().sum();
        for (s, &ei) in shares.iter_mut().zip(&e) {
            s.push(if total > 0.0 { ei / total } else { 1.0 / e.len() as f64 });
        }
    }
    Ok(EnergyShares {
        energy: probe.name.clone(),
        dt,
        subspaces: subspaces.iter().zip(shares).map(|(s, v)| (irreps[s.irrep()].id().to_owned(), v)).collect(),
    })
}
