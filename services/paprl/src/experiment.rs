//! `paprl experiment NAME`: the paper's experiments as presets (`presets/*.toml`, or
//! `--preset-file`), run by `paprl_lab::experiment` — flags in, a progress bar while it runs,
//! the statistics table, CSV, `summary.json` and PNG/SVG plots out.

use std::path::PathBuf;

use clap::Args;
use paprl_lab::distributed::Placement;
use paprl_lab::experiment::{Options, STAGE, run_preset};
use paprl_lab::preset::{BUILTIN, ExpMethod, Preset};

#[derive(Args, Debug)]
pub struct ExperimentArgs {
    /// A preset (fig3-single-rotating, fig3-single-arc, fig3-two-rotating, fig3-two-arc,
    /// mixed, fig4-add-remove, transfer, transfer-arc, transfer-new-scene, fig3-wide-arc,
    /// many-objects-1, -2, -4, -8), several of them comma-separated (reported together, as
    /// `all`'s), or `all`; ignored with --preset-file.
    #[arg(default_value = "all")]
    pub name: String,
    /// Run the preset in this TOML file instead.
    #[arg(long)]
    pub preset_file: Option<PathBuf>,
    /// Episodes per run (default: the preset's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: Option<u64>,
    /// World seeds 0..N per method (default: the preset's; 10 for the built-in presets).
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
        // Several built-in presets, comma-separated, are run and reported together as `all`'s.
        a.name.split(',').map(|n| Preset::builtin(n.trim())).collect::<Result<_, _>>()?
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
        print!("{}", paprl_lab::experiment::table(&report));
        println!("wrote {}/ (CSV per run, summary.json, {}.png, {}.svg)", out.display(), preset.name, preset.name);
        reports.push((report, out));
    }
    if several {
        let path = root.join("results.md");
        std::fs::write(&path, paprl_lab::experiment::markdown(&reports, &root))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        println!("wrote {} (a table and the plot of every preset)", path.display());
        let claims = paprl_lab::claims::of_summaries(&paprl_lab::claims::load_dir(&root)?);
        let md = root.join("claims.md");
        std::fs::write(&md, paprl_lab::claims::markdown(&claims))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", md.display()))?;
        let json = root.join("claims.json");
        std::fs::write(&json, serde_json::to_string_pretty(&claims)?)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", json.display()))?;
        println!("wrote {} and {} (the paper's claims and their verdicts)", md.display(), json.display());
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct ClaimsArgs {
    /// A folder of summaries: `<preset>.summary.json` files (as in docs/results) or
    /// `<preset>/summary.json` (as `paprl experiment all --out DIR` writes them).
    #[arg(default_value = "docs/results")]
    pub dir: PathBuf,
    /// Print JSON instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
}

/// `paprl claims`: the paper's claims and their verdicts, read from summaries already written.
pub fn claims(a: ClaimsArgs) -> anyhow::Result<()> {
    let summaries = paprl_lab::claims::load_dir(&a.dir)?;
    if summaries.is_empty() {
        anyhow::bail!(
            "no summaries of built-in presets in {} (expected <preset>.summary.json or <preset>/summary.json)",
            a.dir.display()
        );
    }
    let claims = paprl_lab::claims::of_summaries(&summaries);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&claims)?);
    } else {
        print!("{}", paprl_lab::claims::markdown(&claims));
        print!(
            "\nEach preset's final level (mean reward over the final window; normalised in brackets):\n\n{}",
            paprl_lab::claims::levels(&summaries)
        );
    }
    Ok(())
}
