//! `paprl demo`: the embedded default. Starts a class registry (local directory store), an
//! environment and one agent process per slot of a scene on loopback ports it picks (each object
//! its own OS process, started from this same binary), runs episodes with a progress bar —
//! halfway an object joins and inherits its class's models — prints the summary and the learning
//! curve next to random agents, and stops every process it started, also on ctrl-c. With
//! `--http` the env also serves the live viewer; its URL is printed, and after the summary the
//! world goes on (one episode every `--http-pace-ms`) so the page keeps showing it learn, until
//! ctrl-c.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use paprl_env::scene::SceneSpec;
use paprl_lab::harness::agent_seed;
use paprl_lab::launch::{AgentSpec, LocalWorld};

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Built-in scene name or TOML file.
    #[arg(long, default_value = "two-rotating")]
    pub scene: String,
    /// Episodes to run (at least 2: an object joins halfway).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(2..))]
    pub episodes: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policy of every agent.
    #[arg(long, value_enum, default_value_t = paprl_agent::Method::Pap)]
    pub method: paprl_agent::Method,
    /// Keep the processes' logs in this directory (default: a temporary one, removed at exit).
    #[arg(long)]
    pub log_dir: Option<std::path::PathBuf>,
    /// Serve the live viewer on HOST:PORT (`--http` alone: 127.0.0.1:8080; port 0 picks one)
    /// and keep the world running after the summary until ctrl-c.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    pub http: Option<String>,
    /// With --http: after the summary, one episode every this many milliseconds.
    #[arg(long, default_value_t = 1000, requires = "http")]
    pub http_pace_ms: u64,
}

pub async fn run(a: DemoArgs) -> anyhow::Result<()> {
    let scene = SceneSpec::load(&a.scene).context("--scene")?;
    let exe = std::env::current_exe().context("locating this executable")?;
    let tmp = tempfile::tempdir()?;
    let dir = match &a.log_dir {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => tmp.path().to_path_buf(),
    };
    let mut world = LocalWorld::new(&exe, &dir);
    let outcome = tokio::select! {
        r = drive(&a, &scene, &mut world) => r,
        _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!("interrupted")),
    };
    let outcome = match (outcome, &a.http, world.env()) {
        (Ok(()), Some(_), Some(env)) => linger(env, a.http_pace_ms).await,
        (o, _, _) => o,
    };
    world.stop().await;
    if outcome.is_err() && a.log_dir.is_none() {
        // Keep the logs of a failed demo where the user can read them.
        let kept = tmp.keep();
        eprintln!("process logs kept in {}", kept.display());
    }
    outcome
}

/// After the summary, with the viewer on: the world goes on, paced, until ctrl-c.
async fn linger(env_addr: &str, pace_ms: u64) -> anyhow::Result<()> {
    println!("\nthe world goes on for the viewer (an episode every {pace_ms} ms); ctrl-c stops it");
    let mut client = crate::commands::connect(env_addr).await?;
    let pace = async {
        loop {
            let mut s = client
                .run_episodes(paprl_proto::v1::RunEpisodesRequest { episodes: 1 })
                .await
                .map_err(|s| crate::commands::explain("running episodes", s))?
                .into_inner();
            while futures::StreamExt::next(&mut s).await.is_some() {}
            tokio::time::sleep(Duration::from_millis(pace_ms)).await;
        }
    };
    tokio::select! {
        r = pace => r,
        _ = tokio::signal::ctrl_c() => Ok(()),
    }
}

fn agent_spec(a: &DemoArgs, registry: &str, slot: &paprl_env::scene::SlotSpec, seed: u64) -> AgentSpec {
    let mut spec = AgentSpec::new(slot.class.as_str(), a.method.as_str(), seed);
    spec.at = Some((slot.x, slot.y));
    if a.method == paprl_agent::Method::Pap {
        spec.registry = Some(registry.into());
        spec.publish = Some((100, 100));
    }
    spec
}

/// Starts one agent and waits until it has joined; prints where it is.
async fn start_agent(
    world: &mut LocalWorld,
    name: &str,
    spec: &AgentSpec,
    slot: &paprl_env::scene::SlotSpec,
) -> anyhow::Result<u64> {
    let id = world.start_agent(name, spec).await?;
    let s = world.service(name).context("the agent just started")?;
    eprintln!(
        "{name:<12} {}  {} at ({}, {})  object {id}  pid {}",
        s.addr,
        slot.class,
        slot.x,
        slot.y,
        s.child.id().unwrap_or(0)
    );
    Ok(id)
}

/// The whole demo: registry, env, agents; halfway an object joins (or, in a one-object scene,
/// replaces the first) and inherits what its class learned so far.
async fn drive(a: &DemoArgs, scene: &SceneSpec, world: &mut LocalWorld) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let store = world.dir().join("registry-store");
    let reg_addr = world.start_registry(&store, None).await?;
    eprintln!("registry     {reg_addr}  store {}", store.display());
    // The demo asks for its episodes in two calls; the env allows exactly that many per call.
    let mut env_args: Vec<String> =
        ["--scene", &a.scene, "--seed", &a.seed.to_string(), "--max-episodes-per-call", &a.episodes.to_string()]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let http_file = world.dir().join("env.http");
    if let Some(h) = &a.http {
        env_args.extend(["--http".into(), h.clone(), "--http-port-file".into(), http_file.display().to_string()]);
    }
    let env_addr = world.start_env(&env_args).await?;
    eprintln!("environment  {env_addr}  scene {}  seed {}", scene.name, a.seed);
    if a.http.is_some() {
        let http = std::fs::read_to_string(&http_file).context("reading the viewer's address")?;
        // On stdout, for people and for scripts that open it.
        println!("viewer       http://{http}/  (open it in a browser)");
    }

    let n = scene.slots.len();
    // With several slots the last one starts empty and is filled halfway; with one, the object
    // there is replaced halfway by a newcomer.
    let late = if n >= 2 { n - 1 } else { 0 };
    let initial: Vec<usize> = if n >= 2 { (0..n - 1).collect() } else { vec![0] };
    let seed_of = |i: u64| agent_seed(a.seed, i as usize);
    let mut client = crate::commands::connect(&env_addr).await?;
    let env = crate::commands::EnvAddr::plain(&env_addr);
    for &i in &initial {
        let slot = &scene.slots[i];
        start_agent(world, &format!("agent-{i}"), &agent_spec(a, &reg_addr, slot, seed_of(i as u64)), slot).await?;
    }
    eprintln!(
        "{} processes up in {:.1} s; running {} episodes",
        initial.len() + 2,
        t0.elapsed().as_secs_f64(),
        a.episodes
    );
    let t1 = Instant::now();
    let first_half = a.episodes / 2;
    let mut summary = crate::commands::stream_episodes(&mut client, &env, first_half, None).await?;

    if n < 2 {
        // Replace: the first object leaves (publishing what it learned), a newcomer takes its slot.
        world.stop_one("agent-0").await;
        world.wait_objects(0).await?;
    }
    let name = format!("agent-{late}-late");
    let slot = &scene.slots[late];
    start_agent(world, &name, &agent_spec(a, &reg_addr, slot, seed_of(100 + late as u64)), slot).await?;
    let late_addr = world.service(&name).context("the newcomer just started")?.addr.clone();
    let late_describe =
        paprl_proto::v1::object_agent_client::ObjectAgentClient::connect(paprl_core::server::to_uri(&late_addr))
            .await?
            .describe(paprl_proto::v1::DescribeRequest {})
            .await
            .map_err(|s| crate::commands::explain("describing the newcomer", s))?
            .into_inner();
    let rest = crate::commands::stream_episodes(&mut client, &env, a.episodes - first_half, None).await?;
    summary.results.extend(rest.results);
    let secs = t1.elapsed().as_secs_f64();
    println!(
        "\nscene {}  method {}  seed {}  ({:.0} episodes/s over gRPC)\n",
        scene.name,
        a.method.as_str(),
        a.seed,
        summary.results.len() as f64 / secs.max(1e-9)
    );
    print!("{}", summary.table(100));
    println!(
        "\nat episode {first_half} object {} ({} at ({}, {})) {} and started on its {} model (c.Q: {})",
        late_describe.object_id,
        late_describe.class_name,
        scene.slots[late].x,
        scene.slots[late].y,
        if n >= 2 { "joined" } else { "replaced the first" },
        if late_describe.model_in_use.is_empty() { "own" } else { late_describe.model_in_use.as_str() },
        if late_describe.class_model.is_empty() { "none" } else { late_describe.class_model.as_str() },
    );
    // The same episodes with uniform-random agents in every slot, in-process (fast), as the baseline.
    let total = summary.results.len() as u64;
    let random =
        paprl_lab::harness::run_curve(scene, paprl_agent::Method::Random, a.seed, total, &Default::default(), |_| {})
            .await?;
    println!(
        "\nlearning curve: mean reward per block, next to random agents (every slot filled) on the same episodes\n"
    );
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
