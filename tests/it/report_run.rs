//! The run page of a small real evaluation in headless Chromium: `eval_run`'s run on the
//! default model, then `retask report`; the tables say what `summary.json` and `summary.md` say,
//! filtering to failures shows only failures, Enter opens a transfer and its plan steps to the
//! end (the checks of `report_browser`).

use crate::report_browser::{artefacts, check_stepper, open_clean};
use crate::support::browser::Browser;
use retask::eval::record::EvalRecord;
use retask::eval::summary::{Summary, RANGES};
use retask::transfer::TransferTask;
use serde_json::json;
use std::ffi::OsStr;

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
    assert_eq!(
        shown.len(),
        failures,
        "rows shown when filtering to failures"
    );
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

/// The table cells of `#id` as (row key, column, text, value).
fn table_cells(browser: &mut Browser, id: &str) -> Vec<(String, String, String, Option<f64>)> {
    let value = browser.eval(&format!(
        "Array.from(document.querySelectorAll('#{id} tbody td[data-col]')).map(td => \
         [td.parentElement.dataset.key, td.dataset.col, td.textContent, \
          td.dataset.value === undefined ? null : Number(td.dataset.value)])"
    ));
    serde_json::from_value(value).unwrap()
}

/// The success tables and the criteria table show `summary.json`'s numbers, and each success
/// row reads exactly as `summary.md` writes it.
pub fn check_summary_tables(browser: &mut Browser, summary: &Summary, markdown: &str) {
    for table in &summary.success {
        let filter = serde_json::to_value(table.filter).unwrap();
        let id = format!("success-{}", filter.as_str().unwrap());
        let cells = table_cells(browser, &id);
        for row in &table.rows {
            let key = row.system.as_str();
            let mut line = vec![row.system.label().to_owned()];
            for (i, rate) in row.ranges.iter().chain([&row.total]).enumerate() {
                let col = if i < 3 { RANGES[i] } else { "total" };
                let (_, _, text, value) = cells
                    .iter()
                    .find(|(k, c, ..)| k == key && c == col)
                    .unwrap_or_else(|| panic!("no cell {key}/{col} in #{id}"));
                assert_eq!(*value, rate.percent(), "{id} {key} {col}");
                let expected = match rate.percent() {
                    Some(p) if i < 3 => format!("{p:.1}"),
                    Some(p) => format!("{p:.1} ({} / {})", rate.success, rate.filtered),
                    None if i < 3 => "–".to_owned(),
                    None => format!("– ({} / {})", rate.success, rate.filtered),
                };
                assert_eq!(text, &expected, "{id} {key} {col}");
                line.push(text.clone());
            }
            let md_row = format!("| {} |", line.join(" | "));
            assert!(
                markdown.contains(&md_row),
                "summary.md has no row `{md_row}`"
            );
        }
    }
    let cells = table_cells(browser, "criteria");
    for row in &summary.criteria {
        let key = row.system.as_str();
        for (col, rate) in [
            ("grounded", Some(&row.grounded)),
            ("roles", Some(&row.roles)),
            ("executable", row.executable.as_ref()),
            ("success", Some(&row.success)),
        ] {
            let Some(rate) = rate else { continue };
            let (_, _, _, value) = cells
                .iter()
                .find(|(k, c, ..)| k == key && c == col)
                .unwrap_or_else(|| panic!("no criteria cell {key}/{col}"));
            assert_eq!(*value, rate.percent(), "criteria {key} {col}");
        }
    }
}

/// The index in the page's list of each record (the page orders them itself).
fn page_index(browser: &mut Browser, record: &EvalRecord) -> usize {
    let rows = browser.eval("retaskReport.data.rows.map(r => [r.pair, r.variant])");
    let rows: Vec<(String, String)> = serde_json::from_value(rows).unwrap();
    rows.iter()
        .position(|(p, v)| p == &record.key.pair_id && v == record.key.system.as_str())
        .unwrap_or_else(|| panic!("record {:?} is not in the list", record.key))
}

#[test]
fn a_report_of_a_real_run_works_in_chromium() {
    let Some(mut browser) = Browser::launch(1280, 900) else {
        return;
    };
    // The small evaluation of `eval_run` (made once per test process), through `retask report`.
    let run = &crate::eval_run::small_run().dir;
    let pages = tempfile::tempdir().unwrap();
    let page = pages.path().join("report.html");
    crate::support::cli::retask_ok([
        OsStr::new("report"),
        run.path().as_os_str(),
        OsStr::new("--out"),
        page.as_os_str(),
    ]);
    let summary = retask::report::run::read_summary(run.path()).unwrap();
    let markdown = std::fs::read_to_string(run.path().join("summary.md")).unwrap();
    let records = retask::eval::records_of_run(run.path(), &summary.run).unwrap();
    assert!(records.len() >= 4, "{} records", records.len());

    open_clean(&mut browser, &page, "");
    check_summary_tables(&mut browser, &summary, &markdown);
    check_failure_filter(&mut browser, &records);
    browser.screenshot(&artefacts().join("run.png"));

    // Open, with the keyboard, the transfer view of a record whose plan failed (else of any
    // record with a plan), and step through it.
    let with_plan: Vec<&EvalRecord> = records.iter().filter(|r| r.transfer.is_some()).collect();
    assert!(!with_plan.is_empty(), "no record has a plan");
    let record = with_plan
        .iter()
        .find(|r| {
            r.transfer
                .as_ref()
                .unwrap()
                .execution
                .first_failure()
                .is_some()
        })
        .unwrap_or(&with_plan[0]);
    let execution = &record.transfer.as_ref().unwrap().execution;
    let i = page_index(&mut browser, record);
    browser.eval(&format!(
        "document.querySelector('#pairs tr[data-i=\"{i}\"] a').focus()"
    ));
    browser.key("Enter");
    assert!(
        browser.wait_until("!document.getElementById('transfer-view').hidden && document.getElementById('step-pos')"),
        "Enter on a pair's link did not open its transfer view"
    );
    check_stepper(&mut browser, execution);
    if execution.first_failure().is_none() {
        browser.key("Home");
    }
    browser.screenshot(&artefacts().join("transfer.png"));
    let errors = browser.errors();
    assert!(
        errors.is_empty(),
        "console errors while stepping: {errors:#?}"
    );

    // The same transfer as `retask transfer --html` writes it: the view alone.
    let dataset = retask::data::Dataset::load(crate::support::data::committed()).unwrap();
    let task = TransferTask::from_pair(&dataset, &record.key.pair_id).unwrap();
    let single = run.path().join("transfer.html");
    let html = retask::report::transfer_html(&task, &[record.transfer.clone().unwrap()]).unwrap();
    retask::report::write_html(&single, &html).unwrap();
    open_clean(&mut browser, &single, "");
    check_stepper(&mut browser, execution);
}
