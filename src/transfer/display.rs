//! The readable rendering of a result (`retask transfer` without `--json`): C; P, P_cp and
//! P_t side by side; each source step beside its target step with substitutions marked
//! `(pan → pot)`, dropped and added steps shown; and tokens and seconds per stage.

use super::render::{object_names, one_line};
use super::result::TransferResult;
use super::stages::{CoreProperty, Decision};
use super::task::TransferTask;
use std::fmt::Write;

/// Cuts `text` to `width` characters, marking the cut with `…`.
fn fit(text: &str, width: usize) -> String {
    let count = text.chars().count();
    if count <= width {
        format!("{text:width$}")
    } else {
        let cut: String = text.chars().take(width.saturating_sub(1)).collect();
        format!("{cut}…")
    }
}

/// True when `text` mentions `name` as whole words.
fn mentions(text: &str, name: &str) -> bool {
    let words: Vec<String> = text
        .to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_owned)
        .collect();
    let name_words: Vec<&str> = name.split_whitespace().collect();
    !name_words.is_empty()
        && words
            .windows(name_words.len())
            .any(|w| w.iter().zip(&name_words).all(|(a, b)| a == b))
}

/// The substitutions a modified step makes: the source objects its source text names that
/// the target text does not (`pan`), and the target objects it uses that the source text does
/// not name (`pot`). The HTML report marks these; [`replacements`] writes them as text.
pub fn replacement_parts(
    source_text: &str,
    target_text: &str,
    target_objects: &[String],
    task: &TransferTask,
) -> (Vec<String>, Vec<String>) {
    let removed: Vec<String> = object_names(&task.source_scene)
        .into_iter()
        .filter(|n| mentions(source_text, n) && !mentions(target_text, n))
        .collect();
    let mut added: Vec<String> = Vec::new();
    for name in target_objects
        .iter()
        .filter_map(|id| task.target_scene.node(id).map(|n| n.name.to_lowercase()))
        .filter(|n| !mentions(source_text, n))
    {
        if !added.contains(&name) {
            added.push(name);
        }
    }
    (removed, added)
}

/// The substitutions a modified step makes (see [`replacement_parts`]), as `(pan → pot)`,
/// `(+ salt)` or `(− pepper)`.
pub fn replacements(
    source_text: &str,
    target_text: &str,
    target_objects: &[String],
    task: &TransferTask,
) -> String {
    let (removed, added) = replacement_parts(source_text, target_text, target_objects, task);
    match (removed.is_empty(), added.is_empty()) {
        (true, true) => String::new(),
        (false, false) => format!("({} → {})", removed.join(", "), added.join(", ")),
        (false, true) => format!("(− {})", removed.join(", ")),
        (true, false) => format!("(+ {})", added.join(", ")),
    }
}

fn property_table(out: &mut String, result: &TransferResult) {
    let Some(p) = &result.core_property else {
        return;
    };
    let empty = CoreProperty {
        verb: vec![],
        noun: vec![],
    };
    let p_cp = result.common_property.as_ref().unwrap_or(&empty);
    let p_t = result.target_property.as_ref().unwrap_or(&empty);
    let words = result
        .core_activity
        .as_ref()
        .map(|c| (c.verb.clone(), c.noun.clone()))
        .unwrap_or_default();
    let _ = writeln!(
        out,
        "\n  {:<10} {:<22} {:<18} {:<18} P_t",
        "", "key", "P", "P_cp"
    );
    for (d, (dictionary, entries)) in p.dictionaries().iter().enumerate() {
        let word = if *dictionary == "verb" {
            &words.0
        } else {
            &words.1
        };
        for (i, entry) in entries.iter().enumerate() {
            let cp = p_cp
                .dictionaries()
                .get(d)
                .and_then(|(_, e)| e.get(i))
                .map_or("", |e| e.value.as_str());
            let t = p_t
                .dictionaries()
                .get(d)
                .and_then(|(_, e)| e.get(i))
                .map_or("", |e| e.value.as_str());
            let mark = if !t.is_empty() && t != entry.value {
                format!("   ({} → {t})", entry.value)
            } else {
                String::new()
            };
            let _ = writeln!(
                out,
                "  {:<10} {:<22} {:<18} {:<18} {}{mark}",
                fit(if i == 0 { word } else { "" }, 10),
                fit(&entry.key, 22),
                fit(&entry.value, 18),
                fit(cp, 18),
                t
            );
        }
    }
}

/// The readable rendering of `result` for `task`.
pub fn render_text(result: &TransferResult, task: &TransferTask) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} · variant {} · model {}",
        result.task.as_deref().unwrap_or("task"),
        result.variant,
        result.model
    );
    if let Some(c) = &result.core_activity {
        let _ = writeln!(out, "\nCore activity C: {c}");
    }
    property_table(&mut out, result);
    if let Some(r) = &result.retrieval {
        let ids: Vec<String> = r
            .goal_step
            .iter()
            .map(|d| format!("{} ({:.2})", one_line(&d.goal), d.score))
            .collect();
        let _ = writeln!(out, "\nRetrieved: {}", ids.join("; "));
        for cut in &r.cut {
            let _ = writeln!(out, "  cut to {} tokens: {cut}", r.token_budget);
        }
    }
    let width = task
        .source_sequence
        .iter()
        .map(|s| one_line(s).chars().count())
        .max()
        .unwrap_or(10)
        .clamp(10, 44);
    let _ = writeln!(out, "\nSource S → target S_t:");
    let mut number = 0;
    for step in &result.target_sequence.steps {
        let source = step
            .source
            .and_then(|i| task.source_sequence.get(i))
            .map(|s| one_line(s))
            .unwrap_or_default();
        let source_col = match step.source {
            Some(i) => format!("{:>2}. {}", i + 1, fit(&source, width)),
            None => format!("    {}", fit("", width)),
        };
        if step.decision == Decision::Drop {
            let _ = writeln!(out, "  {source_col}  ×  dropped");
            continue;
        }
        number += 1;
        let mark = match step.decision {
            Decision::Keep => "=",
            Decision::Modify => "~",
            Decision::Add => "+",
            Decision::Drop => "×",
        };
        let mut line = format!(
            "  {source_col}  {mark}  {number}. {} [{}]",
            step.text,
            step.objects.join(", ")
        );
        let subs = if step.decision == Decision::Add {
            "(added)".to_owned()
        } else {
            replacements(&source, &step.text, &step.objects, task)
        };
        if !subs.is_empty() {
            let _ = write!(line, "  {subs}");
        }
        if !step.makes.is_empty() {
            let _ = write!(line, "  makes {}", step.makes.join(", "));
        }
        let _ = writeln!(out, "{line}");
        if let Some(plan) = result.plan.steps.get(number - 1) {
            let primitives: Vec<String> = plan.primitives.iter().map(|p| p.to_string()).collect();
            let _ = writeln!(
                out,
                "  {}        {}",
                fit("", width + 4),
                primitives.join(" ")
            );
        }
    }
    let execution = &result.execution;
    let _ = writeln!(
        out,
        "\nExecutor: {} ({} of {} steps executable){}",
        if execution.executable {
            "executable"
        } else {
            "NOT executable"
        },
        execution.executable_steps,
        execution.steps.len(),
        match result.refinements.len() {
            0 => String::new(),
            n => format!(" after {n} rewrite(s)"),
        }
    );
    for finding in execution.findings() {
        let _ = writeln!(out, "  {}: {finding}", finding.kind.as_str());
    }
    for attempt in &result.refinements {
        let failures = attempt.execution.failures().count();
        let _ = writeln!(
            out,
            "  round {}: {failures} failure(s), first: {}",
            attempt.round,
            attempt
                .execution
                .first_failure()
                .map_or_else(String::new, |f| f.to_string())
        );
    }
    let _ = writeln!(
        out,
        "\n  {:<16} {:>5} {:>7} {:>7} {:>7} {:>7} {:>8}",
        "stage", "round", "prompt", "reused", "decoded", "forced", "seconds"
    );
    for call in &result.calls {
        let _ = writeln!(
            out,
            "  {:<16} {:>5} {:>7} {:>7} {:>7} {:>7} {:>8}",
            call.stage.as_str(),
            call.round,
            call.prompt_tokens,
            call.reused_prompt_tokens,
            call.generated_tokens,
            call.forced_tokens,
            if call.computed {
                format!("{:.2}", call.seconds())
            } else {
                "shared".to_owned()
            }
        );
    }
    if result.retrieval_seconds > 0.0 {
        let _ = writeln!(out, "  retrieval: {:.2} s", result.retrieval_seconds);
    }
    let _ = writeln!(out, "  executor: {:.4} s", result.executor_seconds);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::scene::{Scene, SceneNode};

    fn node(id: &str) -> SceneNode {
        SceneNode {
            id: id.into(),
            name: id.replace('_', " "),
            category: None,
            initial_state: None,
            final_state: None,
        }
    }

    #[test]
    fn replacements_name_what_left_and_what_came() {
        let task = TransferTask {
            id: None,
            source_sequence: vec!["Fry the steak in the frying pan".into()],
            source_scene: Scene {
                nodes: vec![node("steak"), node("frying_pan"), node("pepper")],
                edges: vec![],
            },
            target_scene: Scene {
                nodes: vec![node("steak"), node("pot"), node("salt")],
                edges: vec![],
            },
        };
        let ids = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            replacements(
                "Fry the steak in the frying pan",
                "Fry the steak in the pot",
                &ids(&["steak", "pot"]),
                &task
            ),
            "(frying pan → pot)"
        );
        assert_eq!(
            replacements("Add pepper", "Add nothing", &[], &task),
            "(− pepper)"
        );
        assert_eq!(
            replacements("Season", "Season with salt", &ids(&["salt"]), &task),
            "(+ salt)"
        );
        assert_eq!(fit("abcdef", 4), "abc…");
        assert_eq!(fit("ab", 4), "ab  ");
    }
}
