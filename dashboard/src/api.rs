//! The routes: the pages (one HTML page, its script draws each view), the assets and the JSON
//! API. Only GET; anything else is 405.

use std::sync::Arc;

use axum::Router;
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderValue, header};
use axum::middleware;
use axum::response::{IntoResponse, Json, Response};
use axum::routing::get;
use serde_json::Value;

use dha_db::JobStatus;

use crate::db::{Db, JobQuery, MAX_PAGE};
use crate::{ApiError, assets, auth};

/// The dashboard's routes over `db`; every request needs `token` when it is set.
pub fn router(db: Db, token: Option<String>) -> Router {
    let api = Router::new()
        .route("/api/sweeps", get(sweeps))
        .route("/api/sweeps/{id}", get(sweep))
        .route("/api/sweeps/{id}/jobs", get(sweep_jobs))
        .route("/api/sweeps/{id}/figures", get(figures))
        .route("/api/jobs/{id}", get(job))
        .route("/api/jobs/{id}/metrics", get(metrics))
        .route("/api/jobs/{id}/model", get(model))
        .route("/api/workers", get(workers))
        .route("/api/{*rest}", get(no_such_endpoint))
        .with_state(db)
        .layer(middleware::map_response(no_store));
    Router::new()
        .route("/", get(assets::index))
        .route("/assets/{file}", get(assets::asset))
        .merge(api)
        .layer(middleware::from_fn_with_state(Arc::new(token), auth::require_token))
        .layer(middleware::map_response(security_headers))
}

async fn no_store(mut response: Response) -> Response {
    response.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

async fn security_headers(mut response: Response) -> Response {
    let h = response.headers_mut();
    h.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
        ),
    );
    response
}

async fn no_such_endpoint(Path(rest): Path<String>) -> ApiError {
    ApiError::NotFound(format!("no API endpoint /api/{rest}; see the README's list"))
}

/// An id from the path: anything that is not an integer names nothing (404).
fn id(what: &str, text: &str) -> Result<i64, ApiError> {
    text.parse::<i64>().map_err(|_| ApiError::not_found(what, format!("`{text}`")))
}

/// The query's pairs; `token` belongs to the token check and is dropped.
fn pairs(query: Option<String>) -> Vec<(String, String)> {
    query
        .map(|q| form_urlencoded::parse(q.as_bytes()).into_owned().filter(|(k, _)| k != "token").collect())
        .unwrap_or_default()
}

fn only(pairs: &[(String, String)], allowed: &[&str]) -> Result<(), ApiError> {
    match pairs.iter().find(|(k, _)| !allowed.contains(&k.as_str())) {
        Some((k, _)) if allowed.is_empty() => {
            Err(ApiError::BadRequest(format!("unknown parameter `{k}`: this endpoint takes none")))
        }
        Some((k, _)) => Err(ApiError::BadRequest(format!("unknown parameter `{k}`; use {}", allowed.join(", ")))),
        None => Ok(()),
    }
}

fn integer(key: &str, value: &str, min: i64, max: i64) -> Result<i64, ApiError> {
    value
        .parse::<i64>()
        .ok()
        .filter(|v| (min..=max).contains(v))
        .ok_or_else(|| ApiError::BadRequest(format!("{key}={value}: expected an integer from {min} to {max}")))
}

async fn sweeps(State(db): State<Db>, RawQuery(q): RawQuery) -> Result<Json<Value>, ApiError> {
    only(&pairs(q), &[])?;
    Ok(Json(db.sweeps().await?))
}

async fn sweep(
    State(db): State<Db>,
    Path(sweep): Path<String>,
    RawQuery(q): RawQuery,
) -> Result<Json<Value>, ApiError> {
    let sweep = id("sweep", &sweep)?;
    only(&pairs(q), &[])?;
    Ok(Json(db.sweep(sweep).await?))
}

/// `status`, `sort`, `order`, `offset`, `limit`; every other key filters on a column.
fn job_query(pairs: Vec<(String, String)>) -> Result<JobQuery, ApiError> {
    let mut q = JobQuery { limit: 200, ..JobQuery::default() };
    for (k, v) in pairs {
        match k.as_str() {
            "status" => match JobStatus::parse(&v) {
                JobStatus::Other(_) => {
                    let known: Vec<&str> = JobStatus::KNOWN.iter().map(JobStatus::as_str).collect();
                    return Err(ApiError::BadRequest(format!("status={v}: use one of {}", known.join(", "))));
                }
                status => q.status = Some(status),
            },
            "sort" => q.sort = Some(v),
            "order" => {
                q.descending = match v.as_str() {
                    "asc" => false,
                    "desc" => true,
                    _ => return Err(ApiError::BadRequest(format!("order={v}: use asc or desc"))),
                }
            }
            "offset" => q.offset = integer("offset", &v, 0, i64::MAX)?,
            "limit" => q.limit = integer("limit", &v, 1, MAX_PAGE)?,
            _ => q.filters.push((k, v)),
        }
    }
    Ok(q)
}

async fn sweep_jobs(
    State(db): State<Db>,
    Path(sweep): Path<String>,
    RawQuery(q): RawQuery,
) -> Result<Json<Value>, ApiError> {
    let sweep = id("sweep", &sweep)?;
    let query = job_query(pairs(q))?;
    Ok(Json(db.sweep_jobs(sweep, &query).await?))
}

async fn figures(
    State(db): State<Db>,
    Path(sweep): Path<String>,
    RawQuery(q): RawQuery,
) -> Result<Json<Value>, ApiError> {
    let sweep = id("sweep", &sweep)?;
    only(&pairs(q), &[])?;
    let name = db.sweep_name(sweep).await?;
    let data = dha_experiments::figure_data(db.read(), &name)
        .await
        .map_err(|e| ApiError::Database(format!("{e:#}")))?
        .ok_or_else(|| ApiError::not_found("sweep", sweep))?;
    Ok(Json(serde_json::json!({
        "sweep": sweep, "name": name, "figures": data.figures, "skipped": data.skipped, "notes": data.notes,
    })))
}

async fn job(State(db): State<Db>, Path(job): Path<String>, RawQuery(q): RawQuery) -> Result<Json<Value>, ApiError> {
    let job = id("job", &job)?;
    only(&pairs(q), &[])?;
    Ok(Json(db.job(job).await?))
}

async fn metrics(
    State(db): State<Db>,
    Path(job): Path<String>,
    RawQuery(q): RawQuery,
) -> Result<Json<Value>, ApiError> {
    let job = id("job", &job)?;
    let pairs = pairs(q);
    only(&pairs, &["attempt", "from"])?;
    let mut attempt = None;
    let mut from = 0;
    for (k, v) in &pairs {
        match k.as_str() {
            "attempt" => attempt = Some(integer("attempt", v, 1, i64::from(u32::MAX))?),
            _ => from = integer("from", v, 0, i64::MAX)?,
        }
    }
    Ok(Json(db.metrics(job, attempt, from).await?))
}

/// The job's model file, as a download.
async fn model(State(db): State<Db>, Path(job): Path<String>, RawQuery(q): RawQuery) -> Result<Response, ApiError> {
    let job = id("job", &job)?;
    only(&pairs(q), &[])?;
    let (sha, bytes) = db.job_model(job).await?;
    let disposition = format!("attachment; filename=\"dha-job-{job}.safetensors\"");
    let headers = [
        (header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream")),
        (header::CONTENT_DISPOSITION, HeaderValue::from_str(&disposition).expect("ASCII")),
        (header::ETAG, HeaderValue::from_str(&format!("\"{sha}\"")).expect("hex")),
    ];
    Ok((headers, bytes).into_response())
}

async fn workers(State(db): State<Db>, RawQuery(q): RawQuery) -> Result<Json<Value>, ApiError> {
    only(&pairs(q), &[])?;
    Ok(Json(db.workers().await?))
}
