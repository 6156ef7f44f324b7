//! `paprl bench physics`: headless episodes and physics steps per second of each scene on one
//! core, uniform-random actions, through the one synchronous episode driver.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::{Termination, run_episode};
use paprl_env::scene::{BUILTIN_NAMES, SceneSpec};
use paprl_env::template::Template;
use rapier2d::prelude::PhysicsPipeline;

use crate::error::LabError;

#[derive(Args, Debug)]
pub struct PhysicsBench {
    /// Built-in scene, TOML file, or `all`.
    #[arg(long, default_value = "all")]
    pub scene: String,
    #[arg(long, default_value_t = 3000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Timed repetitions per scene; the median is reported (this machine's timings vary).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
}

pub fn physics(b: &PhysicsBench, out: &mut impl Write) -> Result<(), LabError> {
    let scenes: Vec<SceneSpec> = if b.scene == "all" {
        BUILTIN_NAMES.iter().map(|n| SceneSpec::load(n)).collect::<Result<_, _>>()?
    } else {
        vec![SceneSpec::load(&b.scene)?]
    };
    writeln!(
        out,
        "{:<16} {:>9} {:>12} {:>13} {:>12} {:>11} {:>8} {:>14} {:>17}",
        "scene",
        "episodes",
        "episodes/s",
        "steps/episode",
        "steps/s",
        "free steps",
        "basket",
        "out of bounds",
        "decisions/episode"
    )?;
    for scene in scenes {
        let template = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
        let mut pipeline = PhysicsPipeline::new();
        // Warm-up: page in code and data before timing.
        for e in 0..50 {
            let draw = BallDraw::for_episode(&scene, b.seed, e);
            run_episode(&template, &draw, &mut pipeline, |_, _| None);
        }
        let mut rates = Vec::with_capacity(b.repeats.max(1));
        let (mut steps, mut free, mut baskets, mut exits, mut decisions) = (0u64, 0u64, 0u64, 0u64, 0u64);
        for _ in 0..b.repeats.max(1) {
            (steps, free, baskets, exits, decisions) = (0, 0, 0, 0, 0);
            let t0 = Instant::now();
            for e in 0..b.episodes {
                let draw = BallDraw::for_episode(&scene, b.seed, e);
                let mut rng = seed::rng(b.seed, seed::stream::BENCH, e);
                let o = run_episode(&template, &draw, &mut pipeline, |k, _| {
                    decisions += 1;
                    Some(template.objects[k].class.action_box().sample(&mut rng))
                });
                steps += u64::from(o.steps);
                free += u64::from(o.free_steps);
                baskets += u64::from(o.in_basket());
                exits += u64::from(o.termination == Termination::OutOfBounds);
            }
            rates.push(b.episodes as f64 / t0.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        let eps = rates[rates.len() / 2];
        let steps_per_episode = steps as f64 / b.episodes as f64;
        writeln!(
            out,
            "{:<16} {:>9} {:>12.0} {:>13.1} {:>12.0} {:>10.1}% {:>7.1}% {:>13.1}% {:>17.2}",
            scene.name,
            b.episodes,
            eps,
            steps_per_episode,
            eps * steps_per_episode,
            100.0 * free as f64 / steps.max(1) as f64,
            100.0 * baskets as f64 / b.episodes as f64,
            100.0 * exits as f64 / b.episodes as f64,
            decisions as f64 / b.episodes as f64
        )?;
    }
    Ok(())
}
