//! `index.html`: every figure with its sweep's description, settings and job counts. Static
//! HTML, no script.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write;
use std::path::Path;

use dha_db::StoredSweep;
use dha_proto::Sweep;
use dha_proto::sweep::short_name;
use serde_json::Value;

use crate::JobCounts;
use crate::data::{Plan, leaves, show};

pub(crate) struct SweepPage<'a> {
    pub stored: &'a StoredSweep,
    pub plan: Plan,
    pub selected: bool,
}

fn esc(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Quotes a word for a POSIX shell when it needs it.
fn shell_word(text: &str) -> String {
    if !text.is_empty() && text.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:+,@".contains(c)) {
        text.to_owned()
    } else {
        format!("'{}'", text.replace('\'', r"'\''"))
    }
}

fn command(db: &Path, out: &Path, sweep: Option<&str>) -> String {
    let mut cmd = format!(
        "dha figures --db {} --out {}",
        shell_word(&db.display().to_string()),
        shell_word(&out.display().to_string())
    );
    if let Some(s) = sweep {
        cmd.push_str(&format!(" --sweep {}", shell_word(s)));
    }
    cmd
}

/// The settings of a sweep.
struct Parameters {
    /// Each varied path with its values, in sweep order.
    axes: Vec<(String, Vec<String>)>,
    /// Every other setting with its value in all jobs (defaults included).
    base: Vec<(String, String)>,
}

fn parameters(sweep: &Sweep) -> Parameters {
    let all: Vec<BTreeMap<String, Value>> = sweep.jobs.iter().map(leaves).collect();
    let mut axes = Vec::new();
    for path in &sweep.varied {
        let mut values: Vec<String> = Vec::new();
        let mut seen: HashSet<String> = HashSet::new();
        for l in &all {
            let v = show(l.get(path).unwrap_or(&Value::Null));
            if seen.insert(v.clone()) {
                values.push(v);
            }
        }
        axes.push((path.clone(), values));
    }
    let mut base = Vec::new();
    if let Some(first) = all.first() {
        for (path, value) in first {
            if sweep.varied.contains(path) {
                continue;
            }
            if all.iter().all(|l| l.get(path) == Some(value)) {
                base.push((path.clone(), show(value)));
            } else {
                // Differs with a varied setting (a default that depends on the model kind).
                base.push((path.clone(), "depends on the varied settings".to_owned()));
            }
        }
    }
    Parameters { axes, base }
}

const STYLE: &str = "body{font-family:'DejaVu Sans',sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}\
h2{border-top:2px solid #ccc;padding-top:1em}\
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}\
figcaption{color:#444;font-size:0.95em}\
table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #ddd;padding:2px 8px;text-align:left}\
code,pre{background:#f4f4f4;padding:2px 4px}pre{padding:0.6em;overflow-x:auto}\
.counts{font-weight:bold}.skipped{color:#a33}.notes li{color:#555}";

pub(crate) fn index(db: &Path, out: &Path, pages: &[SweepPage<'_>]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>dha figures</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>dha figures</h1>\n"
    );
    let _ = writeln!(
        h,
        "<p>Drawn from the results database <code>{}</code> alone. Regenerate all with <code>{}</code>.</p>",
        esc(&db.display().to_string()),
        esc(&command(db, out, None))
    );
    let _ = writeln!(
        h,
        "<p>Metric: the paper's figures call it \"MSE\"; it is the test state prediction error, the mean over test windows and steps t = 0..H of ||x_t - x_pred(t)|| (Euclidean norm, not squared; t = 0 included), unless a panel says otherwise.</p>"
    );
    h.push_str("<ul>\n");
    for page in pages {
        let s = page.stored;
        let _ = writeln!(
            h,
            "<li><a href=\"#{}\">{}</a>: {}</li>",
            esc(&s.name),
            esc(&s.name),
            esc(&JobCounts::of(&s.jobs).to_string())
        );
    }
    h.push_str("</ul>\n");

    for page in pages {
        let s = page.stored;
        let _ = writeln!(h, "<section id=\"{}\">\n<h2>{}</h2>", esc(&s.name), esc(&s.name));
        if let Some(d) = &s.description {
            let _ = writeln!(h, "<p>{}</p>", esc(d));
        }
        let c = JobCounts::of(&s.jobs);
        let _ = writeln!(
            h,
            "<p class=\"counts\">{} of {} jobs done; {} failed; {} pending ({} queued, {} running); {} cancelled</p>",
            c.done,
            c.total,
            c.failed,
            c.pending(),
            c.queued,
            c.running,
            c.cancelled
        );
        if !page.selected {
            let _ = writeln!(
                h,
                "<p class=\"skipped\">Not redrawn by this run; figures below are from an earlier run if present.</p>"
            );
        }
        if let Some(why) = &page.plan.skipped {
            let _ = writeln!(h, "<p class=\"skipped\">No figure: {}</p>", esc(why));
        }
        if !page.plan.notes.is_empty() {
            h.push_str("<ul class=\"notes\">\n");
            for note in &page.plan.notes {
                let _ = writeln!(h, "<li>{}</li>", esc(note));
            }
            h.push_str("</ul>\n");
        }
        for figure in &page.plan.figures {
            let png = format!("{}.png", figure.stem);
            let svg = format!("{}.svg", figure.stem);
            if !page.selected && !out.join(&png).is_file() {
                continue;
            }
            let _ = writeln!(
                h,
                "<figure>\n<a href=\"{svg}\"><img src=\"{png}\" alt=\"{alt}\"></a>\n<figcaption>{cap} <a href=\"{svg}\">SVG</a> · <a href=\"{png}\">PNG</a> · <a href=\"{data}\">data</a></figcaption>\n</figure>",
                svg = esc(&svg),
                png = esc(&png),
                data = esc(&format!("{}.json", figure.stem)),
                alt = esc(&figure.title),
                cap = esc(&figure.caption),
            );
        }
        if let Some(sweep) = &page.plan.sweep {
            let Parameters { axes, base } = parameters(sweep);
            h.push_str("<h3>Parameters</h3>\n<table>\n<tr><th>axis</th><th>values</th></tr>\n");
            for (path, values) in &axes {
                let _ = writeln!(
                    h,
                    "<tr><td>{} <small>({})</small></td><td>{}</td></tr>",
                    esc(short_name(path)),
                    esc(path),
                    esc(&values.join(", "))
                );
            }
            let seeds: Vec<String> = sweep.seeds.iter().map(u64::to_string).collect();
            let _ = writeln!(
                h,
                "<tr><td>seeds</td><td>{}</td></tr>\n</table>\n<details><summary>base settings (the same in every job, defaults included)</summary>\n<table>",
                esc(&seeds.join(", "))
            );
            for (path, value) in &base {
                let _ = writeln!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(path), esc(value));
            }
            h.push_str("</table>\n</details>\n");
        }
        let _ = writeln!(
            h,
            "<details><summary>sweep file <code>{}</code></summary>\n<pre>{}</pre>\n</details>",
            esc(&s.file_name),
            esc(&s.source)
        );
        let _ = writeln!(h, "<p>Regenerate: <code>{}</code></p>\n</section>", esc(&command(db, out, Some(&s.name))));
    }
    h.push_str("</body>\n</html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_and_quotes() {
        assert_eq!(esc("<a & 'b'>"), "&lt;a &amp; &#39;b&#39;&gt;");
        assert_eq!(shell_word("results.db"), "results.db");
        assert_eq!(shell_word("my figs"), "'my figs'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
    }
}
