//! Robot symmetry descriptions: how the generators of a robot's symmetry group act on each
//! observable of its state, as signed permutations, and the state representation they define.
//!
//! # Format (JSON)
//! ```json
//! {
//!   "generators": ["sagittal", "transversal", "frontal"],
//!   "state_layout": ["joint_pos", "joint_vel", ...],
//!   "observables": {
//!     "joint_pos": {"dim": 24, "actions": {"sagittal": {"perm": [6, 7, ...], "sign": [1, -1, ...]}, ...}},
//!     ...
//!   },
//!   "subgroups": {"K4xC2": ["sagittal", "transversal", "frontal"], "K4": ["transversal", "frontal"], "C2": ["sagittal"]}
//! }
//! ```
//! Other fields (descriptions) are ignored. Generator `g` acts on an observable as
//! `(g x)[i] = sign[i] x[perm[i]]`. The state is the concatenation of the observables in
//! `state_layout` order, and a generator acts on it block-diagonally.
//!
//! A subgroup label is a group name accepted by [`Group::parse`], optionally followed by `_` and
//! a free suffix (`"K4_sagittal_transversal"` is a `K4`). Its listed generators are mapped, in
//! order, to the named group's generators ([`Group::generators`]), so for `K4xC2` the first
//! listed generator is the first `C2` factor's generator, and so on. Loading checks that the
//! images satisfy the group's relations and generate a group of the named order (the action
//! is faithful), so the subgroup is isomorphic to the named group and its irreps apply.

use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::DMatrix;
use serde::Deserialize;

use crate::error::{HarmonicsError, Result};
use crate::group::Group;
use crate::rep::{MAX_ENTRIES, Representation, SignedPermutation};

/// Names accepted by [`Robot::builtin`].
pub const BUILTIN_ROBOTS: &[&str] = &["mini_cheetah"];

/// The mini-cheetah quadruped: 46-dim state, group `K4xC2` with subgroups `K4` and `C2`.
const MINI_CHEETAH: &str = include_str!("../robots/mini_cheetah.json");

#[derive(Deserialize)]
struct RobotFile {
    generators: Vec<String>,
    state_layout: Vec<String>,
    observables: BTreeMap<String, ObservableFile>,
    subgroups: BTreeMap<String, Vec<String>>,
}

#[derive(Deserialize)]
struct ObservableFile {
    dim: usize,
    actions: BTreeMap<String, ActionFile>,
}

#[derive(Deserialize)]
struct ActionFile {
    perm: Vec<usize>,
    sign: Vec<i8>,
}

/// One observable of the state: its name, its coordinates in the state vector, and the action
/// of each robot generator on it.
#[derive(Clone, Debug)]
pub struct Observable {
    name: String,
    range: Range<usize>,
    actions: Vec<SignedPermutation>,
}

impl Observable {
    /// The name, e.g. `"joint_vel"`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its coordinates in the state vector, e.g. `24..36`.
    pub fn range(&self) -> Range<usize> {
        self.range.clone()
    }

    /// Its dimension.
    pub fn dim(&self) -> usize {
        self.range.len()
    }

    /// The action of each robot generator ([`Robot::generators`] order).
    pub fn actions(&self) -> &[SignedPermutation] {
        &self.actions
    }
}

/// A subgroup of the robot's symmetries with its state representation.
#[derive(Clone, Debug)]
pub struct Subgroup {
    label: String,
    generators: Vec<usize>,
    representation: Representation,
}

impl Subgroup {
    /// The label in the description, e.g. `"K4"` or `"K4_sagittal_transversal"`.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// The robot generators (indices into [`Robot::generators`]) mapped to the group's
    /// generators, in order.
    pub fn generators(&self) -> &[usize] {
        &self.generators
    }

    /// The abstract group (named by the label without its `_` suffix).
    pub fn group(&self) -> &Group {
        self.representation.group()
    }

    /// The representation of the group on the whole state.
    pub fn representation(&self) -> &Representation {
        &self.representation
    }
}

/// The symmetry description of a robot (see the module documentation), validated.
#[derive(Clone, Debug)]
pub struct Robot {
    generators: Vec<String>,
    observables: Vec<Observable>,
    subgroups: Vec<Subgroup>,
}

impl Robot {
    /// A description built into the crate: `"mini_cheetah"` (see [`BUILTIN_ROBOTS`]).
    pub fn builtin(name: &str) -> Result<Robot> {
        match name {
            "mini_cheetah" => Robot::from_json(MINI_CHEETAH),
            _ => Err(HarmonicsError::UnknownRobot { name: name.to_string(), known: BUILTIN_ROBOTS.join(", ") }),
        }
    }

    /// Parses and validates a description: every layout entry is a defined observable and every
    /// observable is in the layout exactly once; every observable has a valid signed permutation
    /// of its dimension for every generator and no others; every subgroup label names a group
    /// whose generator count matches, and the subgroup's action is a faithful representation.
    pub fn from_json(text: &str) -> Result<Robot> {
        let file: RobotFile = serde_json::from_str(text)?;
        let invalid = |reason: String| HarmonicsError::InvalidRobot(reason);
        if file.generators.is_empty() {
            return Err(invalid("no generators".into()));
        }
        let generator_index = |name: &str| file.generators.iter().position(|g| g == name);
        for (i, g) in file.generators.iter().enumerate() {
            if generator_index(g) != Some(i) {
                return Err(invalid(format!("generator {g:?} listed twice")));
            }
        }
        if let Some(name) = file.observables.keys().find(|name| !file.state_layout.contains(name)) {
            return Err(invalid(format!("observable {name:?} is not in state_layout")));
        }
        let mut observables: Vec<Observable> = Vec::new();
        let mut offset = 0;
        for name in &file.state_layout {
            if observables.iter().any(|o| &o.name == name) {
                return Err(invalid(format!("observable {name:?} appears twice in state_layout")));
            }
            let obs = file
                .observables
                .get(name)
                .ok_or_else(|| invalid(format!("state_layout entry {name:?} is not an observable")))?;
            if let Some(g) = obs.actions.keys().find(|g| generator_index(g).is_none()) {
                return Err(invalid(format!("observable {name:?}: action for unknown generator {g:?}")));
            }
            let actions = file
                .generators
                .iter()
                .map(|g| {
                    let action = obs
                        .actions
                        .get(g)
                        .ok_or_else(|| invalid(format!("observable {name:?} has no action for generator {g:?}")))?;
                    let p = SignedPermutation::new(action.perm.clone(), action.sign.clone())
                        .map_err(|e| invalid(format!("observable {name:?}, generator {g:?}: {e}")))?;
                    if p.dim() != obs.dim {
                        return Err(invalid(format!(
                            "observable {name:?}, generator {g:?}: action has dimension {}, observable {}",
                            p.dim(),
                            obs.dim
                        )));
                    }
                    Ok(p)
                })
                .collect::<Result<Vec<_>>>()?;
            observables.push(Observable { name: name.clone(), range: offset..offset + obs.dim, actions });
            offset += obs.dim;
        }
        if observables.is_empty() {
            return Err(invalid("empty state_layout".into()));
        }
        // Dense matrices of the state's dimension, one per generator: bounded before they are made.
        let entries = offset.checked_mul(offset).and_then(|d2| d2.checked_mul(file.generators.len()));
        if entries.is_none_or(|e| e > MAX_ENTRIES) {
            return Err(HarmonicsError::TooLarge {
                what: format!("the actions of {} generators on a state of dimension {offset}", file.generators.len()),
                size: entries.unwrap_or(usize::MAX),
                limit: MAX_ENTRIES,
            });
        }
        // The action of each generator on the whole state: block diagonal over observables.
        let state_actions: Vec<DMatrix<f64>> = (0..file.generators.len())
            .map(|g| {
                let mut m = DMatrix::zeros(offset, offset);
                for o in &observables {
                    m.view_mut((o.range.start, o.range.start), (o.dim(), o.dim())).copy_from(&o.actions[g].matrix());
                }
                m
            })
            .collect();
        let subgroups = file
            .subgroups
            .iter()
            .map(|(label, names)| {
                let generators = names
                    .iter()
                    .map(|n| {
                        generator_index(n)
                            .ok_or_else(|| invalid(format!("subgroup {label:?}: unknown generator {n:?}")))
                    })
                    .collect::<Result<Vec<_>>>()?;
                subgroup(label, generators, &state_actions).map_err(|e| invalid(format!("subgroup {label:?}: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Robot { generators: file.generators, observables, subgroups })
    }

    /// The generator names, e.g. `["sagittal", "transversal", "frontal"]`.
    pub fn generators(&self) -> &[String] {
        &self.generators
    }

    /// The observables in state-layout order; their ranges tile `0..state_dim()`.
    pub fn observables(&self) -> &[Observable] {
        &self.observables
    }

    /// The observable called `name`.
    pub fn observable(&self, name: &str) -> Result<&Observable> {
        self.observables.iter().find(|o| o.name == name).ok_or_else(|| HarmonicsError::UnknownObservable(name.into()))
    }

    /// The dimension of the state vector (46 for the mini-cheetah).
    pub fn state_dim(&self) -> usize {
        self.observables.last().map_or(0, |o| o.range.end)
    }

    /// The subgroups, sorted by label.
    pub fn subgroups(&self) -> &[Subgroup] {
        &self.subgroups
    }

    /// The subgroup labelled `label`.
    pub fn subgroup(&self, label: &str) -> Result<&Subgroup> {
        self.subgroups.iter().find(|s| s.label == label).ok_or_else(|| HarmonicsError::UnknownSubgroup {
            name: label.to_string(),
            known: self.subgroups.iter().map(|s| s.label.as_str()).collect::<Vec<_>>().join(", "),
        })
    }

    /// The representation of subgroup `label` on the whole state.
    pub fn representation(&self, label: &str) -> Result<&Representation> {
        Ok(self.subgroup(label)?.representation())
    }

    /// The representation of subgroup `label` on one observable (its diagonal block of the
    /// state representation).
    pub fn observable_representation(&self, label: &str, observable: &str) -> Result<Representation> {
        let rep = self.representation(label)?;
        let range = self.observable(observable)?.range();
        let (o, d) = (range.start, range.len());
        let matrices = rep.matrices().iter().map(|m| m.view((o, o), (d, d)).into_owned()).collect();
        Ok(Representation::from_trusted(rep.group(), matrices))
    }
}

/// Builds and checks the subgroup `label` generated by the given robot generators.
fn subgroup(label: &str, generators: Vec<usize>, state_actions: &[DMatrix<f64>]) -> Result<Subgroup> {
    let group = match Group::parse(label) {
        Ok(group) => group,
        Err(e) => match label.split_once('_') {
            Some((name, _)) => Group::parse(name)?,
            None => return Err(e),
        },
    };
    let images: Vec<DMatrix<f64>> = generators.iter().map(|&g| state_actions[g].clone()).collect();
    let representation = match state_actions.first() {
        Some(m) if images.is_empty() && group.generators().is_empty() => Representation::trivial(&group, m.nrows())?,
        _ => Representation::from_generators(&group, &images)?,
    };
    if !images.is_empty() {
        let image_order = Representation::generated_by(&images, group.order())?.group().order();
        if image_order != group.order() {
            return Err(HarmonicsError::NotARepresentation {
                group: group.name().to_string(),
                reason: format!(
                    "the generators generate a group of order {image_order}, not {} (the action is not faithful)",
                    group.order()
                ),
            });
        }
    }
    Ok(Subgroup { label: label.to_string(), generators, representation })
}
