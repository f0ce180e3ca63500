//! HTML reports: one self-contained file (no server, no network: styles, script and data
//! inline) that shows an evaluation run or a single transfer.
//!
//! - [`view`]: what one transfer view shows (P → P_cp → P_t, S beside S_t with
//!   substitutions, both scene graphs with marks, the primitive plan with the executor's
//!   trace), decided in Rust and serialised as JSON.
//! - [`page`]: the page template, the inlined assets (`assets/`), the summary tables and the
//!   success-vs-inclusion figure as inline SVG.
//! - [`run`]: an evaluation run directory (`results.jsonl`, `summary.json`) made into a page.
//!
//! The script (`assets/report.js`) draws the list and the transfer views from the JSON and
//! replays the executor's recorded changes for the stepper; it computes no verdict itself.

pub mod page;
pub mod run;
pub mod view;

pub use page::Page;
pub use run::run_html;
pub use view::TransferView;

use crate::transfer::result::TransferResult;
use crate::transfer::task::TransferTask;
use std::path::{Path, PathBuf};

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: cannot read: {cause}", path.display())]
    Read { path: PathBuf, cause: String },
    #[error("{}: line {line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("{}: cannot write the report: {cause}", path.display())]
    Write { path: PathBuf, cause: String },
    #[error("cannot render the report: {0}")]
    Render(String),
}

/// The page of one task's transfers (`retask transfer --html FILE`): the transfer view alone
/// for one variant, a list of the variants in front of their views for several.
pub fn transfer_html(
    task: &TransferTask,
    results: &[TransferResult],
) -> Result<String, ReportError> {
    let mut views: Vec<TransferView> = results
        .iter()
        .map(|r| TransferView::of_result(task, r))
        .collect();
    if views.len() == 1 {
        return Page::single(views.remove(0)).render();
    }
    let name = task.id.as_deref().unwrap_or("task");
    let page = Page {
        title: format!("{name} · retask transfer"),
        subtitle: results
            .first()
            .map(|r| vec![format!("model {}", r.model)])
            .unwrap_or_default(),
        rows: views
            .iter()
            .map(|v| page::ListRow {
                pair: name.to_owned(),
                variant: v.variant.clone(),
                inclusion: None,
                range: None,
                success: None,
                failed: Vec::new(),
                errors: v.plan.failure_kinds(),
                source_steps: task.source_sequence.len(),
                target_steps: v.steps.iter().filter(|s| s.target_text.is_some()).count(),
            })
            .collect(),
        variants: views.iter().map(|v| v.variant.clone()).collect(),
        error_kinds: {
            let mut kinds: Vec<String> =
                views.iter().flat_map(|v| v.plan.failure_kinds()).collect();
            kinds.sort();
            kinds.dedup();
            kinds
        },
        transfers: views,
        ..Page::default()
    };
    page.render()
}

/// Writes `html` to `path` through a temporary file and a rename, so that a reader never sees
/// half a report.
pub fn write_html(path: &Path, html: &str) -> Result<(), ReportError> {
    let fail = |e: std::io::Error| ReportError::Write {
        path: path.to_path_buf(),
        cause: e.to_string(),
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(fail)?;
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "report.html".into());
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, html).map_err(fail)?;
    std::fs::rename(&tmp, path).map_err(fail)
}
