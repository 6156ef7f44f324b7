//! `paprl bench experiment`: one experiment run's episodes/s in one process, over processes,
//! and over processes with the agents pinned to CPUs, with the ratios and whether the three
//! gave the same results.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_env::scene::SceneSpec;

use crate::distributed::{Placement, run_distributed};
use crate::error::LabError;
use crate::experiment::{RunInputs, run_in_process};
use crate::preset::Preset;

#[derive(Args, Debug)]
pub struct ExperimentBench {
    /// The preset whose scene, schedule and configuration are run.
    #[arg(long, default_value = "fig3-two-rotating")]
    pub preset: String,
    /// Method of every object.
    #[arg(long, default_value = "pap-online")]
    pub method: crate::preset::ExpMethod,
    /// Episodes per transport (the preset's schedule is cut to them).
    #[arg(long, default_value_t = 1000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub async fn transports(b: &ExperimentBench, out: &mut impl Write) -> Result<(), LabError> {
    let mut preset = Preset::builtin(&b.preset)?;
    preset.episodes = b.episodes;
    preset.schedule.retain(|c| c.after < b.episodes);
    let scene = SceneSpec::load(&preset.scene)?;
    let pretrained = std::collections::BTreeMap::new();
    let inputs = RunInputs { preset: &preset, scene: &scene, method: b.method, seed: b.seed, pretrained: &pretrained };
    // Each mode's whole run, and when its first and last episodes came in: the time to the first
    // includes starting the processes (distributed) or building the agents (in-process), and the
    // time after the last stopping them; a longer run spreads both over more episodes.
    let (mut first, mut last) = (None, None);
    let t0 = Instant::now();
    let local = run_in_process(&inputs, |_| {
        first.get_or_insert_with(Instant::now);
        last = Some(Instant::now());
    })
    .await?;
    let local_t = Timing::of(t0, first, last, local.len());
    let exe = std::env::current_exe().map_err(LabError::io("locating this executable"))?;
    let distributed = async |placement: Placement| -> Result<(Vec<_>, Timing), LabError> {
        let dir = tempfile::tempdir().map_err(LabError::io("creating a temporary directory"))?;
        let (mut first, mut last) = (None, None);
        let t = Instant::now();
        let results = run_distributed(&inputs, &exe, dir.path(), placement, |_| {
            first.get_or_insert_with(Instant::now);
            last = Some(Instant::now());
        })
        .await?;
        let timing = Timing::of(t, first, last, results.len());
        Ok((results, timing))
    };
    let (remote, remote_t) = distributed(Placement::Scheduler).await?;
    let (pinned, pinned_t) = distributed(Placement::PinAgents).await?;
    let same = local == remote && local == pinned;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    writeln!(
        out,
        "{} ({} objects at most), {}, {} episodes, seed {}, {cores} cores",
        preset.name,
        scene.slots.len(),
        b.method,
        b.episodes,
        b.seed
    )?;
    writeln!(
        out,
        "{:<20} {:>8} {:>12} {:>18} {:>22} {:>13}",
        "transport", "seconds", "episodes/s", "to first episode s", "episodes/s first-last", "after last s"
    )?;
    for (name, t) in [("in-process", &local_t), ("distributed", &remote_t), ("distributed, pinned", &pinned_t)] {
        writeln!(
            out,
            "{name:<20} {:>8.1} {:>12.0} {:>18.2} {:>22.0} {:>13.2}",
            t.seconds,
            t.rate(),
            t.to_first,
            t.steady_rate(),
            t.after_last()
        )?;
    }
    writeln!(
        out,
        "distributed / in-process: {:.2}, first to last episode {:.2}; pinned agents (--pin-agents): {:.2}, {:.2}  \
         (results identical: {same})",
        remote_t.rate() / local_t.rate(),
        remote_t.steady_rate() / local_t.steady_rate(),
        pinned_t.rate() / local_t.rate(),
        pinned_t.steady_rate() / local_t.steady_rate()
    )?;
    Ok(())
}

/// One transport's run in [`transports`].
struct Timing {
    seconds: f64,
    to_first: f64,
    /// From the first episode's result to the last's.
    between: f64,
    episodes: usize,
}

impl Timing {
    fn of(start: Instant, first: Option<Instant>, last: Option<Instant>, episodes: usize) -> Timing {
        let seconds = start.elapsed().as_secs_f64();
        let to_first = first.map_or(seconds, |f| (f - start).as_secs_f64());
        let between = match (first, last) {
            (Some(f), Some(l)) => (l - f).as_secs_f64(),
            _ => 0.0,
        };
        Timing { seconds, to_first, between, episodes }
    }

    fn rate(&self) -> f64 {
        self.episodes as f64 / self.seconds
    }

    /// From the last episode's result to the end of the run (stopping the processes).
    fn after_last(&self) -> f64 {
        (self.seconds - self.to_first - self.between).max(0.0)
    }

    /// Episodes/s between the first episode's result and the last's (start-up and shutdown
    /// left out).
    fn steady_rate(&self) -> f64 {
        self.episodes.saturating_sub(1) as f64 / self.between
    }
}
