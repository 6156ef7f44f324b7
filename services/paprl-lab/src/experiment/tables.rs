//! A preset's results as text: the table `paprl experiment` prints after each preset, its
//! per-phase table, and the Markdown report of several presets (the core of `docs/results.md`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{Ordering, PresetReport};

fn ci(e: &crate::stats::Estimate) -> String {
    format!("{:.3} [{:.3}, {:.3}]", e.value, e.lo, e.hi)
}

/// `P(a > b)` with its interval, and the paired difference where the seeds are shared.
fn comparison(o: &Ordering) -> String {
    let paired = o
        .paired_difference
        .as_ref()
        .map_or(String::new(), |d| format!(", paired {} − {} = {}", o.better, o.worse, signed(d)));
    let sooner = o.paired_episodes_to_80pct.as_ref().map_or(String::new(), |d| {
        format!(
            "; episodes to 80 % of the oracle, paired {} − {} = {:+.0} [{:+.0}, {:+.0}]",
            o.better, o.worse, d.value, d.lo, d.hi
        )
    });
    format!("P({} > {}) = {}{paired}{sooner}", o.better, o.worse, ci(&o.probability_of_improvement))
}

fn signed(e: &crate::stats::Estimate) -> String {
    format!("{:+.3} [{:+.3}, {:+.3}]", e.value, e.lo, e.hi)
}

/// The table printed after a preset.
pub fn table(r: &PresetReport) -> String {
    let mut s = String::new();
    let p = &r.preset;
    let _ = writeln!(
        s,
        "\n{} — {} episodes × {} seeds; final window {} episodes; commit {}",
        p.name, p.episodes, p.seeds, p.last, r.commit
    );
    if !r.references.is_empty() {
        let o = r.reference_mean(|x| x.oracle_mean);
        let rnd = r.reference_mean(|x| x.random_mean);
        let c = r.constant.as_ref().map_or(String::new(), |c| format!(", best constant action {:.3}", c.mean()));
        let _ = writeln!(s, "references on the same episodes: oracle {o:.3}, random actions {rnd:.3}{c}");
    }
    let _ = writeln!(
        s,
        "{:<12} {:>24} {:>24} {:>24} {:>26}",
        "method", "mean reward [95% CI]", "IQM [95% CI]", "normalised [95% CI]", "episodes to 80% oracle"
    );
    for m in &r.methods {
        let norm = m.normalised.as_ref().map_or("—".into(), ci);
        let t = m.episodes_to_80pct_oracle.as_ref().map_or("—".into(), |e| {
            format!("{:.0} [{:.0}, {:.0}] ({}/{})", e.value, e.lo, e.hi, m.seeds_reaching_80pct, m.seeds.len())
        });
        let _ =
            writeln!(s, "{:<12} {:>24} {:>24} {:>24} {:>26}", m.method, ci(&m.final_mean), ci(&m.final_iqm), norm, t);
    }
    for o in &r.orderings {
        let _ = writeln!(s, "{}", comparison(o));
    }
    s.push_str(&phase_table(r));
    s.push_str(&change_table(r));
    let _ = writeln!(
        s,
        "time: runs {:.0} s ({} episodes, {:.0} episodes/s on {} jobs); references {:.0} s; pre-training {:.0} s",
        r.run_seconds,
        r.episodes_run,
        r.episodes_per_second(),
        r.jobs,
        r.reference_seconds,
        r.pretrain_seconds
    );
    s
}

/// Per-phase statistics of a preset with a schedule, as a Markdown table (empty without one).
pub fn phase_table(r: &PresetReport) -> String {
    let mut s = String::new();
    let Some(first) = r.phases.first() else { return s };
    let names: Vec<String> = first.methods.iter().map(|m| m.method.to_string()).collect();
    let _ = writeln!(
        s,
        "\n| phase (episodes) | slots | window | oracle | random | {} |",
        names.iter().map(|n| format!("{n}: mean [95 % CI] (normalised)")).collect::<Vec<_>>().join(" | ")
    );
    let _ = writeln!(s, "|{}", " --- |".repeat(5 + names.len()));
    for p in &r.phases {
        let opt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.3}"));
        let cells: Vec<String> = p
            .methods
            .iter()
            .map(|m| {
                let n = m.normalised.as_ref().map_or(String::new(), |n| format!(" ({:.2})", n.value));
                format!("{}{n}", ci(&m.mean))
            })
            .collect();
        let _ = writeln!(
            s,
            "| {}–{} | {:?} | {}–{} | {} | {} | {} |",
            p.phase.start,
            p.phase.end,
            p.phase.slots,
            p.window.0,
            p.window.1,
            opt(p.oracle_mean),
            opt(p.random_mean),
            cells.join(" | ")
        );
    }
    let pis: Vec<String> = r
        .phases
        .iter()
        .flat_map(|p| p.orderings.iter().map(move |o| format!("{}–{}: {}", p.phase.start, p.phase.end, comparison(o))))
        .collect();
    if !pis.is_empty() {
        let _ = writeln!(s, "\nPer phase, probability of improvement: {}.", pis.join("; "));
    }
    s
}

/// What each membership change did, as a Markdown table (empty without a schedule): per
/// change and method, the mean reward over the first episodes after it, the level change (the
/// 300 episodes after against the 300 before), the rate of improvement (their slopes' difference)
/// and episodes to 80 % of the
/// phase's oracle counted from the change; then the paired comparisons of the methods there.
pub fn change_table(r: &PresetReport) -> String {
    let mut s = String::new();
    if r.changes.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "\n| change | method | first 250 after | first 500 after | first 1000 after | 300 after − 300 before | slope after − slope before (per 1000 episodes) | episodes from the change to 80 % of the oracle (seeds reaching it) |"
    );
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for c in &r.changes {
        let what = match (c.joined.is_empty(), c.left.is_empty()) {
            (false, true) => format!("{:?} join after {}", c.joined, c.after),
            (true, false) => format!("{:?} leave after {}", c.left, c.after),
            _ => format!("{:?} join, {:?} leave after {}", c.joined, c.left, c.after),
        };
        for m in &c.methods {
            let after: Vec<String> = m
                .after
                .iter()
                .map(|x| {
                    let n = x.episodes.1 - x.episodes.0;
                    let clipped =
                        if crate::experiment::AFTER.contains(&n) { String::new() } else { format!(" ({n} episodes)") };
                    format!("{}{clipped}", ci(&x.mean))
                })
                .collect();
            let imp = m.improvement.as_ref().map_or("—".into(), |x| signed(&x.mean));
            let slope = m.slope_change.as_ref().map_or("—".into(), |x| signed(&x.mean));
            let t = m.episodes_to_80pct_oracle.as_ref().map_or("—".into(), |e| {
                format!("{:.0} [{:.0}, {:.0}] ({}/{})", e.value, e.lo, e.hi, m.seeds_reaching_80pct, r.preset.seeds)
            });
            let _ = writeln!(s, "| {what} | {} | {} | {imp} | {slope} | {t} |", m.method, after.join(" | "));
        }
    }
    let lines: Vec<String> = r
        .changes
        .iter()
        .flat_map(|c| {
            c.comparisons.iter().map(move |x| {
                format!(
                    "after {}, {}: {} − {} = {} (ahead on {:.0} % of seeds)",
                    c.after,
                    x.what,
                    x.better,
                    x.worse,
                    signed(&x.paired_difference),
                    100.0 * x.seeds_ahead
                )
            })
        })
        .collect();
    if !lines.is_empty() {
        let _ = writeln!(
            s,
            "\nPaired on the same world seeds (mean difference [95 % paired-bootstrap interval]): {}.",
            lines.join("; ")
        );
    }
    let recoveries: Vec<String> = r
        .changes
        .iter()
        .flat_map(|c| {
            c.methods.iter().filter_map(move |m| {
                let x = m.recovery.as_ref()?;
                Some(format!(
                    "{}: back to its level of episodes {}–{} ({:.3}) after {:.0} [{:.0}, {:.0}] episodes ({}/{} seeds get there), final window − that level {}",
                    m.method,
                    x.earlier_phase.0,
                    x.earlier_phase.1,
                    crate::stats::mean(&x.level_per_seed),
                    x.episodes.value,
                    x.episodes.lo,
                    x.episodes.hi,
                    x.seeds_recovering,
                    r.preset.seeds,
                    signed(&x.final_minus_level.mean)
                ))
            })
        })
        .collect();
    if !recoveries.is_empty() {
        let after = r.changes.iter().filter(|c| !c.left.is_empty()).map(|c| c.after.to_string()).collect::<Vec<_>>();
        let _ = writeln!(s, "\nAfter the objects left (after {}): {}.", after.join(", "), recoveries.join("; "));
    }
    s
}

/// The Markdown tables of several presets' reports (the core of `docs/results.md`): one table
/// per preset, with its plot.
pub fn markdown(reports: &[(PresetReport, PathBuf)], root: &Path) -> String {
    let mut s = String::new();
    for (r, out) in reports {
        let p = &r.preset;
        let rel = out.strip_prefix(root).unwrap_or(out).display().to_string();
        let _ = writeln!(
            s,
            "### `{}` — {}
",
            p.name, p.description
        );
        let _ = writeln!(
            s,
            "![{}]({rel}/{}.png)
",
            p.name, p.name
        );
        let o = r.reference_mean(|x| x.oracle_mean);
        let rnd = r.reference_mean(|x| x.random_mean);
        let c = r.constant.as_ref().map_or(String::new(), |c| {
            let a: Vec<String> = c
                .constant
                .actions
                .iter()
                .map(|a| format!("[{}]", a.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(", ")))
                .collect();
            format!(", best constant action {:.3} ({})", c.mean(), a.join(" "))
        });
        let robust = r.reference_mean(|x| x.robust_oracle_mean);
        let shifted = r.reference_mean(|x| x.start_shifted_mean);
        let _ = writeln!(
            s,
            "{} episodes × {} seeds, final window {} episodes, {} candidates; oracle {o:.3}, robust oracle (±2 % action noise) {robust:.3}, oracle with the ball's start moved ±1 mm, ±1 mm/s {shifted:.3}, random actions {rnd:.3}{c} on the same episodes; commit `{}`.\n",
            p.episodes, p.seeds, p.last, p.learn.candidates, r.commit
        );
        let _ = writeln!(
            s,
            "| method | mean reward [95 % CI] | IQM [95 % CI] | normalised [95 % CI] | to the robust oracle | episodes to 80 % of the oracle (seeds reaching it) |"
        );
        let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
        for m in &r.methods {
            let norm = m.normalised.as_ref().map_or("—".into(), ci);
            let robust = m.normalised_robust.as_ref().map_or("—".into(), |e| format!("{:.2}", e.value));
            let t = m.episodes_to_80pct_oracle.as_ref().map_or("—".into(), |e| {
                format!("{:.0} [{:.0}, {:.0}] ({}/{})", e.value, e.lo, e.hi, m.seeds_reaching_80pct, m.seeds.len())
            });
            let _ = writeln!(
                s,
                "| {} | {} | {} | {norm} | {robust} | {t} |",
                m.method,
                ci(&m.final_mean),
                ci(&m.final_iqm)
            );
        }
        if let Some(c) = &r.constant {
            let norm = |top: fn(&super::Reference) -> f64| {
                let v: Vec<f64> = c
                    .per_seed
                    .iter()
                    .filter_map(|(seed, v)| {
                        r.references.get(seed).map(|x| crate::stats::normalised(v.0, x.random_mean, top(x)))
                    })
                    .collect();
                crate::stats::mean(&v)
            };
            let _ = writeln!(
                s,
                "| *best constant action* (reference) | {:.3} | — | {:.3} | {:.2} | — |",
                c.mean(),
                norm(|x| x.oracle_mean),
                norm(|x| x.robust_oracle_mean)
            );
        }
        if !r.orderings.is_empty() {
            let list: Vec<String> = r.orderings.iter().map(comparison).collect();
            let _ = writeln!(s, "\nProbability of improvement: {}.", list.join("; "));
        }
        s.push_str(&phase_table(r));
        s.push_str(&change_table(r));
        let _ = writeln!(
            s,
            "\nTime: runs {:.0} s ({:.0} episodes/s on {} jobs), references {:.0} s, pre-training {:.0} s.\n",
            r.run_seconds,
            r.episodes_per_second(),
            r.jobs,
            r.reference_seconds,
            r.pretrain_seconds
        );
    }
    s
}
