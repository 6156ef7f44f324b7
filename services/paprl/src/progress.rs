//! Progress for long work: an indicatif bar on a terminal, nothing when stderr is not one (logs
//! and CI stay clean; the summary tables say what happened).

use std::io::IsTerminal;

/// A bar of `len` `unit`s with rate and ETA, hidden when stderr is not a terminal.
pub fn bar(len: u64, unit: &str) -> indicatif::ProgressBar {
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    let template = format!("{{bar:40}} {{pos}}/{{len}} {unit}  {{per_sec}}  eta {{eta}}  {{msg}}");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&template).unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}
