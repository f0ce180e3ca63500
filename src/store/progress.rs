//! Progress bars on stderr. indicatif draws nothing when stderr is not a terminal, so logs and
//! test output stay clean.

use indicatif::{ProgressBar, ProgressStyle};

/// A byte-count bar for copying, extracting, downloading or hashing `total` bytes.
pub fn bytes(enabled: bool, total: u64, message: impl Into<String>) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:32!} [{elapsed_precise}] [{wide_bar}] {bytes}/{total_bytes} {bytes_per_sec} ({eta})",
        )
        .expect("progress template is valid")
        .progress_chars("=> "),
    );
    bar.set_message(message.into());
    bar
}

/// A spinner for work of unknown length (a pip run).
pub fn spinner(enabled: bool, message: impl Into<String>) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{elapsed_precise}]")
            .expect("spinner template is valid"),
    );
    bar.set_message(message.into());
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}

/// Feeds hf-hub's download callbacks into one of our bars.
pub struct HubProgress {
    pub bar: ProgressBar,
}

impl hf_hub::api::Progress for HubProgress {
    fn init(&mut self, size: usize, _filename: &str) {
        self.bar.set_length(size as u64);
        self.bar.set_position(0);
    }

    fn update(&mut self, size: usize) {
        self.bar.inc(size as u64);
    }

    fn finish(&mut self) {
        self.bar.finish_and_clear();
    }
}
