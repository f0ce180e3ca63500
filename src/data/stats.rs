//! `retask data stats`: the dataset's numbers, laid out like the paper's Table I (scenario
//! counts for all data and the evaluation split, hours of video), the length of S next to the
//! paper's, and histograms of object counts and inclusion ratios.
//!
//! Scenarios overlap, as in the paper: a video counts for every scenario one of its steps or
//! sub-steps belongs to, by Ego4D step category ("Make baked goods: ..." → baking).

use crate::data::dataset::Dataset;
use crate::data::goalstep::GoalStepRecord;
use crate::data::pairs::LEVELS;
use std::fmt::Write;

/// The paper's source sequence length: mean and standard deviation (its Table III).
pub const PAPER_S_MEAN: f64 = 10.7;
pub const PAPER_S_SD: f64 = 7.6;

/// A scenario of Table I and how a video qualifies for it.
pub struct Scenario {
    pub name: &'static str,
    /// A video qualifies when its goal category starts with this (e.g. `COOKING:`).
    goal_prefixes: &'static [&'static str],
    /// ... or when a step or sub-step category starts with one of these.
    step_prefixes: &'static [&'static str],
}

pub const SCENARIOS: &[Scenario] = &[
    Scenario {
        name: "Cooking",
        goal_prefixes: &["COOKING:"],
        step_prefixes: &[],
    },
    Scenario {
        name: "Baking",
        goal_prefixes: &[],
        step_prefixes: &["Make baked goods", "Cook in an oven"],
    },
    Scenario {
        name: "Cleaning",
        goal_prefixes: &["HOUSEKEEPING:"],
        step_prefixes: &["Kitchen cleaning activity"],
    },
    Scenario {
        name: "Laundry",
        goal_prefixes: &[],
        step_prefixes: &["General activity: Do laundry"],
    },
    Scenario {
        name: "Phone/PC",
        goal_prefixes: &["USE_ELECTRONICS:", "MISC:STUDY"],
        step_prefixes: &[
            "General activity: Use phone",
            "General activity: Move phone",
            "General activity: Use computer",
        ],
    },
    Scenario {
        name: "Eating",
        goal_prefixes: &[],
        step_prefixes: &[
            "General activity: Eat food",
            "General activity: Drink water or other drinks",
        ],
    },
];

impl Scenario {
    pub fn covers(&self, record: &GoalStepRecord) -> bool {
        self.goal_prefixes
            .iter()
            .any(|p| record.goal_category.starts_with(p))
            || record.steps.iter().any(|step| {
                std::iter::once(&step.category)
                    .chain(step.substeps.iter().map(|s| &s.category))
                    .any(|c| self.step_prefixes.iter().any(|p| c.starts_with(p)))
            })
    }
}

/// Mean and (sample) standard deviation.
pub fn mean_sd(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// Counts of `values` in bins `[edges[i], edges[i+1])`, the last bin closed.
pub fn histogram(values: &[f64], edges: &[f64]) -> Vec<usize> {
    let mut counts = vec![0; edges.len().saturating_sub(1)];
    for &v in values {
        let last = counts.len() - 1;
        let bin = (0..counts.len())
            .find(|&i| v >= edges[i] && (v < edges[i + 1] || (i == last && v <= edges[i + 1])));
        if let Some(b) = bin {
            counts[b] += 1;
        }
    }
    counts
}

fn bar(count: usize, max: usize) -> String {
    let width = if max == 0 {
        0
    } else {
        (count * 40).div_ceil(max)
    };
    "#".repeat(width)
}

fn render_histogram(
    out: &mut String,
    title: &str,
    values: &[f64],
    edges: &[f64],
    labels: &[String],
) {
    let counts = histogram(values, edges);
    let max = counts.iter().copied().max().unwrap_or(0);
    let _ = writeln!(out, "{title}");
    for (label, count) in labels.iter().zip(&counts) {
        let _ = writeln!(out, "  {label:>11} {count:>5} {}", bar(*count, max));
    }
}

/// The whole `data stats` report as text.
pub fn render_stats(dataset: &Dataset) -> String {
    let mut out = String::new();
    let all: Vec<&GoalStepRecord> = dataset.records.iter().collect();
    let eval: Vec<&GoalStepRecord> = dataset.eval_records().collect();
    let retrieval: Vec<&GoalStepRecord> = dataset.retrieval_records().collect();

    // Table I.
    let _ = writeln!(
        out,
        "Scenario counts (overlap allowed) and hours of video, like the paper's Table I"
    );
    let mut header = format!("  {:<12}", "Split");
    for s in SCENARIOS {
        let _ = write!(header, " {:>9}", s.name);
    }
    let _ = writeln!(out, "{header} {:>7} {:>11}", "Videos", "Total time");
    for (name, records) in [
        ("All data", &all),
        ("Evaluation", &eval),
        ("Retrieval", &retrieval),
    ] {
        let mut row = format!("  {name:<12}");
        for s in SCENARIOS {
            let _ = write!(
                row,
                " {:>9}",
                records.iter().filter(|r| s.covers(r)).count()
            );
        }
        let hours: f64 = records.iter().map(|r| r.duration_seconds()).sum::<f64>() / 3600.0;
        let _ = writeln!(out, "{row} {:>7} {:>8.1} h", records.len(), hours);
    }
    let _ = writeln!(out, "  (paper: all 166 cooking / 32 baking / 28 laundry / 9 talking / 5 eating, 44.0 h; evaluation 83 / 6 / 9 / 8 / 2, 22.6 h)");

    // Length of S.
    let _ = writeln!(
        out,
        "\nLength of the action sequence S (actions): mean (sd) [min..max]"
    );
    for (name, records) in [
        ("All data", &all),
        ("Evaluation", &eval),
        ("Retrieval", &retrieval),
    ] {
        let lengths: Vec<f64> = records.iter().map(|r| r.actions().len() as f64).collect();
        let (mean, sd) = mean_sd(&lengths);
        let min = lengths.iter().copied().fold(f64::INFINITY, f64::min);
        let max = lengths.iter().copied().fold(0.0, f64::max);
        let _ = writeln!(out, "  {name:<12} {mean:>5.1} ({sd:.1}) [{min}..{max}]");
    }
    let _ = writeln!(
        out,
        "  {:<12} {PAPER_S_MEAN:>5.1} ({PAPER_S_SD:.1})  source sequences of successful pairs",
        "Paper"
    );
    let steps: Vec<f64> = all.iter().map(|r| r.steps.len() as f64).collect();
    let substeps: Vec<f64> = all
        .iter()
        .map(|r| r.steps.iter().map(|s| s.substeps.len()).sum::<usize>() as f64)
        .collect();
    let (ms, ss) = mean_sd(&steps);
    let (mu, su) = mean_sd(&substeps);
    let _ = writeln!(
        out,
        "  (raw steps per video {ms:.1} ({ss:.1}); sub-steps per video {mu:.1} ({su:.1}))"
    );

    // Spatial annotations.
    let _ = writeln!(
        out,
        "\nSpatial annotations: {} silver, {} gold ({} of {} evaluation videos)",
        dataset.silver.len(),
        dataset.gold.len(),
        dataset
            .split
            .eval
            .iter()
            .filter(|id| dataset.gold.contains_key(*id))
            .count(),
        dataset.split.eval.len()
    );
    let object_counts = |ids: &[&GoalStepRecord]| -> Vec<f64> {
        ids.iter()
            .filter_map(|r| dataset.spatial(&r.video_id))
            .map(|a| a.initial.nodes.len() as f64)
            .collect()
    };
    let edges: Vec<f64> = (0..=10)
        .map(|i| f64::from(i) * 10.0)
        .chain([1000.0])
        .collect();
    let labels: Vec<String> = (0..10)
        .map(|i| format!("{}-{}", i * 10, i * 10 + 9))
        .chain(["100+".to_string()])
        .collect();
    for (name, records) in [("all videos", &all), ("evaluation videos (gold)", &eval)] {
        let counts = object_counts(records);
        let (mean, sd) = mean_sd(&counts);
        render_histogram(
            &mut out,
            &format!("Objects per initial scene graph, {name}: mean {mean:.1} (sd {sd:.1})"),
            &counts,
            &edges,
            &labels,
        );
    }
    let _ = writeln!(
        out,
        "Lexicon: {} object kinds",
        dataset.lexicon.entries.len()
    );
    for category in crate::data::scene::ObjectCategory::ALL {
        let n = dataset.lexicon.of_category(category).count();
        let _ = writeln!(out, "  {:<11} {n:>4}", category.as_str());
    }

    // Pairs.
    let pairs = &dataset.pairs;
    let _ = writeln!(out, "\nEvaluation pairs: {}", pairs.len());
    if !pairs.is_empty() {
        let target_sizes: Vec<f64> = pairs
            .iter()
            .map(|p| p.target_scene.nodes.len() as f64)
            .collect();
        let (tm, ts) = mean_sd(&target_sizes);
        let _ = writeln!(out, "  objects per target scene: mean {tm:.1} (sd {ts:.1})");
        let _ = writeln!(
            out,
            "  {:>6} {:>6} {:>15} {:>9}",
            "level", "pairs", "inclusion mean", "feasible"
        );
        for level in LEVELS {
            let at: Vec<_> = pairs.iter().filter(|p| p.level == level).collect();
            let ratios: Vec<f64> = at.iter().map(|p| p.inclusion_ratio).collect();
            let (mean, sd) = mean_sd(&ratios);
            let feasible = at.iter().filter(|p| p.feasible).count();
            let _ = writeln!(
                out,
                "  {:>5}% {:>6} {:>8.3} ({sd:.3}) {:>5.1} %",
                level,
                at.len(),
                mean,
                100.0 * feasible as f64 / at.len().max(1) as f64
            );
        }
        let feasible = pairs.iter().filter(|p| p.feasible).count();
        let _ = writeln!(
            out,
            "  all    {:>6} {:>8.3}         {:>5.1} %  ({feasible} feasible)",
            pairs.len(),
            mean_sd(&pairs.iter().map(|p| p.inclusion_ratio).collect::<Vec<_>>()).0,
            100.0 * feasible as f64 / pairs.len() as f64
        );
        let floor = crate::data::baseline::floor_figure(dataset);
        let _ = writeln!(
            out,
            "  same-parent rule (keep S, replace each missing object by a target object of the \
             same class-path parent) fills every role in {:.1} % of feasible pairs ({:.1} % \
             below level 100)",
            100.0 * floor.share(),
            100.0 * floor.share_below_full()
        );
        let cells: Vec<String> = floor
            .per_level
            .iter()
            .map(|(level, feasible, filled)| format!("{level}%: {filled}/{feasible}"))
            .collect();
        let _ = writeln!(out, "    by level: {}", cells.join(", "));
        let (need, filled) = floor.needing_substitute;
        let _ = writeln!(
            out,
            "    feasible pairs that need a substitute (a role with none of its source objects \
             present): {filled}/{need} filled ({:.1} %)",
            100.0 * floor.share_needing_substitute()
        );
        let ratios: Vec<f64> = pairs.iter().map(|p| p.inclusion_ratio).collect();
        let ranges = [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0];
        let counts = histogram(&ratios, &ranges);
        let _ = writeln!(
            out,
            "  by the paper's Table II ranges: 0-0.33: {}, 0.33-0.67: {}, 0.67-1.0: {}",
            counts[0], counts[1], counts[2]
        );
        let edges: Vec<f64> = (0..=10).map(|i| f64::from(i) / 10.0).collect();
        let labels: Vec<String> = (0..10)
            .map(|i| format!("{:.1}-{:.1}", f64::from(i) / 10.0, f64::from(i + 1) / 10.0))
            .collect();
        render_histogram(
            &mut out,
            "Inclusion ratio, all pairs",
            &ratios,
            &edges,
            &labels,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_closes_the_last_bin() {
        assert_eq!(histogram(&[0.0, 0.5, 1.0, 1.5], &[0.0, 0.5, 1.0]), [1, 2]);
    }

    #[test]
    fn sample_sd() {
        let (m, s) = mean_sd(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert!((m - 5.0).abs() < 1e-12);
        assert!((s - 2.138).abs() < 1e-3);
    }
}
