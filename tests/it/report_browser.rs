//! The HTML report in a real headless Chromium (`support::browser`), made from a small real
//! evaluation run on the default model: the page loads without console errors or network
//! requests, its tables say what `summary.json` says, filtering to failures shows only
//! failures, the keyboard opens a transfer and steps its plan to the last primitive, the
//! first failure is shown with the executor's reason, the script's replay of the executor's
//! changes ends in the executor's own final state, and stepping moves nothing on the page.
//! Screenshots of the run page and a transfer view are kept under
//! `$CARGO_TARGET_TMPDIR/report/`.

use crate::support::browser::Browser;
use retask::eval::record::EvalRecord;
use retask::transfer::executor::Execution;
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
    assert!(errors.is_empty(), "console errors on {}: {errors:#?}", page.display());
    let requests = browser.requests();
    assert!(requests.is_empty(), "the report fetched {requests:?}");
}

/// The text of every visible list row's result cell.
fn visible_results(browser: &mut Browser) -> Vec<String> {
    let value = browser.eval(
        "Array.from(document.querySelectorAll('#pairs tbody tr')).filter(tr => !tr.hidden)\
         .map(tr => tr.cells[4].innerText.trim())",
    );
    serde_json::from_value(value).unwrap()
}

/// Filtering the list to failures shows exactly the failed records, and back to all shows all.
pub fn check_failure_filter(browser: &mut Browser, records: &[EvalRecord]) {
    let failures = records.iter().filter(|r| !r.verdict.success).count();
    browser.eval(
        "(() => { const s = document.getElementById('f-success'); s.value = 'failure'; \
         s.dispatchEvent(new Event('input')); })()",
    );
    let shown = visible_results(browser);
    assert_eq!(shown.len(), failures, "rows shown when filtering to failures");
    assert!(
        shown.iter().all(|t| t.contains("failure")),
        "a success among the failures: {shown:?}"
    );
    let count = browser.eval("document.getElementById('list-count').textContent");
    assert_eq!(
        count,
        json!(format!("Showing {failures} of {} transfers", records.len()))
    );
    browser.eval(
        "(() => { const s = document.getElementById('f-success'); s.value = ''; \
         s.dispatchEvent(new Event('input')); })()",
    );
    assert_eq!(visible_results(browser).len(), records.len());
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
    let count = browser.eval("retaskReport.position().count").as_u64().unwrap() as usize;
    let primitives: usize = execution.steps.iter().map(|s| s.primitives.len()).sum();
    assert!(count > primitives, "{count} positions for {primitives} primitives");
    let controls = rect(browser, "#step-next");
    let panel = rect(browser, "#plan-list");
    for k in 1..count {
        browser.key("ArrowRight");
        assert_eq!(browser.eval("retaskReport.position().at"), json!(k));
        assert_eq!(rect(browser, "#step-next"), controls, "the controls moved at {k}");
        assert_eq!(rect(browser, "#plan-list"), panel, "the plan list moved at {k}");
    }
    // One more → stays at the end; the buttons say so.
    browser.key("ArrowRight");
    assert_eq!(browser.eval("retaskReport.position().at"), json!(count - 1));
    assert_eq!(browser.eval("document.getElementById('step-next').disabled"), json!(true));
    browser.key("Home");
    browser.key("End");
    assert_eq!(browser.eval("retaskReport.position().at"), json!(count - 1));
    if let Some(last) = execution.steps.iter().rev().find_map(|s| s.primitives.last()) {
        assert_eq!(
            browser.eval("document.getElementById('current-primitive').textContent"),
            json!(last.primitive.to_string())
        );
    }
    // The replay agrees with the executor's.
    let (_, final_world) = execution
        .replay()
        .pop()
        .unwrap_or_else(|| (Default::default(), execution.initial.clone()));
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
            assert!(text.contains("failed") || text.contains(failure.kind.as_str()), "{text}");
        }
        None => {
            let badges = browser.eval("document.getElementById('verdict').innerText");
            assert!(badges.as_str().unwrap().contains("steps executable"), "{badges}");
        }
    }
}

/// Objects serialised by the executor omit empty fields; the script's copies may carry them
/// (an empty `states`, an empty `hands`). Drops those so the two compare by meaning.
fn normalise(value: Value) -> Value {
    match value {
        Value::Object(map) => Value::Object(
            map.into_iter()
                .filter(|(_, v)| {
                    !v.is_null()
                        && v != &json!([])
                        && v != &json!({})
                })
                .map(|(k, v)| (k, normalise(v)))
                .collect(),
        ),
        Value::Array(items) => Value::Array(items.into_iter().map(normalise).collect()),
        other => other,
    }
}
