//! A probe's report as Markdown: the sensitivity table over seeds, a fit table per object, and
//! the nearest-neighbour policy's table (what `paprl probe` writes for `docs/`).

use std::fmt::Write as _;

use super::{NeighbourData, ProbeReport};

/// The report as Markdown: a sensitivity table over seeds and a fit table per object.
pub fn markdown(r: &ProbeReport) -> String {
    let mut s = String::new();
    let objs: Vec<String> = r.objects.iter().map(|(slot, c)| format!("slot {slot} {c}")).collect();
    let _ = writeln!(
        s,
        "#### `{}` — scene `{}` ({}), episodes {}..{} of seeds {:?}\n",
        r.preset,
        r.scene,
        objs.join(", "),
        r.window.0,
        r.window.1,
        r.seeds
    );
    if let Some((_, first)) = r.sensitivity.first() {
        let _ = writeln!(
            s,
            "| seed | oracle basket | oracle mean | kept under ±{:.0} % action noise | robust oracle mean | kept under ±{} mm, ±{} mm/s start shift | shifted mean |",
            first.action_noise * 100.0,
            first.start_shift * 1e3,
            first.start_shift * 1e3
        );
        let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- | --- |");
    }
    let kept = |v: Option<f64>| v.map_or("— (no successes)".into(), |v| format!("{v:.3}"));
    for (seed, x) in &r.sensitivity {
        let _ = writeln!(
            s,
            "| {seed} | {:.3} | {:.3} | {} | {:.3} | {} | {:.3} |",
            x.oracle_basket,
            x.oracle_mean,
            kept(x.kept_under_action_noise),
            x.robust_oracle_mean,
            kept(x.kept_under_start_shift),
            x.start_shifted_mean
        );
    }
    if !r.fits.is_empty() {
        let _ = writeln!(
            s,
            "\nHeld-out error per output (MSE / variance of the target: 0 exact, 1 no better than its mean), {} random-action episodes of tuning seed {}:\n",
            r.fit_episodes,
            crate::experiment::TUNING_SEEDS[0]
        );
        let _ = writeln!(s, "| object | model | rows (train / held out) | per output |");
        let _ = writeln!(s, "| --- | --- | --- | --- |");
    }
    for f in &r.fits {
        let per: Vec<String> = f.per_output.iter().map(|(n, v)| format!("{n} {v:.2}")).collect();
        let _ = writeln!(
            s,
            "| {} {} | {} | {} / {} | {} |",
            f.object,
            f.class,
            f.model,
            f.train_rows,
            f.held_out_rows,
            per.join(", ")
        );
    }
    if let Some((_, first)) = r.robust.first() {
        let d0 = first.first().cloned().unwrap_or_default();
        let _ = writeln!(
            s,
            "\nThe δ-robust oracle: per episode, the best of {} candidate actions by mean reward over {} starts with x, y, vx, vy each moved uniformly within ±δ (m, m/s), scored on {} fresh such starts; the first {} episodes of the window, means over the {} seeds:\n",
            d0.candidates,
            d0.starts,
            d0.starts,
            d0.episodes,
            r.robust.len()
        );
        let _ = writeln!(
            s,
            "| δ | δ-robust oracle mean | basket | clairvoyant's actions on the box | basket | clairvoyant oracle (exact start) | random |"
        );
        let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- | --- |");
        let seeds = r.robust.len().max(1) as f64;
        for (i, d) in first.iter().enumerate() {
            let mean = |f: &dyn Fn(&super::DeltaRobust) -> f64| {
                r.robust.iter().filter_map(|(_, v)| v.get(i)).map(f).sum::<f64>() / seeds
            };
            let _ = writeln!(
                s,
                "| {} mm | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                d.delta * 1e3,
                mean(&|x| x.robust_mean),
                mean(&|x| x.robust_basket),
                mean(&|x| x.clairvoyant_on_box_mean),
                mean(&|x| x.clairvoyant_on_box_basket),
                mean(&|x| x.oracle_mean),
                mean(&|x| x.random_mean)
            );
        }
    }
    if let Some(n) = &r.neighbours {
        let _ = match n.data {
            NeighbourData::EveryAction => writeln!(
                s,
                "\nNearest-neighbour policy of the state: each of {} grid actions simulated on {} episodes of seed {} ({} reached the object); each episode above takes the action with the best mean over its k nearest training states ({}, standardised):\n",
                n.actions,
                n.train_episodes,
                n.train_seed,
                n.train_states,
                n.features.join(", ")
            ),
            NeighbourData::OneAction => writeln!(
                s,
                "\nNearest-neighbour policy of the state from one random action per episode (as much as a run observes): {} episodes of seed {} ({} reached the object); each episode above takes the one of {} grid actions whose k nearest training pairs ({} and the action, standardised) have the best mean reward:\n",
                n.train_episodes,
                n.train_seed,
                n.train_states,
                n.actions,
                n.features.join(", ")
            ),
        };
        let _ = writeln!(s, "| k | mean reward | basket |");
        let _ = writeln!(s, "| --- | --- | --- |");
        for row in &n.rows {
            let all = row.k == n.train_states && n.data == NeighbourData::EveryAction;
            let k = if all { format!("{} (all: the best constant)", row.k) } else { row.k.to_string() };
            let _ = writeln!(s, "| {k} | {:.3} | {:.3} |", row.mean, row.basket);
        }
    }
    s
}
