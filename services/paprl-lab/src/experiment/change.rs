//! What each membership change of a scheduled preset does to its world, measured from the
//! change: the mean reward over the first episodes after it (a newcomer's head start, or its
//! cost), the level change (the episodes after against those before), the rate of improvement
//! (the least-squares slope of the episodes after against that of those before), and episodes to
//! 80 % of the oracle counted from the change — per seed, and per pair of methods as paired
//! differences on the same world seeds. The final window cannot see a head start that the other
//! method makes up later; these figures can.

use serde::Serialize;

use super::phase::{PhaseSummary, SeedCurves};
use super::summary::{SMOOTHING, stats_seed};
use crate::preset::{Change, ExpMethod, Preset};
use crate::stats::{self, Estimate};

/// Episodes after a change over which the mean reward is taken (each clipped to the episodes
/// before the next change).
pub const AFTER: [u64; 3] = [250, 500, 1000];
/// Episodes on either side of a change for its level change and its rate of improvement.
pub const RATE_WINDOW: u64 = 300;

/// Slopes are given in reward per this many episodes.
pub const SLOPE_PER: f64 = 1000.0;

/// One method's mean reward over a stretch of episodes, per seed and over seeds.
#[derive(Clone, Debug, Serialize)]
pub struct Stretch {
    /// The episodes averaged: `[start, end)`.
    pub episodes: (u64, u64),
    pub per_seed: Vec<f64>,
    pub mean: Estimate,
}

/// One method around one change.
#[derive(Clone, Debug, Serialize)]
pub struct ChangeMethod {
    pub method: ExpMethod,
    /// The first [`AFTER`] episodes after the change, in that order.
    pub after: Vec<Stretch>,
    /// Per seed, the mean over the [`RATE_WINDOW`] episodes after the change minus the mean
    /// over the [`RATE_WINDOW`] before it (absent for a change at episode 0).
    pub improvement: Option<Stretch>,
    /// Per seed, the least-squares slope of the reward over the [`RATE_WINDOW`] episodes after
    /// the change minus that over the [`RATE_WINDOW`] before, in reward per [`SLOPE_PER`]
    /// episodes: the rate of improvement itself, which the level change above cannot tell from
    /// a drop at the change (absent for a change at episode 0).
    pub slope_change: Option<Stretch>,
    /// Episodes from the change until the moving average of the episodes since the change
    /// reaches 80 % of the oracle of the phase the change starts (that phase's seed's oracle);
    /// seeds that never reach it before the next change count the whole phase.
    pub episodes_to_80pct_oracle: Option<Estimate>,
    pub seeds_reaching_80pct: usize,
    /// After a change that leaves an earlier membership behind again (objects left): whether
    /// and when the world gets back to the level it had then.
    pub recovery: Option<Recovery>,
}

/// A world returned to a membership it had before: the level it had then (the mean over the
/// final window of that earlier phase, per seed) and the episodes from the change until the
/// moving average gets back to it (seeds that never do count the whole phase).
#[derive(Clone, Debug, Serialize)]
pub struct Recovery {
    /// The earlier phase with the same objects: `[start, end)`.
    pub earlier_phase: (u64, u64),
    pub level_per_seed: Vec<f64>,
    pub episodes: Estimate,
    pub seeds_recovering: usize,
    /// Per seed, the final window of this phase minus the earlier level.
    pub final_minus_level: Stretch,
}

/// Two methods compared around one change, on the same world seeds.
#[derive(Clone, Debug, Serialize)]
pub struct ChangeComparison {
    pub better: ExpMethod,
    pub worse: ExpMethod,
    /// What is compared: `"first 250"`, `"first 500"`, `"first 1000"`, `"improvement"` (the
    /// level change) or `"slope change"`.
    pub what: String,
    /// Mean of `better − worse` per seed, with its paired-bootstrap interval.
    pub paired_difference: Estimate,
    /// The share of seeds on which `better` scored more (ties count half).
    pub seeds_ahead: f64,
}

/// Everything measured around one change.
#[derive(Clone, Debug, Serialize)]
pub struct ChangeSummary {
    /// The change comes after this many episodes.
    pub after: u64,
    pub joined: Vec<usize>,
    pub left: Vec<usize>,
    /// Where the next change (or the run's end) comes: every stretch ends by then.
    pub until: u64,
    pub methods: Vec<ChangeMethod>,
    pub comparisons: Vec<ChangeComparison>,
}

/// The share of pairs `(x[i], y[i])` with `x[i] > y[i]`, ties counted half.
fn share_ahead(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    if n == 0 {
        return f64::NAN;
    }
    let wins: f64 = x
        .iter()
        .zip(y)
        .map(|(a, b)| {
            if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            }
        })
        .sum();
    wins / n as f64
}

/// The least-squares slope of `c[from..to]` (clipped to the curve) against the episode, in
/// reward per [`SLOPE_PER`] episodes; 0 for fewer than two episodes.
fn slope_of(c: &[f64], from: u64, to: u64) -> f64 {
    let (a, b) = ((from as usize).min(c.len()), (to as usize).min(c.len()));
    let y = &c[a..b];
    let n = y.len() as f64;
    if y.len() < 2 {
        return 0.0;
    }
    let (tm, ym) = ((n - 1.0) / 2.0, stats::mean(y));
    let (mut sty, mut stt) = (0.0, 0.0);
    for (t, v) in y.iter().enumerate() {
        let dt = t as f64 - tm;
        sty += dt * (v - ym);
        stt += dt * dt;
    }
    SLOPE_PER * sty / stt
}

/// Mean of `c[from..to]`, clipped to the curve.
fn mean_of(c: &[f64], from: u64, to: u64) -> f64 {
    let (a, b) = ((from as usize).min(c.len()), (to as usize).min(c.len()));
    stats::mean(&c[a..b])
}

/// After a change with objects leaving: the latest earlier phase with the membership the world
/// has now, its final-window level per seed, and when the world gets back to it.
fn recovery(c: &Change, until: u64, phases: &[PhaseSummary], per_seed: &SeedCurves, rng: u64) -> Option<Recovery> {
    if c.leave.is_empty() {
        return None;
    }
    let now = phases.iter().find(|p| p.phase.start == c.after)?;
    let earlier = phases.iter().rev().find(|p| p.phase.end <= c.after && p.phase.slots == now.phase.slots)?;
    let level: Vec<f64> = per_seed.iter().map(|(_, x)| mean_of(x, earlier.window.0, earlier.window.1)).collect();
    let (mut times, mut back) = (Vec::new(), 0);
    for ((_, x), l) in per_seed.iter().zip(&level) {
        let since = &x[(c.after as usize).min(x.len())..(until as usize).min(x.len())];
        let (t, got_there) = stats::episodes_to_reach_censored(since, SMOOTHING, *l);
        times.push(t);
        back += usize::from(got_there);
    }
    let finals: Vec<f64> =
        per_seed.iter().zip(&level).map(|((_, x), l)| mean_of(x, now.window.0, now.window.1) - l).collect();
    Some(Recovery {
        earlier_phase: (earlier.phase.start, earlier.phase.end),
        episodes: stats::bootstrap(&times, stats::mean, rng),
        seeds_recovering: back,
        final_minus_level: Stretch {
            episodes: now.window,
            mean: stats::bootstrap(&finals, stats::mean, rng),
            per_seed: finals,
        },
        level_per_seed: level,
    })
}

/// The summaries of every change of `preset` (none without a schedule), from each method's
/// per-seed curves (seeds in the preset's order) and the per-phase summaries, whose per-seed
/// oracles set each change's threshold.
pub fn change_summaries(
    preset: &Preset,
    curves: &[(ExpMethod, SeedCurves)],
    phases: &[PhaseSummary],
) -> Vec<ChangeSummary> {
    let mut out = Vec::new();
    // With a source world, the initial objects joining at episode 0 are a change too: the one
    // whose inheritance is measured.
    let start = preset.inherit_from.as_ref().map(|_| Change {
        after: 0,
        join: phases.first().map(|p| p.phase.slots.clone()).unwrap_or_default(),
        leave: Vec::new(),
    });
    for c in start.iter().chain(&preset.schedule) {
        let until = preset.schedule.iter().map(|d| d.after).filter(|&a| a > c.after).min().unwrap_or(preset.episodes);
        let phase = phases.iter().find(|p| p.phase.start == c.after);
        let mut methods = Vec::new();
        for (m, per_seed) in curves {
            let rng = stats_seed(*m);
            let after = AFTER
                .iter()
                .map(|&w| {
                    let episodes = (c.after, (c.after + w).min(until));
                    let v: Vec<f64> = per_seed.iter().map(|(_, x)| mean_of(x, episodes.0, episodes.1)).collect();
                    Stretch { episodes, mean: stats::bootstrap(&v, stats::mean, rng), per_seed: v }
                })
                .collect();
            // `f` over the RATE_WINDOW episodes after the change minus over those before, per seed.
            let after_minus_before = |f: fn(&[f64], u64, u64) -> f64| {
                (c.after > 0).then(|| {
                    let before = c.after.saturating_sub(RATE_WINDOW);
                    let next = (c.after + RATE_WINDOW).min(until);
                    let v: Vec<f64> =
                        per_seed.iter().map(|(_, x)| f(x, c.after, next) - f(x, before, c.after)).collect();
                    Stretch { episodes: (before, next), mean: stats::bootstrap(&v, stats::mean, rng), per_seed: v }
                })
            };
            let improvement = after_minus_before(mean_of);
            let slope_change = after_minus_before(slope_of);
            let (mut times, mut reached) = (Vec::new(), 0);
            if let Some(p) = phase.filter(|p| p.oracle_per_seed.len() == per_seed.len()) {
                for ((_, x), oracle) in per_seed.iter().zip(&p.oracle_per_seed) {
                    let since = &x[(c.after as usize).min(x.len())..(until as usize).min(x.len())];
                    let (t, got_there) = stats::episodes_to_reach_censored(since, SMOOTHING, 0.8 * oracle);
                    times.push(t);
                    reached += usize::from(got_there);
                }
            }
            let recovery = recovery(c, until, phases, per_seed, rng);
            methods.push(ChangeMethod {
                method: *m,
                after,
                improvement,
                slope_change,
                episodes_to_80pct_oracle: (!times.is_empty()).then(|| stats::bootstrap(&times, stats::mean, rng)),
                seeds_reaching_80pct: reached,
                recovery,
            });
        }
        let mut comparisons = Vec::new();
        for (i, a) in methods.iter().enumerate() {
            for b in &methods[i + 1..] {
                let mut pairs: Vec<(String, &Stretch, &Stretch)> = a
                    .after
                    .iter()
                    .zip(&b.after)
                    .map(|(x, y)| (format!("first {}", x.episodes.1 - x.episodes.0), x, y))
                    .collect();
                if let (Some(x), Some(y)) = (&a.improvement, &b.improvement) {
                    pairs.push(("improvement".into(), x, y));
                }
                if let (Some(x), Some(y)) = (&a.slope_change, &b.slope_change) {
                    pairs.push(("slope change".into(), x, y));
                }
                for (what, x, y) in pairs {
                    comparisons.push(ChangeComparison {
                        better: a.method,
                        worse: b.method,
                        what,
                        paired_difference: stats::paired_difference(&x.per_seed, &y.per_seed, 7),
                        seeds_ahead: share_ahead(&x.per_seed, &y.per_seed),
                    });
                }
            }
        }
        out.push(ChangeSummary {
            after: c.after,
            joined: c.join.clone(),
            left: c.leave.clone(),
            until,
            methods,
            comparisons,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::phase::Phase;

    /// A change's figures are those of the episodes after it: a method that starts a join at
    /// the level another reaches only later is ahead over the first episodes, level by the end,
    /// and the paired difference says so on every seed.
    #[test]
    fn a_head_start_shows_after_the_change_and_not_in_the_final_window() {
        let mut preset = Preset::builtin("transfer").unwrap();
        preset.episodes = 3000;
        let seeds = preset.seed_list();
        // Both methods at 0.5 before the join at 1000; after it the first climbs to 0.9 at once,
        // the second over 600 episodes; each seed shifted by its own offset.
        let curve = |ramp: f64, off: f64| -> Vec<f64> {
            (0..3000u64)
                .map(|e| if e < 1000 { 0.5 + off } else { 0.5 + off + 0.4 * ((e - 1000) as f64 / ramp).min(1.0) })
                .collect()
        };
        let per = |ramp: f64| -> SeedCurves { seeds.iter().map(|&s| (s, curve(ramp, 0.001 * s as f64))).collect() };
        let curves = vec![(ExpMethod::PapOnline, per(1.0)), (ExpMethod::PapFresh, per(600.0))];
        let phases = vec![PhaseSummary {
            phase: Phase { start: 1000, end: 3000, slots: vec![0, 1] },
            window: (2500, 3000),
            oracle_mean: Some(1.0),
            oracle_per_seed: vec![1.0; seeds.len()],
            random_mean: Some(0.1),
            methods: Vec::new(),
            orderings: Vec::new(),
        }];
        let ch = change_summaries(&preset, &curves, &phases);
        assert_eq!(ch.len(), 1);
        let c = &ch[0];
        assert_eq!((c.after, c.until, c.joined.clone()), (1000, 3000, vec![1]));
        assert_eq!(c.methods[0].after[0].episodes, (1000, 1250));
        let first_250 = c.comparisons.iter().find(|x| x.what == "first 250").unwrap();
        assert_eq!(
            (first_250.better, first_250.worse, first_250.seeds_ahead),
            (ExpMethod::PapOnline, ExpMethod::PapFresh, 1.0)
        );
        assert!(first_250.paired_difference.lo > 0.2, "{first_250:?}");
        // Over the first 1000 episodes the gap is smaller (the fresh one caught up at 1600).
        let first_1000 = c.comparisons.iter().find(|x| x.what == "first 1000").unwrap();
        assert!(first_1000.paired_difference.value < first_250.paired_difference.value);
        // Improvement: 300 after against 300 before.
        let imp = c.methods[0].improvement.as_ref().unwrap();
        assert!((imp.mean.value - 0.4).abs() < 0.01, "{imp:?}");
        // Episodes to 80 % of the oracle (0.8) from the join: the fast one's window of 100 is
        // the first it can have; the slow one's ramp passes 0.8 at 450 episodes, and its
        // moving average later.
        let fast = c.methods[0].episodes_to_80pct_oracle.unwrap();
        let slow = c.methods[1].episodes_to_80pct_oracle.unwrap();
        assert_eq!(c.methods[0].seeds_reaching_80pct, seeds.len());
        assert!(fast.value <= 100.0 && slow.value > 450.0, "{fast:?} {slow:?}");
    }

    /// A newcomer that costs the world its level at first and then lets it climb: the level
    /// change (300 after − 300 before) is negative, the rate of improvement (the slope after −
    /// the slope before) positive, and each is what a straight line says.
    #[test]
    fn a_drop_then_a_climb_is_a_lower_level_and_a_higher_rate() {
        let mut preset = Preset::builtin("transfer").unwrap();
        preset.episodes = 3000;
        let seeds = preset.seed_list();
        // Flat at 0.6 before the join at 1000; then from 0.2 up by 0.5 per 1000 episodes.
        let curve: Vec<f64> =
            (0..3000u64).map(|e| if e < 1000 { 0.6 } else { 0.2 + 0.5 * (e - 1000) as f64 / 1000.0 }).collect();
        let curves = vec![(ExpMethod::PapOnline, seeds.iter().map(|&s| (s, curve.clone())).collect::<SeedCurves>())];
        let ch = change_summaries(&preset, &curves, &[]);
        let m = &ch[0].methods[0];
        let level = m.improvement.as_ref().unwrap();
        let slope = m.slope_change.as_ref().unwrap();
        // The 300 after average 0.2 + 0.5 · 0.1495: 0.325, against 0.6 before.
        assert!((level.mean.value - (0.2 + 0.5 * 0.1495 - 0.6)).abs() < 1e-9, "{level:?}");
        assert!((slope.mean.value - 0.5).abs() < 1e-9, "{slope:?}");
        assert_eq!(slope.episodes, (700, 1300));
        assert_eq!(slope_of(&curve, 0, 1), 0.0);
    }

    /// After objects leave, the world is measured against the level it had with the same
    /// objects before: when it gets back there, and where its final window ends against it.
    #[test]
    fn after_a_removal_the_world_is_measured_against_its_level_with_the_same_objects() {
        let mut preset = Preset::builtin("transfer").unwrap();
        preset.episodes = 3000;
        preset.schedule.push(Change { after: 2000, join: Vec::new(), leave: vec![1] });
        let seeds = preset.seed_list();
        // 0.5 alone, 0.3 with the second object, then from 0.2 back up to 0.6 over 400 episodes.
        let curve: Vec<f64> = (0..3000u64)
            .map(|e| match e {
                0..1000 => 0.5,
                1000..2000 => 0.3,
                _ => 0.2 + 0.4 * ((e - 2000) as f64 / 400.0).min(1.0),
            })
            .collect();
        let curves = vec![(ExpMethod::PapOnline, seeds.iter().map(|&s| (s, curve.clone())).collect::<SeedCurves>())];
        let phase = |start, end, slots: Vec<usize>| PhaseSummary {
            phase: Phase { start, end, slots },
            window: (end - 500, end),
            oracle_mean: Some(1.0),
            oracle_per_seed: vec![1.0; seeds.len()],
            random_mean: Some(0.1),
            methods: Vec::new(),
            orderings: Vec::new(),
        };
        let phases = vec![phase(0, 1000, vec![0]), phase(1000, 2000, vec![0, 1]), phase(2000, 3000, vec![0])];
        let ch = change_summaries(&preset, &curves, &phases);
        let leave = ch.iter().find(|c| c.after == 2000).unwrap();
        let r = leave.methods[0].recovery.as_ref().expect("a recovery after the removal");
        assert_eq!(r.earlier_phase, (0, 1000));
        assert!(r.level_per_seed.iter().all(|&l| (l - 0.5).abs() < 1e-12), "{r:?}");
        // The ramp passes 0.5 at 300 episodes; its 100-episode moving average somewhat later.
        assert_eq!(r.seeds_recovering, seeds.len());
        assert!(r.episodes.value > 300.0 && r.episodes.value < 400.0, "{r:?}");
        assert!((r.final_minus_level.mean.value - 0.1).abs() < 1e-9, "{r:?}");
        // A join is no removal: nothing to recover.
        assert!(ch.iter().find(|c| c.after == 1000).unwrap().methods[0].recovery.is_none());
    }
}
