//! `paprl demo`: the embedded default. Starts a class registry (local directory store), an
//! environment and one agent process per slot of a scene on loopback ports it picks (each object
//! its own OS process, started from this same binary), runs episodes with a progress bar —
//! halfway an object joins and inherits its class's models — prints the summary and the learning
//! curve next to random agents, and stops every process it started, also on ctrl-c. With
//! `--http` the env also serves the live viewer; its URL is printed, and after the summary the
//! world goes on (one episode every `--http-pace-ms`) so the page keeps showing it learn, until
//! ctrl-c.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use paprl_env::scene::SceneSpec;
use paprl_lab::harness::agent_seed;
use paprl_lab::launch::{self, Service};
use paprl_proto::v1::ListObjectsRequest;
use paprl_proto::v1::environment_client::EnvironmentClient;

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
    let mut services: Vec<Service> = Vec::new();
    let outcome = tokio::select! {
        r = drive(&a, &scene, &exe, &dir, &mut services) => r,
        _ = tokio::signal::ctrl_c() => Err(anyhow::anyhow!("interrupted")),
    };
    let outcome = match (outcome, &a.http) {
        (Ok(()), Some(_)) => linger(&services[1].addr, a.http_pace_ms).await,
        (o, _) => o,
    };
    launch::stop_all(&mut services).await;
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

fn agent_args(a: &DemoArgs, env: &str, registry: &str, slot: &paprl_env::scene::SlotSpec, seed: u64) -> Vec<String> {
    let mut v: Vec<String> = vec![
        "agent".into(),
        "--env".into(),
        env.into(),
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
    if a.method == paprl_agent::Method::Pap {
        v.extend([
            "--registry".into(),
            registry.into(),
            "--publish-after".into(),
            "100".into(),
            "--publish-every".into(),
            "100".into(),
        ]);
    }
    v
}

async fn wait_objects(client: &mut EnvironmentClient<tonic::transport::Channel>, n: usize) -> anyhow::Result<Vec<u64>> {
    let deadline = Instant::now() + launch::START_TIMEOUT;
    loop {
        let objs = client
            .list_objects(ListObjectsRequest {})
            .await
            .map_err(|s| crate::commands::explain("listing objects", s))?
            .into_inner()
            .objects;
        if objs.len() == n {
            return Ok(objs.iter().map(|o| o.object_id).collect());
        }
        if Instant::now() > deadline {
            bail!("{} of {n} agents joined within {:?}", objs.len(), launch::START_TIMEOUT);
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

async fn start_agent(
    exe: &std::path::Path,
    dir: &std::path::Path,
    name: &str,
    args: &[String],
    slot: &paprl_env::scene::SlotSpec,
) -> anyhow::Result<Service> {
    let s = launch::spawn(exe, dir, name, args).await?;
    launch::wait_healthy(&s.addr, "paprl.v1.ObjectAgent", launch::START_TIMEOUT).await?;
    eprintln!("{name:<12} {}  {} at ({}, {})  pid {}", s.addr, slot.class, slot.x, slot.y, s.child.id().unwrap_or(0));
    Ok(s)
}

/// The whole demo: registry, env, agents; halfway an object joins (or, in a one-object scene,
/// replaces the first) and inherits what its class learned so far.
async fn drive(
    a: &DemoArgs,
    scene: &SceneSpec,
    exe: &std::path::Path,
    dir: &std::path::Path,
    services: &mut Vec<Service>,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let store = dir.join("registry-store");
    let reg_args: Vec<String> = vec!["registry".into(), "--store".into(), store.display().to_string()];
    services.push(launch::spawn(exe, dir, "registry", &reg_args).await?);
    let reg_addr = services[0].addr.clone();
    launch::wait_healthy(&reg_addr, "paprl.v1.ClassRegistry", launch::START_TIMEOUT).await?;
    eprintln!("registry     {reg_addr}  store {}", store.display());
    // The demo asks for its episodes in two calls; the env allows exactly that many per call.
    let env_args: Vec<String> =
        ["env", "--scene", &a.scene, "--seed", &a.seed.to_string(), "--max-episodes-per-call", &a.episodes.to_string()]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let mut env_args = env_args;
    let http_file = dir.join("env.http");
    if let Some(h) = &a.http {
        env_args.extend(["--http".into(), h.clone(), "--http-port-file".into(), http_file.display().to_string()]);
    }
    services.push(launch::spawn(exe, dir, "env", &env_args).await?);
    let env_addr = services[1].addr.clone();
    launch::wait_healthy(&env_addr, "paprl.v1.Environment", launch::START_TIMEOUT).await?;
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
    let mut agent_index = Vec::new();
    for &i in &initial {
        let s = start_agent(
            exe,
            dir,
            &format!("agent-{i}"),
            &agent_args(a, &env_addr, &reg_addr, &scene.slots[i], seed_of(i as u64)),
            &scene.slots[i],
        )
        .await?;
        agent_index.push(services.len());
        services.push(s);
        wait_objects(&mut client, agent_index.len()).await?;
    }
    eprintln!(
        "{} processes up in {:.1} s; running {} episodes",
        services.len(),
        t0.elapsed().as_secs_f64(),
        a.episodes
    );
    let t1 = Instant::now();
    let first_half = a.episodes / 2;
    let mut summary = crate::commands::stream_episodes(&mut client, &env, first_half, None).await?;

    if n < 2 {
        // Replace: the first object leaves (publishing what it learned), a newcomer takes its slot.
        let idx = agent_index[0];
        services[idx].stop().await;
        wait_objects(&mut client, 0).await?;
    }
    let name = format!("agent-{late}-late");
    let s = start_agent(
        exe,
        dir,
        &name,
        &agent_args(a, &env_addr, &reg_addr, &scene.slots[late], seed_of(100 + late as u64)),
        &scene.slots[late],
    )
    .await?;
    let late_addr = s.addr.clone();
    services.push(s);
    let expected = if n >= 2 { n } else { 1 };
    wait_objects(&mut client, expected).await?;
    // The env lists the newcomer as soon as it answers Join; the agent stores its id a moment
    // later, when the answer reaches it.
    let late_describe = {
        let mut c =
            paprl_proto::v1::object_agent_client::ObjectAgentClient::connect(paprl_core::server::to_uri(&late_addr))
                .await?;
        let deadline = Instant::now() + launch::START_TIMEOUT;
        loop {
            let d = c
                .describe(paprl_proto::v1::DescribeRequest {})
                .await
                .map_err(|s| crate::commands::explain("describing the newcomer", s))?
                .into_inner();
            if d.object_id != 0 {
                break d;
            }
            if Instant::now() > deadline {
                bail!("the newcomer did not learn its object id within {:?}", launch::START_TIMEOUT);
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    };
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
