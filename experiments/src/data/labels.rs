//! Names, units and captions for axes, legends and figure texts.

use dha_proto::sweep::short_name;
use dha_proto::{JobResult, Sweep};

pub(crate) fn file_safe(text: &str) -> String {
    text.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

/// What a metric is called on axes: honest about what is measured, with the paper's name.
pub(crate) fn metric_label(metric: &str) -> &'static str {
    match metric {
        "mse" => "test mean squared error (per coordinate)",
        _ => "test state prediction error, mean ||x - x_pred|| (paper: \"MSE\")",
    }
}

pub(crate) fn metric_value(metric: &str, result: &JobResult) -> f64 {
    match metric {
        "mse" => result.mse,
        _ => result.state_pred_loss,
    }
}

pub(crate) fn x_label(path: &str, sweep: &Sweep) -> String {
    let mini_cheetah = sweep.jobs.iter().any(|j| j.system_kind() == "mini_cheetah");
    match path {
        "system.train_ratio" if mini_cheetah => "fraction of the training recording used (train_ratio)".to_owned(),
        "system.train_ratio" => "fraction of the 118 training trajectories used (train_ratio)".to_owned(),
        "system.state_dim" => "state dimension |X|".to_owned(),
        "model.latent_ratio" => "latent ratio |Z| / |X|".to_owned(),
        "system.noise_level" => "noise level (sigma = 0.0025 T x level)".to_owned(),
        other => short_name(other).to_owned(),
    }
}

pub(crate) fn unit(observable: &str) -> Option<&'static str> {
    match observable {
        "joint_pos" => Some("rad"),
        "joint_vel" => Some("rad/s"),
        "base_z" => Some("m"),
        "base_vel" => Some("m/s"),
        "base_ang_vel" => Some("rad/s"),
        _ => None,
    }
}

pub(crate) fn seeds_line(sweep: &Sweep) -> String {
    let seeds: Vec<String> = sweep.seeds.iter().map(u64::to_string).collect();
    format!("seeds {}", seeds.join(", "))
}

pub(crate) fn series_name(sweep: &Sweep, x_path: Option<&str>) -> String {
    let names: Vec<&str> = sweep.varied.iter().filter(|p| Some(p.as_str()) != x_path).map(|p| short_name(p)).collect();
    if names.is_empty() { "configuration".to_owned() } else { names.join(" x ") }
}

pub(crate) fn capitalise(text: &str) -> String {
    let mut chars = text.chars();
    match chars.next() {
        Some(c) => c.to_uppercase().chain(chars).collect(),
        None => String::new(),
    }
}

/// A time step for a caption: four significant digits (`0.05527`, `0.003`, `12.5`).
pub(crate) fn seconds(dt: f64) -> String {
    if !dt.is_finite() || dt <= 0.0 {
        return format!("{dt}");
    }
    let digits = (3 - dt.log10().floor() as i32).max(0) as usize;
    let s = format!("{dt:.digits$}");
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_owned() } else { s }
}

pub(crate) fn summarise(items: &[String], max: usize) -> String {
    let mut text = items[..items.len().min(max)].join("; ");
    if items.len() > max {
        text.push_str(&format!("; and {} more", items.len() - max));
    }
    text
}

#[cfg(test)]
mod caption_tests {
    #[test]
    fn time_steps_are_printed_with_four_significant_digits() {
        assert_eq!(super::seconds(0.055265203006453_98), "0.05527");
        assert_eq!(super::seconds(0.003), "0.003");
        assert_eq!(super::seconds(12.5), "12.5");
        assert_eq!(super::seconds(1.0), "1");
        assert_eq!(super::seconds(1234.0), "1234");
    }
}
