//! `dha analyze`: facts about groups and representations, as one JSON object on stdout.

use std::path::PathBuf;

use anyhow::Context;
use clap::{ArgGroup, Args, Subcommand};
use dha_harmonics::{Group, IsotypicDecomposition, Representation, Robot};
use serde::Serialize;

/// Arguments of `dha analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    #[command(subcommand)]
    command: AnalyzeCommand,
}

#[derive(Debug, Subcommand)]
enum AnalyzeCommand {
    /// A group's element order and generators, its real irreps, and the isotypic decomposition of
    /// its regular representation
    ///
    /// Prints {"group", "order", "generators": [{"name", "element"}], "elements": [word, ...],
    /// "irreps": [{"id", "dim", "type"}], "regular": {"multiplicities", "max_error"}}.
    /// elements[k] is element k as a word in the generators (the order of a dataset.json's
    /// `elements`): "e" the identity, element k of C<n> is "r^k", element k + n f of D<n> is
    /// "r^k s" for f = 1; in a product AxB element (a, b) is a |B| + b, its generators numbered
    /// by factor (K4xC2: r1, r2, r3). generators are in the order of a dataset.json's
    /// `generators`. max_error is the largest entry of |Q^T rho(g) Q - block form| over all g and
    /// of |Q^T Q - I|.
    Group(GroupArgs),
    /// The isotypic decomposition of a robot's state representation under a symmetry subgroup
    ///
    /// Prints {"group", "dim", "isotypic": [{"irrep", "multiplicity", "dim"}], "max_error"},
    /// with the isotypic subspaces in order (trivial first).
    #[command(group(ArgGroup::new("source").required(true).args(["robot", "robot_file"])))]
    Rep(RepArgs),
}

#[derive(Debug, Args)]
struct GroupArgs {
    /// Group name: C<n>, D<n> (order 2n), K4, or products such as K4xC2, C2xD3, C3xC4
    #[arg(value_name = "NAME")]
    name: String,
}

#[derive(Debug, Args)]
struct RepArgs {
    /// A built-in robot description: mini_cheetah
    #[arg(long, value_name = "NAME")]
    robot: Option<String>,
    /// A robot description JSON file (the format of harmonics/robots/mini_cheetah.json)
    #[arg(long, value_name = "PATH")]
    robot_file: Option<PathBuf>,
    /// A subgroup label defined by the robot description, e.g. K4xC2, K4 or C2
    #[arg(long, value_name = "LABEL")]
    group: String,
}

#[derive(Serialize)]
struct GroupReport<'a> {
    group: &'a str,
    order: usize,
    generators: Vec<GeneratorReport>,
    elements: Vec<String>,
    irreps: Vec<IrrepReport<'a>>,
    regular: RegularReport,
}

#[derive(Serialize)]
struct GeneratorReport {
    name: String,
    element: usize,
}

#[derive(Serialize)]
struct IrrepReport<'a> {
    id: &'a str,
    dim: usize,
    #[serde(rename = "type")]
    kind: &'static str,
}

#[derive(Serialize)]
struct RegularReport {
    multiplicities: Vec<usize>,
    max_error: f64,
}

#[derive(Serialize)]
struct RepReport<'a> {
    group: &'a str,
    dim: usize,
    isotypic: Vec<IsotypicReport<'a>>,
    max_error: f64,
}

#[derive(Serialize)]
struct IsotypicReport<'a> {
    irrep: &'a str,
    multiplicity: usize,
    dim: usize,
}

/// Runs `dha analyze`.
pub fn run(args: &AnalyzeArgs) -> anyhow::Result<()> {
    match &args.command {
        AnalyzeCommand::Group(a) => group(a),
        AnalyzeCommand::Rep(a) => rep(a),
    }
}

fn group(args: &GroupArgs) -> anyhow::Result<()> {
    let group = Group::parse(&args.name)?;
    let irreps = group.irreps()?;
    let regular = Representation::regular(&group)?;
    let decomposition = IsotypicDecomposition::new(&regular)?;
    // A parsed name is built from cyclic and dihedral factors, which have names and words.
    let names = group.generator_names().context("the group's generators have no names")?;
    let elements = group.element_words().context("the group's elements have no words")?;
    print_json(&GroupReport {
        group: &args.name,
        order: group.order(),
        generators: names
            .into_iter()
            .zip(group.generators())
            .map(|(name, &element)| GeneratorReport { name, element })
            .collect(),
        elements,
        irreps: irreps.iter().map(|k| IrrepReport { id: k.id(), dim: k.dim(), kind: k.kind().as_str() }).collect(),
        regular: RegularReport {
            multiplicities: decomposition.multiplicities().to_vec(),
            max_error: decomposition.max_error(),
        },
    })
}

fn rep(args: &RepArgs) -> anyhow::Result<()> {
    let robot = match (&args.robot, &args.robot_file) {
        (_, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read robot description {}", path.display()))?;
            Robot::from_json(&text).with_context(|| format!("in {}", path.display()))?
        }
        (Some(name), None) => Robot::builtin(name)?,
        // clap requires one of the two
        (None, None) => anyhow::bail!("one of --robot or --robot-file is required"),
    };
    let representation = robot.representation(&args.group)?;
    let decomposition = IsotypicDecomposition::new(representation)?;
    let irreps = decomposition.irreps();
    print_json(&RepReport {
        group: &args.group,
        dim: representation.dim(),
        isotypic: decomposition
            .subspaces()
            .iter()
            .map(|s| IsotypicReport { irrep: irreps[s.irrep()].id(), multiplicity: s.multiplicity(), dim: s.dim() })
            .collect(),
        max_error: decomposition.max_error(),
    })
}

fn print_json(value: &impl Serialize) -> anyhow::Result<()> {
    // Rendered first, so that a write error is an io::Error `main` recognises (a closed pipe).
    let text = serde_json::to_string_pretty(value).context("rendering the report as JSON")?;
    crate::cli::out::outln!("{text}")?;
    Ok(())
}
