//! Synthetic constrained symmetric linear systems (paper Sec. 5, Fig. 2; SPEC 3.1).
//!
//! Facts of the reference generator (DynamicsHarmonicsAnalysis' `stable_linear_system.py`),
//! reproduced in distribution (not bit for bit):
//! - Group `C_n`; the state is `m` copies of the regular representation, arranged by isotypic
//!   subspace and then rotated by a random orthogonal `R`, so the stored basis is not a
//!   permutation basis: `rho(g) = R B(g) R^T`, `B(g) = (+)_k I (x) psi_k(g)`.
//! - Continuous-time `A = R A_B R^T`, `A_B` one independent block per irrep copy: `[re]` for 1-dim
//!   irreps, `[[re, -im], [im, re]]` for 2-dim ones; `re = 0` with probability 1/2, else
//!   `-1/U(1, 5)`; `im ~ U(0.0955, 0.628)`. `A` commutes with every `rho(g)` and is stable.
//! - Constraints `n . x >= c`, in every non-trivial isotypic subspace of dimension above one:
//!   `n_constraints` orthonormalised vectors `e` of `U(0, 1)` entries in that subspace, each with
//!   its whole orbit `B(g) e`, one offset `c = -U(0.1, 0.5)` per orbit, and one trivial-subspace
//!   component `t` per subspace (`U(-1, 1)` on every trivial coordinate); the normals are
//!   `R (B(g) e + t)` normalised. The constraint set is G-invariant and contains the origin in
//!   its interior.
//! - Euler steps `x+ = x + dt (A x + sigma eps)`, `eps ~ N(0, I)`. A step that violates a
//!   constraint loses its component along the (most) violated unit normal, repeatedly until
//!   feasible (at most [`MAX_PROJECTIONS`] times; then the state stays put).
//! - Horizon `T = max(6 tau_min, P_min)` (fastest time constant `1/|re|`, fastest period
//!   `2 pi / im`), `dt = 0.005 T`, [`FRAMES`] = 200 states (199 steps),
//!   `sigma = 0.0025 T noise_level`.
//! - Initial states: uniform direction, radius `max(Beta(6, 1), 0.4)`; while a constraint is
//!   violated, the state loses its whole component along that constraint's normal (it moves to
//!   the parallel plane through the origin, strictly inside the feasible set); a state left
//!   shorter than 0.4 is drawn again.
//! - 170 trajectories: 118 train, 26 validation, 26 test (`int(0.7 n)`, `int(0.85 n)`);
//!   validation and test also hold every group-transformed copy; `train_ratio` keeps
//!   `ceil(118 r)` training trajectories chosen by the fixed [`SUBSET_SEED`]. No
//!   standardisation.
//!
//! Deliberately not reproduced: the reference multiplies each orbit normal by
//! `det(rho(g))`, which for an isotypic subspace of an odd number of sign-irrep copies folds
//! the orbit `{e, -e}` into `{e}` and leaves the constraint set not G-invariant; its
//! constraint rows are normalised in place during generation. See `koopman/FIDELITY.md`.
//!
//! The system and its trajectories come from `data_seed` alone.

use dha_harmonics::{Group, Representation};
use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, Distribution, StandardNormal};

use super::{Dataset, EnergyProbe, Trajectory, orbit};
use crate::error::KoopmanError;
use crate::symmetry::StateSymmetry;

/// States per trajectory: 199 Euler steps.
pub const FRAMES: usize = 200;
pub const TRAIN_TRAJECTORIES: usize = 118;
pub const VAL_TRAJECTORIES: usize = 26;
pub const TEST_TRAJECTORIES: usize = 26;
/// Initial states shorter than this are drawn again.
pub const MIN_INITIAL_NORM: f64 = 0.4;
/// Seed of the choice of the training subset, the same for every model, seed and system.
pub const SUBSET_SEED: u64 = 0x5EED_0F7A;
/// How far outside a constraint (along its unit normal) a state may be and count as feasible.
pub const FEASIBILITY_TOLERANCE: f64 = 1e-10;
/// Projections per step (or per initial state) before giving up on feasibility.
pub const MAX_PROJECTIONS: usize = 100;

/// What determines a synthetic dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearConfig {
    /// `n` of the cyclic group `C_n`.
    pub order: usize,
    /// `m n` for `m` copies of the regular representation.
    pub state_dim: usize,
    /// 0..=9.
    pub noise_level: u32,
    /// Constraint orbits per non-trivial isotypic subspace.
    pub n_constraints: usize,
    /// Fraction of the training trajectories kept, in (0, 1].
    pub train_ratio: f64,
    pub data_seed: u64,
}

/// One constraint `normal . x >= offset`.
#[derive(Clone, Debug, PartialEq)]
pub struct Constraint {
    pub normal: DVector<f64>,
    pub offset: f64,
}

/// A sampled system.
#[derive(Clone, Debug)]
pub struct LinearSystem {
    pub rep: Representation,
    /// Continuous-time dynamics matrix.
    pub a: DMatrix<f64>,
    pub constraints: Vec<Constraint>,
    /// Horizon `T` of a trajectory.
    pub horizon: f64,
    pub dt: f64,
    pub sigma: f64,
}

impl LinearSystem {
    /// Samples a system from `rng` (see the module documentation).
    pub fn sample(config: &LinearConfig, rng: &mut ChaCha8Rng) -> Result<LinearSystem, KoopmanError> {
        let n = config.order;
        if n == 0 || config.state_dim == 0 || !config.state_dim.is_multiple_of(n) {
            return Err(KoopmanError::config(
                "system.state_dim",
                format!("must be a positive multiple of |C{n}|, got {}", config.state_dim),
            ));
        }
        let copies = config.state_dim / n;
        let group = Group::cyclic(n)?;
        let irreps = group.irreps()?;
        let reg_mults = Representation::regular(&group)?.multiplicities()?;
        let dim = config.state_dim;
        // Blocks in isotypic order: (irrep, first row).
        let mut blocks = Vec::new();
        let mut off = 0;
        for (k, &m) in reg_mults.iter().enumerate() {
            for _ in 0..m * copies {
                blocks.push((k, off));
                off += irreps[k].dim();
            }
        }
        debug_assert_eq!(off, dim);
        let rotation = random_orthogonal(dim, rng);
        let rep_matrices: Vec<DMatrix<f64>> = group
            .elements()
            .map(|g| {
                let mut b = DMatrix::zeros(dim, dim);
                for &(k, o) in &blocks {
                    let d = irreps[k].dim();
                    b.view_mut((o, o), (d, d)).copy_from(irreps[k].matrix(g));
                }
                &rotation * b * rotation.transpose()
            })
            .collect();
        let rep = Representation::new(&group, rep_matrices)?;

        let mut a_blocks = DMatrix::zeros(dim, dim);
        let mut tau_min = f64::INFINITY;
        let mut period_min = f64::INFINITY;
        for &(k, o) in &blocks {
            let re = if rng.random_bool(0.5) { 0.0 } else { -1.0 / rng.random_range(1.0..5.0) };
            if re != 0.0 {
                tau_min = tau_min.min(-1.0 / re);
            }
            if irreps[k].dim() == 1 {
                a_blocks[(o, o)] = re;
            } else {
                let im = rng.random_range(0.0955..0.628);
                period_min = period_min.min(2.0 * std::f64::consts::PI / im);
                a_blocks[(o, o)] = re;
                a_blocks[(o + 1, o + 1)] = re;
                a_blocks[(o, o + 1)] = -im;
                a_blocks[(o + 1, o)] = im;
            }
        }
        let a = &rotation * a_blocks * rotation.transpose();
        let horizon = match (tau_min.is_finite(), period_min.is_finite()) {
            (false, false) => 10.0,
            _ => (6.0 * if tau_min.is_finite() { tau_min } else { 0.0 }).max(if period_min.is_finite() {
                period_min
            } else {
                0.0
            }),
        };
        let dt = 0.005 * horizon;
        let sigma = 0.0025 * horizon * config.noise_level as f64;

        // Constraints, built in the block basis and rotated.
        let trivial_rows: Vec<usize> = blocks.iter().filter(|(k, _)| *k == 0).map(|&(_, o)| o).collect();
        let mut constraints = Vec::new();
        for k in 1..irreps.len() {
            let rows: Vec<usize> =
                blocks.iter().filter(|(kk, _)| *kk == k).flat_map(|&(_, o)| o..o + irreps[k].dim()).collect();
            if rows.len() < 2 || config.n_constraints == 0 {
                continue;
            }
            // n_constraints orthonormal directions with U(0, 1) entries in the subspace.
            let mut dirs: Vec<DVector<f64>> = Vec::new();
            for _ in 0..config.n_constraints.min(rows.len()) {
                let mut e = DVector::zeros(dim);
                for &r in &rows {
                    e[r] = rng.random_range(0.0..1.0);
                }
                for d in &dirs {
                    let along = d.dot(&e);
                    e -= d * along;
                }
                let norm = e.norm();
                if norm > 1e-9 {
                    dirs.push(e / norm);
                }
            }
            let mut t = DVector::zeros(dim);
            for &r in &trivial_rows {
                t[r] = rng.random_range(-1.0..1.0);
            }
            for e in dirs {
                let offset = -rng.random_range(0.1..0.5);
                let mut orbit_normals: Vec<DVector<f64>> = Vec::new();
                for g in group.elements() {
                    let mut b = DMatrix::zeros(dim, dim);
                    for &(kk, o) in &blocks {
                        let d = irreps[kk].dim();
                        b.view_mut((o, o), (d, d)).copy_from(irreps[kk].matrix(g));
                    }
                    let v = &rotation * (b * &e + &t);
                    let v = &v / v.norm();
                    if !orbit_normals.iter().any(|u| (u - &v).norm() < 1e-9) {
                        orbit_normals.push(v);
                    }
                }
                constraints.extend(orbit_normals.into_iter().map(|normal| Constraint { normal, offset }));
            }
        }
        Ok(LinearSystem { rep, a, constraints, horizon, dt, sigma })
    }

    pub fn dim(&self) -> usize {
        self.a.nrows()
    }

    /// The most violated constraint at `x`, if any. States on a constraint's plane up to
    /// [`FEASIBILITY_TOLERANCE`] are feasible, so a state sliding along a face after a
    /// projection is not re-projected because of rounding.
    fn most_violated(&self, x: &DVector<f64>) -> Option<&Constraint> {
        let mut worst: Option<(&Constraint, f64)> = None;
        for c in &self.constraints {
            let gap = c.normal.dot(x) - c.offset;
            if gap < -FEASIBILITY_TOLERANCE && worst.is_none_or(|(_, w)| gap < w) {
                worst = Some((c, gap));
            }
        }
        worst.map(|(c, _)| c)
    }

    pub fn feasible(&self, x: &DVector<f64>) -> bool {
        self.most_violated(x).is_none()
    }

    /// Projects `x` onto the feasible set by successive projections onto violated half-spaces;
    /// falls back to shrinking towards the (interior) origin.
    pub fn make_feasible(&self, x: &mut DVector<f64>) {
        for _ in 0..MAX_PROJECTIONS {
            match self.most_violated(x) {
                None => return,
                Some(c) => {
                    let gap = c.offset - c.normal.dot(x);
                    *x += &c.normal * gap;
                }
            }
        }
        while !self.feasible(x) {
            *x *= 0.5;
        }
    }

    /// One Euler step from a feasible `x` with noise `eps` (`None`: noiseless).
    pub fn step(&self, x: &DVector<f64>, eps: Option<&DVector<f64>>) -> DVector<f64> {
        let mut dx = &self.a * x;
        if let Some(e) = eps {
            dx += e * self.sigma;
        }
        dx *= self.dt;
        for _ in 0..MAX_PROJECTIONS {
            let next = x + &dx;
            match self.most_violated(&next) {
                None => return next,
                Some(c) => {
                    let along = c.normal.dot(&dx);
                    dx -= &c.normal * along;
                }
            }
        }
        x.clone()
    }

    /// A trajectory of [`FRAMES`] states from `x0` (made feasible first) with standard normal
    /// noise from `rng` (`None`: noiseless).
    pub fn simulate(&self, x0: &DVector<f64>, rng: Option<&mut ChaCha8Rng>) -> Trajectory {
        let dim = self.dim();
        match rng {
            Some(r) => self.simulate_with(x0, |_| Some(DVector::from_fn(dim, |_, _| StandardNormal.sample(&mut *r)))),
            None => self.simulate_with(x0, |_| None),
        }
    }

    /// A trajectory of [`FRAMES`] states from `x0` (made feasible first), `noise(k)` the noise
    /// of step `k`.
    pub fn simulate_with(&self, x0: &DVector<f64>, mut noise: impl FnMut(usize) -> Option<DVector<f64>>) -> Trajectory {
        let dim = self.dim();
        let mut x = x0.clone();
        self.make_feasible(&mut x);
        let mut data = Vec::with_capacity(dim * FRAMES);
        data.extend_from_slice(x.as_slice());
        for k in 1..FRAMES {
            x = self.step(&x, noise(k).as_ref());
            data.extend_from_slice(x.as_slice());
        }
        Trajectory::new(dim, data)
    }

    /// An initial state: uniform direction, radius `max(Beta(6, 1), 0.4)`; while it violates a
    /// constraint, its component along the (most) violated normal is removed; drawn again when
    /// left shorter than [`MIN_INITIAL_NORM`] or still infeasible after [`MAX_PROJECTIONS`]
    /// removals. Feasible.
    pub fn initial_state(&self, rng: &mut ChaCha8Rng) -> DVector<f64> {
        let dim = self.dim();
        let beta = Beta::new(6.0, 1.0).expect("valid Beta parameters");
        loop {
            let mut u = DVector::from_fn(dim, |_, _| StandardNormal.sample(rng));
            let norm = u.norm();
            u /= norm;
            let r: f64 = beta.sample(rng);
            let mut x = u * r.max(MIN_INITIAL_NORM);
            let mut feasible = false;
            for _ in 0..MAX_PROJECTIONS {
                match self.most_violated(&x) {
                    None => {
                        feasible = true;
                        break;
                    }
                    Some(c) => {
                        let along = c.normal.dot(&x);
                        x -= &c.normal * along;
                    }
                }
            }
            if feasible && x.norm() >= MIN_INITIAL_NORM {
                return x;
            }
        }
    }
}

/// A random orthogonal matrix (QR of a Gaussian matrix, signs fixed so it is Haar-distributed).
fn random_orthogonal(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    let g = DMatrix::from_fn(n, n, |_, _| StandardNormal.sample(rng));
    let qr = g.qr();
    let (mut q, r) = (qr.q(), qr.r());
    for j in 0..n {
        if r[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    q
}

/// The training trajectories kept for `train_ratio`: `ceil(118 r)` indices chosen by
/// [`SUBSET_SEED`], in increasing order.
pub fn train_subset(train_ratio: f64) -> Vec<usize> {
    let keep = ((TRAIN_TRAJECTORIES as f64 * train_ratio - 1e-9).ceil() as usize).clamp(1, TRAIN_TRAJECTORIES);
    let mut idx: Vec<usize> = (0..TRAIN_TRAJECTORIES).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(SUBSET_SEED));
    let mut kept = idx[..keep].to_vec();
    kept.sort_unstable();
    kept
}

/// A sampled system and its trajectories.
#[derive(Clone, Debug)]
pub struct Generated {
    pub system: LinearSystem,
    /// All [`TRAIN_TRAJECTORIES`] training trajectories.
    pub train: Vec<Trajectory>,
    /// The validation and test originals (no orbit copies).
    pub val: Vec<Trajectory>,
    pub test: Vec<Trajectory>,
}

/// The system and the trajectories of `config`.
pub fn generate(config: &LinearConfig) -> Result<Generated, KoopmanError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.data_seed);
    let system = LinearSystem::sample(config, &mut rng)?;
    let total = TRAIN_TRAJECTORIES + VAL_TRAJECTORIES + TEST_TRAJECTORIES;
    let mut trajectories: Vec<Trajectory> = (0..total)
        .map(|_| {
            let x0 = system.initial_state(&mut rng);
            system.simulate(&x0, Some(&mut rng))
        })
        .collect();
    let test = trajectories.split_off(TRAIN_TRAJECTORIES + VAL_TRAJECTORIES);
    let val = trajectories.split_off(TRAIN_TRAJECTORIES);
    Ok(Generated { system, train: trajectories, val, test })
}

/// The dataset of `config` (SPEC 3.1).
pub fn dataset(config: &LinearConfig) -> Result<Dataset, KoopmanError> {
    if !(config.train_ratio > 0.0 && config.train_ratio <= 1.0) {
        return Err(KoopmanError::config(
            "system.train_ratio",
            format!("must be in (0, 1], got {}", config.train_ratio),
        ));
    }
    let Generated { system, train: train_all, val, test } = generate(config)?;
    let train = train_subset(config.train_ratio).into_iter().map(|i| train_all[i].clone()).collect();
    let symmetry = StateSymmetry::new(&system.rep)?;
    let energy = EnergyProbe {
        name: "state energy 0.5 |x|^2".to_owned(),
        range: 0..system.dim(),
        rep: system.rep.clone(),
        trajectory: test[0].clone(),
    };
    Ok(Dataset {
        name: format!(
            "linear C{} state {} noise {} seed {}",
            config.order, config.state_dim, config.noise_level, config.data_seed
        ),
        dt: system.dt,
        train,
        val: orbit(&val, &system.rep),
        test: orbit(&test, &system.rep),
        symmetry,
        observables: Vec::new(),
        standardization: None,
        orbit: system.rep.group().order(),
        energy,
        files: None,
    })
}

/// Writes the dataset of `config` (all 118 training trajectories) as a
/// [`trajectories`](super::trajectories) directory `out`, with the system's `A`
/// (`transition_matrix.npy`), constraints `P x >= z` (`constraint_matrix.npy`,
/// `constraint_vector.npy`, unit normals) and `params.json` (dt, T, sigma, the job settings),
/// so that it can be inspected, compared with other generators, or trained on as recorded data.
pub fn export(config: &LinearConfig, out: &std::path::Path) -> Result<(), KoopmanError> {
    use super::npy;
    let Generated { system, train, val, test } = generate(config)?;
    std::fs::create_dir_all(out).map_err(|e| KoopmanError::data(out, format!("cannot create: {e}")))?;
    let d = system.dim();
    let write_split = |name: &str, ts: &[Trajectory]| {
        let data: Vec<f64> = ts.iter().flat_map(|t| t.as_slice().iter().copied()).collect();
        npy::write(&out.join(name), &[ts.len(), FRAMES, d], &data, true)
    };
    write_split("train.npy", &train)?;
    write_split("val.npy", &val)?;
    write_split("test.npy", &test)?;
    let rows = |m: &DMatrix<f64>| {
        (0..m.nrows()).flat_map(move |i| (0..m.ncols()).map(move |j| m[(i, j)])).collect::<Vec<f64>>()
    };
    let rep: Vec<f64> = system.rep.matrices().iter().flat_map(rows).collect();
    npy::write(&out.join("rep_state.npy"), &[system.rep.group().order(), d, d], &rep, false)?;
    npy::write(&out.join("transition_matrix.npy"), &[d, d], &rows(&system.a), false)?;
    let p: Vec<f64> = system.constraints.iter().flat_map(|c| c.normal.iter().copied().collect::<Vec<_>>()).collect();
    let z: Vec<f64> = system.constraints.iter().map(|c| c.offset).collect();
    npy::write(&out.join("constraint_matrix.npy"), &[system.constraints.len(), d], &p, false)?;
    npy::write(&out.join("constraint_vector.npy"), &[system.constraints.len()], &z, false)?;
    let group = system.rep.group().name().to_owned();
    let meta = serde_json::json!({
        "format": super::trajectories::FORMAT,
        "name": format!("linear {group} state {d} noise {} data seed {} (dha's generator)", config.noise_level, config.data_seed),
        "dt": system.dt,
        "group": group,
        "representation": { "elements": "rep_state.npy" },
        "val_test_orbit": "absent",
        "standardize": false,
    });
    let params = serde_json::json!({
        "generator": "dha koopman::data::linear",
        "group": group,
        "state_dim": d,
        "noise_level": config.noise_level,
        "n_constraints": config.n_constraints,
        "data_seed": config.data_seed,
        "dt": system.dt,
        "T": system.horizon,
        "noise_std_sigma": system.sigma,
        "frames": FRAMES,
        "constraint_rows": system.constraints.len(),
        "split": { "train": TRAIN_TRAJECTORIES, "val": VAL_TRAJECTORIES, "test": TEST_TRAJECTORIES },
    });
    for (name, v) in [(super::trajectories::METADATA, meta), ("params.json", params)] {
        let path = out.join(name);
        std::fs::write(&path, serde_json::to_string_pretty(&v).expect("JSON") + "\n")
            .map_err(|e| KoopmanError::data(&path, format!("cannot write: {e}")))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(order: usize, state_dim: usize) -> LinearConfig {
        LinearConfig { order, state_dim, noise_level: 2, n_constraints: 1, train_ratio: 1.0, data_seed: 3 }
    }

    #[test]
    fn dynamics_are_equivariant_and_stable() {
        for (n, d) in [(5, 10), (10, 30), (3, 9)] {
            let sys = LinearSystem::sample(&config(n, d), &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
            for g in sys.rep.group().elements() {
                let r = sys.rep.matrix(g);
                let err = (r * &sys.a - &sys.a * r).abs().max();
                assert!(err < 1e-12, "C{n}: [rho(g), A] = {err}");
            }
            let eig = sys.a.complex_eigenvalues();
            assert!(eig.iter().all(|l| l.re <= 1e-12), "unstable: {eig}");
            assert!((sys.dt - 0.005 * sys.horizon).abs() < 1e-15);
        }
    }

    #[test]
    fn constraint_set_is_invariant() {
        let sys = LinearSystem::sample(&config(5, 10), &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        // C5 has irreps 0 (trivial), 1 and 2 (complex): two orbits of 5 distinct normals.
        assert_eq!(sys.constraints.len(), 2 * 5);
        for c in &sys.constraints {
            assert!((c.normal.norm() - 1.0).abs() < 1e-12);
            for g in sys.rep.group().elements() {
                let moved = sys.rep.matrix(g) * &c.normal;
                assert!(
                    sys.constraints.iter().any(|d| (&d.normal - &moved).norm() < 1e-9 && d.offset == c.offset),
                    "rho(g) n is not a constraint normal"
                );
            }
        }
        // C10, one regular copy: frequencies 1 and 3 have orbits of 10, 2 and 4 of 5 (rotations
        // by multiples of 4 pi / 10); the sign irrep's subspace is one-dimensional: none.
        let sys = LinearSystem::sample(&config(10, 10), &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        assert_eq!(sys.constraints.len(), 10 + 5 + 10 + 5);
    }

    #[test]
    fn transformed_trajectory_is_a_trajectory() {
        // Noiseless, and with the noise transformed along: g maps trajectories to trajectories,
        // constraint projections included.
        let sys = LinearSystem::sample(&config(5, 10), &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut projected = 0;
        for noisy in [false, true] {
            for _ in 0..4 {
                let mut x0 = sys.initial_state(&mut rng);
                sys.make_feasible(&mut x0);
                let noise: Vec<DVector<f64>> =
                    (0..FRAMES).map(|_| DVector::from_fn(10, |_, _| StandardNormal.sample(&mut rng)) * 20.0).collect();
                let traj = sys.simulate_with(&x0, |k| noisy.then(|| noise[k].clone()));
                for t in 1..traj.len() {
                    let (x, y) =
                        (DVector::from_column_slice(traj.state(t - 1)), DVector::from_column_slice(traj.state(t)));
                    let free =
                        &x + (&sys.a * &x + if noisy { &noise[t] * sys.sigma } else { DVector::zeros(10) }) * sys.dt;
                    if (free - y).norm() > 1e-12 {
                        projected += 1;
                    }
                }
                for g in sys.rep.group().elements() {
                    let r = sys.rep.matrix(g);
                    let moved = traj.mapped(r.as_slice());
                    let direct = sys.simulate_with(&(r * &x0), |k| noisy.then(|| r * &noise[k]));
                    let err =
                        moved.as_slice().iter().zip(direct.as_slice()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                    assert!(err < 1e-9, "g = {g}: {err}");
                    for t in 0..traj.len() {
                        assert!(sys.feasible(&DVector::from_column_slice(direct.state(t))));
                    }
                }
            }
        }
        assert!(projected > 0, "no step hit a constraint: the test does not exercise the projections");
    }

    #[test]
    fn dataset_sizes_and_subsets() {
        let data = dataset(&LinearConfig { train_ratio: 0.1, ..config(5, 10) }).unwrap();
        assert_eq!(data.train.len(), 12);
        assert_eq!(data.val.len(), 26 * 5);
        assert_eq!(data.test.len(), 26 * 5);
        assert!(data.test.iter().all(|t| t.len() == FRAMES && t.dim() == 10));
        assert_eq!(train_subset(0.1), train_subset(0.1));
        assert_eq!(train_subset(1.0).len(), 118);
        assert_eq!(train_subset(0.05).len(), 6);
        // Same seed, same data; other seed, other data.
        let again = dataset(&LinearConfig { train_ratio: 0.1, ..config(5, 10) }).unwrap();
        assert_eq!(data.train, again.train);
        let other = dataset(&LinearConfig { train_ratio: 0.1, data_seed: 4, ..config(5, 10) }).unwrap();
        assert_ne!(data.train, other.train);
        // Validation copies are the group orbit of the first trajectory.
        let rep = data.symmetry.representation();
        let expected = data.val[0].mapped(rep.matrix(1).as_slice());
        let err =
            data.val[1].as_slice().iter().zip(expected.as_slice()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-12);
    }
}
