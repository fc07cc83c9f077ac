//! The migrations against the one list of job parameters and against the README's schema table.

use dha_db::schema::{JOB_COLUMNS, resolve};
use dha_test_support::TempDb;
use sqlx::sqlite::{SqliteConnectOptions, SqlitePool, SqlitePoolOptions};

/// A database migrated to this release's schema, and a read-only pool on it.
async fn migrated() -> (TempDb, SqlitePool) {
    let db = TempDb::new("schema.db");
    let options = SqliteConnectOptions::new().filename(db.path()).create_if_missing(true);
    let pool = SqlitePoolOptions::new().max_connections(1).connect_with(options).await.unwrap();
    dha_db::MIGRATOR.run(&pool).await.unwrap();
    (db, pool)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn generated_columns_are_the_parameter_table() {
    // Every parameter of dha_proto::params::PARAMS is a generated column of `jobs`, of its SQL
    // type, read from its JSON path; no other generated column exists; and each is filterable.
    let (_db, pool) = migrated().await;
    let schema: String = sqlx::query_scalar("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")
        .fetch_one(&pool)
        .await
        .unwrap();
    let squashed = schema.split_whitespace().collect::<Vec<_>>().join(" ");
    // table_xinfo: hidden = 2 (virtual) or 3 (stored) for generated columns.
    let generated: Vec<(String, String)> =
        sqlx::query_as("SELECT name, type FROM pragma_table_xinfo('jobs') WHERE hidden IN (2, 3) ORDER BY cid")
            .fetch_all(&pool)
            .await
            .unwrap();
    let mut expected: Vec<&str> = dha_proto::params::PARAMS.iter().map(|p| p.column).collect();
    let mut found: Vec<&str> = generated.iter().map(|(n, _)| n.as_str()).collect();
    expected.sort_unstable();
    found.sort_unstable();
    assert_eq!(found, expected, "generated columns against PARAMS");
    for p in &dha_proto::params::PARAMS {
        let (_, ty) = generated.iter().find(|(n, _)| n == p.column).unwrap();
        assert_eq!(ty, p.sql.as_str(), "type of {}", p.column);
        let definition = format!("{} {} GENERATED ALWAYS AS ({})", p.column, p.sql.as_str(), p.sql_expr());
        assert!(squashed.contains(&definition), "`{definition}` not in the schema:\n{squashed}");
        assert_eq!(resolve(&p.path(), &[]).map(|c| c.name), Ok(p.column));
    }
    // And the job columns the read layer names exist, of their type.
    let columns: Vec<(String, String)> =
        sqlx::query_as("SELECT name, type FROM pragma_table_xinfo('jobs')").fetch_all(&pool).await.unwrap();
    for c in JOB_COLUMNS {
        let (_, ty) = columns.iter().find(|(n, _)| n == c.name).unwrap_or_else(|| panic!("no column {}", c.name));
        let want = match c.ty {
            dha_db::ColumnType::Integer => "INTEGER",
            dha_db::ColumnType::Real => "REAL",
            dha_db::ColumnType::Text => "TEXT",
        };
        assert_eq!(ty, want, "type of jobs.{}", c.name);
    }
    pool.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_schema_table_lists_every_column() {
    // The README's "The results database" table names, for each table, every column the
    // migrations create (generated columns included), and no table that does not exist.
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let section = readme.split("## The results database").nth(1).expect("the README has the section");
    let section = section.split("\n## ").next().unwrap();
    let (_db, pool) = migrated().await;
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' AND name NOT LIKE '_sqlx%'",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    assert!(tables.len() >= 6, "{tables:?}");
    let mut missing = Vec::new();
    for table in &tables {
        let row = section
            .lines()
            .find(|l| l.starts_with(&format!("| `{table}` |")))
            .unwrap_or_else(|| panic!("the README's schema table has no row for `{table}`"));
        let words: std::collections::BTreeSet<&str> =
            row.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).filter(|w| !w.is_empty()).collect();
        let columns: Vec<String> =
            sqlx::query_scalar("SELECT name FROM pragma_table_xinfo(?1)").bind(table).fetch_all(&pool).await.unwrap();
        for c in columns {
            if !words.contains(c.as_str()) {
                missing.push(format!("{table}.{c}"));
            }
        }
    }
    assert!(missing.is_empty(), "columns the README's schema table does not mention: {missing:?}");
    for line in section.lines().filter(|l| l.starts_with("| `")) {
        let name = line.trim_start_matches("| `").split('`').next().unwrap();
        assert!(tables.iter().any(|t| t == name), "the README lists a table `{name}` that does not exist");
    }
    pool.close().await;
}
