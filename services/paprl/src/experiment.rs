//! `paprl experiment NAME`: the paper's experiments as presets (`presets/*.toml`, or
//! `--preset-file`), run by `paprl_lab::experiment` — flags in, a progress bar while it runs,
//! the statistics table, CSV, `summary.json` and PNG/SVG plots out.

use std::path::PathBuf;

use clap::Args;
use paprl_lab::distributed::Placement;
use paprl_lab::experiment::{Options, PresetReport, STAGE, run_preset};
use paprl_lab::preset::{BUILTIN, ExpMethod, Preset};

#[derive(Args, Debug)]
pub struct ExperimentArgs {
    /// A preset (fig3-single-rotating, fig3-single-arc, fig3-two-rotating, fig3-two-arc,
    /// mixed, fig4-add-remove, transfer, fig3-wide-arc) or `all`; ignored with --preset-file.
    #[arg(default_value = "all")]
    pub name: String,
    /// Run the preset in this TOML file instead.
    #[arg(long)]
    pub preset_file: Option<PathBuf>,
    /// Episodes per run (default: the preset's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: Option<u64>,
    /// World seeds 0..N per method (default: the preset's, 5).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub seeds: Option<u64>,
    /// The first world seed (default 0, the reported seeds; tuning runs use 100 and up).
    #[arg(long)]
    pub first_seed: Option<u64>,
    /// Methods to run, comma-separated (default: the preset's): pap-offline, pap-online,
    /// pap-fresh, dqn, random.
    #[arg(long, value_delimiter = ',')]
    pub methods: Option<Vec<ExpMethod>>,
    /// The final window the statistics use (default: the preset's, 500; at most --episodes).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub last: Option<u64>,
    /// Oracle search budget per episode (0: no oracle reference; default: the preset's).
    #[arg(long)]
    pub oracle_budget: Option<usize>,
    /// Candidate actions per decision (default: the preset's, 10,000).
    #[arg(long)]
    pub candidates: Option<usize>,
    /// Hidden width of every model (default: the preset's, 32).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub hidden: Option<u64>,
    /// Trust rule of every PaP agent (default: the preset's, guarded): `paper` switches whenever
    /// TF ≤ h, `guarded` only to a real class model whose trust factor is higher.
    #[arg(long, value_enum)]
    pub trust_rule: Option<paprl_agent::trust::TrustRule>,
    /// What every PaP agent's reward model is trained on (default: the preset's, predicted):
    /// the transition model's `predicted` post-states or the `observed` ones (the paper's).
    #[arg(long, value_enum)]
    pub reward_input: Option<paprl_agent::config::RewardInput>,
    /// Members of every learner's own models, each trained on its own minibatches and scored
    /// by their mean (default: the preset's, 1 — the paper's single model).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=paprl_agent::config::MAX_ENSEMBLE as u64))]
    pub ensemble: Option<u64>,
    /// The pre-state entries every learner's models see, comma-separated
    /// (`x,y,vx,vy,omega,theta,f,e,m`; default: the preset's, all nine — the paper's).
    #[arg(long, value_delimiter = ',')]
    pub state_features: Option<Vec<String>>,
    /// Decoupled weight decay λ of every learner's models (default: the preset's, 0 — the
    /// paper's plain Adam); checked with the preset's learning rate (lr·λ below 1).
    #[arg(long)]
    pub weight_decay: Option<f64>,
    /// Output folder (default: runs/<preset>/; with several presets, DIR/<preset>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Runs in parallel (default: the cores).
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub jobs: usize,
    /// Redo runs whose CSV exists (by default they are skipped and only summarised again).
    #[arg(long)]
    pub force: bool,
    /// Run every object as its own agent process, with a registry and an environment process,
    /// driven over gRPC (the same results as in one process, slower).
    #[arg(long)]
    pub distributed: bool,
    /// With --distributed: run the agent of slot k on the k-th CPU (modulo the CPUs), so that two
    /// agents training at once never share one (Linux; results unchanged).
    #[arg(long, requires = "distributed")]
    pub pin_agents: bool,
}

fn presets(a: &ExperimentArgs) -> anyhow::Result<Vec<Preset>> {
    let mut list = if let Some(f) = &a.preset_file {
        vec![Preset::load_file(f)?]
    } else if a.name == "all" {
        BUILTIN.iter().map(|(n, _)| Preset::builtin(n)).collect::<Result<_, _>>()?
    } else {
        vec![Preset::builtin(&a.name)?]
    };
    for p in &mut list {
        if let Some(e) = a.episodes {
            p.episodes = e;
            p.schedule.retain(|c| c.after < e);
        }
        if let Some(s) = a.seeds {
            p.seeds = s;
        }
        if let Some(s) = a.first_seed {
            p.first_seed = s;
        }
        if let Some(h) = a.hidden {
            p.learn.hidden = h as usize;
        }
        if let Some(k) = a.ensemble {
            p.learn.ensemble = k as usize;
        }
        if let Some(f) = &a.state_features {
            p.learn.state_features = f.clone();
        }
        if let Some(w) = a.weight_decay {
            p.learn.weight_decay = w;
        }
        if let Some(r) = a.trust_rule {
            p.learn.trust_rule = r;
        }
        if let Some(r) = a.reward_input {
            p.learn.reward_input = r;
        }
        if let Some(m) = &a.methods {
            p.methods = m.clone();
        }
        if let Some(l) = a.last {
            p.last = l;
        }
        p.last = p.last.min(p.episodes);
        if let Some(b) = a.oracle_budget {
            p.oracle_budget = b;
        }
        if let Some(c) = a.candidates {
            p.learn.candidates = c;
        }
        p.learn.validate()?;
    }
    Ok(list)
}

fn ci(e: &paprl_lab::stats::Estimate) -> String {
    format!("{:.3} [{:.3}, {:.3}]", e.value, e.lo, e.hi)
}

/// The table printed after a preset.
pub fn table(r: &PresetReport) -> String {
    use std::fmt::Write as _;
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
        let _ = writeln!(s, "P({} > {}) = {}", o.better, o.worse, ci(&o.probability_of_improvement));
    }
    s.push_str(&phase_table(r));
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
    use std::fmt::Write as _;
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
        .flat_map(|p| {
            p.orderings.iter().map(move |o| {
                format!(
                    "{}–{}: P({} > {}) = {}",
                    p.phase.start,
                    p.phase.end,
                    o.better,
                    o.worse,
                    ci(&o.probability_of_improvement)
                )
            })
        })
        .collect();
    if !pis.is_empty() {
        let _ = writeln!(s, "\nPer phase, probability of improvement: {}.", pis.join("; "));
    }
    s
}

/// The Markdown tables of several presets' reports (the core of `docs/results.md`): one table
/// per preset, with its plot.
pub fn markdown(reports: &[(PresetReport, PathBuf)], root: &std::path::Path) -> String {
    use std::fmt::Write as _;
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
            let norm = |top: fn(&paprl_lab::experiment::Reference) -> f64| {
                let v: Vec<f64> = c
                    .per_seed
                    .iter()
                    .filter_map(|(seed, v)| {
                        r.references.get(seed).map(|x| paprl_lab::stats::normalised(v.0, x.random_mean, top(x)))
                    })
                    .collect();
                paprl_lab::stats::mean(&v)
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
            let list: Vec<String> = r
                .orderings
                .iter()
                .map(|o| format!("P({} > {}) = {}", o.better, o.worse, ci(&o.probability_of_improvement)))
                .collect();
            let _ = writeln!(s, "\nProbability of improvement: {}.", list.join("; "));
        }
        s.push_str(&phase_table(r));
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

pub async fn run(a: ExperimentArgs) -> anyhow::Result<()> {
    let list = presets(&a)?;
    let several = list.len() > 1;
    let root = a.out.clone().unwrap_or_else(|| PathBuf::from("runs"));
    let mut reports = Vec::new();
    for preset in list {
        let out = match &a.out {
            Some(d) if several => d.join(&preset.name),
            Some(d) => d.clone(),
            None => PathBuf::from("runs").join(&preset.name),
        };
        let distributed = if a.distributed { Some(std::env::current_exe()?) } else { None };
        let placement = if a.pin_agents { Placement::PinAgents } else { Placement::Scheduler };
        let opts = Options { jobs: a.jobs.max(1), force: a.force, distributed, placement, ..Options::new(out.clone()) };
        let total = preset.episodes * preset.seeds * preset.methods.len() as u64;
        let bar = crate::progress::bar(total, "episodes");
        bar.set_message(preset.name.clone());
        let (b, name) = (bar.clone(), preset.name.clone());
        let on = move |label: &str, _: u64| match label.strip_prefix(STAGE) {
            Some(stage) => b.stage(format!("{name}: {stage}")),
            None => b.inc(1),
        };
        let p = preset.clone();
        let report = tokio::task::spawn_blocking(move || run_preset(&p, &opts, &on)).await??;
        bar.finish_and_clear();
        print!("{}", table(&report));
        println!("wrote {}/ (CSV per run, summary.json, {}.png, {}.svg)", out.display(), preset.name, preset.name);
        reports.push((report, out));
    }
    if several {
        let path = root.join("results.md");
        std::fs::write(&path, markdown(&reports, &root))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        println!("wrote {} (a table and the plot of every preset)", path.display());
    }
    Ok(())
}
