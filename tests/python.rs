//! The Python package, tested through its installed wheel: `pip install ./python` (maturin
//! builds the wheel, as it does for a user) into a virtual environment under the target
//! directory, then the package's own tests (`python/tests`, pytest), which compare it with this
//! `dha` binary: the same numbers, files and rows.
//!
//! Needs a CPython 3.9 or newer (`python3`, or `$PYTHON`) with `venv` and pip, and PyPI for the
//! package's dependencies (numpy, pandas, tqdm) and pytest; the wheel is built in the `dev`
//! profile the tests use, reusing the workspace's build.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(what: &str, command: &mut Command) -> Output {
    let out = command.output().unwrap_or_else(|e| panic!("cannot run {what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn python3() -> PathBuf {
    PathBuf::from(std::env::var_os("PYTHON").unwrap_or_else(|| "python3".into()))
}

#[test]
fn the_python_package_passes_its_tests_through_the_installed_wheel() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let target = tmp.parent().expect("the target directory holds its tmp directory");
    let venv = tmp.join("python-venv");
    let python = venv.join("bin").join("python");
    if !python.exists() {
        run("python3 -m venv", Command::new(python3()).args(["-m", "venv"]).arg(&venv));
    }
    let pip = |args: &[&str]| {
        let mut c = Command::new(&python);
        c.args(["-m", "pip", "--disable-pip-version-check", "--no-input"]).args(args);
        c
    };
    run(
        "pip install of the test requirements",
        pip(&["install", "--quiet", "numpy", "pandas", "tqdm", "pytest"]).current_dir(root),
    );
    // The wheel as `pip install ./python` builds it, with the profile and target directory of
    // this test build (so only the extension module's own crates are compiled).
    run(
        "pip install ./python",
        pip(&["install", "--quiet", "--force-reinstall", "--no-deps", "./python"])
            .current_dir(root)
            .env("MATURIN_PEP517_ARGS", "--profile dev")
            .env("CARGO_TARGET_DIR", target)
            .env("CARGO_TERM_COLOR", "never"),
    );
    run("pip check", &mut pip(&["check"]));
    let out = run(
        "pytest python/tests",
        Command::new(&python)
            .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfEs"])
            .arg(root.join("python/tests"))
            .current_dir(root.join("python/tests"))
            .env("DHA_BIN", env!("CARGO_BIN_EXE_dha"))
            .env("DHA_DATA_DIR", root.join("data"))
            .env("DHA_CACHE_DIR", tmp.join("python-cache")),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    // Not one test skipped: every capability the package claims was exercised.
    let summary = text.lines().last().unwrap_or_default();
    assert!(summary.contains(" passed") && !summary.contains("skipped"), "{summary}");
}
