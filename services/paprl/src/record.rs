//! `paprl record`: its flags, checked, and the call into `paprl_lab::record`, which renders
//! episodes to an animated SVG — of a scene run in this process (deterministic: the same flags
//! write the same file) or of a running env's live viewer (`--from HOST:PORT`).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use paprl_env::scene::SceneSpec;
pub use paprl_lab::record::{Actions, EpisodeDrawing, SceneDrawing};
use paprl_lab::record::{HOLD_S, drawing_of, duration_s, from_viewer, in_process, render};

#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Where to write the animation (`.svg`).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Built-in scene name or TOML file (every slot filled).
    #[arg(long, default_value = "two-rotating")]
    pub scene: String,
    /// What the objects do.
    #[arg(long, value_enum, default_value_t = Actions::Oracle)]
    pub policy: Actions,
    /// Episodes to record, one after the other in the animation (1..=50).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub episodes: u32,
    /// The world seed (the ball's draws) and the first episode index.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
    /// With --policy oracle: whole episodes' worth of search per episode.
    #[arg(long, default_value_t = 2000)]
    pub oracle_budget: usize,
    /// Record the next episodes of a running env's viewer (`paprl-env --http HOST:PORT`)
    /// instead of running a scene here.
    #[arg(long, value_name = "HOST:PORT", conflicts_with_all = ["scene", "policy", "seed", "first_episode"])]
    pub from: Option<String>,
    /// Frames per simulated second (1..=60).
    #[arg(long, default_value_t = 30.0)]
    pub sample_hz: f64,
    /// Playback speed relative to real time.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Width of the picture in pixels.
    #[arg(long, default_value_t = 480, value_parser = clap::value_parser!(u32).range(120..=4000))]
    pub width: u32,
}

pub async fn run(a: RecordArgs) -> anyhow::Result<()> {
    let (svg, episodes) = make(&a).await?;
    std::fs::write(&a.out, &svg).with_context(|| format!("writing {}", a.out.display()))?;
    let secs: f64 = episodes.iter().map(|e| duration_s(e, a.speed) + HOLD_S).sum();
    println!(
        "wrote {} ({} episodes, {:.1} s loop, {} KiB): {}",
        a.out.display(),
        episodes.len(),
        secs,
        svg.len() / 1024,
        episodes.iter().map(|e| format!("{} {:.3}", e.outcome, e.reward)).collect::<Vec<_>>().join(", ")
    );
    Ok(())
}

/// The SVG the flags ask for, and the episodes in it (nothing is written).
pub async fn make(a: &RecordArgs) -> anyhow::Result<(String, Vec<EpisodeDrawing>)> {
    if !(1.0..=60.0).contains(&a.sample_hz) {
        bail!("--sample-hz {} is outside 1..=60 frames per simulated second", a.sample_hz);
    }
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= 100.0) {
        bail!("--speed {} must be in (0, 100]", a.speed);
    }
    match a.out.extension().and_then(|e| e.to_str()) {
        Some("svg") => {}
        _ => bail!("--out {}: only animated SVG is written (name the file *.svg)", a.out.display()),
    }
    let (scene, episodes, what) = match &a.from {
        Some(addr) => {
            let (s, e) = from_viewer(addr, a.episodes).await?;
            (s, e, format!("live from {addr}"))
        }
        None => {
            let spec = SceneSpec::load(&a.scene).context("--scene")?;
            let every = paprl_env::viewer::frame_every(a.sample_hz);
            let eps = in_process(&spec, a.policy, a.seed, a.first_episode, a.episodes, a.oracle_budget, every);
            let policy = format!("{:?}", a.policy).to_lowercase();
            (drawing_of(&spec), eps, format!("{policy} actions, seed {}", a.seed))
        }
    };
    Ok((render(&scene, &episodes, &what, a.width, a.speed), episodes))
}
