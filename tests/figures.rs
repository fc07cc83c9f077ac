//! End to end: `dha run` trains a tiny real sweep with two worker processes, writes its
//! figures, and `dha figures` regenerates them from the database alone.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const DHA: &str = env!("CARGO_BIN_EXE_dha");

fn dha(args: &[&str]) -> Output {
    let out = Command::new(DHA).args(args).env("RUST_LOG", "warn").stdin(Stdio::null()).output().unwrap();
    assert!(out.status.success(), "dha {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Width and height from a PNG's IHDR chunk, after checking the signature and that an IDAT
/// and an IEND chunk follow.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    let (mut at, mut idat, mut iend) = (8, 0usize, false);
    while at + 8 <= bytes.len() {
        let len = be(at) as usize;
        match &bytes[at + 4..at + 8] {
            b"IDAT" => idat += len,
            b"IEND" => iend = true,
            _ => {}
        }
        at += 12 + len;
    }
    assert!(iend && idat > 1000, "{}: truncated or empty image data", path.display());
    (be(16), be(20))
}

fn figure_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files
}

#[test]
fn a_trained_sweep_s_figures_come_from_the_database() {
    let tmp = tempfile::tempdir().unwrap();
    let sweep = tmp.path().join("tiny.toml");
    std::fs::write(
        &sweep,
        r#"
name = "tiny"
seeds = [0, 1]
[base]
system = { kind = "linear", group = "C5", state_dim = 10 }
model = { latent_ratio = 1, hidden = 16, layers = 3 }
training = { epochs = 4, batch_size = 256, eval_horizon = 5, test_horizon = 20 }
[axes]
model = ["dae", "edae"]
train_ratio = [0.1, 0.5]
[plot]
x = "train_ratio"
log_y = true
"#,
    )
    .unwrap();
    let db = tmp.path().join("results.db");
    let run_figures = tmp.path().join("run-figures");
    let out = dha(&[
        "run",
        sweep.to_str().unwrap(),
        "--workers",
        "2",
        "--db",
        db.to_str().unwrap(),
        "--figures",
        run_figures.to_str().unwrap(),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("edae") && table.contains("2/2"), "{table}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("index.html"));

    let regenerated = tmp.path().join("figures");
    dha(&["figures", "--db", db.to_str().unwrap(), "--out", regenerated.to_str().unwrap()]);
    for dir in [&run_figures, &regenerated] {
        let files = figure_files(dir);
        let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
        for expected in ["index.html", "tiny.png", "tiny.svg"] {
            assert!(names.iter().any(|n| n == expected), "{expected} missing from {names:?}");
        }
        let index = std::fs::read_to_string(dir.join("index.html")).unwrap();
        for file in &files {
            let name = file.file_name().unwrap().to_string_lossy();
            match file.extension().and_then(|e| e.to_str()) {
                Some("png") => {
                    let (w, h) = png_size(file);
                    assert!((400..=4000).contains(&w) && (300..=3000).contains(&h), "{name}: {w}x{h}");
                    assert!(index.contains(&*name), "index.html does not show {name}");
                }
                Some("svg") => {
                    let svg = std::fs::read_to_string(file).unwrap();
                    assert!(svg.trim_start().starts_with("<svg") || svg.contains("<svg"), "{name}");
                    assert!(svg.trim_end().ends_with("</svg>"), "{name} is truncated");
                    assert!(svg.contains("<text"), "{name} has no labels");
                    if name == "tiny.svg" {
                        assert!(svg.contains("train_ratio") && svg.contains("eDAE"), "{name} lacks labels");
                    }
                    assert!(index.contains(&*name), "index.html does not link {name}");
                }
                _ => {}
            }
        }
    }
    // The plotted values are the database's: the eDAE line's point at train_ratio 0.5 is the
    // mean, min and max over the two seeds of their state_pred_loss.
    let out = dha(&["results", "--db", db.to_str().unwrap(), "--sweep", "tiny", "--format", "json"]);
    let jobs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let losses: Vec<f64> = jobs
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["model"] == "edae" && j["train_ratio"] == 0.5)
        .map(|j| j["result"]["state_pred_loss"].as_f64().unwrap())
        .collect();
    assert_eq!(losses.len(), 2);
    let data: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(regenerated.join("tiny.json")).unwrap()).unwrap();
    assert_eq!(data["chart"]["kind"], "lines");
    let series = data["chart"]["series"].as_array().unwrap();
    let edae = series.iter().find(|s| s["label"].as_str().unwrap().starts_with("eDAE")).expect("an eDAE line");
    let point = edae["points"].as_array().unwrap().iter().find(|p| p["x"] == 0.5).expect("a point at 0.5");
    let mean = (losses[0] + losses[1]) / 2.0;
    assert!((point["mean"].as_f64().unwrap() - mean).abs() <= 1e-12 * mean, "{point} against {losses:?}");
    assert_eq!(point["lo"].as_f64().unwrap(), losses[0].min(losses[1]));
    assert_eq!(point["hi"].as_f64().unwrap(), losses[0].max(losses[1]));
    assert_eq!(point["n"], 2);
    assert_eq!(series.len(), 2, "one line per model: {series:?}");
    // Both renderings come from the same database: the same figures, byte for byte.
    assert_eq!(
        std::fs::read(run_figures.join("tiny.svg")).unwrap(),
        std::fs::read(regenerated.join("tiny.svg")).unwrap()
    );
}

#[test]
fn a_trained_sweep_at_the_papers_settings_is_compared_with_the_paper() {
    // Fig. 2(b)'s C10 point at |X| 10, both models, trained for real at a tiny budget.
    let tmp = tempfile::tempdir().unwrap();
    let sweep = tmp.path().join("small.toml");
    std::fs::write(
        &sweep,
        r#"
name = "small"
seeds = [0]
[base]
system = { kind = "linear", group = "C10", state_dim = 10, noise_level = 2 }
model = { latent_ratio = 3 }
training = { epochs = 2 }
[axes]
model = ["dae", "edae"]
"#,
    )
    .unwrap();
    let db = tmp.path().join("results.db");
    let db_arg = db.to_str().unwrap();
    dha(&["run", sweep.to_str().unwrap(), "--workers", "2", "--db", db_arg, "--no-estimate"]);

    let table =
        String::from_utf8_lossy(&dha(&["compare", "--db", db_arg, "--sweep", "small", "--paper"]).stdout).into_owned();
    for expected in
        ["fig2b C10 dae state_dim=10", "fig2b C10 edae state_dim=10", "epochs 2 (paper 300)", "1 seed (paper 4 runs)"]
    {
        assert!(table.contains(expected), "{expected} missing from:\n{table}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&dha(&["compare", "--db", db_arg, "--sweep", "small", "--paper", "--json"]).stdout)
            .unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    let results: serde_json::Value =
        serde_json::from_slice(&dha(&["results", "--db", db_arg, "--format", "json"]).stdout).unwrap();
    for row in rows {
        let model = row["model"].as_str().unwrap();
        let ours =
            results.as_array().unwrap().iter().find(|j| j["model"] == model).unwrap()["result"]["state_pred_loss"]
                .as_f64()
                .unwrap();
        assert_eq!(row["ours_mean"].as_f64().unwrap(), ours, "the row holds the database's number");
        let ratio = row["ratio"].as_f64().unwrap();
        assert!((ratio - ours / row["paper_mean"].as_f64().unwrap()).abs() < 1e-12);
        assert!(["inside", "within10pct", "above", "below"].contains(&row["verdict"].as_str().unwrap()), "{row}");
        assert_eq!(row["paper_runs"], 4);
    }
    assert_eq!(json["claims"].as_array().unwrap().len(), 1, "the eDAE against the DAE");

    let figures = tmp.path().join("figures");
    dha(&["figures", "--db", db_arg, "--out", figures.to_str().unwrap(), "--paper"]);
    let data = std::fs::read_to_string(figures.join("small.json")).unwrap();
    assert!(data.contains("\"paper: "), "the paper's series are drawn");

    let missing = Command::new(DHA).args(["compare", "--db", db_arg, "--sweep", "nope", "--paper"]).output().unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no sweep named `nope`"));
}
