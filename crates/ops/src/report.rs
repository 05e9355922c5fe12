//! The JSON documents of the analyses, written once for every caller: `voltile stats --json`,
//! `voltile histogram` and the HTTP API's `/stats` and `/histogram` answer with these exact
//! bytes for the same selection (`serde_json::to_string` of the document).

use crate::Selection;
use serde_json::{Value, json};
use voltile_core::Histogram;
use voltile_process::{Histogram2d, VolumeStats};

/// Value and gradient bins of a 2D histogram when the caller gives none (the CLI, the HTTP
/// API, the transfer-function editor and the lens histogram alike).
pub const HIST2D_DEFAULT_BINS: (usize, usize) = (256, 128);

/// Bins of a 1D histogram when the caller gives none.
pub const HIST1D_DEFAULT_BINS: usize = 256;

fn selection_fields(dataset: &str, sel: &Selection) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert("dataset".into(), json!(dataset));
    m.insert("level".into(), json!(sel.level));
    m.insert("time".into(), json!(sel.t));
    m.insert("region".into(), json!(sel.region.to_string()));
    m
}

fn counts(counts: &[u64], log: bool) -> Value {
    if log {
        counts
            .iter()
            .map(|&c| ((1.0 + c as f64).ln() * 1e6).round() / 1e6)
            .collect()
    } else {
        counts.iter().copied().collect()
    }
}

/// Statistics of a selection: count, non-finite samples skipped, min, max, mean, std and the
/// exact percentiles.
/// The JSON of [`crate::time_statistics`]: the dataset, the level, the step duration and, for
/// each step, its count, min, max, mean and std.
pub fn time_statistics_json(
    info: &voltile_store::DatasetInfo,
    level: usize,
    steps: &[voltile_core::Stats],
) -> Value {
    json!({
        "dataset": info.name,
        "level": level,
        "time_steps": info.time_steps,
        "time_step_seconds": info.time_step_seconds,
        "steps": steps.iter().enumerate().map(|(t, s)| json!({
            "t": t, "count": s.count, "min": s.min, "max": s.max, "mean": s.mean, "std": s.std,
        })).collect::<Vec<_>>(),
    })
}

pub fn statistics_json(dataset: &str, sel: &Selection, s: &VolumeStats) -> Value {
    let mut m = selection_fields(dataset, sel);
    let st = &s.stats;
    m.insert("count".into(), json!(st.count));
    m.insert("non_finite".into(), json!(st.non_finite));
    m.insert("min".into(), json!(st.min));
    m.insert("max".into(), json!(st.max));
    m.insert("mean".into(), json!(st.mean));
    m.insert("std".into(), json!(st.std));
    m.insert(
        "percentiles".into(),
        json!(
            s.percentiles
                .map(|p| json!({"p1": p.p1, "p5": p.p5, "p50": p.p50, "p95": p.p95, "p99": p.p99}))
        ),
    );
    Value::Object(m)
}

/// A 1D histogram of a selection (`log`: counts as ln(1 + count), rounded to 1e-6).
pub fn histogram_1d_json(dataset: &str, sel: &Selection, h: &Histogram, log: bool) -> Value {
    let mut m = selection_fields(dataset, sel);
    m.insert("kind".into(), json!("1d"));
    m.insert("log".into(), json!(log));
    m.insert("value_range".into(), json!([h.min, h.max]));
    m.insert("bins".into(), json!(h.bins()));
    m.insert("counts".into(), counts(&h.counts, log));
    m.insert("outside".into(), json!(h.outside));
    m.insert("non_finite".into(), json!(h.non_finite));
    m.insert("total".into(), json!(h.total()));
    Value::Object(m)
}

/// A value × gradient-magnitude histogram of a selection, counts in `g * value_bins + v`
/// order.
pub fn histogram_2d_json(dataset: &str, sel: &Selection, h: &Histogram2d, log: bool) -> Value {
    let mut m = selection_fields(dataset, sel);
    m.insert("kind".into(), json!("2d"));
    m.insert("log".into(), json!(log));
    m.insert("value_range".into(), json!([h.value_min, h.value_max]));
    m.insert("gradient_range".into(), json!([h.grad_min, h.grad_max]));
    m.insert("value_bins".into(), json!(h.value_bins));
    m.insert("gradient_bins".into(), json!(h.grad_bins));
    m.insert("layout".into(), json!("counts[g * value_bins + v]"));
    m.insert("counts".into(), counts(&h.counts, log));
    m.insert("outside".into(), json!(h.outside));
    m.insert("non_finite".into(), json!(h.non_finite));
    m.insert("total".into(), json!(h.total()));
    Value::Object(m)
}
