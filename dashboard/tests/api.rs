//! The JSON API against a database written by the coordinator's own store: contents, status
//! codes, bad input, the token, and that nothing can be written through it.

use std::path::{Path, PathBuf};

use axum::Router;
use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use dha_coordinator::store::{StoreConfig, open};
use dha_dashboard::{Dashboard, DashboardConfig, Db, router};
use dha_proto::{
    AttemptRef, Delivery, Eigenvalue, FailureKind, JobResult, MetricBatch, MetricPoint, Outcome, Sweep, WorkerHello,
};
use serde_json::Value;
use tower::ServiceExt;

const SWEEP: &str = r#"
name = "api"
description = "dashboard API fixture"
seeds = [0, 1, 2]
[base]
system = { kind = "noop", sleep_ms = 0, metric_points = 3 }
[axes]
hidden = [8, 16]
[plot]
x = "hidden"
"#;

fn result(seed: f64) -> JobResult {
    JobResult {
        state_pred_loss: seed + 1.0,
        mse: seed * seed,
        pred_loss_per_step: vec![seed, seed + 0.5],
        dt: 0.1,
        epochs: 3,
        best_epoch: 2,
        best_val_loss: seed,
        train_seconds: 0.1,
        params: 10,
        state_dim: 2,
        latent_dim: 4,
        hidden: 8,
        eigenvalues: vec![Eigenvalue { re: 0.5, im: 0.1, isotypic: "A".into() }],
        observables: Vec::new(),
        energy: None,
        spectral_radius: None,
        resumed_epochs: None,
    }
}

fn points(from: u64, to: u64) -> Vec<MetricPoint> {
    (from..to)
        .flat_map(|i| {
            [
                MetricPoint { step: i, name: "train_loss".into(), value: 1.0 / (i + 1) as f64 },
                MetricPoint { step: i, name: "val_loss".into(), value: 2.0 / (i + 1) as f64 },
            ]
        })
        .collect()
}

/// Worker `w1` on `node-a` with `slots` slots.
fn worker(slots: u32) -> WorkerHello {
    WorkerHello {
        worker_id: "w1".into(),
        host: "node-a".into(),
        pid: 42,
        slots,
        release: "test".into(),
        capabilities: dha_test_support::capabilities(),
    }
}

/// A database of the sweep `api` (6 jobs): 3 done with 3 epochs of metrics each, 1 failed, 1
/// running with 2 epochs streamed, 1 queued. The writer is stopped before it is returned.
async fn fixture() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.db");
    let (store, task, reader) = open(&path, &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    store.submit(Sweep::parse("api.toml", SWEEP).unwrap(), "api.toml", SWEEP).await.unwrap();
    store.hello(worker(4)).await.unwrap();
    let leases = store.lease("w1", 5).await.unwrap();
    assert_eq!(leases.len(), 5);
    for (i, lease) in leases.iter().enumerate() {
        let a = AttemptRef { job_id: lease.job_id, attempt: lease.attempt };
        let batch = |p| MetricBatch { worker_id: "w1".into(), job_id: a.job_id, attempt: a.attempt, points: p };
        match i {
            0..=2 => {
                store.ingest_wait(batch(points(0, 3))).await.unwrap();
                let outcome = Outcome::Done { result: result(lease.spec.seed as f64), model: None };
                let d = Delivery {
                    worker_id: "w1".into(),
                    job_id: a.job_id,
                    attempt: a.attempt,
                    outcome,
                    metric_count: 6,
                    metrics: None,
                    provenance: None,
                };
                store.deliver(d, None).await.unwrap();
            }
            3 => {
                let outcome = Outcome::Failed { kind: FailureKind::Diverged, error: "loss is NaN".into() };
                let d = Delivery {
                    worker_id: "w1".into(),
                    job_id: a.job_id,
                    attempt: a.attempt,
                    outcome,
                    metric_count: 0,
                    metrics: None,
                    provenance: None,
                };
                store.deliver(d, None).await.unwrap();
            }
            _ => store.ingest_wait(batch(points(0, 2))).await.unwrap(),
        }
    }
    reader.close().await;
    drop(store);
    writer.await.unwrap();
    (dir, path)
}

async fn app(path: &Path, token: Option<&str>) -> Router {
    router(Db::open(path).await.unwrap(), token.map(str::to_owned))
}

async fn send(app: &Router, method: Method, uri: &str, headers: &[(&str, &str)]) -> (StatusCode, Value) {
    let mut request = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        request = request.header(*k, *v);
    }
    let response = app.clone().oneshot(request.body(Body::empty()).unwrap()).await.unwrap();
    let status = response.status();
    let bytes = axum::body::to_bytes(response.into_body(), 1 << 24).await.unwrap();
    (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
}

async fn get(app: &Router, uri: &str) -> Value {
    let (status, body) = send(app, Method::GET, uri, &[]).await;
    assert_eq!(status, StatusCode::OK, "{uri}: {body}");
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_api_answers_with_what_the_store_wrote() {
    let (_dir, path) = fixture().await;
    let app = app(&path, None).await;

    let sweeps = get(&app, "/api/sweeps").await;
    let s = &sweeps["sweeps"][0];
    assert_eq!(s["name"], "api");
    assert_eq!(s["description"], "dashboard API fixture");
    let counts = &s["counts"];
    assert_eq!((counts["done"].as_i64(), counts["failed"].as_i64()), (Some(3), Some(1)));
    assert_eq!((counts["running"].as_i64(), counts["queued"].as_i64()), (Some(1), Some(1)));
    assert_eq!(counts["total"], 6);
    assert_eq!(s["workers"], 1, "the worker holding the running job");
    assert_eq!(sweeps["workers_alive"], 1);
    assert!(s["jobs_per_second"].as_f64().unwrap() > 0.0, "3 jobs were done just now");
    assert!(s["eta_seconds"].as_f64().unwrap() > 0.0);
    let id = s["id"].as_i64().unwrap();

    let sweep = get(&app, &format!("/api/sweeps/{id}")).await;
    assert_eq!(sweep["varied"], serde_json::json!(["hidden"]));
    assert_eq!(sweep["metric"], "state_pred_loss");
    assert!(sweep["source"].as_str().unwrap().contains("hidden = [8, 16]"));

    let all = get(&app, &format!("/api/sweeps/{id}/jobs")).await;
    assert_eq!(all["matching"], 6);
    let ids: Vec<i64> = all["jobs"].as_array().unwrap().iter().map(|j| j["id"].as_i64().unwrap()).collect();
    assert!(ids.windows(2).all(|w| w[0] < w[1]), "by id: {ids:?}");
    let done = get(&app, &format!("/api/sweeps/{id}/jobs?status=done&sort=metric&order=desc")).await;
    let metrics: Vec<f64> = done["jobs"].as_array().unwrap().iter().map(|j| j["metric"].as_f64().unwrap()).collect();
    assert_eq!(metrics.len(), 3);
    assert!(metrics.windows(2).all(|w| w[0] >= w[1]), "descending: {metrics:?}");
    let wide = get(&app, &format!("/api/sweeps/{id}/jobs?hidden=16&limit=2")).await;
    assert_eq!(wide["matching"], 3);
    assert_eq!(wide["jobs"].as_array().unwrap().len(), 2);
    assert!(wide["jobs"].as_array().unwrap().iter().all(|j| j["params"]["hidden"] == 16));
    let page2 = get(&app, &format!("/api/sweeps/{id}/jobs?hidden=16&limit=2&offset=2")).await;
    assert_eq!(page2["jobs"].as_array().unwrap().len(), 1);
    // Any parameter filters, by short name, path or column.
    for key in ["model", "model.kind"] {
        let by_model = get(&app, &format!("/api/sweeps/{id}/jobs?{key}=dae")).await;
        assert_eq!(by_model["matching"], 6, "{key}");
    }

    let failed = get(&app, &format!("/api/sweeps/{id}/jobs?status=failed")).await;
    let failed_id = failed["jobs"][0]["id"].as_i64().unwrap();
    let job = get(&app, &format!("/api/jobs/{failed_id}")).await;
    assert_eq!(job["status"], "failed");
    assert!(job["error"].as_str().unwrap().contains("loss is NaN"));
    assert_eq!(job["attempts"][0]["outcome"], "failed");
    assert_eq!(job["attempts"][0]["host"], "node-a");

    let done_id = done["jobs"][0]["id"].as_i64().unwrap();
    let job = get(&app, &format!("/api/jobs/{done_id}")).await;
    assert_eq!(job["result"]["eigenvalues"][0]["isotypic"], "A");
    assert_eq!(job["spec"]["system"]["kind"], "noop");
    assert_eq!(job["metrics_attempt"], 1);
    let m = get(&app, &format!("/api/jobs/{done_id}/metrics")).await;
    assert_eq!(m["series"]["train_loss"].as_array().unwrap().len(), 3);
    assert_eq!(m["series"]["val_loss"][2], serde_json::json!([2, 2.0 / 3.0]));
    assert_eq!(m["last_step"], 2);
    let tail = get(&app, &format!("/api/jobs/{done_id}/metrics?from=2&attempt=1")).await;
    assert_eq!(tail["series"]["train_loss"].as_array().unwrap().len(), 1);
    let none = get(&app, &format!("/api/jobs/{done_id}/metrics?attempt=7")).await;
    assert_eq!(none["series"], serde_json::json!({}));

    let running = get(&app, &format!("/api/sweeps/{id}/jobs?status=running")).await;
    let running_id = running["jobs"][0]["id"].as_i64().unwrap();
    let m = get(&app, &format!("/api/jobs/{running_id}/metrics")).await;
    assert_eq!(m["series"]["train_loss"].as_array().unwrap().len(), 2, "points streamed before the result");
    assert_eq!(get(&app, &format!("/api/jobs/{running_id}")).await["attempts"][0]["outcome"], Value::Null);

    let figures = get(&app, &format!("/api/sweeps/{id}/figures")).await;
    let chart = &figures["figures"][0]["chart"];
    assert_eq!(chart["kind"], "lines");
    let xs: Vec<f64> =
        chart["series"][0]["points"].as_array().unwrap().iter().map(|p| p["x"].as_f64().unwrap()).collect();
    assert!(!xs.is_empty() && xs.iter().all(|x| *x == 8.0 || *x == 16.0), "{xs:?}");

    let workers = get(&app, "/api/workers").await;
    let w = &workers["workers"][0];
    assert_eq!((w["id"].as_str(), w["host"].as_str(), w["slots"].as_i64()), (Some("w1"), Some("node-a"), Some(4)));
    assert_eq!((w["running"].as_i64(), w["completed"].as_i64(), w["alive"].as_bool()), (Some(1), Some(3), Some(true)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_ids_are_404_and_bad_parameters_400_never_500() {
    let (_dir, path) = fixture().await;
    let app = app(&path, None).await;
    let sweep = get(&app, "/api/sweeps").await["sweeps"][0]["id"].as_i64().unwrap();
    let not_found = [
        "/api/jobs/abc".to_owned(),
        "/api/jobs/999999".into(),
        "/api/jobs/-1".into(),
        "/api/jobs/99999999999999999999999".into(),
        "/api/jobs/999999/metrics".into(),
        "/api/sweeps/0".into(),
        "/api/sweeps/x/jobs".into(),
        "/api/sweeps/999/figures".into(),
        "/api/nothing/here".into(),
        "/assets/nothing.js".into(),
        "/nothing".into(),
    ];
    for uri in &not_found {
        let (status, body) = send(&app, Method::GET, uri, &[]).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{uri}: {body}");
    }
    let jobs = format!("/api/sweeps/{sweep}/jobs");
    let bad = [
        (format!("{jobs}?limit=0"), "limit=0"),
        (format!("{jobs}?limit=100000"), "limit=100000"),
        (format!("{jobs}?offset=-3"), "offset=-3"),
        (format!("{jobs}?status=bogus"), "status=bogus"),
        (format!("{jobs}?colour=red"), "unknown column `colour`"),
        (format!("{jobs}?hidden=wide"), "is an integer"),
        (format!("{jobs}?lr=fast"), "is a number"),
        (format!("{jobs}?sort=colour"), "unknown column `colour`"),
        (format!("{jobs}?sort=id;DROP%20TABLE%20jobs"), "unknown column"),
        (format!("{jobs}?order=sideways"), "asc or desc"),
        ("/api/jobs/1/metrics?from=-1".to_owned(), "from=-1"),
        ("/api/jobs/1/metrics?attempt=first".to_owned(), "attempt=first"),
        ("/api/jobs/1/metrics?step=3".to_owned(), "unknown parameter `step`"),
        ("/api/workers?all=1".to_owned(), "unknown parameter `all`"),
        ("/api/sweeps?x=1".to_owned(), "unknown parameter `x`"),
    ];
    for (uri, says) in &bad {
        let (status, body) = send(&app, Method::GET, uri, &[]).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{uri}: {body}");
        assert!(body["error"].as_str().unwrap().contains(says), "{uri}: {body}");
    }
    // Values are bound, not spliced into SQL: quotes match nothing and break nothing.
    let injected = get(&app, &format!("{jobs}?group=x%27%20OR%201%3D1%20--&status=done")).await;
    assert_eq!(injected["matching"], 0);
    let injected = get(&app, &format!("{jobs}?model=dae%22%20OR%20%221%22%3D%221")).await;
    assert_eq!(injected["matching"], 0);
}

fn file_bytes(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_can_be_written_through_the_dashboard() {
    let (_dir, path) = fixture().await;
    let before = file_bytes(&path);
    let db = Db::open(&path).await.unwrap();
    let app = router(db.clone(), None);
    let sweep = get(&app, "/api/sweeps").await["sweeps"][0]["id"].as_i64().unwrap();
    let uris = [
        "/".to_owned(),
        "/api/sweeps".into(),
        format!("/api/sweeps/{sweep}"),
        format!("/api/sweeps/{sweep}/jobs"),
        "/api/jobs/1".into(),
        "/api/jobs/1/metrics".into(),
        "/api/workers".into(),
    ];
    for uri in &uris {
        for method in [Method::POST, Method::PUT, Method::DELETE, Method::PATCH] {
            let (status, body) =
                send(&app, method.clone(), uri, &[(header::CONTENT_TYPE.as_str(), "application/json")]).await;
            assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED, "{method} {uri}: {body}");
        }
    }
    // The pool itself refuses writes: it is opened read-only.
    for sql in
        ["DELETE FROM jobs", "UPDATE jobs SET status = 'queued'", "CREATE TABLE x (y)", "PRAGMA user_version = 7"]
    {
        let err = sqlx::query(sql).execute(db.pool()).await.expect_err(sql).to_string();
        assert!(err.contains("readonly") || err.contains("read-only"), "{sql}: {err}");
    }
    for uri in &uris {
        get(&app, uri).await;
    }
    assert!(file_bytes(&path) == before, "the database file changed");
    let sweeps = get(&app, "/api/sweeps").await;
    assert_eq!(sweeps["sweeps"][0]["counts"]["total"], 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_every_request_needs_it() {
    let (_dir, path) = fixture().await;
    let token = "s3cret-token-0123";
    let app = app(&path, Some(token)).await;
    for uri in ["/", "/assets/app.js", "/api/sweeps", "/api/jobs/1", "/api/nothing"] {
        let (status, body) = send(&app, Method::GET, uri, &[]).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "{uri}");
        assert!(body["error"].as_str().unwrap().contains("?token="), "{body}");
        let wrong = send(&app, Method::GET, uri, &[("authorization", "Bearer s3cret-token-0124")]).await;
        assert_eq!(wrong.0, StatusCode::UNAUTHORIZED, "{uri}");
        let wrong = send(&app, Method::GET, &format!("{uri}?token=s3cret"), &[]).await;
        assert_eq!(wrong.0, StatusCode::UNAUTHORIZED, "{uri}");
    }
    let bearer = format!("Bearer {token}");
    assert_eq!(send(&app, Method::GET, "/api/sweeps", &[("authorization", &bearer)]).await.0, StatusCode::OK);
    // The browser's first load carries the token in the URL and gets a cookie for the rest.
    let request = Request::get(format!("/?token={token}")).body(Body::empty()).unwrap();
    let response = app.clone().oneshot(request).await.unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    let cookie = response.headers()[header::SET_COOKIE].to_str().unwrap().to_owned();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"), "{cookie}");
    let pair = cookie.split(';').next().unwrap();
    assert_eq!(send(&app, Method::GET, "/api/sweeps", &[("cookie", pair)]).await.0, StatusCode::OK);
    assert_eq!(
        send(&app, Method::GET, "/api/sweeps", &[("cookie", "dha_token=nope")]).await.0,
        StatusCode::UNAUTHORIZED
    );
}

/// One GET over a real socket: status line and body.
async fn http_get(addr: std::net::SocketAddr, path: &str, auth: Option<&str>) -> (u16, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let auth = auth.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut text = String::new();
    stream.read_to_string(&mut text).await.unwrap();
    let status = text.split(' ').nth(1).unwrap().parse().unwrap();
    (status, text.split_once("\r\n\r\n").map(|(_, b)| b.to_owned()).unwrap_or_default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_public_address_needs_a_token_and_gets_it_checked_on_the_socket() {
    let (_dir, path) = fixture().await;
    let open = DashboardConfig { db: path.clone(), listen: "0.0.0.0:0".parse().unwrap(), token: None };
    let err = Dashboard::bind(&open).await.unwrap_err().to_string();
    assert!(err.contains("--token-file") && err.contains("ssh -L"), "{err}");
    let weak = DashboardConfig { token: Some("short".into()), ..open.clone() };
    assert!(Dashboard::bind(&weak).await.unwrap_err().to_string().contains("at least 12"));
    let missing =
        DashboardConfig { db: path.with_file_name("missing.db"), listen: "127.0.0.1:0".parse().unwrap(), token: None };
    assert!(Dashboard::bind(&missing).await.unwrap_err().to_string().contains("dha run"));

    let token = "a-long-enough-token";
    let config = DashboardConfig { token: Some(token.into()), ..open };
    let dashboard = Dashboard::bind(&config).await.unwrap();
    assert!(dashboard.url().contains("?token="), "{}", dashboard.url());
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], dashboard.local_addr().port()));
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(dashboard.serve(async move {
        let _ = stopped.await;
    }));
    assert_eq!(http_get(addr, "/api/sweeps", None).await.0, 401);
    let (status, body) = http_get(addr, "/api/sweeps", Some(token)).await;
    assert_eq!(status, 200);
    assert!(body.contains("\"api\""), "{body}");
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_pages_come_from_the_binary_and_load_nothing_from_elsewhere() {
    let (_dir, path) = fixture().await;
    let app = app(&path, None).await;
    for (uri, kind) in [
        ("/", "text/html"),
        ("/assets/app.js", "text/javascript"),
        ("/assets/chart.js", "text/javascript"),
        ("/assets/style.css", "text/css"),
    ] {
        let response = app.clone().oneshot(Request::get(uri).body(Body::empty()).unwrap()).await.unwrap();
        assert_eq!(response.status(), StatusCode::OK, "{uri}");
        let headers = response.headers().clone();
        assert!(headers[header::CONTENT_TYPE].to_str().unwrap().starts_with(kind), "{uri}");
        assert!(headers[header::CONTENT_SECURITY_POLICY].to_str().unwrap().contains("default-src 'self'"));
        let body = axum::body::to_bytes(response.into_body(), 1 << 22).await.unwrap();
        let text = String::from_utf8(body.to_vec()).unwrap();
        assert!(!text.contains("http://") && !text.contains("https://"), "{uri} names another origin");
    }
}

/// With each job's estimate sent with the sweep (`dha run`, `dha launch`), the time left is the
/// estimates of the jobs not finished spread over the jobs running, less what a running job has
/// already run; estimates that do not match the sweep are refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_time_left_comes_from_the_jobs_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.db");
    let (store, task, reader) = open(&path, &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    let sweep = Sweep::parse("api.toml", SWEEP).unwrap();
    let wrong = store.submit_estimated(sweep.clone(), "api.toml", SWEEP, vec![1.0; 5]).await.unwrap_err();
    assert!(wrong.to_string().contains("5 job estimates for a sweep of 6 jobs"), "{wrong}");
    let negative = store.submit_estimated(sweep.clone(), "api.toml", SWEEP, vec![-1.0; 6]).await.unwrap_err();
    assert!(negative.to_string().contains("not negative"), "{negative}");
    // Jobs of 100, 200, ... 600 s; two of them (the oldest: 100 and 200 s) start now.
    let estimates: Vec<f64> = (1..=6).map(|i| 100.0 * i as f64).collect();
    store.submit_estimated(sweep, "api.toml", SWEEP, estimates).await.unwrap();
    store.hello(worker(2)).await.unwrap();
    assert_eq!(store.lease("w1", 2).await.unwrap().len(), 2);
    reader.close().await;
    drop(store);
    writer.await.unwrap();

    let estimated = app(&path, None).await;
    let s = &get(&estimated, "/api/sweeps").await["sweeps"][0];
    assert_eq!(s["eta_from"], "estimate", "{s}");
    // (2100 s in all, less the moments the two running jobs have run) over 2 running jobs.
    let eta = s["eta_seconds"].as_f64().unwrap();
    assert!((1045.0..=1050.0).contains(&eta), "{s}");

    // Without estimates, the rate of the last minute decides.
    let (_dir, plain) = fixture().await;
    let s = &get(&app(&plain, None).await, "/api/sweeps").await["sweeps"][0];
    assert_eq!(s["eta_from"], "rate", "{s}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_at_the_papers_settings_shows_the_papers_points() {
    // Fig. 2(a)'s C10 DAE at two train ratios, one seed each, done with made-up errors.
    const PAPER: &str = r#"
name = "at_paper"
seeds = [0]
[base]
system = { kind = "linear", group = "C10", state_dim = 50, noise_level = 2 }
model = { latent_ratio = 3 }
[axes]
train_ratio = [0.5, 1.0]
[plot]
x = "train_ratio"
"#;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.db");
    let (store, task, reader) = open(&path, &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    store.submit(Sweep::parse("at_paper.toml", PAPER).unwrap(), "at_paper.toml", PAPER).await.unwrap();
    store.hello(worker(2)).await.unwrap();
    const MODEL: &[u8] = b"a model file";
    for lease in store.lease("w1", 2).await.unwrap() {
        let blob = dha_proto::BlobRef { sha256: dha_coordinator::store::sha256_hex(MODEL), size: MODEL.len() as u64 };
        let outcome = Outcome::Done { result: result(0.2), model: Some(blob) };
        let d = Delivery {
            worker_id: "w1".into(),
            job_id: lease.job_id,
            attempt: lease.attempt,
            outcome,
            metric_count: 0,
            metrics: None,
            provenance: None,
        };
        store.deliver(d, Some(MODEL.to_vec())).await.unwrap();
    }
    reader.close().await;
    drop(store);
    writer.await.unwrap();

    let app = app(&path, None).await;
    let id = get(&app, "/api/sweeps").await["sweeps"][0]["id"].as_i64().unwrap();
    let figures = get(&app, &format!("/api/sweeps/{id}/figures")).await;
    let series = figures["figures"][0]["chart"]["series"].as_array().unwrap().clone();
    assert_eq!(series.len(), 2, "ours and the paper's: {series:?}");
    assert_eq!(series[0]["paper"], false);
    assert_eq!(series[1]["paper"], true);
    assert_eq!(series[1]["label"], format!("paper: {}", series[0]["label"].as_str().unwrap()));
    // The paper's Fig. 2(a) C10 DAE at all of the data: 4 runs, mean 0.156.
    let at_one = series[1]["points"].as_array().unwrap().iter().find(|p| p["x"] == 1.0).unwrap();
    assert_eq!(at_one["n"], 4);
    assert!((at_one["mean"].as_f64().unwrap() - 0.156).abs() < 0.001, "{at_one}");
    assert!(at_one["lo"].as_f64().unwrap() < at_one["hi"].as_f64().unwrap());
}

/// A pruned search through the coordinator's store, its trials' rungs delivered out of trial
/// order: each decision waits for the trials before it, is taken once with its basis, a pruned
/// trial's next lease ends at its rung and its result makes it `pruned`; the API shows each
/// trial's rungs and decisions, and a retry revives no pruned trial.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_searchs_rungs_and_decisions_are_stored_once_and_shown() {
    use dha_proto::{RungReport, Until};
    const SEARCH: &str = r#"
name = "pick"
seeds = [0]
[base]
system = { kind = "noop", sleep_ms = 0, metric_points = 3 }
training = { epochs = 8, val_every = 1 }
[search]
trials = 3
hidden = { choice = [8, 16, 32, 64, 128, 256, 512, 1024] }
[prune]
kind = "asha"
grace = 1
reduction = 2
"#;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results.db");
    let (store, task, reader) = open(&path, &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    let sweep = Sweep::parse("pick.toml", SEARCH).unwrap();
    assert_eq!(sweep.jobs.len(), 3);
    store.submit(sweep, "pick.toml", SEARCH).await.unwrap();
    store.hello(worker(4)).await.unwrap();
    let mut leases = store.lease("w1", 3).await.unwrap();
    leases.sort_by_key(|l| l.job_id);
    assert!(leases.iter().all(|l| l.until == Some(Until::Pause { checks: 1 })), "{leases:?}");
    let deliver = |lease: &dha_proto::Lease, outcome: Outcome| Delivery {
        worker_id: "w1".into(),
        job_id: lease.job_id,
        attempt: lease.attempt,
        outcome,
        metric_count: 0,
        metrics: None,
        provenance: None,
    };
    let paused = |value: f64| Outcome::Paused {
        rung: RungReport { checks: 1, epoch: 1, metrics: [("val_loss".to_owned(), Some(value))].into() },
    };
    // Trial 1 reaches its rung first: it waits for trial 0.
    store.deliver(deliver(&leases[1], paused(2.0)), None).await.unwrap();
    assert_eq!(reader.status(Some("pick")).await.unwrap().sweeps[0].counts.paused, 1);
    assert!(store.lease("w1", 3).await.unwrap().is_empty(), "a paused trial is leased to no one");
    // Trial 0: both decided (0 alone, 1 better than 0); trial 2, worst of three: pruned.
    store.deliver(deliver(&leases[0], paused(3.0)), None).await.unwrap();
    store.deliver(deliver(&leases[2], paused(5.0)), None).await.unwrap();
    // A second report of a rung changes nothing.
    assert_eq!(store.deliver(deliver(&leases[2], paused(5.0)), None).await.unwrap(), dha_proto::DeliveryAck::Duplicate);
    let mut next = store.lease("w1", 3).await.unwrap();
    next.sort_by_key(|l| l.job_id);
    let untils: Vec<_> = next.iter().map(|l| (l.job_id, l.until)).collect();
    assert_eq!(
        untils,
        [
            (leases[0].job_id, Some(Until::Pause { checks: 2 })),
            (leases[1].job_id, Some(Until::Pause { checks: 2 })),
            (leases[2].job_id, Some(Until::Stop { checks: 1 })),
        ]
    );
    let done = Outcome::Done { result: result(0.0), model: None };
    store.deliver(deliver(&next[2], done), None).await.unwrap();
    assert_eq!(store.retry("pick", true).await.unwrap(), 0);
    let counts = reader.status(Some("pick")).await.unwrap().sweeps[0].counts.clone();
    assert_eq!((counts.pruned, counts.running, counts.paused), (1, 2, 0), "{counts:?}");
    reader.close().await;
    drop(store);
    writer.await.unwrap();

    let api = app(&path, None).await;
    let pruned = get(&api, &format!("/api/jobs/{}", leases[2].job_id)).await;
    assert_eq!(pruned["status"], "pruned");
    let rungs = pruned["rungs"].as_array().unwrap();
    assert_eq!(rungs.len(), 1);
    assert_eq!((rungs[0]["checks"].as_i64(), rungs[0]["decision"].as_str()), (Some(1), Some("prune")));
    let basis = &rungs[0]["basis"];
    assert_eq!((basis["rank"].as_i64(), basis["keep"].as_i64(), basis["of"].as_i64()), (Some(3), Some(1), Some(3)));
    assert_eq!(basis["threshold"].as_f64(), Some(2.0));
    assert_eq!(basis["compared"].as_array().unwrap().len(), 2);
    let kept = get(&api, &format!("/api/jobs/{}", leases[1].job_id)).await;
    assert_eq!(kept["rungs"][0]["decision"], "promote");
    assert_eq!(kept["status"], "running");
    let first = get(&api, &format!("/api/jobs/{}", leases[0].job_id)).await;
    assert_eq!(first["rungs"][0]["basis"]["of"], 1, "trial 0 is judged alone: {first}");
}
