//! `paprl demo`: the embedded default. Starts an environment and one agent process per slot of
//! a built-in scene on loopback ports it picks (each object its own OS process, started from
//! this same binary), runs episodes with a progress bar, prints the summary, and stops every
//! process it started — also on ctrl-c.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use paprl_env::scene::SceneSpec;
use paprl_proto::v1::ListObjectsRequest;

use crate::launch::{self, Service};

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Built-in scene name or TOML file.
    #[arg(long, default_value = "two-rotating")]
    pub scene: String,
    #[arg(long, default_value_t = 1000)]
    pub episodes: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policy of every agent.
    #[arg(long, value_enum, default_value_t = paprl_agent::Method::Pap)]
    pub method: paprl_agent::Method,
    /// Keep the processes' logs in this directory (default: a temporary one, removed at exit).
    #[arg(long)]
    pub log_dir: Option<std::path::PathBuf>,
}

pub async fn run(a: DemoArgs) -> anyhow::Result<()> {
    let scene = SceneSpec::load(&a.scene)?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let tmp = tempfile::tempdir()?;
    let dir = match &a.log_dir {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => tmp.path().to_path_buf(),
    };
    let mut services: Vec<Service> = Vec::new();
    let outcome = tokio::select! {
        r = drive(&a, &scene, &exe, &dir, &mut services) => r,
        _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!("interrupted")),
    };
    launch::stop_all(&mut services).await;
    if outcome.is_err() && a.log_dir.is_none() {
        // Keep the logs of a failed demo where the user can read them.
        let kept = tmp.keep();
        eprintln!("process logs kept in {}", kept.display());
    }
    outcome
}

async fn drive(
    a: &DemoArgs,
    scene: &SceneSpec,
    exe: &std::path::Path,
    dir: &std::path::Path,
    services: &mut Vec<Service>,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let env_args: Vec<String> =
        ["env", "--scene", &a.scene, "--seed", &a.seed.to_string()].iter().map(|s| s.to_string()).collect();
    services.push(launch::spawn(exe, dir, "env", &env_args).await?);
    let env_addr = services[0].addr.clone();
    launch::wait_healthy(&env_addr, "paprl.v1.Environment", launch::START_TIMEOUT).await?;
    eprintln!("environment  {env_addr}  scene {}  seed {}", scene.name, a.seed);
    for (i, slot) in scene.slots.iter().enumerate() {
        let seed = paprl_core::seed::derive(a.seed, paprl_core::seed::stream::AGENT_INIT, i as u64);
        let args: Vec<String> = vec![
            "agent".into(),
            "--env".into(),
            env_addr.clone(),
            "--class".into(),
            slot.class.as_str().into(),
            "--at".into(),
            format!("{},{}", slot.x, slot.y),
            "--method".into(),
            a.method.as_str().into(),
            "--seed".into(),
            seed.to_string(),
            "--join-timeout-s".into(),
            "20".into(),
        ];
        let name = format!("agent-{i}");
        let s = launch::spawn(exe, dir, &name, &args).await?;
        launch::wait_healthy(&s.addr, "paprl.v1.ObjectAgent", launch::START_TIMEOUT).await?;
        eprintln!(
            "agent {i}      {}  {} at ({}, {})  pid {}",
            s.addr,
            slot.class,
            slot.x,
            slot.y,
            s.child.id().unwrap_or(0)
        );
        services.push(s);
    }
    let mut client = crate::commands::connect(&env_addr).await?;
    let deadline = Instant::now() + launch::START_TIMEOUT;
    loop {
        let n = client.list_objects(ListObjectsRequest {}).await?.into_inner().objects.len();
        if n == scene.slots.len() {
            break;
        }
        if Instant::now() > deadline {
            bail!("only {n} of {} agents joined within {:?}", scene.slots.len(), launch::START_TIMEOUT);
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    eprintln!(
        "{} processes up in {:.1} s; running {} episodes",
        services.len(),
        t0.elapsed().as_secs_f64(),
        a.episodes
    );
    let t1 = Instant::now();
    let summary = crate::commands::stream_episodes(&mut client, a.episodes, None).await?;
    let secs = t1.elapsed().as_secs_f64();
    println!(
        "\nscene {}  method {}  seed {}  ({:.0} episodes/s over gRPC)\n",
        scene.name,
        a.method.as_str(),
        a.seed,
        summary.results.len() as f64 / secs.max(1e-9)
    );
    print!("{}", summary.table(100));
    // The same episodes with uniform-random agents, in-process (fast), as the baseline.
    let bar = indicatif::ProgressBar::hidden();
    let n = summary.results.len() as u64;
    let random =
        crate::learn::run_curve(scene, paprl_agent::Method::Random, a.seed, n, &Default::default(), &bar).await?;
    println!("\nlearning curve: mean reward per block, next to random agents on the same episodes\n");
    println!("{:>12}  {:>10}  {:>10}", "episodes", a.method.as_str(), "random");
    let block = (summary.results.len() / 10).max(1);
    for (chunk, rchunk) in summary.results.chunks(block).zip(random.rewards.chunks(block)) {
        let mean = chunk.iter().map(|r| r.reward).sum::<f64>() / chunk.len() as f64;
        let rmean = rchunk.iter().sum::<f64>() / rchunk.len() as f64;
        let span = format!("{}-{}", chunk[0].episode, chunk[chunk.len() - 1].episode);
        println!("{span:>12}  {mean:>10.3}  {rmean:>10.3}");
    }
    Ok(())
}
