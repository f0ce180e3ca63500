//! How large and how fast a report of a full-size run is: file size, seconds to write it, and
//! in headless Chromium the time to first contentful paint, to the script's first render, to
//! filter the list to failures and to open a transfer view.
//!
//!     RETASK_REPORT_RUN=DIR [RETASK_REPORT_RECORDS=3000] cargo bench --bench report
//!
//! DIR is an evaluation run (`retask eval --out DIR`). When it has fewer records than asked
//! for, its records are repeated (each keeps its pair, so every transfer view is a real one)
//! until there are RETASK_REPORT_RECORDS of them: the size of the paper's 600 pairs × 5
//! variants by default. The summary tables are the run's own.

#[path = "../tests/it/support/browser.rs"]
#[allow(dead_code)]
mod browser;

use browser::Browser;
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let Some(run) = std::env::var_os("RETASK_REPORT_RUN").map(PathBuf::from) else {
        eprintln!("set RETASK_REPORT_RUN to an evaluation run directory (retask eval --out DIR)");
        return;
    };
    let wanted: usize = std::env::var("RETASK_REPORT_RECORDS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(3000);
    let results = run.join("results.jsonl");
    let (records, _) = retask::eval::results::read_records(&results).expect("results.jsonl");
    assert!(!records.is_empty(), "{} has no records", run.display());
    let summary = retask::report::run::read_summary(&run).expect("summary.json");
    let records: Vec<_> = records
        .iter()
        .cycle()
        .take(wanted.max(records.len()))
        .cloned()
        .collect();
    let count = records.len();
    let data_dir = retask::data::resolve_data_dir(None).expect("dataset directory");
    let dataset = retask::data::Dataset::load(&data_dir).expect("dataset");
    let dir = tempfile::tempdir().unwrap();
    let start = Instant::now();
    let html = retask::report::run::summary_page(&summary, &results, records, &dataset)
        .and_then(|page| page.render())
        .expect("report");
    let page = dir.path().join("report.html");
    retask::report::write_html(&page, &html).unwrap();
    let write_seconds = start.elapsed().as_secs_f64();

    let Some(mut browser) = Browser::launch(1366, 900) else {
        return;
    };
    let load = browser.open(&page, "");
    let paint = browser.eval(
        "(performance.getEntriesByName('first-contentful-paint')[0] || {startTime: null}).startTime",
    );
    let rendered = browser.eval("performance.getEntriesByName('retask-rendered')[0].startTime");
    let filter_ms = browser.eval(
        "(() => { const t = performance.now(); const s = document.getElementById('f-success'); \
         s.value = 'failure'; s.dispatchEvent(new Event('input')); \
         document.body.offsetHeight; return performance.now() - t; })()",
    );
    let sort_ms = browser.eval(
        "(() => { const t = performance.now(); \
         document.querySelector('#pairs th[data-key=pair] button').click(); \
         document.body.offsetHeight; return performance.now() - t; })()",
    );
    let last = count - 1;
    let open_ms = browser.eval(&format!(
        "new Promise(done => {{ const t = performance.now(); location.hash = '#t/{last}'; \
         requestAnimationFrame(() => done(performance.now() - t)); }})"
    ));
    println!("| records | file (MiB) | write (s) | load event (s) | first paint (ms) | list rendered (ms) | filter (ms) | sort (ms) | open a transfer (ms) |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    println!(
        "| {count} | {:.1} | {write_seconds:.2} | {:.2} | {paint} | {rendered} | {:.0} | {:.0} | {:.0} |",
        html.len() as f64 / (1 << 20) as f64,
        load.as_secs_f64(),
        filter_ms.as_f64().unwrap_or(f64::NAN),
        sort_ms.as_f64().unwrap_or(f64::NAN),
        open_ms.as_f64().unwrap_or(f64::NAN),
    );
    let errors = browser.errors();
    assert!(errors.is_empty(), "console errors: {errors:?}");
}
