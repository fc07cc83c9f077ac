//! The model store and checkpoints: what the results' models are, how many bytes they take,
//! and the pieces a resuming worker fetches.

use dha_proto::{BlobRef, ModelStoreStatus};

use crate::Db;
use crate::error::DbError;

/// Why a job has no model to hand out.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NoModel {
    #[error("no job {0} in this database")]
    NoJob(i64),
    #[error("job {job} has no result (it is {status}), so it has no model")]
    NoResult { job: i64, status: String },
    #[error("job {0}'s result has no model: it is a no-op job, or was computed by a release that kept no models")]
    NotKept(i64),
    #[error("job {job}'s model {sha256} is missing from the store")]
    Missing { job: i64, sha256: String },
}

impl Db {
    /// How many models the store holds, their bytes, and how many results name one.
    pub async fn model_store(&self) -> Result<ModelStoreStatus, DbError> {
        let (models, bytes, with): (i64, i64, i64) = sqlx::query_as(
            "SELECT (SELECT count(*) FROM models), (SELECT coalesce(sum(size), 0) FROM models),
               (SELECT count(*) FROM results WHERE model_sha256 IS NOT NULL)",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(ModelStoreStatus { models: models as u64, bytes: bytes as u64, results_with_model: with as u64 })
    }

    /// The model file a job's result was computed with, with its SHA-256; [`NoModel`] says why
    /// there is none.
    pub async fn job_model(&self, job_id: i64) -> Result<Result<(String, Vec<u8>), NoModel>, DbError> {
        let row: Option<(String, Option<i64>, Option<String>)> = sqlx::query_as(
            "SELECT j.status, r.job_id, r.model_sha256 FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.id = ?1",
        )
        .bind(job_id)
        .fetch_optional(&self.pool)
        .await?;
        let Some((status, result, sha)) = row else {
            return Ok(Err(NoModel::NoJob(job_id)));
        };
        let sha = match (result, sha) {
            (None, _) => return Ok(Err(NoModel::NoResult { job: job_id, status })),
            (Some(_), None) => return Ok(Err(NoModel::NotKept(job_id))),
            (Some(_), Some(sha)) => sha,
        };
        let data: Option<Vec<u8>> =
            sqlx::query_scalar("SELECT data FROM models WHERE sha256 = ?1").bind(&sha).fetch_optional(&self.pool).await?;
        Ok(data.map(|d| (sha.clone(), d)).ok_or(NoModel::Missing { job: job_id, sha256: sha }))
    }

    /// The worker that holds attempt `attempt` of job `job_id`, if the attempt exists.
    pub async fn attempt_holder(&self, job_id: i64, attempt: u32) -> Result<Option<String>, DbError> {
        Ok(sqlx::query_scalar("SELECT worker_id FROM attempts WHERE job_id = ?1 AND attempt = ?2")
            .bind(job_id)
            .bind(attempt)
            .fetch_optional(&self.pool)
            .await?)
    }

    /// `len` bytes from `offset` of the job's checkpoint, with its reference; `None` when the
    /// job has none.
    pub async fn checkpoint_piece(&self, job_id: i64, offset: u64, len: u64) -> Result<Option<(BlobRef, Vec<u8>)>, DbError> {
        let row: Option<(String, i64, Vec<u8>)> =
            sqlx::query_as("SELECT sha256, size, substr(data, ?2 + 1, ?3) FROM checkpoints WHERE job_id = ?1")
                .bind(job_id)
                .bind(offset as i64)
                .bind(len as i64)
                .fetch_optional(&self.pool)
                .await?;
        Ok(row.map(|(sha256, size, data)| (BlobRef { sha256, size: size as u64 }, data)))
    }
}
