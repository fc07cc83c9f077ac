//! End-to-end tests of a mixed cluster: real `dha coordinator` and `dha worker` processes on
//! loopback with different capabilities (`--no-bf16`, `--max-memory`), a real SQLite file.
//! Every job goes where it can run; a job nobody attached can run waits and says why, or,
//! when it is larger than every worker's memory, fails at once; no worker process aborts; a
//! peer of another protocol version is refused on both sides.

use std::time::Duration;

use dha_test_support::deployment::noop_sweep;
use dha_test_support::{Deployment, wait_for, wait_until};
use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// Four tiny linear training jobs: f32 and bf16, two seeds each.
fn mixed_precision_sweep(name: &str) -> String {
    format!(
        r#"name = "{name}"
seeds = [0, 1]
[base]
system = {{ kind = "linear", group = "C5", state_dim = 10, train_ratio = 0.1 }}
model = {{ kind = "dae", hidden = 16, layers = 3, latent_ratio = 2 }}
training = {{ epochs = 2, batch_size = 128, eval_horizon = 3, test_horizon = 5 }}
[axes]
"training.precision" = ["f32", "bf16"]
"#
    )
}

fn status_json(c: &Deployment) -> Value {
    let out = c.client("status", &["--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn precision(job: &Value) -> &str {
    job["precision"].as_str().unwrap_or("f32")
}

#[test]
fn bf16_jobs_wait_for_a_worker_that_has_bf16_and_go_to_it_only() {
    let mut c = Deployment::new(DHA, "bf16-wait");
    c.start_coordinator(&["--lease-secs", "10"]);
    c.start_worker("plain", &["--slots", "1", "--no-bf16"]);
    let sweep = c.write("mixed.toml", &mixed_precision_sweep("mixed"));
    assert!(c.launch(&sweep, &[]).status.success());
    // The f32 jobs run; the bf16 ones wait, never leased, and say why.
    wait_for("the f32 jobs done", Duration::from_secs(120), || c.status_counts("mixed").done >= 2);
    let status = wait_until("the bf16 jobs reported waiting", Duration::from_secs(10), || {
        let s = status_json(&c);
        (s["sweeps"][0]["waiting"].as_array().is_some_and(|w| !w.is_empty())).then_some(s)
    });
    let sweep_status = &status["sweeps"][0];
    assert_eq!(sweep_status["queued"], 2, "{status:#}");
    let waiting = &sweep_status["waiting"][0];
    assert_eq!(waiting["jobs"], 2);
    let reason = waiting["reason"].as_str().unwrap();
    assert!(reason.starts_with("needs bf16; no attached worker has AMX or AVX-512 BF16"), "{reason}");
    let plain = &status["workers"][0];
    assert_eq!(plain["capabilities"]["bf16"], Value::Null, "{plain:#}");
    let table = c.client("status", &[]);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.contains("mixed: 2 jobs (from job ") && text.contains("waiting: needs bf16"), "{text}");
    let results = c.results_json(&[]);
    for j in results.iter().filter(|j| precision(j) == "bf16") {
        assert_eq!(j["status"], "queued", "{j:#}");
        assert_eq!(j["attempts"], 0, "a bf16 job was leased to a worker without bf16: {j:#}");
    }
    for j in results.iter().filter(|j| precision(j) == "f32") {
        assert_eq!(j["worker_id"], "plain");
        let ran_on = &j["provenance"];
        assert_eq!(ran_on["isa"], dha_koopman::nn::f32_isa(), "{j:#}");
        assert_eq!(ran_on["threads"], 1);
        assert_eq!(ran_on["release"], env!("CARGO_PKG_VERSION"));
    }
    // A worker with bf16 takes them the moment it attaches, and only it does.
    if dha_koopman::bf16::skip_without_bf16("heterogeneous::bf16_jobs_wait_... (the capable worker's half)") {
        return;
    }
    c.start_worker("capable", &["--slots", "1"]);
    c.wait_finished("mixed", Duration::from_secs(120));
    let results = c.results_json(&[]);
    assert!(results.iter().all(|j| j["status"] == "done"), "{results:#?}");
    for j in results.iter().filter(|j| precision(j) == "bf16") {
        assert_eq!(j["worker_id"], "capable", "{j:#}");
        let isa = j["provenance"]["isa"].as_str().unwrap();
        assert!(isa.ends_with("amx-bf16") || isa.ends_with("avx512-bf16"), "{isa}");
    }
    assert!(status_json(&c)["sweeps"][0]["waiting"].as_array().unwrap().is_empty());
}

#[test]
fn a_job_goes_to_the_worker_with_room_for_it_and_one_too_large_for_all_fails_at_once() {
    let mut c = Deployment::new(DHA, "memory");
    c.start_coordinator(&["--lease-secs", "10"]);
    c.start_worker("small", &["--slots", "2", "--max-memory", "100M"]);
    c.start_worker("large", &["--slots", "2", "--max-memory", "2G"]);
    wait_for("both workers attached", Duration::from_secs(20), || status_json(&c)["workers"].as_array().unwrap().len() == 2);
    // No-op jobs whose stand-in model of 60 MB is estimated at ~140 MiB: only `large` has room.
    let big = noop_sweep("big", 3, 50, 2, "").replace("metric_points = 2 }", "metric_points = 2, model_bytes = 60000000 }");
    let small = noop_sweep("small", 6, 50, 2, "");
    // A valid job no machine here can hold: hidden 65536 is estimated above a TiB.
    let huge = r#"name = "huge"
seeds = [0]
[base]
system = { kind = "linear", group = "C5", state_dim = 10 }
model = { kind = "dae", hidden = 65536 }
"#;
    for (name, text) in [("big", big.as_str()), ("small", small.as_str()), ("huge", huge)] {
        let out = c.launch(&c.write(&format!("{name}.toml"), text), &[]);
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
    }
    for sweep in ["big", "small", "huge"] {
        c.wait_finished(sweep, Duration::from_secs(120));
    }
    let results = c.results_json(&[]);
    for j in results.iter().filter(|j| j["sweep"] == "big") {
        assert_eq!(j["status"], "done", "{j:#}");
        assert_eq!(j["worker_id"], "large", "a job estimated above `small`'s --max-memory ran there: {j:#}");
    }
    assert!(results.iter().filter(|j| j["sweep"] == "small").all(|j| j["status"] == "done"));
    let huge = results.iter().find(|j| j["sweep"] == "huge").unwrap();
    assert_eq!(huge["status"], "failed", "{huge:#}");
    assert_eq!(huge["attempts"], 0, "never leased: {huge:#}");
    let error = huge["error"].as_str().unwrap();
    assert!(
        error.contains("needs an estimated 998.1 GiB of memory")
            && error.contains("hidden 65536")
            && error.contains("the largest --max-memory is 2.0 GiB"),
        "{error}"
    );
    // Nothing aborted: both workers are alive and each ran jobs.
    for w in ["small", "large"] {
        assert!(c.worker(w).exited().is_none(), "worker {w} exited:\n{}", c.worker(w).log_text());
    }
    assert!(results.iter().any(|j| j["worker_id"] == "small"), "{results:#?}");
}

/// A multi-threaded runtime for the test's own Zenoh sessions.
fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

async fn session(mode: dha_zenoh::Mode, endpoint: &str) -> zenoh::Session {
    let mut net = dha_proto::net::NetSettings::new(mode);
    match mode {
        dha_zenoh::Mode::Router => net.listen = vec![endpoint.to_owned()],
        dha_zenoh::Mode::Client => net.connect = vec![endpoint.to_owned()],
    }
    net.connect_timeout_ms = Some(10_000);
    let keys = dha_proto::Keys::new("unused").unwrap();
    zenoh::open(dha_zenoh::config(&net, &keys, None).unwrap()).await.unwrap()
}

#[test]
fn a_peer_of_another_protocol_version_is_refused_on_both_sides() {
    // An older worker's hello (protocol 2, no release in its envelope) is refused, naming both
    // versions and what to upgrade; the coordinator says so in its log.
    let mut c = Deployment::new(DHA, "versions");
    c.start_coordinator(&[]);
    let keys = dha_proto::Keys::new(&c.namespace).unwrap();
    let endpoint = c.endpoint();
    let reply = runtime().block_on(async {
        let s = session(dha_zenoh::Mode::Client, &endpoint).await;
        let v2 = br#"{"v":2,"body":{"worker_id":"old","host":"h","pid":1,"slots":1,"release":"0.0.9"}}"#.to_vec();
        let replies = s.get(keys.hello()).payload(v2).timeout(Duration::from_secs(5)).await.unwrap();
        let reply = replies.recv_async().await.expect("the coordinator answers");
        reply.result().expect("a reply").payload().to_bytes().into_owned()
    });
    let e = dha_proto::decode::<dha_proto::Reply<dha_proto::HelloAck>>(&reply).unwrap().unwrap_err();
    assert_eq!(e.code, dha_proto::ErrorCode::Version);
    assert!(
        e.message.contains("speaks protocol 2")
            && e.message.contains(&format!("speaks protocol {}", dha_proto::PROTOCOL_VERSION))
            && e.message.contains(&format!("upgrade the peer to dha {}", env!("CARGO_PKG_VERSION"))),
        "{}",
        e.message
    );
    let log = c.coordinator.as_ref().unwrap();
    wait_for("the refusal in the coordinator's log", Duration::from_secs(5), || log.logged("request of another protocol version refused"));

    // A worker whose coordinator speaks a newer protocol exits with what to upgrade.
    let fake = Deployment::new(DHA, "newer");
    let endpoint = fake.endpoint();
    let keys = dha_proto::Keys::new(&fake.namespace).unwrap();
    let rt = runtime();
    let _router = rt.block_on(async {
        let s = session(dha_zenoh::Mode::Router, &endpoint).await;
        let q = s
            .declare_queryable(keys.hello())
            .callback(|query| {
                let newer = br#"{"v":99,"release":"9.9.9","body":{"Ok":{}}}"#.to_vec();
                let key = query.key_expr().clone();
                std::thread::spawn(move || zenoh::Wait::wait(query.reply(key, newer)));
            })
            .await
            .unwrap();
        (s, q)
    });
    let mut fake = fake;
    fake.start_worker("w", &[]);
    let status = fake.worker("w").wait_exit(Duration::from_secs(30));
    assert!(!status.success());
    let text = fake.worker("w").log_text();
    assert!(
        text.contains("the peer (dha 9.9.9) speaks protocol 99")
            && text.contains("upgrade this side to the peer's release (dha 9.9.9)"),
        "{text}"
    );
}
