//! Trained models as artifacts, end to end: real coordinator and worker processes on loopback,
//! a real SQLite file. Every job's model lands beside its result, exactly once and whole, also
//! when the coordinator is killed mid-upload; an exported model reproduces its job's stored
//! test metric through `dha predict`, and its dense form, run by the numpy reference reader in
//! `docs/dha_model.py`, forecasts what `dha predict` forecasts.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use dha_test_support::{Proc, free_port, wait_for};
use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// A coordinator and workers of one test, in a temporary directory (each process's log shown
/// when the test fails, by [`Proc`]).
struct Cluster {
    dir: tempfile::TempDir,
    db: PathBuf,
    port: u16,
    namespace: String,
    coordinator: Option<Proc>,
    workers: BTreeMap<String, Proc>,
}

impl Cluster {
    fn new(test: &str) -> Cluster {
        let dir = tempfile::tempdir().unwrap();
        Cluster {
            db: dir.path().join("results.db"),
            dir,
            port: free_port(),
            namespace: format!("m-{test}-{}", std::process::id()),
            coordinator: None,
            workers: BTreeMap::new(),
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn spawn(&self, name: &str, args: &[String]) -> Proc {
        let mut command = Command::new(DHA);
        command.args(args).env("RUST_LOG", "info,zenoh=warn");
        Proc::spawn(name, command, &self.path(&format!("{name}.log")))
    }

    fn start_coordinator(&mut self, extra: &[&str]) {
        let mut args: Vec<String> =
            ["coordinator", "--db", self.db.to_str().unwrap(), "--listen"].iter().map(|s| (*s).to_owned()).collect();
        args.push(format!("tcp/127.0.0.1:{}", self.port));
        args.extend(["--namespace".to_owned(), self.namespace.clone()]);
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        self.coordinator = Some(self.spawn("coordinator", &args));
        wait_for("the coordinator's database", Duration::from_secs(20), || self.db.exists());
    }

    fn kill_coordinator(&mut self) {
        if let Some(mut c) = self.coordinator.take() {
            c.kill9();
        }
    }

    fn start_worker(&mut self, id: &str, extra: &[&str]) {
        let mut args: Vec<String> = vec!["worker".into(), "--connect".into(), format!("tcp/127.0.0.1:{}", self.port)];
        args.extend(["--namespace".into(), self.namespace.clone(), "--worker-id".into(), id.into()]);
        args.extend(["--spool".into(), self.path("spool").display().to_string()]);
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let p = self.spawn(id, &args);
        self.workers.insert(id.to_owned(), p);
    }

    fn log(&self, worker: &str) -> String {
        self.workers[worker].log_text()
    }

    fn launch(&self, name: &str, toml: &str) {
        let file = self.path(name);
        fs::write(&file, toml).unwrap();
        let out = Command::new(DHA)
            .args(["launch", file.to_str().unwrap(), "--connect", &format!("tcp/127.0.0.1:{}", self.port)])
            .args(["--namespace", &self.namespace])
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }

    fn results(&self) -> Vec<Value> {
        let out = dha(&["results", "--db", self.db.to_str().unwrap(), "--format", "json"]);
        serde_json::from_slice::<Value>(&out.stdout).unwrap().as_array().unwrap().clone()
    }

    fn wait_finished(&self, jobs: usize, timeout: Duration) -> Vec<Value> {
        let mut last = Vec::new();
        wait_for("the sweep to finish", timeout, || {
            last = if self.db.exists() { self.results() } else { Vec::new() };
            last.len() == jobs && last.iter().all(|j| j["status"] == "done" || j["status"] == "failed")
        });
        last
    }

    /// `SELECT` on the database through the read-only API of `dha results` is not enough here:
    /// the models table itself, as sqlite3 would show it.
    fn models(&self) -> Vec<(String, i64, Vec<u8>)> {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
        rt.block_on(async {
            use sqlx::ConnectOptions;
            let mut conn = sqlx::sqlite::SqliteConnectOptions::new().filename(&self.db).read_only(true).connect().await.unwrap();
            let rows: Vec<(String, i64, Vec<u8>)> =
                sqlx::query_as("SELECT sha256, size, data FROM models ORDER BY sha256").fetch_all(&mut conn).await.unwrap();
            let check: String = sqlx::query_scalar("PRAGMA integrity_check").fetch_one(&mut conn).await.unwrap();
            assert_eq!(check, "ok");
            // No model without a result naming it, no result naming a missing model.
            let (orphans, dangling): (i64, i64) = sqlx::query_as(
                "SELECT (SELECT count(*) FROM models WHERE sha256 NOT IN (SELECT model_sha256 FROM results WHERE model_sha256 IS NOT NULL)),
                        (SELECT count(*) FROM results WHERE model_sha256 IS NOT NULL AND model_sha256 NOT IN (SELECT sha256 FROM models))",
            )
            .fetch_one(&mut conn)
            .await
            .unwrap();
            assert_eq!((orphans, dangling), (0, 0), "models without results, results without models");
            rows
        })
    }
}

/// Runs `dha` and asserts it succeeded.
fn dha(args: &[&str]) -> Output {
    let out = Command::new(DHA).args(args).env("RUST_LOG", "warn").output().unwrap();
    assert!(out.status.success(), "dha {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    out
}

fn sha256(bytes: &[u8]) -> String {
    dha_koopman::artifact::sha256_hex(bytes)
}

#[test]
fn every_job_keeps_its_model_and_the_model_reproduces_the_job() {
    let bf16 = !dha_koopman::bf16::skip_without_bf16(
        "models::every_job_keeps_its_model_and_the_model_reproduces_the_job (its bf16 jobs)",
    );
    let precisions = if bf16 { r#"["f32", "bf16"]"# } else { r#"["f32"]"# };
    let sweep = format!(
        r#"name = "kept"
seeds = [0]
[base]
system = {{ kind = "linear", group = "C5", state_dim = 10, train_ratio = 0.1 }}
model = {{ hidden = 20, layers = 3, latent_ratio = 2 }}
training = {{ epochs = 4, batch_size = 256, eval_horizon = 5, test_horizon = 20 }}
[axes]
model = ["dae", "dae_aug", "edae"]
precision = {precisions}
"#
    );
    let jobs = if bf16 { 6 } else { 3 };
    let mut c = Cluster::new("kept");
    c.start_coordinator(&[]);
    c.start_worker("w1", &["--slots", "1"]);
    c.start_worker("w2", &["--slots", "1"]);
    c.launch("kept.toml", &sweep);
    let results = c.wait_finished(jobs, Duration::from_secs(180));
    let models = c.models();
    assert_eq!(models.len(), jobs, "one model per job (no two trained models are the same file)");
    for (sha, size, data) in &models {
        assert_eq!(*sha, sha256(data));
        assert_eq!(*size as usize, data.len());
    }
    let db = c.db.to_str().unwrap().to_owned();
    for j in &results {
        assert_eq!(j["status"], "done", "{j:#}");
        let id = j["job_id"].as_i64().unwrap().to_string();
        let sha = j["model_sha256"].as_str().unwrap_or_else(|| panic!("job {id} has no model"));
        assert!(j["result"]["spectral_radius"].as_f64().is_some(), "job {id} records its spectral radius");
        let file = c.path(&format!("job{id}.safetensors"));
        dha(&["model", "export", "--db", &db, "--job", &id, "--out", file.to_str().unwrap()]);
        assert_eq!(sha256(&fs::read(&file).unwrap()), sha, "the exported file is the stored one");
        // The job's own test split, through `dha predict`: the stored metric to 1e-6.
        let out = dha(&["predict", "--model", file.to_str().unwrap(), "--split", "test", "--json"]);
        let eval: Value = serde_json::from_slice(&out.stdout).unwrap();
        let stored = j["result"]["state_pred_loss"].as_f64().unwrap();
        let again = eval["state_pred_loss"].as_f64().unwrap();
        assert!((again - stored).abs() <= 1e-6 * stored, "job {id} ({}): {again} against {stored}", j["model"]);
        let info = String::from_utf8(dha(&["model", "info", file.to_str().unwrap()]).stdout).unwrap();
        assert!(info.contains(j["model"].as_str().unwrap()) && info.contains("C5 (order 5)"), "{info}");
    }
    // The best eDAE, as --best chooses it.
    let edae: Vec<&Value> = results.iter().filter(|j| j["model"] == "edae").collect();
    let best = edae
        .iter()
        .min_by(|a, b| {
            a["result"]["state_pred_loss"]
                .as_f64()
                .unwrap()
                .total_cmp(&b["result"]["state_pred_loss"].as_f64().unwrap())
        })
        .unwrap();
    let file = c.path("best.safetensors");
    let out = dha(&[
        "model",
        "export",
        "--db",
        &db,
        "--sweep",
        "kept",
        "--best",
        "--filter",
        "model=edae",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&out.stdout).starts_with(&format!("job {} ", best["job_id"])),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    // `dha status` reports the store.
    let status = Command::new(DHA)
        .args(["status", "--connect", &format!("tcp/127.0.0.1:{}", c.port), "--namespace", &c.namespace])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    let bytes: usize = models.iter().map(|m| m.2.len()).sum();
    assert!(text.contains(&format!("models: {jobs} stored ({bytes} bytes")), "{text}");
}

/// The dense form run by an independent reader (numpy, `docs/dha_model.py`) forecasts what
/// `dha predict` forecasts, for a DAE and a standardised eDAE.
#[test]
fn the_numpy_reference_forecasts_what_dha_predicts() {
    let dir = tempfile::tempdir().unwrap();
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let has_numpy = Command::new(&python).args(["-c", "import numpy"]).status().is_ok_and(|s| s.success());
    assert!(has_numpy, "this test needs {python} with numpy (`pip install numpy`, which .ci/run does)");
    let reference = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/dha_model.py");
    let jobs = [
        (
            "dae",
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30, "train_ratio": 0.1}, "model": {"kind": "dae", "hidden": 32, "layers": 3, "latent_ratio": 2}, "training": {"epochs": 3, "eval_horizon": 5, "test_horizon": 10}, "seed": 2}"#,
        ),
        (
            "edae",
            r#"{"system": {"kind": "mini_cheetah", "train_ratio": 0.05}, "model": {"kind": "edae", "hidden": 32, "layers": 3, "latent_ratio": 1}, "training": {"epochs": 1, "horizon": 5, "eval_horizon": 5, "test_horizon": 10}, "seed": 1}"#,
        ),
    ];
    for (name, job) in jobs {
        let p = |f: &str| dir.path().join(format!("{name}-{f}")).display().to_string();
        fs::write(p("job.json"), job).unwrap();
        dha(&["train", &p("job.json"), "--out", &p("result.json"), "--save-model", &p("model.safetensors")]);
        let m = match dha_koopman::artifact::load(&fs::read(p("model.safetensors")).unwrap(), u64::MAX).unwrap() {
            dha_koopman::artifact::ModelFile::Koopman(m) => m,
            _ => panic!("a Koopman model"),
        };
        // Initial states near the data: test states of the model's own dataset scale.
        let d = m.state_dim();
        let mut x0 = Vec::new();
        for i in 0..5 {
            for f in 0..d {
                let mean = m.standardization.as_ref().map_or(0.0, |s| s.mean[f]);
                let std = m.standardization.as_ref().map_or(1.0, |s| s.std[f]);
                x0.push(mean + std * (((i * 37 + f * 11) % 17) as f64 / 8.0 - 1.0));
            }
        }
        dha_koopman::data::npy::write(Path::new(&p("x0.npy")), &[5, d], &x0, true).unwrap();
        dha(&[
            "predict",
            "--model",
            &p("model.safetensors"),
            "--initial",
            &p("x0.npy"),
            "--steps",
            "30",
            "--out",
            &p("dha.npy"),
        ]);
        let out = Command::new(&python)
            .args([reference, "forecast", &p("model.safetensors"), &p("x0.npy"), "30", &p("numpy.npy")])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let a = dha_koopman::data::npy::read(Path::new(&p("dha.npy"))).unwrap();
        let b = dha_koopman::data::npy::read(Path::new(&p("numpy.npy"))).unwrap();
        assert_eq!(a.shape, vec![5, 31, d]);
        assert_eq!(a.shape, b.shape);
        let scale = b.data.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let diff = a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-5 * scale, "{name}: dha and numpy differ by {diff:e} (scale {scale})");
        // The reference refuses a damaged file as dha does.
        let mut bytes = fs::read(p("model.safetensors")).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        fs::write(p("bad.safetensors"), &bytes).unwrap();
        let out = Command::new(&python).args([reference, "info", &p("bad.safetensors")]).output().unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("checksum"));
        let out = Command::new(DHA).args(["model", "info", &p("bad.safetensors")]).output().unwrap();
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("checksum mismatch"));
    }
}

/// The stand-in model the no-op job `j` (of `dha results --format json`) delivers.
fn noop_model(j: &Value) -> Vec<u8> {
    let text = format!(
        r#"{{"system": {{"kind": "noop", "sleep_ms": {}, "metric_points": {}, "model_bytes": {}}}, "seed": {}}}"#,
        j["sleep_ms"], j["metric_points"], j["model_bytes"], j["seed"]
    );
    let spec = dha_proto::JobSpec::from_json(&text).unwrap();
    assert_eq!(spec.config_hash(), j["config_hash"].as_str().unwrap(), "the job's own spec");
    let dha_proto::SystemSpec::Noop { model_bytes: Some(n), .. } = spec.system else {
        panic!("a no-op job with a model")
    };
    dha_koopman::artifact::save_noop(
        dha_exec::execute::provenance(&spec),
        env!("CARGO_PKG_VERSION"),
        n as usize,
        spec.seed,
    )
    .unwrap()
}

#[test]
fn a_coordinator_killed_mid_upload_keeps_nothing_half_written_and_loses_nothing() {
    let mut c = Cluster::new("upload");
    c.start_coordinator(&["--upload-chunk-kib", "64"]);
    c.start_worker("w1", &["--slots", "1"]);
    // 24 MiB models in 64 KiB pieces: hundreds of upload round trips each.
    c.launch(
        "big.toml",
        "name = \"big\"\nseeds = [0, 1, 2]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 10, metric_points = 3, model_bytes = 25165824 }\n",
    );
    let start = Instant::now();
    while !c.log("w1").contains("uploading the model") {
        assert!(start.elapsed() < Duration::from_secs(60), "no upload started");
        std::thread::sleep(Duration::from_millis(2));
    }
    c.kill_coordinator();
    // Nothing of the interrupted upload is in the database.
    let before = c.models();
    std::thread::sleep(Duration::from_millis(300));
    c.start_coordinator(&[]);
    let results = c.wait_finished(3, Duration::from_secs(180));
    let log = c.log("w1");
    assert!(log.contains("no answer on") && log.contains("/coord/upload"), "an upload was cut by the kill");
    let models = c.models();
    assert!(before.len() < 3, "the kill came before every model was stored");
    assert_eq!(models.len(), 3);
    for j in &results {
        assert_eq!(j["status"], "done");
        let expected = noop_model(j);
        let sha = j["model_sha256"].as_str().unwrap();
        assert_eq!(sha, sha256(&expected), "job {}", j["job_id"]);
        let (_, size, data) = models.iter().find(|m| m.0 == sha).unwrap();
        assert_eq!((*size as usize, data.len()), (expected.len(), expected.len()));
        assert!(*data == expected, "job {}: the stored model is the worker's file, byte for byte", j["job_id"]);
    }
}

#[test]
fn a_model_above_the_limit_fails_its_job_clearly_and_the_worker_goes_on() {
    let mut c = Cluster::new("limit");
    c.start_coordinator(&["--max-model-mb", "1"]);
    c.start_worker("w1", &["--slots", "1"]);
    c.launch(
        "limit.toml",
        "name = \"limit\"\nseeds = [0]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 10, metric_points = 1 }\n[axes]\nmodel_bytes = [2000000, 1000]\n",
    );
    let results = c.wait_finished(2, Duration::from_secs(60));
    let big = results.iter().find(|j| j["model_bytes"] == 2000000).unwrap();
    let small = results.iter().find(|j| j["model_bytes"] == 1000).unwrap();
    assert_eq!(big["status"], "failed");
    let error = big["error"].as_str().unwrap();
    assert!(error.contains("too_large") && error.contains("--max-model-mb") && error.contains("1048576"), "{error}");
    assert_eq!(small["status"], "done");
    assert_eq!(c.models().len(), 1);
    // Asking for the failed job's model says why there is none; a no-op model predicts nothing.
    let db = c.db.to_str().unwrap();
    let out = Command::new(DHA)
        .args([
            "model",
            "export",
            "--db",
            db,
            "--job",
            &big["job_id"].to_string(),
            "--out",
            c.path("x.safetensors").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("has no result (it is failed)"), "{err}");
    let small_file = c.path("small.safetensors");
    dha(&["model", "export", "--db", db, "--job", &small["job_id"].to_string(), "--out", small_file.to_str().unwrap()]);
    let out = Command::new(DHA)
        .args(["predict", "--model", small_file.to_str().unwrap(), "--split", "test"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no-op job"), "{err}");
    let info = String::from_utf8(dha(&["model", "info", small_file.to_str().unwrap()]).stdout).unwrap();
    assert!(info.contains("noop") && info.contains("1000 bytes"), "{info}");
}

#[test]
fn a_worker_killed_mid_upload_delivers_from_its_spool_when_it_comes_back() {
    let mut c = Cluster::new("wkill");
    c.start_coordinator(&["--upload-chunk-kib", "64", "--grace-secs", "60"]);
    c.start_worker("w1", &["--slots", "1"]);
    c.launch(
        "wk.toml",
        "name = \"wk\"\nseeds = [0, 1]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 10, metric_points = 2, model_bytes = 16777216 }\n",
    );
    let start = Instant::now();
    while !c.log("w1").contains("uploading the model") {
        assert!(start.elapsed() < Duration::from_secs(60), "no upload started");
        std::thread::sleep(Duration::from_millis(2));
    }
    let pid = c.workers["w1"].pid();
    let _ = Command::new("kill").args(["-KILL", &pid.to_string()]).status();
    c.workers.remove("w1");
    // The same worker id on the same spool: it adopts what it left and delivers it.
    c.start_worker("w1", &["--slots", "1"]);
    let results = c.wait_finished(2, Duration::from_secs(120));
    let models = c.models();
    assert_eq!(models.len(), 2);
    for j in &results {
        assert_eq!(j["status"], "done");
        let expected = noop_model(j);
        assert_eq!(j["model_sha256"].as_str().unwrap(), sha256(&expected));
    }
    assert!(c.log("w1").contains("delivering a spooled outcome"), "the restarted worker delivered from its spool");
}

/// `dha predict --dataset DIR --split test` evaluates on a dataset directory a user brings: on
/// the job's own directory it reproduces the job's stored metric.
#[test]
fn predict_over_a_dataset_directory() {
    let dir = tempfile::tempdir().unwrap();
    let p = |f: &str| dir.path().join(f).display().to_string();
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/data/reference/c10_state30");
    let job = format!(
        r#"{{"system": {{"kind": "trajectories", "path": "{data}", "train_ratio": 0.1}}, "model": {{"kind": "edae", "hidden": 40, "layers": 3, "latent_ratio": 1}}, "training": {{"epochs": 2, "eval_horizon": 5, "test_horizon": 15}}, "seed": 4}}"#
    );
    fs::write(p("job.json"), job).unwrap();
    dha(&["train", &p("job.json"), "--out", &p("result.json"), "--save-model", &p("m.safetensors")]);
    let result: Value = serde_json::from_str(&fs::read_to_string(p("result.json")).unwrap()).unwrap();
    let out = dha(&[
        "predict",
        "--model",
        &p("m.safetensors"),
        "--split",
        "test",
        "--dataset",
        data,
        "--json",
        "--out",
        &p("t.npy"),
    ]);
    let eval: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(eval["state_pred_loss"].as_f64(), result["state_pred_loss"].as_f64());
    assert_eq!(eval["horizon"], 15);
    let t = dha_koopman::data::npy::read(Path::new(&p("t.npy"))).unwrap();
    assert_eq!(&t.shape[1..], &[16, 30], "one forecast of 15 steps per test trajectory");
    // A dataset of another dimension is refused, naming both.
    let out = Command::new(DHA)
        .args([
            "predict",
            "--model",
            &p("m.safetensors"),
            "--initial",
            &p("t.npy"),
            "--steps",
            "3",
            "--out",
            &p("u.npy"),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("30 dimensions"), "{err}");
}
