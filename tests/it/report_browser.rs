//! The HTML report in a real headless Chromium (`support::browser`): the checks every report
//! page must pass (it loads without console errors or network requests; the keyboard steps a
//! plan to its last primitive without moving the controls; the executor's first failure is
//! shown with its reason; the script's replay of the recorded changes ends in the executor's
//! own final state), run here on the real executor's trace of a hand-written plan, and by
//! `report_run` on a real evaluation. Screenshots are kept under
//! `$CARGO_TARGET_TMPDIR/report/`.

use crate::support::browser::Browser;
use retask::report::view::PlanView;
use retask::report::{Page, TransferView};
use retask::transfer::executor::state::WorldState;
use retask::transfer::executor::{execute, Execution};
use retask::transfer::stages::{Decision, TargetSequence, TargetStep};
use retask::transfer::{Plan, StepPlan, TransferTask};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// Where the screenshots are kept (inside the target directory, so CI can collect them).
pub fn artefacts() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report")
}

/// Loads `page` and checks it loaded clean: the script ran, nothing was logged as an error
/// and nothing was fetched from anywhere.
pub fn open_clean(browser: &mut Browser, page: &Path, fragment: &str) {
    browser.open(page, fragment);
    let errors = browser.errors();
    assert!(
        errors.is_empty(),
        "console errors on {}: {errors:#?}",
        page.display()
    );
    let requests = browser.requests();
    assert!(requests.is_empty(), "the report fetched {requests:?}");
}

fn rect(browser: &mut Browser, selector: &str) -> Value {
    browser.eval(&format!(
        "(() => {{ const r = document.querySelector('{selector}').getBoundingClientRect(); \
         return [r.x, r.y, r.width, r.height]; }})()"
    ))
}

/// Steps the open transfer view's plan with the keyboard: Home, then → until the last
/// position, checking the controls never move; End agrees; the last primitive shown is the
/// plan's last; F shows the first failure with the executor's reason; the script's replayed
/// final world equals [`Execution::replay`]'s.
pub fn check_stepper(browser: &mut Browser, execution: &Execution) {
    browser.key("Home");
    let count = browser
        .eval("retaskReport.position().count")
        .as_u64()
        .unwrap() as usize;
    let primitives: usize = execution.steps.iter().map(|s| s.primitives.len()).sum();
    assert!(
        count > primitives,
        "{count} positions for {primitives} primitives"
    );
    let controls = rect(browser, "#step-next");
    let panel = rect(browser, "#plan-list");
    for k in 1..count {
        browser.key("ArrowRight");
        assert_eq!(browser.eval("retaskReport.position().at"), json!(k));
        assert_eq!(
            rect(browser, "#step-next"),
            controls,
            "the controls moved at {k}"
        );
        assert_eq!(
            rect(browser, "#plan-list"),
            panel,
            "the plan list moved at {k}"
        );
    }
    // One more → stays at the end; the buttons say so.
    browser.key("ArrowRight");
    assert_eq!(browser.eval("retaskReport.position().at"), json!(count - 1));
    assert_eq!(
        browser.eval("document.getElementById('step-next').disabled"),
        json!(true)
    );
    browser.key("Home");
    browser.key("End");
    assert_eq!(browser.eval("retaskReport.position().at"), json!(count - 1));
    if let Some(last) = execution
        .steps
        .iter()
        .rev()
        .find_map(|s| s.primitives.last())
    {
        assert_eq!(
            browser.eval("document.getElementById('current-primitive').textContent"),
            json!(last.primitive.to_string())
        );
    }
    // The replay agrees with the executor's.
    let final_world = execution
        .replay()
        .pop()
        .map(|(_, world)| world)
        .unwrap_or_else(|| execution.initial.clone());
    check_world_states(browser, &final_world);
    let shown = browser.eval("retaskReport.finalWorld()");
    assert_eq!(
        normalise(shown),
        normalise(serde_json::to_value(&final_world).unwrap()),
        "the page's replay of the trace disagrees with the executor's"
    );
    match execution.first_failure() {
        Some(failure) => {
            browser.key("f");
            let text = browser.eval("document.getElementById('step-current').innerText");
            let text = text.as_str().unwrap();
            assert!(
                text.contains(&failure.message),
                "the first failure `{}` is not shown: {text}",
                failure.message
            );
            assert!(
                text.contains("failed") || text.contains(failure.kind.as_str()),
                "{text}"
            );
        }
        None => {
            let badges = browser.eval("document.getElementById('verdict').innerText");
            assert!(
                badges.as_str().unwrap().contains("steps executable"),
                "{badges}"
            );
        }
    }
}

/// The world pane at the current position says each object's state once: open or closed and
/// on or off as the executor has them (never also the scene's initial word for it, which
/// contradicts the executor once a door is opened), and no state word twice. Returns how many
/// drawn objects open or switch.
pub fn check_world_states(browser: &mut Browser, world: &WorldState) -> usize {
    let shown = browser.eval(
        "Array.from(document.querySelectorAll('#scene-world .obj[data-id]')).map(o => { \
         const s = document.querySelector(`#scene-world .state[data-of=\"${o.dataset.id}\"]`); \
         return [o.dataset.id, s ? s.textContent : '']; })",
    );
    let shown: Vec<(String, String)> = serde_json::from_value(shown).unwrap();
    let mut checked = 0;
    for (id, text) in &shown {
        let words: Vec<&str> = text
            .trim_matches(|c| c == '(' || c == ')')
            .split(", ")
            .filter(|w| !w.is_empty())
            .collect();
        let mut unique = words.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(
            unique.len(),
            words.len(),
            "{id} shows a state twice: {text}"
        );
        let Some(object) = world.object(id) else {
            continue;
        };
        for (flag, yes, no) in [(object.open, "open", "closed"), (object.on, "on", "off")] {
            let Some(flag) = flag else { continue };
            checked += 1;
            let (right, wrong) = if flag { (yes, no) } else { (no, yes) };
            assert!(
                words.contains(&right) && !words.contains(&wrong),
                "{id} is {right} in the executor's world but the pane says {text}"
            );
        }
    }
    checked
}

/// Objects serialised by the executor omit empty fields; the script's copies may carry them
/// (an empty `states`, an empty `hands`). Drops those so the two compare by meaning.
fn normalise(value: Value) -> Value {
    match value {
        Value::Object(map) => Value::Object(
            map.into_iter()
                .filter(|(_, v)| !v.is_null() && v != &json!([]) && v != &json!({}))
                .map(|(k, v)| (k, normalise(v)))
                .collect(),
        ),
        Value::Array(items) => Value::Array(items.into_iter().map(normalise).collect()),
        other => other,
    }
}

/// A hand-written S_t and plan for `examples/tasks/steak.json` (pot for the frying pan, salt
/// for the pepper) whose second step forgets to go to the cabinet.
fn steak_transfer() -> (TransferTask, TargetSequence, Plan) {
    let task = TransferTask::load(Path::new("examples/tasks/steak.json")).unwrap();
    let steps: [(Decision, &str, &[&str], &[&str]); 5] = [
        (
            Decision::Keep,
            "Take the steak out of the fridge",
            &["steak", "fridge"],
            &["move(fridge)", "interact(fridge, open)", "take(steak)"],
        ),
        (
            Decision::Modify,
            "Season the steak with salt",
            &["steak", "salt"],
            &["take(salt)", "interact(steak, season)"],
        ),
        (
            Decision::Modify,
            "Heat oil in the pot on the stove",
            &["oil", "pot", "stove"],
            &[
                "move(counter)",
                "take(oil)",
                "move(stove)",
                "drop(oil, in, pot)",
                "interact(stove, switch_on)",
            ],
        ),
        (
            Decision::Modify,
            "Cook the steak in the pot",
            &["steak", "pot", "stove"],
            &["drop(steak, in, pot)", "interact(steak, cook)"],
        ),
        (
            Decision::Keep,
            "Put the steak on a plate",
            &["steak", "plate"],
            &[
                "take(steak)",
                "move(cabinet)",
                "interact(cabinet, open)",
                "take(plate)",
                "drop(steak, on, plate)",
            ],
        ),
    ];
    let sequence = TargetSequence {
        steps: steps
            .iter()
            .enumerate()
            .map(|(i, (decision, text, objects, _))| TargetStep {
                source: Some(i),
                decision: *decision,
                text: text.to_string(),
                objects: objects.iter().map(|o| o.to_string()).collect(),
                makes: Vec::new(),
            })
            .collect(),
    };
    let plan = Plan {
        steps: steps
            .iter()
            .enumerate()
            .map(|(i, (_, text, _, primitives))| StepPlan {
                step: i,
                description: text.to_string(),
                makes: Vec::new(),
                primitives: primitives.iter().map(|p| p.parse().unwrap()).collect(),
            })
            .collect(),
    };
    (task, sequence, plan)
}

#[test]
fn a_transfer_view_steps_through_the_executors_trace_in_chromium() {
    let Some(mut browser) = Browser::launch(1280, 900) else {
        return;
    };
    let (task, sequence, plan) = steak_transfer();
    let execution = execute(&task.target_scene, &plan);
    assert!(execution.first_failure().is_some(), "{execution}");
    let mut view = TransferView::of_sequence(&task, "hand-written", "none", &sequence);
    view.plan = PlanView::of(&execution);
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("steak.html");
    retask::report::write_html(&page, &Page::single(view).render().unwrap()).unwrap();
    open_clean(&mut browser, &page, "");
    // S beside S_t: the swaps are marked with words, not colour alone.
    let sequences = browser.eval("document.getElementById('sequences').innerText");
    let sequences = sequences.as_str().unwrap();
    assert!(
        sequences.contains("frying pan") && sequences.contains("pot"),
        "{sequences}"
    );
    assert!(
        sequences.contains("modified") && sequences.contains("kept"),
        "{sequences}"
    );
    // Both swaps are marked in G with the symbol and the target object, not by colour alone.
    let source = browser.eval("document.getElementById('scene-source').innerText");
    let source = source.as_str().unwrap();
    assert!(
        source.contains("⇄ → pot") && source.contains("⇄ → salt"),
        "{source}"
    );
    check_stepper(&mut browser, &execution);
    // At the end the fridge is open (step 1 opened it): the pane says so once, and no longer
    // shows the scene's `closed`.
    let fridge = browser
        .eval("document.querySelector('#scene-world .state[data-of=\"fridge\"]').textContent");
    assert_eq!(
        fridge.as_str().unwrap().matches("open").count(),
        1,
        "{fridge}"
    );
    assert!(!fridge.as_str().unwrap().contains("closed"), "{fridge}");
    browser.screenshot(&artefacts().join("steak-transfer.png"));
    let errors = browser.errors();
    assert!(
        errors.is_empty(),
        "console errors while stepping: {errors:#?}"
    );
}

/// `retask transfer --html FILE` on an example task (one cheap variant, no rewrite): the file
/// is one self-contained page (nothing to fetch: no URL in it, no request when it opens), it
/// holds the transfer that `--json` printed, and its plan steps to the end in Chromium.
#[test]
fn retask_transfer_html_writes_one_self_contained_page() {
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("wash.html");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["transfer", "--task", "examples/tasks/wash-vegetables.json"])
        .args([
            "--variant",
            "direct",
            "--rounds",
            "0",
            "--threads",
            "2",
            "--json",
        ])
        .arg("--html")
        .arg(&page)
        .output()
        .expect("retask transfer runs");
    assert!(
        out.status.success(),
        "retask transfer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let result: retask::transfer::TransferResult =
        serde_json::from_slice(&out.stdout).expect("--json prints one result");
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.starts_with("<!doctype html>"), "{}", &html[..80]);
    for external in [
        "http:", "https:", "//cdn", "@import", "url(", " src=", "<link",
    ] {
        assert!(
            !html.contains(external),
            "the page refers to something outside it: `{external}`"
        );
    }
    let Some(mut browser) = Browser::launch(1280, 900) else {
        return;
    };
    open_clean(&mut browser, &page, "");
    // The page's transfer is the one printed: its variant, model and every step of S_t.
    let shown = browser.eval("retaskReport.transfer(0)");
    assert_eq!(shown["variant"], json!(result.variant.as_str()));
    assert_eq!(shown["model"], json!(result.model));
    let steps: Vec<Option<String>> = shown["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["target_text"].as_str().map(str::to_owned))
        .collect();
    let expected: Vec<Option<String>> = result
        .target_sequence
        .steps
        .iter()
        .map(|s| (s.decision != Decision::Drop).then(|| s.text.clone()))
        .collect();
    assert_eq!(steps, expected);
    let text = browser.eval("document.getElementById('sequences').innerText");
    for step in expected.iter().flatten() {
        assert!(text.as_str().unwrap().contains(step.trim()), "{step}");
    }
    check_stepper(&mut browser, &result.execution);
    let errors = browser.errors();
    assert!(errors.is_empty(), "console errors: {errors:#?}");
}
