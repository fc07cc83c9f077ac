//! The job spec: everything that determines one training run.
//!
//! A [`JobSpec`] is complete and validated: every field has its value, defaults included, so the
//! spec (with its seed) alone determines the run's numbers on one machine. Users write partial
//! specs ([`JobDraft`], the same shape with optional fields); [`JobDraft::resolve`] fills the
//! defaults of SPEC section 7 (which depend on the system and the model kind) and validates.
//! The model's and the training's hyper-parameters are the vocabulary's ([`ModelSpec`],
//! [`TrainingSpec`], from `dha-vocab`), which the trainer takes as they are; this module adds
//! the system, the seed, the drafts with their defaults, validation and the job's identity.
//!
//! Since protocol version 1.

pub use dha_vocab::{Activation, ModelKind, ModelSpec, Precision, TrainingSpec};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Groups the mini-cheetah state representation supports (the robot's group and the two
/// subgroups the paper used).
pub const MINI_CHEETAH_GROUPS: [&str; 3] = ["K4xC2", "K4", "C2"];
/// Recordings shipped in the data directory.
pub const MINI_CHEETAH_TERRAINS: [&str; 2] = ["flat", "uneven_hard_squares"];
/// Dimension of the mini-cheetah state (joint_pos 24, joint_vel 12, base_z 1, base_vel 3,
/// base_ori 3, base_ang_vel 3).
pub const MINI_CHEETAH_STATE_DIM: usize = 46;
/// Frames of one synthetic trajectory (horizon T with dt = 0.005 T, both ends included).
pub const LINEAR_TRAJECTORY_FRAMES: usize = 200;

/// A complete, validated job.
///
/// Deserialising validates ([`JobSpec::validate`]): a spec that arrives in a lease, from the
/// database or from a spool file is as checked as one resolved from a draft, so no invalid spec
/// reaches the trainer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobSpec {
    pub system: SystemSpec,
    pub model: ModelSpec,
    pub training: TrainingSpec,
    /// Seed of model initialisation and mini-batch order. Data subsets have their own seeds.
    pub seed: u64,
}

/// The wire form of a [`JobSpec`], before validation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UncheckedJobSpec {
    system: SystemSpec,
    model: ModelSpec,
    training: TrainingSpec,
    seed: u64,
}

impl<'de> Deserialize<'de> for JobSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<JobSpec, D::Error> {
        let u = UncheckedJobSpec::deserialize(d)?;
        let spec = JobSpec { system: u.system, model: u.model, training: u.training, seed: u.seed };
        spec.validate().map_err(serde::de::Error::custom)?;
        Ok(spec)
    }
}

/// The dynamical system (dataset) a job learns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SystemSpec {
    /// Synthetic constrained symmetric linear system (SPEC 3.1).
    Linear {
        /// A cyclic group `C<n>`.
        group: String,
        /// `m |G|` for m copies of the regular representation.
        state_dim: usize,
        /// 0..=9; sigma = 0.0025 T noise_level.
        noise_level: u32,
        /// Constraint orbits per non-trivial isotypic subspace.
        n_constraints: usize,
        /// Fraction of the 118 training trajectories kept, in (0, 1].
        train_ratio: f64,
        /// Seed of the system (A, constraints) and of its trajectories.
        data_seed: u64,
    },
    /// Mini-cheetah closed-loop trotting recordings (SPEC 3.2).
    MiniCheetah {
        terrain: String,
        /// `K4xC2`, `K4` or `C2`.
        group: String,
        /// Fraction of the training time span kept, in (0, 1].
        train_ratio: f64,
    },
    /// Recorded trajectories a user brings: a directory with `train.npy`, `val.npy`,
    /// `test.npy` and a `dataset.json` (dt, group, state representation; see the README).
    /// Since protocol version 1 (a new kind; older workers reject it as an unknown variant).
    Trajectories {
        /// The dataset directory. A relative path is resolved against the worker's data
        /// directory (`--data-dir`, else `DHA_DATA_DIR`, else the repository's `data/`).
        path: String,
        /// The model's group: one the dataset declares (its group or one of its subgroups);
        /// absent for the dataset's own group.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        group: Option<String>,
        /// Fraction of the training trajectories kept, in (0, 1], drawn with the job's seed.
        train_ratio: f64,
        /// Exactly these training trajectories (indices into `train.npy`) instead of a drawn
        /// fraction; `train_ratio` must then be 1.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        train_trajectories: Option<Vec<u32>>,
    },
    /// No training: sleeps and emits metric points. For orchestration tests and benchmarks.
    Noop {
        /// Total time the job takes.
        sleep_ms: u64,
        /// Metric points emitted, evenly over the sleep.
        metric_points: u64,
        /// Make the job fail this way instead of completing.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fail: Option<NoopFailure>,
        /// Deliver a stand-in model file with a payload of this many bytes (none when absent).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        model_bytes: Option<u64>,
    },
}

/// How a no-op job fails on purpose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoopFailure {
    /// Reports a diverged (NaN) loss.
    Nan,
    /// Reports invalid input data.
    BadData,
}

/// A job as users write it: the shape of [`JobSpec`] with every defaultable field optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobDraft {
    pub system: Option<SystemDraft>,
    #[serde(default)]
    pub model: ModelDraft,
    #[serde(default)]
    pub training: TrainingDraft,
    pub seed: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SystemDraft {
    Linear {
        group: Option<String>,
        state_dim: Option<usize>,
        noise_level: Option<u32>,
        n_constraints: Option<usize>,
        train_ratio: Option<f64>,
        data_seed: Option<u64>,
    },
    MiniCheetah {
        terrain: Option<String>,
        group: Option<String>,
        train_ratio: Option<f64>,
    },
    Trajectories {
        path: Option<String>,
        group: Option<String>,
        train_ratio: Option<f64>,
        train_trajectories: Option<Vec<u32>>,
    },
    Noop {
        sleep_ms: Option<u64>,
        metric_points: Option<u64>,
        fail: Option<NoopFailure>,
        model_bytes: Option<u64>,
    },
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDraft {
    pub kind: Option<ModelKind>,
    pub latent_ratio: Option<f64>,
    pub hidden: Option<usize>,
    pub layers: Option<usize>,
    pub activation: Option<Activation>,
    pub latent_weight: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingDraft {
    pub epochs: Option<u32>,
    pub batch_size: Option<usize>,
    pub lr: Option<f64>,
    pub horizon: Option<usize>,
    pub eval_horizon: Option<usize>,
    pub test_horizon: Option<usize>,
    pub patience: Option<u32>,
    pub val_every: Option<u32>,
    pub precision: Option<Precision>,
    pub validation_precision: Option<Precision>,
    pub checkpoint_every: Option<u32>,
}

/// A field of a job spec that is missing or impossible. `field` is the dotted path
/// (`system.state_dim`), so callers can point at the place it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SpecError {
    pub field: String,
    pub message: String,
}

impl SpecError {
    fn new(field: &str, message: impl Into<String>) -> Self {
        SpecError { field: field.to_owned(), message: message.into() }
    }
}

/// Which defaults of SPEC section 7 apply.
#[derive(Clone, Copy)]
enum Family {
    Synthetic,
    MiniCheetah,
}

impl JobDraft {
    /// Parses a job from JSON, naming the field of any error.
    pub fn from_json(text: &str) -> Result<JobDraft, SpecError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." || path.is_empty() { "job".to_owned() } else { path };
            SpecError { field, message: e.into_inner().to_string() }
        })
    }

    /// Fills the defaults and validates. The defaults reproduce the paper's reference
    /// implementation: synthetic systems ELU, hidden 128, batch 1024, H = 2, 300 epochs,
    /// patience 50, validation H = 20, test H = 99, latent ratio 3; mini-cheetah ReLU, hidden 256,
    /// batch 512, H = 30, 200 epochs, patience 30, test H = 100, latent ratio 5; latent weight 1.0
    /// for DAE and DAE_aug, 0.1 for eDAE; 5 layers, lr 1e-3, validation every 2 epochs.
    pub fn resolve(&self) -> Result<JobSpec, SpecError> {
        let system = self.system.as_ref().ok_or_else(|| SpecError::new("system", "missing (set system.kind)"))?;
        let (system, family) = resolve_system(system)?;
        let m = &self.model;
        let kind = m.kind.unwrap_or(ModelKind::Dae);
        let model = ModelSpec {
            kind,
            latent_ratio: m.latent_ratio.unwrap_or(match family {
                Family::Synthetic => 3.0,
                Family::MiniCheetah => 5.0,
            }),
            hidden: m.hidden.unwrap_or(match family {
                Family::Synthetic => 128,
                Family::MiniCheetah => 256,
            }),
            layers: m.layers.unwrap_or(5),
            activation: m.activation.unwrap_or(match family {
                Family::Synthetic => Activation::Elu,
                Family::MiniCheetah => Activation::Relu,
            }),
            latent_weight: m.latent_weight.unwrap_or(default_latent_weight(kind)),
        };
        let t = &self.training;
        let training = match family {
            Family::Synthetic => TrainingSpec {
                epochs: t.epochs.unwrap_or(300),
                batch_size: t.batch_size.unwrap_or(1024),
                lr: t.lr.unwrap_or(1e-3),
                horizon: t.horizon.unwrap_or(2),
                eval_horizon: t.eval_horizon.unwrap_or(20),
                test_horizon: t.test_horizon.unwrap_or(99),
                patience: t.patience.unwrap_or(50),
                val_every: t.val_every.unwrap_or(2),
                precision: t.precision.unwrap_or_default(),
                validation_precision: t.validation_precision.unwrap_or_default(),
                checkpoint_every: t.checkpoint_every,
            },
            Family::MiniCheetah => TrainingSpec {
                epochs: t.epochs.unwrap_or(200),
                batch_size: t.batch_size.unwrap_or(512),
                lr: t.lr.unwrap_or(1e-3),
                horizon: t.horizon.unwrap_or(30),
                eval_horizon: t.eval_horizon.unwrap_or(30),
                test_horizon: t.test_horizon.unwrap_or(100),
                patience: t.patience.unwrap_or(30),
                val_every: t.val_every.unwrap_or(2),
                precision: t.precision.unwrap_or_default(),
                validation_precision: t.validation_precision.unwrap_or_default(),
                checkpoint_every: t.checkpoint_every,
            },
        };
        let spec = JobSpec { system, model, training, seed: self.seed.unwrap_or(0) };
        spec.validate()?;
        Ok(spec)
    }
}

/// The latent loss weight the paper's code used for a model kind: 0.1 for the eDAE, 1.0 for
/// the DAE and DAE_aug (SPEC 7).
pub fn default_latent_weight(kind: ModelKind) -> f64 {
    match kind {
        ModelKind::Edae => 0.1,
        ModelKind::Dae | ModelKind::DaeAug => 1.0,
    }
}

fn required<T: Clone>(value: &Option<T>, field: &str) -> Result<T, SpecError> {
    value.clone().ok_or_else(|| SpecError::new(field, "missing"))
}

fn resolve_system(draft: &SystemDraft) -> Result<(SystemSpec, Family), SpecError> {
    Ok(match draft {
        SystemDraft::Linear { group, state_dim, noise_level, n_constraints, train_ratio, data_seed } => (
            SystemSpec::Linear {
                group: required(group, "system.group")?,
                state_dim: required(state_dim, "system.state_dim")?,
                noise_level: noise_level.unwrap_or(2),
                n_constraints: n_constraints.unwrap_or(1),
                train_ratio: train_ratio.unwrap_or(1.0),
                data_seed: data_seed.unwrap_or(0),
            },
            Family::Synthetic,
        ),
        SystemDraft::MiniCheetah { terrain, group, train_ratio } => (
            SystemSpec::MiniCheetah {
                terrain: terrain.clone().unwrap_or_else(|| "flat".to_owned()),
                group: group.clone().unwrap_or_else(|| "K4xC2".to_owned()),
                train_ratio: train_ratio.unwrap_or(1.0),
            },
            Family::MiniCheetah,
        ),
        SystemDraft::Trajectories { path, group, train_ratio, train_trajectories } => (
            SystemSpec::Trajectories {
                path: required(path, "system.path")?,
                group: group.clone(),
                train_ratio: train_ratio.unwrap_or(1.0),
                train_trajectories: train_trajectories.clone(),
            },
            Family::Synthetic,
        ),
        SystemDraft::Noop { sleep_ms, metric_points, fail, model_bytes } => (
            SystemSpec::Noop {
                sleep_ms: sleep_ms.unwrap_or(0),
                metric_points: metric_points.unwrap_or(0),
                fail: *fail,
                model_bytes: *model_bytes,
            },
            Family::Synthetic,
        ),
    })
}

/// The order n of a cyclic group name `C<n>`, if it is one.
pub fn cyclic_order(name: &str) -> Option<usize> {
    let digits = name.strip_prefix('C')?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) || digits.starts_with('0') {
        return None;
    }
    digits.parse().ok().filter(|&n| n >= 1)
}

fn check(ok: bool, field: &str, message: impl FnOnce() -> String) -> Result<(), SpecError> {
    if ok { Ok(()) } else { Err(SpecError::new(field, message())) }
}

fn check_ratio(value: f64, field: &str) -> Result<(), SpecError> {
    check(value > 0.0 && value <= 1.0, field, || format!("must be in (0, 1], got {value}"))
}

impl JobSpec {
    /// Checks every field against what a run can do; the error names the field.
    pub fn validate(&self) -> Result<(), SpecError> {
        let state_dim = match &self.system {
            SystemSpec::Linear { group, state_dim, noise_level, n_constraints, train_ratio, .. } => {
                let order = cyclic_order(group).ok_or_else(|| {
                    SpecError::new(
                        "system.group",
                        format!(
                            "unknown group `{group}` for a linear system: expected a cyclic group C<n>, n >= 1 (e.g. C5, C10)"
                        ),
                    )
                })?;
                check(*state_dim > 0 && state_dim % order == 0, "system.state_dim", || {
                    format!(
                        "must be a positive multiple of |{group}| = {order} (copies of the regular representation), got {state_dim}"
                    )
                })?;
                check(*noise_level <= 9, "system.noise_level", || format!("must be in 0..=9, got {noise_level}"))?;
                check(*n_constraints <= 16, "system.n_constraints", || {
                    format!("must be in 0..=16, got {n_constraints}")
                })?;
                check_ratio(*train_ratio, "system.train_ratio")?;
                Some(*state_dim)
            }
            SystemSpec::MiniCheetah { terrain, group, train_ratio } => {
                check(MINI_CHEETAH_TERRAINS.contains(&terrain.as_str()), "system.terrain", || {
                    format!("unknown terrain `{terrain}`: expected one of {}", MINI_CHEETAH_TERRAINS.join(", "))
                })?;
                check(MINI_CHEETAH_GROUPS.contains(&group.as_str()), "system.group", || {
                    format!(
                        "unknown group `{group}` for the mini-cheetah: expected one of {}",
                        MINI_CHEETAH_GROUPS.join(", ")
                    )
                })?;
                check_ratio(*train_ratio, "system.train_ratio")?;
                Some(MINI_CHEETAH_STATE_DIM)
            }
            SystemSpec::Trajectories { path, group, train_ratio, train_trajectories } => {
                check(!path.trim().is_empty(), "system.path", || "must name the dataset directory".to_owned())?;
                if let Some(g) = group {
                    check(!g.is_empty(), "system.group", || {
                        "must not be empty (leave it out for the dataset's group)".to_owned()
                    })?;
                }
                check_ratio(*train_ratio, "system.train_ratio")?;
                if let Some(idx) = train_trajectories {
                    check(!idx.is_empty(), "system.train_trajectories", || {
                        "must name at least one trajectory".to_owned()
                    })?;
                    if let Some((k, i)) = idx.iter().enumerate().find(|(k, i)| idx[..*k].contains(i)) {
                        return Err(SpecError::new(
                            "system.train_trajectories",
                            format!(
                                "trajectory {i} is listed twice (at positions {} and {k})",
                                idx.iter().position(|j| j == i).unwrap_or(0)
                            ),
                        ));
                    }
                    check(*train_ratio == 1.0, "system.train_ratio", || {
                        format!(
                            "is {train_ratio}, but system.train_trajectories already chooses the training trajectories: set one of the two"
                        )
                    })?;
                }
                None
            }
            SystemSpec::Noop { sleep_ms, metric_points, model_bytes, .. } => {
                check(*sleep_ms <= 24 * 3600 * 1000, "system.sleep_ms", || format!("at most one day, got {sleep_ms}"))?;
                check(*metric_points <= 100_000_000, "system.metric_points", || {
                    format!("at most 1e8, got {metric_points}")
                })?;
                check(model_bytes.is_none_or(|b| b <= 1 << 32), "system.model_bytes", || {
                    format!("at most 2^32, got {}", model_bytes.unwrap_or(0))
                })?;
                None
            }
        };
        let m = &self.model;
        check(
            m.latent_ratio.is_finite() && m.latent_ratio > 0.0 && m.latent_ratio <= 64.0,
            "model.latent_ratio",
            || format!("must be in (0, 64], got {}", m.latent_ratio),
        )?;
        check((1..=65536).contains(&m.hidden), "model.hidden", || format!("must be in 1..=65536, got {}", m.hidden))?;
        check((2..=32).contains(&m.layers), "model.layers", || {
            format!("must be in 2..=32 (hidden layers plus a linear head), got {}", m.layers)
        })?;
        check(m.latent_weight.is_finite() && m.latent_weight >= 0.0, "model.latent_weight", || {
            format!("must be finite and >= 0, got {}", m.latent_weight)
        })?;
        let t = &self.training;
        check(t.epochs >= 1, "training.epochs", || "must be >= 1".to_owned())?;
        check(t.batch_size >= 1, "training.batch_size", || "must be >= 1".to_owned())?;
        check(t.lr.is_finite() && t.lr > 0.0, "training.lr", || format!("must be finite and > 0, got {}", t.lr))?;
        check(t.horizon >= 1, "training.horizon", || "must be >= 1".to_owned())?;
        check(t.eval_horizon >= 1, "training.eval_horizon", || "must be >= 1".to_owned())?;
        check(t.test_horizon >= 1, "training.test_horizon", || "must be >= 1".to_owned())?;
        check(t.val_every >= 1, "training.val_every", || "must be >= 1".to_owned())?;
        if let SystemSpec::Linear { .. } = self.system {
            for (h, field) in [
                (t.horizon, "training.horizon"),
                (t.eval_horizon, "training.eval_horizon"),
                (t.test_horizon, "training.test_horizon"),
            ] {
                check(h < LINEAR_TRAJECTORY_FRAMES, field, || {
                    format!(
                        "a window of {} states does not fit a trajectory of {LINEAR_TRAJECTORY_FRAMES} frames",
                        h + 1
                    )
                })?;
            }
        }
        if let Some(dim) = state_dim {
            let latent = self.latent_dim(dim);
            check(latent <= 65536, "model.latent_ratio", || {
                format!("gives a latent dimension of {latent}, more than 65536")
            })?;
        }
        Ok(())
    }

    /// This job with `change` applied, validated again: the way to derive one job from another
    /// (a benchmark's shorter budget, say) without holding a spec no check has seen.
    pub fn modified(&self, change: impl FnOnce(&mut JobSpec)) -> Result<JobSpec, SpecError> {
        let mut spec = self.clone();
        change(&mut spec);
        spec.validate()?;
        Ok(spec)
    }

    /// |Z| = ceil(latent_ratio |X|) ([`ModelSpec::latent_dim`]).
    pub fn latent_dim(&self, state_dim: usize) -> usize {
        self.model.latent_dim(state_dim)
    }

    /// The hidden width actually used ([`ModelSpec::effective_hidden`]): `model.hidden`, raised
    /// to the next power of two when |Z| exceeds it (|Z| = 150 with hidden 128 gives 256).
    pub fn effective_hidden(&self, state_dim: usize) -> usize {
        self.model.effective_hidden(state_dim)
    }

    /// Canonical hash of everything but the seed: two jobs with the same hash and seed are the
    /// same job. SHA-256, lowercase hex, of the canonical form: the compact JSON (no spaces) of
    /// the spec with seed 0, object keys in the declaration order of the types above
    /// (`system`, `model`, `training`, `seed`; `system` starts with its `kind` tag), optional
    /// fields omitted when absent, numbers as serde_json writes them (`2` for integers, `0.1`,
    /// `1.0` for floats). This form is part of the database's identity of every job: reordering,
    /// renaming or retyping a field changes it, and `canonical_form_is_pinned` fails.
    pub fn config_hash(&self) -> String {
        let mut unseeded = self.clone();
        unseeded.seed = 0;
        // Operational, not part of what a job computes.
        unseeded.training.checkpoint_every = None;
        let canonical = serde_json::to_vec(&unseeded).expect("a job spec always serialises");
        let digest = Sha256::digest(&canonical);
        digest.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The group the job's data and model use, if any.
    pub fn group(&self) -> Option<&str> {
        match &self.system {
            SystemSpec::Linear { group, .. } | SystemSpec::MiniCheetah { group, .. } => Some(group),
            SystemSpec::Trajectories { group, .. } => group.as_deref(),
            SystemSpec::Noop { .. } => None,
        }
    }

    /// Short system kind name: `linear`, `mini_cheetah`, `trajectories` or `noop`.
    pub fn system_kind(&self) -> &'static str {
        match self.system {
            SystemSpec::Linear { .. } => "linear",
            SystemSpec::MiniCheetah { .. } => "mini_cheetah",
            SystemSpec::Trajectories { .. } => "trajectories",
            SystemSpec::Noop { .. } => "noop",
        }
    }

    /// Parses and resolves a job JSON file's text.
    pub fn from_json(text: &str) -> Result<JobSpec, SpecError> {
        JobDraft::from_json(text)?.resolve()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn linear(extra: &str) -> Result<JobSpec, SpecError> {
        JobSpec::from_json(&format!(r#"{{"system": {{"kind": "linear", "group": "C10", "state_dim": 30 {extra}}}}}"#))
    }

    #[test]
    fn defaults_follow_the_paper() {
        let spec = linear("").unwrap();
        assert_eq!(spec.model.hidden, 128);
        assert_eq!(spec.model.activation, Activation::Elu);
        assert_eq!(spec.training.batch_size, 1024);
        assert_eq!(spec.training.test_horizon, 99);
        assert_eq!(spec.latent_dim(30), 90);
        let edae = JobSpec::from_json(r#"{"system": {"kind": "mini_cheetah"}, "model": {"kind": "edae"}, "seed": 3}"#)
            .unwrap();
        assert_eq!(edae.model.latent_weight, 0.1);
        assert_eq!(edae.model.hidden, 256);
        assert_eq!(edae.training.horizon, 30);
        assert_eq!(edae.latent_dim(46), 230);
        assert_eq!(edae.effective_hidden(46), 256);
        assert_eq!(edae.seed, 3);
    }

    #[test]
    fn hidden_width_rule() {
        let spec = JobSpec::from_json(r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 50}}"#).unwrap();
        assert_eq!(spec.latent_dim(50), 150);
        assert_eq!(spec.effective_hidden(50), 256);
    }

    #[test]
    fn errors_name_the_field() {
        let err = linear(r#", "nosie_level": 3"#).unwrap_err();
        assert_eq!(err.field, "system");
        assert!(err.message.contains("nosie_level"), "{err}");
        let err = linear(r#", "noise_level": 12"#).unwrap_err();
        assert_eq!(err.field, "system.noise_level");
        let err = JobSpec::from_json(r#"{"system": {"kind": "linear", "group": "D4", "state_dim": 8}}"#).unwrap_err();
        assert_eq!(err.field, "system.group");
        let err = JobSpec::from_json(r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 12}}"#).unwrap_err();
        assert_eq!(err.field, "system.state_dim");
        let err = JobSpec::from_json(
            r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "model": {"hidden": "x"}}"#,
        )
        .unwrap_err();
        assert_eq!(err.field, "model.hidden");
        let err = JobSpec::from_json(r#"{"system": {"kind": "mini_cheetah", "group": "C3"}}"#).unwrap_err();
        assert_eq!(err.field, "system.group");
    }

    #[test]
    fn hash_ignores_seed_only() {
        let a = linear("").unwrap();
        let mut b = a.clone();
        b.seed = 7;
        assert_eq!(a.config_hash(), b.config_hash());
        b.model.hidden = 64;
        assert_ne!(a.config_hash(), b.config_hash());
        assert_eq!(a.config_hash().len(), 64);
    }

    #[test]
    fn resolved_spec_round_trips() {
        let a = linear(r#", "train_ratio": 0.1"#).unwrap();
        let text = serde_json::to_string(&a).unwrap();
        assert_eq!(JobSpec::from_json(&text).unwrap(), a);
        let strict: JobSpec = serde_json::from_str(&text).unwrap();
        assert_eq!(strict, a);
    }

    #[test]
    fn canonical_form_is_pinned() {
        // The identity of jobs across releases: resubmitting a sweep after an upgrade must find
        // its jobs again. If this fails, the canonical form changed: either undo the change or
        // migrate the database's config_hash column.
        let specs = [
            (
                r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30, "train_ratio": 0.1}, "model": {"kind": "edae", "latent_ratio": 2}, "seed": 7}"#,
                r#"{"system":{"kind":"linear","group":"C10","state_dim":30,"noise_level":2,"n_constraints":1,"train_ratio":0.1,"data_seed":0},"model":{"kind":"edae","latent_ratio":2.0,"hidden":128,"layers":5,"activation":"elu","latent_weight":0.1},"training":{"epochs":300,"batch_size":1024,"lr":0.001,"horizon":2,"eval_horizon":20,"test_horizon":99,"patience":50,"val_every":2},"seed":0}"#,
            ),
            (
                r#"{"system": {"kind": "mini_cheetah", "group": "K4", "train_ratio": 0.5}, "model": {"kind": "dae_aug"}}"#,
                r#"{"system":{"kind":"mini_cheetah","terrain":"flat","group":"K4","train_ratio":0.5},"model":{"kind":"dae_aug","latent_ratio":5.0,"hidden":256,"layers":5,"activation":"relu","latent_weight":1.0},"training":{"epochs":200,"batch_size":512,"lr":0.001,"horizon":30,"eval_horizon":30,"test_horizon":100,"patience":30,"val_every":2},"seed":0}"#,
            ),
            (
                r#"{"system": {"kind": "trajectories", "path": "reference/c10_state30", "train_trajectories": [45, 95]}, "model": {"kind": "dae", "latent_ratio": 2}}"#,
                r#"{"system":{"kind":"trajectories","path":"reference/c10_state30","train_ratio":1.0,"train_trajectories":[45,95]},"model":{"kind":"dae","latent_ratio":2.0,"hidden":128,"layers":5,"activation":"elu","latent_weight":1.0},"training":{"epochs":300,"batch_size":1024,"lr":0.001,"horizon":2,"eval_horizon":20,"test_horizon":99,"patience":50,"val_every":2},"seed":0}"#,
            ),
            (
                r#"{"system": {"kind": "noop", "sleep_ms": 5, "metric_points": 3}}"#,
                r#"{"system":{"kind":"noop","sleep_ms":5,"metric_points":3},"model":{"kind":"dae","latent_ratio":3.0,"hidden":128,"layers":5,"activation":"elu","latent_weight":1.0},"training":{"epochs":300,"batch_size":1024,"lr":0.001,"horizon":2,"eval_horizon":20,"test_horizon":99,"patience":50,"val_every":2},"seed":0}"#,
            ),
        ];
        let pinned = [
            "63327abea199942e33379c7ea283d94ecbf7d93ca03eb16778ff5eaf3ee2957c",
            "f0599c20b00022e84475efb1bb139d6cf3c27932cf5a811327aa87522246c4bc",
            "99d721d2ff67dc95d5088117b9dc61fa0ded3e71237125d4de9865f7d2681d30",
            "d9d761da47d2f6e67447561a93ed8403c3ea8844b748a9e3d65a9b44d3ad3a68",
        ];
        for ((job, canonical), hash) in specs.iter().zip(pinned) {
            let spec = JobSpec::from_json(job).unwrap();
            let mut unseeded = spec.clone();
            unseeded.seed = 0;
            assert_eq!(serde_json::to_string(&unseeded).unwrap(), *canonical);
            assert_eq!(spec.config_hash(), hash, "{job}");
        }
    }

    #[test]
    fn precision_is_part_of_the_identity_only_when_not_f32() {
        let draft = |training: &str| -> JobSpec {
            let text = format!(
                r#"{{"system": {{"kind": "linear", "group": "C5", "state_dim": 10}}, "training": {training}}}"#
            );
            serde_json::from_str::<JobDraft>(&text).unwrap().resolve().unwrap()
        };
        let (default, f32, bf16) = (draft("{}"), draft(r#"{"precision": "f32"}"#), draft(r#"{"precision": "bf16"}"#));
        assert_eq!(default.training.precision, Precision::F32);
        assert_eq!(bf16.training.precision, Precision::Bf16);
        // f32 specs serialise without the field: jobs from before it keep their config_hash.
        assert_eq!(default.config_hash(), f32.config_hash());
        assert!(!serde_json::to_string(&f32).unwrap().contains("precision"));
        assert_ne!(default.config_hash(), bf16.config_hash());
        let back: JobSpec = serde_json::from_str(&serde_json::to_string(&bf16).unwrap()).unwrap();
        assert_eq!(back, bf16);
        let err = serde_json::from_str::<JobDraft>(r#"{"training": {"precision": "fp16"}}"#).unwrap_err().to_string();
        assert!(err.contains("fp16") && err.contains("bf16"), "{err}");
        // The validation pass's precision alike: f32 leaves the identity as it was.
        let val = draft(r#"{"validation_precision": "bf16"}"#);
        assert_eq!((val.training.precision, val.training.validation_precision), (Precision::F32, Precision::Bf16));
        assert_eq!(draft(r#"{"validation_precision": "f32"}"#).config_hash(), default.config_hash());
        assert!(!serde_json::to_string(&default).unwrap().contains("validation_precision"));
        assert_ne!(val.config_hash(), default.config_hash());
        assert_ne!(val.config_hash(), bf16.config_hash());
    }

    #[test]
    fn deserialising_validates() {
        // A spec as a lease or the database carries it, with an impossible value: rejected when
        // read, with the field named, not at training time.
        let good = serde_json::to_value(linear("").unwrap()).unwrap();
        let mut bad = good.clone();
        bad["training"]["val_every"] = 0.into();
        let err = serde_json::from_value::<JobSpec>(bad).unwrap_err().to_string();
        assert!(err.contains("training.val_every"), "{err}");
        let mut bad = good.clone();
        bad["system"]["state_dim"] = 31.into();
        assert!(serde_json::from_value::<JobSpec>(bad).unwrap_err().to_string().contains("system.state_dim"));
        let mut bad = good.clone();
        bad["model"]["extra"] = 1.into();
        assert!(serde_json::from_value::<JobSpec>(bad).is_err());
        assert_eq!(serde_json::from_value::<JobSpec>(good).unwrap(), linear("").unwrap());
    }

    #[test]
    fn cyclic_names() {
        assert_eq!(cyclic_order("C10"), Some(10));
        assert_eq!(cyclic_order("C1"), Some(1));
        for bad in ["C0", "C", "C05", "Cx", "D5", "c5", "C5x"] {
            assert_eq!(cyclic_order(bad), None, "{bad}");
        }
    }
}
