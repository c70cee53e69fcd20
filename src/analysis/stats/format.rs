//! The statistics as the summary prints them.

use super::blocks::BlockComparison;

/// "−12.3 [−20.1, −4.5], p = 0.003"
pub fn describe_diff(b: &BlockComparison) -> String {
    match &b.diff {
        Some(d) => format!(
            "{}: {:+.1} steps [{:+.1}, {:+.1}], p = {}",
            b.block.label(),
            d.mean,
            d.low,
            d.high,
            format_p(d.p)
        ),
        None => format!("{}: fewer than 2 paired runs", b.block.label()),
    }
}

/// p-values as summary.md prints them.
pub fn format_p(p: f64) -> String {
    if p.is_nan() {
        "n/a".into()
    } else if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}
