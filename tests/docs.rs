//! Every `dha ...` command the documentation shows parses: its subcommands, flags and
//! enumerated values exist. Each command is run with `--help` appended, which clap answers only
//! after it has accepted every argument before it (an unknown flag or a value outside an
//! enumeration is an error first), so nothing is trained and nothing is written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The Markdown files of the repository (outside `target/` and hidden directories).
fn markdown_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with('.') || name == "target" {
            continue;
        }
        if path.is_dir() {
            markdown_files(&path, out);
        } else if name.ends_with(".md") {
            out.push(path);
        }
    }
}

/// `dha` commands of one Markdown text, with their line numbers: the lines of fenced code
/// blocks and the inline code spans that start with `dha ` (after any `VAR=value` prefixes),
/// without their trailing `# comment`. Spans with `[optional]` or `...` parts are synopses,
/// not commands, and are skipped.
fn commands(text: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    let mut fenced = false;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("```") {
            fenced = !fenced;
            continue;
        }
        let candidates: Vec<&str> = if fenced {
            vec![trimmed.split(" # ").next().unwrap()]
        } else {
            line.split('`').skip(1).step_by(2).collect()
        };
        for c in candidates {
            let words: Vec<&str> = c.split_whitespace().skip_while(|w| is_env_assignment(w)).collect();
            if words.first() != Some(&"dha") || words.len() < 2 || c.contains('[') || c.contains("...") {
                continue;
            }
            found.push((i + 1, words.join(" ")));
        }
    }
    found
}

fn is_env_assignment(word: &str) -> bool {
    word.split_once('=').is_some_and(|(name, _)| {
        !name.is_empty() && name.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
    })
}

/// Runs a documented `dha ...` command with `--help` appended. Shell redirections and pipes end
/// the command; `a|b|c` inside a word lists alternatives: the first is taken.
fn with_help(command: &str) -> Output {
    let args: Vec<&str> = command
        .split_whitespace()
        .skip(1)
        .take_while(|w| !matches!(*w, ">" | "|" | "&&" | ">>") && !w.starts_with('>'))
        .map(|w| w.split('|').next().unwrap())
        .collect();
    Command::new(env!("CARGO_BIN_EXE_dha"))
        .args(&args)
        .arg("--help")
        .env_remove("DHA_DATA_DIR")
        .output()
        .expect("the dha binary runs")
}

#[test]
fn every_documented_command_parses() {
    let mut files = Vec::new();
    markdown_files(Path::new(ROOT), &mut files);
    let mut checked = 0;
    let mut failures = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (line, command) in commands(&text) {
            let out = with_help(&command);
            checked += 1;
            if !out.status.success() {
                failures.push(format!(
                    "{}:{line}: `{command}`: {}",
                    file.strip_prefix(ROOT).unwrap().display(),
                    String::from_utf8_lossy(&out.stderr).lines().next().unwrap_or("")
                ));
            }
        }
    }
    assert!(checked >= 40, "only {checked} documented commands found: has the README moved?");
    assert!(failures.is_empty(), "documented commands that do not parse:\n{}", failures.join("\n"));
}

#[test]
fn a_misspelt_command_is_caught() {
    // The check above can fail: a flag that does not exist, and a value outside an enumeration,
    // are errors even with --help after them.
    let text = "```sh\ndha bench train --case minicheetah\ndha results --no-such-flag\n```\n";
    let found = commands(text);
    assert_eq!(found.len(), 2);
    for (_, command) in found {
        assert!(!with_help(&command).status.success(), "`{command} --help` succeeded");
    }
}
