//! Progress for long work: an indicatif bar on a terminal; when stderr is not one (a log file,
//! a pipe, CI), a plain line every [`PLAIN_EVERY`] and one at the end, so a long run that is
//! piped still says how far it is and how long it has left.

use std::io::IsTerminal;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often a plain progress line is written when stderr is not a terminal.
pub const PLAIN_EVERY: Duration = Duration::from_secs(15);

/// How long units must have been coming in before a plain line measures its rate from the first
/// of them and gives an ETA: one from the first unit alone would be a guess (after one episode it
/// once said 20,562 min).
const ETA_AFTER: Duration = Duration::from_secs(5);

/// A bar of `len` `unit`s with rate and ETA, or plain lines when stderr is not a terminal.
pub fn bar(len: u64, unit: &str) -> Progress {
    if !std::io::stderr().is_terminal() {
        return Progress::Plain(Arc::new(Mutex::new(Plain::new(len, unit))));
    }
    let bar = indicatif::ProgressBar::new(len);
    let template = format!("{{bar:40}} {{pos}}/{{len}} {unit}  {{per_sec}}  eta {{eta}}  {{msg}}");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&template).unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    Progress::Bar(bar)
}

/// One progress display, cheap to clone into the worker that advances it.
#[derive(Clone)]
pub enum Progress {
    Bar(indicatif::ProgressBar),
    Plain(Arc<Mutex<Plain>>),
}

/// The state of plain-line progress.
pub struct Plain {
    len: u64,
    pos: u64,
    unit: String,
    message: String,
    started: Instant,
    last_line: Instant,
    /// When the first units were counted, and the count after them: the rate is measured from
    /// there, so that the set-up before them (pre-training, building the agents) does not make
    /// the work look slower than it is.
    first: Option<(Instant, u64)>,
}

impl Plain {
    fn new(len: u64, unit: &str) -> Plain {
        let now = Instant::now();
        Plain { len, pos: 0, unit: unit.into(), message: String::new(), started: now, last_line: now, first: None }
    }

    /// `[message: ]pos/len unit (p %), rate unit/s, elapsed[, eta]` (the CLI's own lines are
    /// checked by `tests/integration/experiments.rs`, which runs it piped).
    fn line(&self) -> String {
        let secs = self.started.elapsed().as_secs_f64();
        // Since the first units once they have come in for a while; until then, since the start.
        let measured = self.first.filter(|(at, n)| at.elapsed() >= ETA_AFTER && self.pos > *n);
        let rate = match measured {
            Some((at, n)) => (self.pos - n) as f64 / at.elapsed().as_secs_f64(),
            None if secs > 0.0 => self.pos as f64 / secs,
            None => 0.0,
        };
        let share = if self.len > 0 { 100.0 * self.pos as f64 / self.len as f64 } else { 100.0 };
        let eta = if measured.is_some() && self.pos < self.len {
            format!(", eta {}", human((self.len - self.pos) as f64 / rate))
        } else {
            String::new()
        };
        let label = if self.message.is_empty() { String::new() } else { format!("{}: ", self.message) };
        format!(
            "{label}{}/{} {} ({share:.0} %), {rate:.0} {}/s, {} elapsed{eta}",
            self.pos,
            self.len,
            self.unit,
            self.unit,
            human(secs)
        )
    }
}

fn human(secs: f64) -> String {
    let s = secs.round() as u64;
    if s < 120 { format!("{s} s") } else { format!("{} min {} s", s / 60, s % 60) }
}

impl Progress {
    fn plain(p: &Mutex<Plain>) -> std::sync::MutexGuard<'_, Plain> {
        // A panicked worker leaves the counters usable: progress is only a display.
        p.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn inc(&self, n: u64) {
        match self {
            Progress::Bar(b) => b.inc(n),
            Progress::Plain(p) => {
                let mut p = Self::plain(p);
                let before = p.pos;
                p.pos = (p.pos + n).min(p.len);
                if p.first.is_none() {
                    p.first = Some((Instant::now(), p.pos));
                }
                // A line every PLAIN_EVERY, and one when the count first reaches the end.
                if p.last_line.elapsed() >= PLAIN_EVERY || (before < p.len && p.pos == p.len) {
                    p.last_line = Instant::now();
                    eprintln!("{}", p.line());
                }
            }
        }
    }

    pub fn set_message(&self, message: String) {
        match self {
            Progress::Bar(b) => b.set_message(message),
            Progress::Plain(p) => Self::plain(p).message = message,
        }
    }

    /// Announces a stage of the work that the count does not measure (the references after
    /// the runs): the bar shows it as its message; plain output writes it as a line of its own.
    pub fn stage(&self, text: String) {
        match self {
            Progress::Bar(b) => b.set_message(text),
            Progress::Plain(_) => eprintln!("{text}"),
        }
    }

    /// Ends the display (the plain form has already written its last line at 100 %).
    pub fn finish_and_clear(&self) {
        if let Progress::Bar(b) = self {
            b.finish_and_clear();
        }
    }

    pub fn abandon_with_message(&self, message: &'static str) {
        match self {
            Progress::Bar(b) => b.abandon_with_message(message),
            Progress::Plain(p) => {
                let p = Self::plain(p);
                eprintln!("{} — {message}", p.line());
            }
        }
    }
}
