//! Row decoding, once: every column is read with `try_get` and a surprise (a missing column, a
//! value of another type) becomes [`DbError::Decode`] naming the column, never a panic.

use serde_json::{Value, json};
use sqlx::sqlite::SqliteRow;
use sqlx::{Column, Row, Sqlite, TypeInfo, ValueRef};

use crate::error::DbError;

/// Column `index` of `row` as a `T`.
pub(crate) fn get<'r, T>(row: &'r SqliteRow, index: usize) -> Result<T, DbError>
where
    T: sqlx::Decode<'r, Sqlite> + sqlx::Type<Sqlite>,
{
    row.try_get(index).map_err(|e| DbError::Decode(format!("column {}: {e}", name(row, index))))
}

fn name(row: &SqliteRow, index: usize) -> String {
    row.columns().get(index).map_or_else(|| format!("#{index}"), |c| format!("`{}`", c.name()))
}

/// Column `index` of `row` as JSON, by the value's own storage class: null, an integer, a
/// real or a string (parameter columns hold whatever type the spec's JSON gave them).
pub(crate) fn value(row: &SqliteRow, index: usize) -> Result<Value, DbError> {
    let raw = row.try_get_raw(index).map_err(|e| DbError::Decode(format!("column {}: {e}", name(row, index))))?;
    if raw.is_null() {
        return Ok(Value::Null);
    }
    Ok(match raw.type_info().name() {
        "INTEGER" => json!(get::<i64>(row, index)?),
        "REAL" => json!(get::<f64>(row, index)?),
        _ => json!(get::<String>(row, index)?),
    })
}

/// A JSON document as the database stores it (a job's spec, a whole result).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Json(pub(crate) String);

impl Json {
    /// The text as stored.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The document as a JSON value; `None` if it does not parse (the column is checked
    /// `json_valid` when written, so only a foreign writer makes it fail).
    pub fn value(&self) -> Option<Value> {
        serde_json::from_str(&self.0).ok()
    }

    /// The document as a `T`, or why it is not one.
    pub fn decode<T: serde::de::DeserializeOwned>(&self) -> Result<T, String> {
        serde_json::from_str(&self.0).map_err(|e| e.to_string())
    }
}
