//! Model search with pruning, end to end: real coordinator and worker processes on loopback, a
//! real SQLite file. The same search run without interruption, and run through a `kill -9` of
//! the coordinator mid-search and of a worker while its trial is being pruned, takes the same
//! decisions on the same values and ends with the same numbers; every trial ends once, as
//! `done` or `pruned`, and `dha retry` revives no pruned trial.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use dha_test_support::{Deployment, wait_for};

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// Ten trials of an eDAE on a small C5 system, 30 epochs validated at each: rungs at checks 2,
/// 6 and 18.
const SEARCH: &str = r#"
name = "pick"
seeds = [0]
[base]
system = { kind = "linear", group = "C5", state_dim = 10 }
model = { kind = "edae" }
training = { epochs = 30, val_every = 1, patience = 100 }
[search]
trials = 10
lr = { log_uniform = [3e-4, 1e-2] }
hidden = { choice = [32, 64] }
[prune]
kind = "asha"
grace = 2
reduction = 3
"#;

/// Per trial: status, the result's test error and best epoch as bits, the epochs trained.
type Ends = BTreeMap<i64, (String, Option<u64>, Option<i64>, Option<i64>)>;
/// Per (trial, rung): checks, epoch, the value's bits, the decision and its basis.
type Decisions = BTreeMap<(i64, i64), (i64, i64, Option<u64>, Option<String>, Option<String>)>;

/// A job's row: trial, status, test error, best epoch, epochs.
type EndRow = (i64, String, Option<f64>, Option<i64>, Option<i64>);
/// A rung's row: trial, rung, checks, epoch, value, decision, basis.
type RungRow = (i64, i64, i64, i64, Option<f64>, Option<String>, Option<String>);

fn query<T: Send + Unpin + for<'r> sqlx::FromRow<'r, sqlx::sqlite::SqliteRow>>(
    rt: &tokio::runtime::Runtime,
    c: &Deployment,
    sql: &str,
) -> Vec<T> {
    rt.block_on(async {
        use sqlx::ConnectOptions;
        let mut conn =
            sqlx::sqlite::SqliteConnectOptions::new().filename(&c.db).read_only(true).connect().await.unwrap();
        sqlx::query_as(sqlx::AssertSqlSafe(sql.to_owned())).fetch_all(&mut conn).await.unwrap()
    })
}

fn ends(rt: &tokio::runtime::Runtime, c: &Deployment) -> Ends {
    let rows: Vec<EndRow> = query(
        rt,
        c,
        "SELECT j.trial, j.status, r.state_pred_loss, r.best_epoch, r.epochs FROM jobs j
         LEFT JOIN results r ON r.job_id = j.id ORDER BY j.trial",
    );
    rows.into_iter().map(|(t, s, e, b, n)| (t, (s, e.map(f64::to_bits), b, n))).collect()
}

fn decisions(rt: &tokio::runtime::Runtime, c: &Deployment) -> Decisions {
    let rows: Vec<RungRow> = query(
        rt,
        c,
        "SELECT j.trial, r.rung, r.checks, r.epoch, r.value, r.decision, r.basis FROM rungs r
         JOIN jobs j ON j.id = r.job_id ORDER BY j.trial, r.rung",
    );
    rows.into_iter().map(|(t, k, c, e, v, d, b)| ((t, k), (c, e, v.map(f64::to_bits), d, b))).collect()
}

fn deployment(test: &str) -> Deployment {
    let mut c = Deployment::new(DHA, test);
    c.start_coordinator(&["--lease-secs", "4", "--grace-secs", "1"]);
    for w in ["w1", "w2"] {
        c.start_worker(w, &["--slots", "1", "--checkpoint-secs", "0"]);
    }
    c
}

#[test]
fn a_pruned_search_takes_the_same_decisions_through_a_killed_coordinator_and_worker() {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();

    // The reference: uninterrupted.
    let reference = deployment("search-ref");
    let file = reference.write("pick.toml", SEARCH);
    assert!(reference.launch(&file, &[]).status.success());
    let counts = reference.wait_finished("pick", Duration::from_secs(180));
    assert_eq!((counts.done + counts.pruned, counts.failed, counts.paused), (10, 0, 0), "{counts:?}");
    assert!(counts.pruned >= 4 && counts.done >= 1, "{counts:?}");
    let want_ends = ends(&rt, &reference);
    let want = decisions(&rt, &reference);
    // Every rung reached is decided once, and a pruned trial's last decision is its prune.
    assert!(want.values().all(|d| d.3.is_some()), "{want:#?}");
    for (trial, (status, ..)) in &want_ends {
        let last = want.range((*trial, 0)..(*trial + 1, 0)).next_back().map(|(_, d)| d.3.as_deref());
        match status.as_str() {
            "pruned" => assert_eq!(last, Some(Some("prune")), "trial {trial}"),
            "done" => assert!(last.is_none_or(|d| d == Some("promote")), "trial {trial}"),
            other => panic!("trial {trial} ended {other}"),
        }
    }
    // A pruned trial's model is that of its rung: it trained no epoch past it.
    let pruned_at: Vec<(i64, i64, i64)> = query(
        &rt,
        &reference,
        "SELECT j.trial, r.epoch, res.epochs FROM jobs j JOIN rungs r ON r.job_id = j.id AND r.rung = j.pruned_rung
         JOIN results res ON res.job_id = j.id WHERE j.status = 'pruned'",
    );
    assert_eq!(pruned_at.len() as u64, counts.pruned);
    assert!(pruned_at.iter().all(|(_, rung_epoch, epochs)| rung_epoch == epochs), "{pruned_at:?}");
    drop(reference);

    // The same search through a kill -9 of the coordinator, then of a worker holding a pruned
    // trial's last lease.
    let mut c = deployment("search-kill");
    let file = c.write("pick.toml", SEARCH);
    assert!(c.launch(&file, &[]).status.success());
    wait_for("a few rungs decided", Duration::from_secs(120), || {
        decisions(&rt, &c).values().filter(|d| d.3.is_some()).count() >= 3
    });
    c.kill_coordinator();
    std::thread::sleep(Duration::from_millis(500));
    c.start_coordinator(&[]);
    // Catch a pruned trial's lease (it ends training at its rung and tests the model) and kill
    // its worker.
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut killed = None;
    while Instant::now() < deadline && killed.is_none() {
        let held: Vec<(String,)> = query(
            &rt,
            &c,
            "SELECT a.worker_id FROM attempts a JOIN jobs j ON j.id = a.job_id
             WHERE a.outcome IS NULL AND j.pruned_rung IS NOT NULL AND j.status = 'running'",
        );
        if let Some((worker,)) = held.into_iter().next() {
            c.worker(&worker).kill9();
            killed = Some(worker);
        } else if c.status_counts("pick").finished() {
            break;
        } else {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    let killed = killed.expect("a pruned trial's lease was caught running");
    c.start_worker("w3", &["--slots", "1", "--checkpoint-secs", "0"]);
    let counts = c.wait_finished("pick", Duration::from_secs(180));
    assert_eq!((counts.done + counts.pruned, counts.failed, counts.paused), (10, 0, 0), "{counts:?}");
    // The killed worker's attempt was lost, and another ran the trial's lease again.
    let lost: Vec<(i64,)> = query(
        &rt,
        &c,
        &format!("SELECT job_id FROM attempts WHERE worker_id = '{killed}' AND outcome IN ('lost', 'expired')"),
    );
    assert!(!lost.is_empty(), "the killed worker's attempt is not marked lost");
    assert_eq!(ends(&rt, &c), want_ends, "the trials' ends and numbers");
    let got = decisions(&rt, &c);
    assert_eq!(got.len(), want.len(), "the rungs reached");
    for (key, d) in &want {
        assert_eq!(got.get(key), Some(d), "trial {} rung {}", key.0, key.1);
    }

    // `dha retry` revives no pruned trial; `dha results --status pruned` says where and why.
    let retry = c.client("retry", &["pick"]);
    assert!(retry.status.success(), "{}", String::from_utf8_lossy(&retry.stderr));
    assert!(String::from_utf8_lossy(&retry.stdout).contains("0 "), "{}", String::from_utf8_lossy(&retry.stdout));
    assert_eq!(c.status_counts("pick").pruned, counts.pruned);
    let pruned = c.results_json(&["--status", "pruned"]);
    assert_eq!(pruned.len() as u64, counts.pruned);
    for row in &pruned {
        assert!(row["pruned_at_check"].as_i64().is_some_and(|k| [2, 6, 18].contains(&k)), "{row}");
        let why = row["pruned_why"].as_str().unwrap_or_default();
        assert!(why.starts_with("rank ") && why.contains("val_loss"), "{row}");
    }
    let status = c.client("status", &[]);
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(text.contains("pruned") && text.contains("paused"), "{text}");
}
