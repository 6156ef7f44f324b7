//! `paprl bench objects`: physics steps per second of worlds of N objects (`crowd-N`: the same
//! episodes' neighbourhood, more objects far away), uniform-random actions, on one core, each
//! N's rate and its ratio to N = 1 — what a step costs as objects are added.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::scene::crowd;
use paprl_env::template::Template;
use rapier2d::prelude::PhysicsPipeline;

use crate::error::LabError;

#[derive(Args, Debug)]
pub struct ObjectsBench {
    /// The numbers of objects, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16,64,256")]
    pub n: Vec<usize>,
    #[arg(long, default_value_t = 2000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rounds; in each, every N runs once, in turn, so that all see the same machine load. The
    /// median round is reported.
    #[arg(long, default_value_t = 5)]
    pub rounds: usize,
}

/// One N's episodes; returns (steps, seconds).
fn run(
    template: &Template,
    scene: &paprl_env::scene::SceneSpec,
    b: &ObjectsBench,
    pipeline: &mut PhysicsPipeline,
) -> (u64, f64) {
    let t0 = Instant::now();
    let mut steps = 0u64;
    for e in 0..b.episodes {
        let draw = BallDraw::for_episode(scene, b.seed, e);
        let mut rng = seed::rng(b.seed, seed::stream::BENCH, e);
        let o = run_episode(template, &draw, pipeline, |k, _| {
            Some(template.objects[k].class.action_box().sample(&mut rng))
        });
        steps += u64::from(o.steps);
    }
    (steps, t0.elapsed().as_secs_f64())
}

pub fn objects(b: &ObjectsBench, out: &mut impl Write) -> Result<(), LabError> {
    let mut worlds = Vec::new();
    for &n in &b.n {
        let scene = crowd(n)
            .ok_or_else(|| LabError::Bench(format!("--n {n}: must be in 1..={}", paprl_env::scene::MAX_CROWD)))?;
        let template = Template::new(&scene, &(0..n).collect::<Vec<_>>());
        worlds.push((n, scene, template));
    }
    let mut pipeline = PhysicsPipeline::new();
    let mut rates: Vec<Vec<f64>> = worlds.iter().map(|_| Vec::new()).collect();
    let mut steps_per_episode = vec![0.0; worlds.len()];
    for round in 0..=b.rounds.max(1) {
        for (i, (_, scene, template)) in worlds.iter().enumerate() {
            let (steps, secs) = run(template, scene, b, &mut pipeline);
            // The first round warms the caches and is not counted.
            if round > 0 {
                rates[i].push(steps as f64 / secs);
                steps_per_episode[i] = steps as f64 / b.episodes as f64;
            }
        }
    }
    writeln!(out, "{:>6} {:>14} {:>14} {:>14} {:>10}", "N", "steps/s p50", "min", "max", "÷ first")?;
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let first = median(&mut rates[0].clone());
    for (i, (n, _, _)) in worlds.iter().enumerate() {
        let p50 = median(&mut rates[i]);
        let (lo, hi) = (rates[i][0], rates[i][rates[i].len() - 1]);
        writeln!(
            out,
            "{n:>6} {p50:>14.0} {lo:>14.0} {hi:>14.0} {:>10.2}   ({:.1} steps/episode)",
            p50 / first,
            steps_per_episode[i]
        )?;
    }
    Ok(())
}
