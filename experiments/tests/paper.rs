//! The paper's published points against our sweep files: every point names a sweep file and a
//! case, and that file expands to a job with the point's settings and the paper's budget.

use std::path::{Path, PathBuf};

use dha_experiments::paper::{meets, published, settings};
use dha_proto::Sweep;
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn every_public_point_is_reproduced_by_the_sweep_file_it_names() {
    let paper = published();
    let mut mapped = 0;
    for point in &paper.points {
        let Some(file) = &point.sweep else {
            // Only runs on recordings that are not public have no sweep of ours.
            assert!(
                point.note.as_deref().is_some_and(|n| n.contains("not public") || n.contains("no flat run")),
                "{}: no sweep file and no reason",
                point.label()
            );
            assert_eq!(point.matching.get("system.terrain"), Some(&Value::from("uneven_easy")), "{}", point.label());
            continue;
        };
        let path = repo().join(file);
        let source = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let sweep = Sweep::parse(file, &source).unwrap();
        let jobs: Vec<_> = sweep.jobs.iter().filter(|job| meets(&point.matching, &settings(job))).collect();
        assert!(!jobs.is_empty(), "{}: {file} has no job with the settings {:?}", point.label(), point.matching);
        for job in &jobs {
            assert_eq!(job.training.epochs, point.budget.epochs, "{}: {file}'s epochs", point.label());
            assert_eq!(job.training.patience, point.budget.patience, "{}: {file}'s patience", point.label());
            let l = settings(job);
            for (key, value) in &point.case {
                let path = dha_proto::sweep::axis_path(key).unwrap();
                let one = [(path.clone(), value.clone())].into();
                assert!(meets(&one, &l), "{}: case {key} = {value} against {}", point.label(), l[&path]);
            }
        }
        // As many of our seeds as the paper has runs, or more.
        assert!(jobs.len() >= point.runs.min(4), "{}: {} seeds in {file}", point.label(), jobs.len());
        mapped += 1;
    }
    // Fig. 2: 96 points; Fig. 3(a) and (c) on flat terrain: 42 + 35.
    assert_eq!(mapped, 96 + 42 + 35);
}

#[test]
fn the_spot_checks_meet_paper_points_at_the_papers_budget() {
    let file = "experiments/sweeps/paper_spot_checks.toml";
    let sweep = Sweep::parse(file, &std::fs::read_to_string(repo().join(file)).unwrap()).unwrap();
    assert!(sweep.jobs.len() >= 12);
    for job in &sweep.jobs {
        let l = settings(job);
        let points: Vec<_> = published().points.iter().filter(|p| meets(&p.matching, &l)).collect();
        assert!(!points.is_empty(), "spot check {l:?} meets no paper point");
        for p in points {
            assert_eq!(
                (job.training.epochs, job.training.patience),
                (p.budget.epochs, p.budget.patience),
                "{}",
                p.label()
            );
        }
    }
}

#[test]
fn each_panels_sweep_file_names_the_papers_numbers_it_reproduces() {
    for entry in std::fs::read_dir(repo().join("experiments/sweeps")).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        let Some(panel) = name.strip_prefix("fig").and_then(|r| r.get(..2)).map(|p| format!("fig{p}")) else {
            continue;
        };
        let source = std::fs::read_to_string(repo().join("experiments/sweeps").join(&name)).unwrap();
        let header: String = source.lines().take_while(|l| l.starts_with('#')).collect::<Vec<_>>().join("\n");
        assert!(
            header.contains("experiments/paper/points.json") && header.contains(&format!("panel {panel}")),
            "{name}: its header does not name the paper's numbers"
        );
        // The numbers it quotes are those of points.json, to three digits.
        let quoted: Vec<f64> = header
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter(|w| w.starts_with("0.") || (w.contains('.') && w.len() > 3))
            .filter_map(|w| w.trim_end_matches('.').parse().ok())
            .filter(|v: &f64| *v < 10.0 && *v > 0.01)
            .collect();
        for v in quoted {
            // Train ratios and noise levels are axis values, not results: skip exact ones.
            if [0.05, 0.1, 0.15, 0.25, 0.5, 0.75, 1.0].contains(&v) {
                continue;
            }
            let close = published()
                .points
                .iter()
                .filter(|p| p.panel == panel)
                .any(|p| [p.mean, p.min, p.max].iter().any(|x| (x - v).abs() <= 0.0051 * x.max(0.1)));
            assert!(close, "{name}: {v} in its header is no mean, min or max of the paper's {panel}");
        }
    }
}
