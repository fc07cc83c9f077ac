//! Workers: every one the coordinator has seen.

use crate::Db;
use crate::decode::get;
use crate::error::DbError;

/// One worker with its running and completed attempts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkerRow {
    pub id: String,
    pub host: String,
    pub pid: i64,
    pub slots: i64,
    /// The release of dha it runs.
    pub release: String,
    pub first_seen: i64,
    pub last_seen: i64,
    /// Its liveliness token is present (as of the coordinator's last look).
    pub alive: bool,
    /// Attempts it runs now.
    pub running: i64,
    /// Attempts it completed with a result.
    pub completed: i64,
    /// What it told in its hello (`None`: a worker of an older release).
    pub capabilities: Option<dha_proto::Capabilities>,
}

impl Db {
    /// Every known worker, in the order they were first seen.
    pub async fn workers(&self) -> Result<Vec<WorkerRow>, DbError> {
        let rows = sqlx::query(
            "SELECT w.id, w.host, w.pid, w.slots, w.release, w.first_seen, w.last_seen, w.alive,
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome IS NULL),
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome = 'done'),
               w.capabilities
             FROM workers w ORDER BY w.first_seen, w.id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(WorkerRow {
                    id: get(r, 0)?,
                    host: get(r, 1)?,
                    pid: get(r, 2)?,
                    slots: get(r, 3)?,
                    release: get(r, 4)?,
                    first_seen: get(r, 5)?,
                    last_seen: get(r, 6)?,
                    alive: get::<i64>(r, 7)? == 1,
                    running: get(r, 8)?,
                    completed: get(r, 9)?,
                    capabilities: match get::<Option<String>>(r, 10)? {
                        Some(text) => Some(serde_json::from_str(&text).map_err(|e| {
                            DbError::Decode(format!("column `capabilities` of worker `{}`: {e}", get::<String>(r, 0).unwrap_or_default()))
                        })?),
                        None => None,
                    },
                })
            })
            .collect()
    }

    /// How many workers are alive.
    pub async fn workers_alive(&self) -> Result<i64, DbError> {
        Ok(sqlx::query_scalar("SELECT count(*) FROM workers WHERE alive = 1").fetch_one(&self.pool).await?)
    }
}
