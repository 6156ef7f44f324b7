//! The plots of a preset: the whole run (every method, references per phase when objects join
//! or leave, markers at the changes) and, per change that brought objects in, the episodes after
//! it aligned at the change. Titles say in words what the world is; captions say what the lines
//! and bands are.

use std::collections::BTreeMap;

use paprl_env::scene::SceneSpec;

use super::change::ChangeSummary;
use super::phase::{PhaseSummary, SeedCurves};
use super::reference::{ConstantReference, Reference, reference_mean};
use super::summary::SMOOTHING;
use crate::plot::{self, Figure};
use crate::preset::{ExpMethod, Preset};
use crate::stats;

/// The caption every plot carries: what a line and a band are, over how many seeds.
fn caption(preset: &Preset) -> String {
    format!(
        "Lines: the mean over {} world seeds of each method's {SMOOTHING}-episode moving average; bands: its 95 % \
         bootstrap interval over the seeds; dashed: references on the same episodes.",
        preset.seeds
    )
}

/// The description with its first letter raised, for a title.
fn title_words(preset: &Preset, scene: &SceneSpec) -> String {
    let mut d = preset.description.clone();
    if let Some(first) = d.get(0..1) {
        d.replace_range(0..1, &first.to_uppercase());
    }
    format!("{d} (scene {})", scene.name)
}

/// The plot of the whole run. Without a schedule the references span it; with one, the oracle
/// and random lines are drawn per phase (each phase's own world, measured on that phase's
/// final window) and the final window's other references over the last phase only.
pub fn run_figure(
    preset: &Preset,
    scene: &SceneSpec,
    series: Vec<plot::Series>,
    references: &BTreeMap<u64, Reference>,
    constant: Option<&ConstantReference>,
    phases: &[PhaseSummary],
) -> Figure {
    let mean_ref = |f: fn(&Reference) -> f64| reference_mean(references, f);
    let last_phase = phases.last().map(|p| (p.phase.start, p.phase.end));
    let mut refs = Vec::new();
    let mut add = |label: &str, value: f64, colour: usize, span: Option<(u64, u64)>| {
        refs.push(plot::Reference { label: label.into(), value, colour, span });
    };
    if !references.is_empty() {
        if phases.len() > 1 {
            for p in phases {
                let span = Some((p.phase.start, p.phase.end));
                if let Some(v) = p.oracle_mean {
                    add("oracle (each phase)", v, 0, span);
                }
                if let Some(v) = p.random_mean {
                    add("random (each phase)", v, 1, span);
                }
            }
        } else {
            add("oracle", mean_ref(|r| r.oracle_mean), 0, None);
            add("random", mean_ref(|r| r.random_mean), 1, None);
        }
        let label = |l: &str| if phases.len() > 1 { format!("{l} (last phase)") } else { l.to_string() };
        let span = if phases.len() > 1 { last_phase } else { None };
        add(&label("robust oracle (±2 % action noise)"), mean_ref(|r| r.robust_oracle_mean), 2, span);
        // The oracle's own actions with the ball's start moved by a millimetre: where it falls far
        // below the oracle, the oracle's solutions rest on knowing the state to the millimetre.
        // No bound: on `mixed` PaP ends far above it, by actions that work across states.
        add(&label("oracle, start ±1 mm, ±1 mm/s"), mean_ref(|r| r.start_shifted_mean), 3, span);
        if let Some(c) = constant {
            add(&label("best constant action"), c.mean(), 4, span);
        }
    }
    Figure {
        smoothing: SMOOTHING,
        title: title_words(preset, scene),
        x_label: "episode".into(),
        caption: caption(preset),
        series,
        references: refs,
        markers: preset
            .schedule
            .iter()
            .map(|c| {
                let what = match (c.join.len(), c.leave.len()) {
                    (j, 0) => format!("+{j}"),
                    (0, l) => format!("−{l}"),
                    (j, l) => format!("+{j} −{l}"),
                };
                (c.after, what)
            })
            .collect(),
    }
}

/// The plot of the episodes after a change that brought objects in, aligned at the change
/// (x = episodes since it), with the references of the phase it starts.
pub fn after_change_figure(
    preset: &Preset,
    scene: &SceneSpec,
    change: &ChangeSummary,
    curves: &[(ExpMethod, SeedCurves)],
    phases: &[PhaseSummary],
) -> Figure {
    let (from, to) = (change.after as usize, change.until as usize);
    let series = curves
        .iter()
        .map(|(m, per_seed)| plot::Series {
            label: m.to_string(),
            per_seed: per_seed
                .iter()
                .map(|(_, c)| stats::moving_average(&c[from.min(c.len())..to.min(c.len())], SMOOTHING))
                .collect(),
        })
        .collect();
    let mut references = Vec::new();
    if let Some(p) = phases.iter().find(|p| p.phase.start == change.after) {
        references.extend(p.oracle_mean.map(|v| plot::Reference::whole("oracle (this phase)", v, 0)));
        references.extend(p.random_mean.map(|v| plot::Reference::whole("random (this phase)", v, 1)));
    }
    let joined: Vec<String> = change.joined.iter().map(|&s| format!("slot {s} ({})", scene.slots[s].class)).collect();
    Figure {
        title: format!("After {} joined at episode {} ({})", joined.join(", "), change.after, preset.name),
        x_label: format!("episodes since episode {}", change.after),
        caption: caption(preset),
        series,
        references,
        markers: Vec::new(),
        smoothing: SMOOTHING,
    }
}
