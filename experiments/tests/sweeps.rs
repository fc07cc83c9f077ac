//! Every sweep file under experiments/sweeps parses and expands to the grid it documents.

use std::collections::BTreeSet;
use std::path::Path;

use dha_proto::{ModelKind, Sweep, SystemSpec};

fn load(name: &str) -> Sweep {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps").join(name);
    let source = std::fs::read_to_string(&path).unwrap();
    Sweep::parse(&path.display().to_string(), &source).unwrap_or_else(|e| panic!("{e}"))
}

fn distinct<T: Ord>(sweep: &Sweep, f: impl Fn(&dha_proto::JobSpec) -> T) -> BTreeSet<T> {
    sweep.jobs.iter().map(f).collect()
}

/// The comment at the head of a sweep file, `#` stripped, lines joined by spaces.
fn header(source: &str) -> String {
    source
        .lines()
        .take_while(|l| l.starts_with('#'))
        .map(|l| l.trim_start_matches('#').trim())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The leading integer of `text`.
fn leading_number(text: &str) -> Option<u64> {
    let digits: String = text.trim_start().chars().take_while(char::is_ascii_digit).collect();
    digits.parse().ok()
}

/// `(factors, total)` of the header's `A things x B things ... = N jobs`.
fn stated_count(header: &str) -> Option<(Vec<u64>, u64)> {
    let at = header.find(" jobs")?;
    let (left, total) = header[..at].rsplit_once('=')?;
    // Each factor is its last integer word: `... 2 models`, `7 train ratios`.
    let factors = left
        .split(" x ")
        .map(|f| f.split_whitespace().rev().find_map(|w| w.parse().ok()))
        .collect::<Option<Vec<_>>>()?;
    Some((factors, leading_number(total)?))
}

/// The cost the header states, `LO[-HI] CPU-hours`, as `(lo, hi)`.
fn stated_cost(header: &str) -> Option<(f64, f64)> {
    let before = header[..header.find(" CPU-hours")?].rsplit(' ').next()?;
    let (lo, hi) = before.split_once('-').unwrap_or((before, before));
    Some((lo.parse().ok()?, hi.parse().ok()?))
}

#[test]
fn every_sweep_file_expands_to_the_jobs_its_header_counts() {
    // Each file's header says `A x B x ... = N jobs` and what they cost: the parsed sweep must
    // expand to exactly N jobs, N must be the product of its factors, and the cost a positive
    // range. A sweep parser that dropped a seed, an axis value or a case (or a header left
    // behind by an edit of its axes) breaks it.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 9, "{names:?}");
    for name in names {
        let source = std::fs::read_to_string(dir.join(&name)).unwrap();
        let header = header(&source);
        let sweep = load(&name);
        assert_eq!(format!("{}.toml", sweep.name), name);
        let (factors, total) =
            stated_count(&header).unwrap_or_else(|| panic!("{name}: no `A x B = N jobs` in {header:?}"));
        assert_eq!(
            sweep.jobs.len() as u64,
            total,
            "{name} expands to {} jobs, its header says {total}",
            sweep.jobs.len()
        );
        assert_eq!(factors.iter().product::<u64>(), total, "{name}: {factors:?} do not make {total}");
        let (lo, hi) = stated_cost(&header).unwrap_or_else(|| panic!("{name}: no `N CPU-hours` in {header:?}"));
        assert!(lo > 0.0 && lo <= hi, "{name}: cost {lo}-{hi} CPU-hours");
    }
}

fn linear_fields(job: &dha_proto::JobSpec) -> (usize, u32, String) {
    match &job.system {
        SystemSpec::Linear { state_dim, noise_level, train_ratio, .. } => {
            (*state_dim, *noise_level, train_ratio.to_string())
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn figure_2_grids_match_the_paper() {
    let a = load("fig2a_sample_efficiency.toml");
    assert_eq!(a.jobs.len(), 2 * 2 * 7 * 4);
    assert_eq!(distinct(&a, |j| linear_fields(j).0), BTreeSet::from([50]));
    assert_eq!(distinct(&a, |j| linear_fields(j).2).len(), 7);
    let b = load("fig2b_state_dimension.toml");
    assert_eq!(distinct(&b, |j| linear_fields(j).0), BTreeSet::from([10, 30, 50, 70, 100]));
    assert_eq!(b.jobs.len(), 80);
    let c = load("fig2c_latent_dimension.toml");
    assert_eq!(c.jobs.len(), 96);
    assert_eq!(distinct(&c, |j| j.latent_dim(30)), BTreeSet::from([30, 60, 90, 120, 180, 240]));
    let d = load("fig2d_noise.toml");
    assert_eq!(distinct(&d, |j| linear_fields(j).1), BTreeSet::from([0, 2, 4, 6, 8, 9]));
    for sweep in [&a, &b, &c, &d] {
        assert_eq!(sweep.seeds, [0, 1, 2, 3]);
        assert_eq!(
            distinct(sweep, |j| j.group().unwrap().to_owned()),
            BTreeSet::from(["C10".to_owned(), "C5".to_owned()])
        );
        assert_eq!(distinct(sweep, |j| j.model.kind.as_str()), BTreeSet::from(["dae", "edae"]));
        // SPEC 7: synthetic runs use ELU, batch 1024, H = 2, 300 epochs, patience 50, test H 99.
        for job in &sweep.jobs {
            assert_eq!(job.training.epochs, 300);
            assert_eq!(job.training.batch_size, 1024);
            assert_eq!(job.training.horizon, 2);
            assert_eq!(job.training.test_horizon, 99);
            assert_eq!(job.training.patience, 50);
        }
    }
}

#[test]
fn figure_3_grids_match_the_paper() {
    let cases = BTreeSet::from([
        ("dae", "K4xC2"),
        ("dae_aug", "K4xC2"),
        ("dae_aug", "K4"),
        ("dae_aug", "C2"),
        ("edae", "K4xC2"),
        ("edae", "K4"),
        ("edae", "C2"),
    ]);
    for (file, jobs) in [
        ("fig3a_sample_efficiency.toml", 7 * 6 * 4),
        ("fig3b_prediction_horizon.toml", 7 * 4),
        ("fig3c_latent_dimension.toml", 7 * 5 * 4),
        ("fig3d_observables.toml", 7 * 2 * 4),
    ] {
        let sweep = load(file);
        assert_eq!(sweep.jobs.len(), jobs, "{file}");
        assert_eq!(sweep.seeds, [1, 2, 3, 4]);
        let found = distinct(&sweep, |j| (j.model.kind.as_str(), j.group().unwrap().to_owned()));
        let found: BTreeSet<_> = found.iter().map(|(m, g)| (*m, g.as_str())).collect();
        assert_eq!(found, cases, "{file}");
        for job in &sweep.jobs {
            assert_eq!(job.training.horizon, 30);
            assert_eq!(job.training.test_horizon, 100);
            assert_eq!(job.model.hidden, 256);
            let w = if job.model.kind == ModelKind::Edae { 0.1 } else { 1.0 };
            assert_eq!(job.model.latent_weight, w);
        }
    }
    let b = load("fig3b_prediction_horizon.toml");
    assert!(b.jobs.iter().all(|j| j.latent_dim(46) == 138));
}
