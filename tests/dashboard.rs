//! `dha dashboard` end to end: a real coordinator and two real worker processes write a sweep
//! into a real SQLite file while headless Chromium watches it through a real `dha dashboard`
//! process. Needs Chromium (Debian: `apt-get install -y chromium`; elsewhere set CHROME to a
//! Chrome or Chromium executable). Screenshots go to `target/tmp/dashboard-screenshots/`.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dha_test_support::{Deployment, free_port, wait_until as wait_for};
use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::protocol::cdp::types::Event;
use headless_chrome::{Browser, LaunchOptions, Tab};
use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// One GET to the dashboard's API over a real socket.
fn api(port: u16, path: &str) -> Option<Value> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    if !head.starts_with("HTTP/1.1 200") {
        return None;
    }
    serde_json::from_str(body).ok()
}

fn chromium() -> PathBuf {
    headless_chrome::browser::default_executable().unwrap_or_else(|_| {
        panic!(
            "the dashboard's browser test needs Chromium and found none: install it (Debian/Ubuntu: \
             `apt-get install -y chromium`) or set CHROME to a Chrome or Chromium executable"
        )
    })
}

/// Evaluates `js` in the page and returns its value as JSON (`JSON.stringify` in the page).
fn eval(tab: &Tab, js: &str) -> Value {
    let wrapped = format!("JSON.stringify((() => {{ {js} }})())");
    let out = tab.evaluate(&wrapped, false).unwrap_or_else(|e| panic!("the browser could not evaluate `{js}`: {e:#}"));
    out.value
        .and_then(|v| v.as_str().map(str::to_owned))
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null)
}

fn screenshot(tab: &Tab, name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
    fs::create_dir_all(&dir).unwrap();
    let png = tab.capture_screenshot(CaptureScreenshotFormatOption::Png, None, None, true).unwrap();
    let path = dir.join(format!("{name}.png"));
    fs::write(&path, png).unwrap();
    path
}

/// Follows an in-page link, as a click on it does.
fn go(tab: &Tab, hash: &str) {
    eval(tab, &format!("location.hash = {}; return true;", Value::String(hash.to_owned())));
}

/// The page's marker survives: the page was not reloaded since it was set.
fn not_reloaded(tab: &Tab) -> bool {
    eval(tab, "return window.__dhaMarker === 'set';") == Value::Bool(true)
}

const SWEEP: &str = r#"
name = "browser"
description = "no-op jobs watched by the browser test"
seeds = [0, 1, 2]
[base]
system = { kind = "noop", sleep_ms = 5000, metric_points = 50 }
[axes]
hidden = [8, 16]
latent_ratio = [1.0, 2.0]
[plot]
x = "hidden"
"#;

#[test]
fn the_dashboard_shows_a_sweep_live_in_a_real_browser() {
    let chrome = chromium();
    let mut d = Deployment::new(DHA, "dashboard");
    d.start_coordinator(&["--lease-secs", "10"]);
    d.start_worker("w1", &["--slots", "2"]);
    d.start_worker("w2", &["--slots", "2"]);
    let sweep = d.write("browser.toml", SWEEP);
    let launch = d.launch(&sweep, &[]);
    assert!(launch.status.success(), "{}", String::from_utf8_lossy(&launch.stderr));

    let db_arg = d.db.to_str().unwrap().to_owned();
    let port = free_port();
    let listen = format!("127.0.0.1:{port}");
    let _dashboard = d.spawn("dashboard", &["dashboard", "--db", &db_arg, "--listen", &listen].map(String::from));
    let sweeps = wait_for("the dashboard's API", Duration::from_secs(30), || api(port, "/api/sweeps"));
    let sweep_id = sweeps["sweeps"][0]["id"].as_i64().unwrap();

    let options = LaunchOptions::default_builder()
        .path(Some(chrome))
        .sandbox(false)
        .window_size(Some((1360, 1000)))
        .idle_browser_timeout(Duration::from_secs(120))
        .args(vec![std::ffi::OsStr::new("--disable-dev-shm-usage")])
        .enable_logging(true)
        .build()
        .unwrap();
    let browser = Browser::new(options).unwrap();
    let tab = browser.new_tab().unwrap();
    tab.set_default_timeout(Duration::from_secs(30));
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    let seen = errors.clone();
    tab.enable_log().unwrap();
    tab.enable_runtime().unwrap();
    tab.add_event_listener(Arc::new(move |event: &Event| {
        let error = match event {
            Event::LogEntryAdded(e) => {
                (format!("{:?}", e.params.entry.level) == "Error").then(|| format!("log: {}", e.params.entry.text))
            }
            Event::RuntimeConsoleAPICalled(e) => {
                (format!("{:?}", e.params.Type) == "Error").then(|| format!("console.error: {:?}", e.params.args))
            }
            Event::RuntimeExceptionThrown(e) => Some(format!("exception: {:?}", e.params.exception_details)),
            _ => None,
        };
        if let Some(e) = error {
            seen.lock().unwrap().push(e);
        }
    }))
    .unwrap();
    let base = format!("http://127.0.0.1:{port}/");

    // Sweeps: the counts grow without a reload.
    tab.navigate_to(&format!("{base}#/sweeps")).unwrap().wait_until_navigated().unwrap();
    tab.wait_for_element("tr[data-sweep=\"browser\"] .done-count").unwrap();
    eval(&tab, "window.__dhaMarker = 'set'; return true;");
    let done_count = |tab: &Tab| {
        eval(tab, "return document.getElementById('total-done').textContent;").as_str().unwrap().parse::<u64>().unwrap()
    };
    let first = done_count(&tab);
    let later = wait_for("the done count to grow on the page", Duration::from_secs(60), || {
        let n = done_count(&tab);
        (n > first && n >= 2).then_some(n)
    });
    assert!(not_reloaded(&tab), "the sweeps page reloaded");
    assert!(later > first);
    let running =
        eval(&tab, "return document.querySelector('tr[data-sweep=\"browser\"] .progress .seg.running') !== null;");
    assert_eq!(running, Value::Bool(true), "the progress bar shows running jobs");
    screenshot(&tab, "sweeps");

    // A running job: its curve grows without a reload.
    let job = wait_for("a running job with a few points", Duration::from_secs(30), || {
        let page = api(port, &format!("/api/sweeps/{sweep_id}/jobs?status=running"))?;
        let id = page["jobs"].as_array()?.first()?["id"].as_i64()?;
        let m = api(port, &format!("/api/jobs/{id}/metrics"))?;
        let n = m["series"]["noop_value"].as_array().map_or(0, Vec::len);
        (3..=35).contains(&n).then_some(id)
    });
    go(&tab, &format!("#/job/{job}"));
    tab.wait_for_element("#curves .chart").unwrap();
    assert!(not_reloaded(&tab), "following a link reloaded the page");
    let points = |tab: &Tab| {
        eval(tab, "const c = document.querySelector('#curves .chart'); return c ? Number(c.dataset.points) : 0;")
            .as_u64()
            .unwrap_or(0)
    };
    let before = points(&tab);
    let after = wait_for("the running job's curve to grow", Duration::from_secs(30), || {
        let n = points(&tab);
        (n > before + 2).then_some(n)
    });
    assert!(not_reloaded(&tab), "the job page reloaded");
    assert!(after <= 50);
    screenshot(&tab, "job-running");
    wait_for("the job to finish", Duration::from_secs(30), || {
        let text = eval(&tab, "return document.querySelector('h1 .badge').textContent;");
        (text == "done").then_some(())
    });
    tab.wait_for_element("#per-step .chart").unwrap();
    // Where the result was computed.
    let ran_on = eval(&tab, "return document.querySelector('#provenance').textContent;");
    let ran_on = ran_on.as_str().unwrap_or_default();
    assert!(ran_on.contains(dha_koopman::nn::f32_isa()) && ran_on.contains(env!("CARGO_PKG_VERSION")), "{ran_on}");
    assert_eq!(wait_for("all 50 points", Duration::from_secs(10), || (points(&tab) == 50).then_some(50)), 50);
    screenshot(&tab, "job");

    // The sweep: once finished, its figure holds the series `dha figures` draws.
    wait_for("the sweep to finish", Duration::from_secs(90), || {
        let s = api(port, &format!("/api/sweeps/{sweep_id}"))?;
        (s["counts"]["done"] == 12).then_some(())
    });
    let figures = d.dir.path().join("figures");
    let out =
        Command::new(DHA).args(["figures", "--db", &db_arg, "--out", figures.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let drawn: Value = serde_json::from_str(&fs::read_to_string(figures.join("browser.json")).unwrap()).unwrap();
    let mut expected: Vec<String> =
        drawn["chart"]["series"].as_array().unwrap().iter().map(|s| s["label"].as_str().unwrap().to_owned()).collect();
    expected.sort();
    assert_eq!(expected.len(), 2, "one series per latent_ratio: {expected:?}");
    let expected_points: usize =
        drawn["chart"]["series"].as_array().unwrap().iter().map(|s| s["points"].as_array().unwrap().len()).sum();
    go(&tab, &format!("#/sweep/{sweep_id}"));
    tab.wait_for_element(".figure[data-stem=\"browser\"] .legend-label").unwrap();
    tab.wait_for_element("#jobs tbody tr").unwrap();
    let mut labels: Vec<String> = serde_json::from_value(eval(
        &tab,
        "return [...document.querySelectorAll('.figure[data-stem=\"browser\"] .legend-label')].map(e => e.textContent);",
    ))
    .unwrap();
    labels.sort();
    assert_eq!(labels, expected, "the page's figure has the series of `dha figures`");
    let shown =
        eval(&tab, "return Number(document.querySelector('.figure[data-stem=\"browser\"] .chart').dataset.points);");
    assert_eq!(shown.as_u64(), Some(expected_points as u64));
    let rows = eval(&tab, "return document.querySelectorAll('#jobs tbody tr').length;");
    assert_eq!(rows, 12);
    // Hovering shows values, a legend click hides a series.
    eval(
        &tab,
        "const c = document.querySelector('.figure canvas'); const b = c.getBoundingClientRect(); c.dispatchEvent(new MouseEvent('mousemove', { clientX: b.left + 64 + 0.03 * (b.width - 80), clientY: b.top + 100, bubbles: true })); return true;",
    );
    let tip = eval(&tab, "return document.querySelector('.figure .chart-tip').textContent;");
    assert!(tip.as_str().unwrap().contains("hidden = 8"), "{tip}");
    screenshot(&tab, "sweep");
    eval(&tab, "document.querySelector('.figure .legend-item').click(); return true;");
    let off = eval(&tab, "return document.querySelectorAll('.figure .legend-item.off').length;");
    assert_eq!(off, 1);
    // Filtering the table by a parameter and by status.
    eval(
        &tab,
        "const i = document.querySelector('input[data-column=\"hidden\"]'); i.value = '16'; i.dispatchEvent(new Event('change')); return true;",
    );
    wait_for("the filtered table", Duration::from_secs(10), || {
        (eval(&tab, "return document.querySelectorAll('#jobs tbody tr').length;") == 6).then_some(())
    });

    // Compare two jobs: both curves on one chart.
    let ids: Vec<i64> = eval(
        &tab,
        "return [...document.querySelectorAll('#jobs tbody tr')].slice(0, 2).map(r => Number(r.dataset.job));",
    )
    .as_array()
    .unwrap()
    .iter()
    .map(|v| v.as_i64().unwrap())
    .collect();
    eval(
        &tab,
        "document.querySelectorAll('#jobs tbody input[type=checkbox]').forEach((c, i) => { if (i < 2) c.click(); }); document.getElementById('compare-selected').click(); return true;",
    );
    tab.wait_for_element("#compare-chart .legend-label").unwrap();
    let compared = wait_for("two compared curves", Duration::from_secs(10), || {
        let n = eval(&tab, "return document.querySelectorAll('#compare-chart .legend-label').length;");
        (n == 2).then_some(n)
    });
    assert_eq!(compared, 2);
    let hash = eval(&tab, "return location.hash;");
    assert_eq!(hash.as_str().unwrap(), format!("#/compare?jobs={},{}", ids[0], ids[1]));
    screenshot(&tab, "compare");

    // Workers: both, alive.
    go(&tab, "#/workers");
    wait_for("both workers listed", Duration::from_secs(10), || {
        (eval(&tab, "return document.querySelectorAll('#workers tbody tr[data-worker]').length;") == 2).then_some(())
    });
    let alive = eval(&tab, "return [...document.querySelectorAll('#workers .badge')].map(b => b.textContent);");
    assert_eq!(alive, serde_json::json!(["alive", "alive"]));
    screenshot(&tab, "workers");
    assert!(not_reloaded(&tab), "the page reloaded");

    let errors = errors.lock().unwrap().clone();
    assert!(errors.is_empty(), "the browser reported errors: {errors:#?}");
}

#[test]
fn dha_dashboard_refuses_a_public_address_without_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.db");
    fs::write(&db, b"").unwrap();
    let out =
        Command::new(DHA).args(["dashboard", "--db", db.to_str().unwrap(), "--listen", "0.0.0.0:0"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--token-file") && err.contains("ssh -L"), "{err}");
    let out = Command::new(DHA)
        .args(["dashboard", "--db", dir.path().join("none.db").to_str().unwrap(), "--listen", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no results database"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
