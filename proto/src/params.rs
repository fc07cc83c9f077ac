//! The one list of job parameters: every field of a job spec's `system`, `model` and
//! `training` sections, with the column that holds it in the results database.
//!
//! The sweep keys ([`crate::sweep::axis_path`]), the result filters and columns of `dha
//! results` and the generated columns of the database's `jobs` table are all this list: the
//! sweep parser and the result reader read it directly, and the coordinator's tests check the
//! migrations against it (column name, SQL type and the JSON path it is generated from).

/// A section of a job spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Section {
    System,
    Model,
    Training,
}

impl Section {
    pub const ALL: [Section; 3] = [Section::System, Section::Model, Section::Training];

    pub fn as_str(self) -> &'static str {
        match self {
            Section::System => "system",
            Section::Model => "model",
            Section::Training => "training",
        }
    }

    pub fn parse(name: &str) -> Option<Section> {
        Section::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

/// The SQL type of a parameter's column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SqlType {
    Integer,
    Real,
    /// Strings, and lists (stored as JSON text).
    Text,
}

impl SqlType {
    pub fn as_str(self) -> &'static str {
        match self {
            SqlType::Integer => "INTEGER",
            SqlType::Real => "REAL",
            SqlType::Text => "TEXT",
        }
    }
}

/// One job parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Param {
    pub section: Section,
    /// The field in the section (`group`, `kind`, `lr`).
    pub field: &'static str,
    /// The generated column of the `jobs` table (`group_name`, `model`, `lr`).
    pub column: &'static str,
    pub sql: SqlType,
    /// The value a spec that leaves the field out means (the column reads it for them).
    pub default: Option<&'static str>,
}

impl Param {
    /// `section.field`, the path sweep files and filters use.
    pub fn path(&self) -> String {
        format!("{}.{}", self.section.as_str(), self.field)
    }

    /// The SQLite JSON path the column is generated from (`$.system.group`).
    pub fn json_path(&self) -> String {
        format!("$.{}.{}", self.section.as_str(), self.field)
    }

    /// The SQL expression the column is generated as: the value at [`Param::json_path`], or the
    /// default when the spec leaves the field out.
    pub fn sql_expr(&self) -> String {
        match self.default {
            None => format!("spec ->> '{}'", self.json_path()),
            Some(d) => format!("coalesce(spec ->> '{}', '{d}')", self.json_path()),
        }
    }
}

const fn p(section: Section, field: &'static str, column: &'static str, sql: SqlType) -> Param {
    Param { section, field, column, sql, default: None }
}

/// A parameter whose field specs may leave out, meaning `default`.
const fn pd(section: Section, field: &'static str, column: &'static str, default: &'static str) -> Param {
    Param { section, field, column, sql: SqlType::Text, default: Some(default) }
}

use Section::{Model, System, Training};
use SqlType::{Integer, Real, Text};

/// Every job parameter, in display order (system, model, training).
pub const PARAMS: [Param; 31] = [
    p(System, "kind", "system", Text),
    p(System, "group", "group_name", Text),
    p(System, "state_dim", "state_dim", Integer),
    p(System, "noise_level", "noise_level", Integer),
    p(System, "n_constraints", "n_constraints", Integer),
    p(System, "train_ratio", "train_ratio", Real),
    p(System, "data_seed", "data_seed", Integer),
    p(System, "terrain", "terrain", Text),
    p(System, "path", "path", Text),
    p(System, "train_trajectories", "train_trajectories", Text),
    p(System, "sleep_ms", "sleep_ms", Integer),
    p(System, "metric_points", "metric_points", Integer),
    p(System, "fail", "fail", Text),
    p(System, "model_bytes", "model_bytes", Integer),
    p(Model, "kind", "model", Text),
    p(Model, "latent_ratio", "latent_ratio", Real),
    p(Model, "hidden", "hidden", Integer),
    p(Model, "layers", "layers", Integer),
    p(Model, "activation", "activation", Text),
    p(Model, "latent_weight", "latent_weight", Real),
    p(Training, "epochs", "epochs", Integer),
    p(Training, "batch_size", "batch_size", Integer),
    p(Training, "lr", "lr", Real),
    p(Training, "horizon", "horizon", Integer),
    p(Training, "eval_horizon", "eval_horizon", Integer),
    p(Training, "test_horizon", "test_horizon", Integer),
    p(Training, "patience", "patience", Integer),
    p(Training, "val_every", "val_every", Integer),
    pd(Training, "precision", "precision", "f32"),
    pd(Training, "validation_precision", "validation_precision", "f32"),
    p(Training, "checkpoint_every", "checkpoint_every", Integer),
];

/// The fields of a section, in order.
pub fn fields(section: Section) -> impl Iterator<Item = &'static str> {
    PARAMS.iter().filter(move |p| p.section == section).map(|p| p.field)
}

/// The parameter at `section.field`.
pub fn find(section: Section, field: &str) -> Option<&'static Param> {
    PARAMS.iter().find(|p| p.section == section && p.field == field)
}

/// The parameter a short name (`group`, `model`, `lr`) or a path (`system.group`) names:
/// a path names its field; a short name is the field of the first section that has it, except
/// `model` (the model kind) and `system` (the system kind); `kind` alone is ambiguous.
pub fn lookup(key: &str) -> Option<&'static Param> {
    if let Some((section, field)) = key.split_once('.') {
        return find(Section::parse(section)?, field);
    }
    match key {
        "model" => find(Model, "kind"),
        "system" => find(System, "kind"),
        "kind" => None,
        _ => PARAMS.iter().find(|p| p.field == key),
    }
}

/// The parameter stored in `column`.
pub fn by_column(column: &str) -> Option<&'static Param> {
    PARAMS.iter().find(|p| p.column == column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_resolve() {
        for (i, a) in PARAMS.iter().enumerate() {
            for b in &PARAMS[..i] {
                assert_ne!(a.column, b.column, "column {} twice", a.column);
                assert_ne!(a.path(), b.path(), "path {} twice", a.path());
            }
            assert_eq!(lookup(&a.path()), Some(a));
            assert_eq!(by_column(a.column), Some(a));
        }
        assert_eq!(lookup("group").map(|p| p.column), Some("group_name"));
        assert_eq!(lookup("model").map(|p| p.column), Some("model"));
        assert_eq!(lookup("lr").map(|p| p.path()), Some("training.lr".to_owned()));
        assert_eq!(lookup("kind"), None);
        assert_eq!(lookup("training.nope"), None);
        assert_eq!(lookup("nope.lr"), None);
    }
}
