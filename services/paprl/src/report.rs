//! Summaries people read: the end-of-run table (episodes, basket rate, mean reward, per-block
//! learning curve in numbers, per-object counters) and CSV rows of episode results.

use std::fmt::Write as _;

use paprl_proto::v1::EpisodeResult;

/// Accumulates episode results for the summary.
#[derive(Default)]
pub struct Summary {
    pub results: Vec<EpisodeResult>,
}

impl Summary {
    pub fn push(&mut self, r: EpisodeResult) {
        self.results.push(r);
    }

    pub fn basket_rate(&self) -> f64 {
        self.results.iter().filter(|r| r.in_basket).count() as f64 / self.results.len().max(1) as f64
    }

    pub fn mean_reward(&self) -> f64 {
        self.results.iter().map(|r| r.reward).sum::<f64>() / self.results.len().max(1) as f64
    }

    /// The table printed at the end of `demo` and `run`.
    pub fn table(&self, block: usize) -> String {
        let mut s = String::new();
        let n = self.results.len();
        let _ = writeln!(s, "episodes     {n}");
        let _ = writeln!(s, "basket rate  {:.1} %", 100.0 * self.basket_rate());
        let _ = writeln!(s, "mean reward  {:.3}", self.mean_reward());
        if n > block {
            let _ = writeln!(s, "\n{:>12}  {:>11}  {:>11}", "episodes", "mean reward", "basket rate");
            for chunk in self.results.chunks(block) {
                let first = chunk[0].episode;
                let last = chunk[chunk.len() - 1].episode;
                let mean = chunk.iter().map(|r| r.reward).sum::<f64>() / chunk.len() as f64;
                let rate = chunk.iter().filter(|r| r.in_basket).count() as f64 / chunk.len() as f64;
                let _ = writeln!(s, "{:>12}  {:>11.3}  {:>10.1} %", format!("{first}-{last}"), mean, 100.0 * rate);
            }
        }
        let mut per_object: std::collections::BTreeMap<u64, (String, u64, u64, u64)> = Default::default();
        for r in &self.results {
            for o in &r.objects {
                let e = per_object.entry(o.object_id).or_insert((o.class_name.clone(), 0, 0, 0));
                e.1 += u64::from(o.triggered);
                e.2 += u64::from(o.acted);
                e.3 += u64::from(o.failed);
            }
        }
        if !per_object.is_empty() {
            let _ =
                writeln!(s, "\n{:>6}  {:<14} {:>9} {:>7} {:>8}", "object", "class", "triggered", "acted", "failures");
            for (id, (class, t, a, f)) in per_object {
                let _ = writeln!(s, "{id:>6}  {class:<14} {t:>9} {a:>7} {f:>8}");
            }
        }
        s
    }
}

/// The CSV header matching [`csv_row`].
pub const CSV_HEADER: &str = "episode,seed,reward,in_basket,outcome,steps,min_distance,acted,failed";

pub fn csv_row(r: &EpisodeResult) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{}",
        r.episode,
        r.seed,
        r.reward,
        r.in_basket,
        r.outcome,
        r.steps,
        r.min_distance,
        r.objects.iter().filter(|o| o.acted).count(),
        r.objects.iter().filter(|o| o.failed).count()
    )
}
