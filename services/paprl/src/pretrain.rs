//! `paprl pretrain`: PaP-offline. The inexpensive, reward-free simulator of one class: the object
//! alone in an empty world, thousands of random balls thrown at it and random actions, headless
//! and parallel over cores; every interaction `(pre-state, action, post-state)` is kept, the
//! class transition model is trained on them, scored on held-out interactions, and published to
//! the registry (and/or written to a file) for objects of the class to plug in.

use std::time::Instant;

use anyhow::Context;
use clap::Args;
use paprl_agent::model::{Arch, Mlp};
use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};
use paprl_core::{ClassName, seed};
use paprl_env::physics::{BallDraw, Template, run_episode};
use paprl_env::scene::{Basket, SceneSpec, SlotSpec, Spawn};
use rand::Rng;
use rapier2d::prelude::PhysicsPipeline;

#[derive(Args, Debug)]
pub struct PretrainArgs {
    /// rotating-wall or arc-wall.
    #[arg(long)]
    pub class: String,
    /// Wall length or arc radius, metres.
    #[arg(long)]
    pub size: Option<f64>,
    /// Simulated episodes (each one ball thrown at the object).
    #[arg(long, default_value_t = 20_000)]
    pub episodes: u64,
    /// Training passes over the interactions.
    #[arg(long, default_value_t = 40)]
    pub epochs: usize,
    #[arg(long, default_value_t = 64)]
    pub hidden: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub threads: usize,
    /// Publish the model to this registry.
    #[arg(long, env = "PAPRL_REGISTRY")]
    pub registry: Option<String>,
    #[arg(long, env = "PAPRL_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Also write the model (safetensors) here.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
}

/// The object alone, centred at (10, 10), balls from above it with random velocity and spin.
pub fn solo_scene(class: ClassName, size: f64) -> SceneSpec {
    let base = paprl_env::scene::builtin("single-rotating").expect("built-in");
    let (cx, cy) = (10.0, 10.0);
    SceneSpec {
        name: format!("pretrain-{class}"),
        basket: Basket { x0: 0.0, x1: 0.5, y0: 0.0, y1: 0.5 },
        spawn: Spawn {
            x: [cx - size, cx + size],
            y: [cy + 2.5, cy + 6.0],
            vx: [-3.0, 3.0],
            vy: [-3.0, 1.0],
            omega: [-3.0, 3.0],
        },
        slots: vec![SlotSpec { class, x: cx, y: cy, size, default: None }],
        ..base
    }
}

fn simulate(scene: &SceneSpec, seed_value: u64, episodes: u64, threads: usize) -> (Vec<f32>, Vec<f32>, u64) {
    let template = Template::new(scene, &[0]);
    let threads = threads.max(1) as u64;
    let parts: Vec<(Vec<f32>, Vec<f32>, u64)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let template = &template;
                s.spawn(move || {
                    let mut pipeline = PhysicsPipeline::new();
                    let (mut x, mut y, mut steps) = (Vec::new(), Vec::new(), 0u64);
                    let mut e = t;
                    while e < episodes {
                        let draw = BallDraw::for_episode(scene, seed_value, e);
                        let mut rng = seed::rng(seed_value, seed::stream::ORACLE, e);
                        let action = scene.slots[0].class.action_box().sample(&mut rng);
                        let o = run_episode(template, &draw, &mut pipeline, |_, _| Some(action.clone()));
                        steps += u64::from(o.steps);
                        let it = &o.interactions[0];
                        if let (Some(pre), Some(post), Some(a)) = (it.pre_state, it.post_state, &it.action) {
                            x.extend(pre.iter().chain(a).map(|&v| v as f32));
                            y.extend(post.iter().map(|&v| v as f32));
                        }
                        e += threads;
                    }
                    (x, y, steps)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("simulation worker panicked")).collect()
    });
    let mut x = Vec::new();
    let mut y = Vec::new();
    let mut steps = 0;
    for (px, py, s) in parts {
        x.extend(px);
        y.extend(py);
        steps += s;
    }
    (x, y, steps)
}

/// Mean squared error in the model's normalised output units (1.0 = predicting the mean).
fn normalised_mse(m: &Mlp, x: &[f32], y: &[f32]) -> f64 {
    let mut rows = x.to_vec();
    let mut out = Vec::new();
    m.predict(&mut rows, &mut out, &mut Default::default());
    let mut sum = 0.0;
    for (p, t) in out.chunks_exact(POST_STATE_DIM).zip(y.chunks_exact(POST_STATE_DIM)) {
        for j in 0..POST_STATE_DIM {
            let d = f64::from((p[j] - t[j]) / m.output_norm.std[j]);
            sum += d * d;
        }
    }
    sum / (out.len().max(1)) as f64
}

pub async fn run(a: PretrainArgs) -> anyhow::Result<()> {
    let class: ClassName =
        a.class.parse().map_err(|e: paprl_core::class::UnknownClass| anyhow::anyhow!("--class: {e}"))?;
    let size = a.size.unwrap_or(match class {
        ClassName::RotatingWall => 5.0,
        ClassName::ArcWall => 2.0,
    });
    let scene = solo_scene(class, size);
    scene.validate()?;
    let t0 = Instant::now();
    let (episodes, seed_value, threads) = (a.episodes, a.seed, a.threads);
    let sc = scene.clone();
    let (x, y, steps) = tokio::task::spawn_blocking(move || simulate(&sc, seed_value, episodes, threads)).await?;
    let sim_secs = t0.elapsed().as_secs_f64();
    let n = y.len() / POST_STATE_DIM;
    anyhow::ensure!(n >= 100, "only {n} interactions in {episodes} episodes: the balls miss the object");
    println!(
        "simulated {episodes} episodes on {threads} threads in {sim_secs:.1} s: {n} interactions ({:.0} interactions/s, {:.0} steps/s)",
        n as f64 / sim_secs,
        steps as f64 / sim_secs
    );

    // 90 % to train, the last 10 % held out.
    let n_train = n * 9 / 10;
    let (x_train, x_test) = x.split_at(n_train * (STATE_DIM + ACTION_DIM));
    let (y_train, y_test) = y.split_at(n_train * POST_STATE_DIM);
    let mut rng = seed::rng(a.seed, 30, 0);
    let mut model =
        Mlp::new(Arch { input: STATE_DIM + ACTION_DIM, hidden: a.hidden, output: POST_STATE_DIM }, 1e-3, &mut rng)?;
    model.input_norm = paprl_agent::model::Normalizer::fit(x_train, STATE_DIM + ACTION_DIM);
    model.output_norm = paprl_agent::model::Normalizer::fit(y_train, POST_STATE_DIM);
    let t1 = Instant::now();
    let batch = 256;
    let bar = indicatif::ProgressBar::new(a.epochs as u64);
    for _ in 0..a.epochs {
        for _ in 0..n_train.div_ceil(batch) {
            let idx: Vec<usize> = (0..batch).map(|_| rng.random_range(0..n_train)).collect();
            let bx: Vec<f32> = idx.iter().flat_map(|&i| x_train[i * 12..(i + 1) * 12].to_vec()).collect();
            let by: Vec<f32> = idx.iter().flat_map(|&i| y_train[i * 6..(i + 1) * 6].to_vec()).collect();
            model.train_raw(&bx, &by)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let train_mse = normalised_mse(&model, x_train, y_train);
    let test_mse = normalised_mse(&model, x_test, y_test);
    println!(
        "trained {} epochs in {:.1} s; mean squared error in output-std units (1.0 = predicting the mean): train {train_mse:.4}, held-out {test_mse:.4} on {} interactions",
        a.epochs,
        t1.elapsed().as_secs_f64(),
        n - n_train
    );

    let tensors = model.export("transition.", false)?;
    let weights = paprl_agent::checkpoint::encode(&tensors, Default::default())?;
    if let Some(p) = &a.out {
        paprl_agent::checkpoint::write_atomic(p, &weights).with_context(|| format!("writing {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    if let Some(addr) = &a.registry {
        let mut c =
            paprl_proto::v1::class_registry_client::ClassRegistryClient::connect(paprl_core::server::to_uri(addr))
                .await?;
        let meta = serde_json::json!({ "hidden": a.hidden, "architecture": "mlp-relu-2x", "pretrained": true, "interactions": n, "size": size });
        let mut req = tonic::Request::new(paprl_proto::v1::PutModelRequest {
            info: Some(paprl_proto::v1::ModelInfo {
                class_name: class.as_str().into(),
                kind: "transition".into(),
                metadata_json: meta.to_string(),
                loss: test_mse,
                ..Default::default()
            }),
            weights,
        });
        if let Some(t) = &a.token {
            req.metadata_mut().insert("authorization", format!("Bearer {t}").parse()?);
        }
        let info = c.put_model(req).await?.into_inner().info.unwrap_or_default();
        println!("published {} transition model v{} to {addr}", class, info.version);
    }
    Ok(())
}
