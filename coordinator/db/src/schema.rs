//! What the schema is: its version, and the columns of `jobs` a caller may name.
//!
//! The version of a database is the highest migration applied to it (`_sqlx_migrations`); this
//! release reads exactly the version of its last migration ([`supported_version`]). A database
//! at an older version is refused with how to migrate it (the coordinator migrates when it opens
//! a database), one at a newer version with both versions: reading a schema one does not know
//! would decode columns that may have changed meaning.

use dha_proto::params::{PARAMS, SqlType};
use sqlx::SqliteConnection;

use crate::error::{DbError, FilterError, SchemaError};

/// The SQL type of a column a filter compares with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    Integer,
    Real,
    Text,
}

impl ColumnType {
    pub fn of(sql: SqlType) -> ColumnType {
        match sql {
            SqlType::Integer => ColumnType::Integer,
            SqlType::Real => ColumnType::Real,
            SqlType::Text => ColumnType::Text,
        }
    }
}

/// A column of `jobs` that callers may filter or sort on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Column {
    pub name: &'static str,
    pub ty: ColumnType,
}

const fn column(name: &'static str, ty: ColumnType) -> Column {
    Column { name, ty }
}

/// The columns of `jobs` that are not job parameters.
pub const JOB_COLUMNS: [Column; 7] = [
    column("id", ColumnType::Integer),
    column("config_hash", ColumnType::Text),
    column("seed", ColumnType::Integer),
    column("status", ColumnType::Text),
    column("attempts", ColumnType::Integer),
    column("created_at", ColumnType::Integer),
    column("updated_at", ColumnType::Integer),
];

/// The result columns a sweep can plot (`plot.metric`), the first the default.
pub const METRICS: [&str; 2] = ["state_pred_loss", "mse"];

/// The parameter columns of `jobs` ([`PARAMS`], generated from the spec), in display order.
pub fn param_columns() -> impl Iterator<Item = Column> {
    PARAMS.iter().map(|p| column(p.column, ColumnType::of(p.sql)))
}

/// The job columns of `allowed` (names from [`JOB_COLUMNS`]) and every parameter column.
pub fn columns(allowed: &[&str]) -> impl Iterator<Item = Column> {
    JOB_COLUMNS.into_iter().filter(|c| allowed.contains(&c.name)).chain(param_columns())
}

/// The column a user's key names among [`columns`]`(allowed)`: a job column, or a parameter by
/// its column (`group_name`), short name (`group`) or path (`model.kind`).
pub fn resolve(key: &str, allowed: &[&str]) -> Result<Column, FilterError> {
    if let Some(p) = dha_proto::params::lookup(key) {
        return Ok(column(p.column, ColumnType::of(p.sql)));
    }
    columns(allowed).find(|c| c.name == key).ok_or_else(|| FilterError::UnknownKey {
        key: key.to_owned(),
        known: columns(allowed).map(|c| c.name).collect(),
    })
}

/// A value bound for a filter on a column.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Bound {
    Text(String),
    Integer(i64),
    Real(f64),
}

/// `value` as a value of `column`'s type; `key` is what the user named it.
pub(crate) fn bind(key: &str, value: &str, column: Column) -> Result<Bound, FilterError> {
    let bad = |expected| FilterError::BadValue {
        key: key.to_owned(),
        value: value.to_owned(),
        column: column.name,
        expected,
    };
    Ok(match column.ty {
        ColumnType::Text => Bound::Text(value.to_owned()),
        ColumnType::Integer => Bound::Integer(value.parse().map_err(|_| bad("an integer"))?),
        ColumnType::Real => Bound::Real(value.parse().map_err(|_| bad("a number"))?),
    })
}

/// Appends ` AND j.<column> = value` (reals: equal to 1e-9 relative) with the value bound.
pub(crate) fn push_filter(q: &mut sqlx::QueryBuilder<sqlx::Sqlite>, column: &'static str, value: &Bound) {
    match value {
        Bound::Text(v) => {
            q.push(format!(" AND j.{column} = ")).push_bind(v.clone());
        }
        Bound::Integer(v) => {
            q.push(format!(" AND j.{column} = ")).push_bind(*v);
        }
        Bound::Real(v) => {
            q.push(format!(" AND abs(j.{column} - "))
                .push_bind(*v)
                .push(") <= 1e-9 * max(1.0, abs(")
                .push_bind(*v)
                .push("))");
        }
    }
}

/// The schema version this release reads and writes: its last migration's.
pub fn supported_version() -> i64 {
    crate::MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0)
}

/// The schema version of the database behind `conn`: `None` when no migration was ever applied
/// (not a database the coordinator made); an error names a migration that did not complete.
pub async fn version(conn: &mut SqliteConnection, path: &str) -> Result<Option<i64>, DbError> {
    let table: Option<i64> =
        sqlx::query_scalar("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = '_sqlx_migrations'")
            .fetch_optional(&mut *conn)
            .await?;
    if table.is_none() {
        return Ok(None);
    }
    let rows: Vec<(i64, bool)> =
        sqlx::query_as("SELECT version, success FROM _sqlx_migrations ORDER BY version").fetch_all(&mut *conn).await?;
    if let Some((version, _)) = rows.iter().find(|(_, ok)| !ok) {
        return Err(SchemaError::Incomplete { path: path.to_owned(), version: *version }.into());
    }
    Ok(rows.last().map(|(v, _)| *v))
}

/// Checks that the database behind `conn` is a results database at [`supported_version`].
pub(crate) async fn check(conn: &mut SqliteConnection, path: &str) -> Result<(), DbError> {
    let jobs: Option<i64> = sqlx::query_scalar("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")
        .fetch_optional(&mut *conn)
        .await?;
    let found = version(conn, path).await?;
    let (Some(_), Some(found)) = (jobs, found) else {
        return Err(DbError::NotResults { path: path.to_owned() });
    };
    check_version(path, found, supported_version())
}

/// `found` against `supported`: equal, or a [`SchemaError`] saying which is newer.
pub fn check_version(path: &str, found: i64, supported: i64) -> Result<(), DbError> {
    let path = path.to_owned();
    match found.cmp(&supported) {
        std::cmp::Ordering::Equal => Ok(()),
        std::cmp::Ordering::Greater => Err(SchemaError::Newer { path, found, supported }.into()),
        std::cmp::Ordering::Less => Err(SchemaError::Older { path, found, supported }.into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_resolve_to_columns_of_their_type() {
        let all = ["id", "config_hash", "seed", "status", "attempts", "created_at", "updated_at"];
        assert_eq!(resolve("group", &all).unwrap().name, "group_name");
        assert_eq!(resolve("model.kind", &all).unwrap().name, "model");
        assert_eq!(resolve("config_hash", &all).unwrap().ty, ColumnType::Text);
        let e = resolve("config_hash", &["id"]).unwrap_err();
        assert!(e.to_string().starts_with("unknown column `config_hash`; use one of id, system,"), "{e}");
        let hidden = resolve("hidden", &[]).unwrap();
        assert_eq!(bind("hidden", "16", hidden), Ok(Bound::Integer(16)));
        let e = bind("hidden", "wide", hidden).unwrap_err().to_string();
        assert_eq!(e, "filter hidden=wide: `hidden` is an integer");
        assert_eq!(bind("lr", "1e-3", resolve("lr", &[]).unwrap()), Ok(Bound::Real(1e-3)));
    }

    #[test]
    fn versions_other_than_this_release_s_are_refused_naming_both() {
        let s = supported_version();
        assert!(s >= 4, "{s}");
        assert!(check_version("r.db", s, s).is_ok());
        let newer = check_version("r.db", s + 1, s).unwrap_err().to_string();
        assert!(newer.contains(&format!("version {}", s + 1)) && newer.contains(&format!("version {s}")), "{newer}");
        assert!(newer.contains("newer"), "{newer}");
        let older = check_version("r.db", 1, s).unwrap_err().to_string();
        assert!(older.contains("older") && older.contains("dha coordinator --db r.db"), "{older}");
    }
}
