//! Benchmarks, not tests: `paprl bench physics` (headless episodes and physics steps per second
//! on one core, per built-in scene, uniform-random actions), `paprl bench agent` (Decide latency
//! in-process and over gRPC, training updates/s), `paprl bench layers` (each dense layer of a
//! decision alone, with every kernel this CPU runs), `paprl bench experiment` (one experiment
//! run's episodes/s in one process, over processes, and over processes with the agents pinned
//! to CPUs, and the ratios).

use std::time::Instant;

use clap::{Args, Subcommand};
use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::scene::{BUILTIN_NAMES, SceneSpec};
use paprl_env::template::Template;
use rand::Rng;
use rapier2d::prelude::PhysicsPipeline;

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Episodes/s and steps/s of the rapier2d platform on one core.
    Physics(PhysicsBench),
    /// Decide latency (in-process and over loopback gRPC) and training updates/s of a PaP agent.
    Agent(AgentBench),
    /// Each dense layer of a PaP decision alone, with every kernel this CPU runs: where Decide's
    /// arithmetic time goes.
    Layers(LayersBench),
    /// Episodes/s of one experiment run in one process and over processes (the two transports),
    /// the agent processes placed by the scheduler and pinned to CPUs.
    Experiment(ExperimentBench),
}

#[derive(Args, Debug)]
pub struct LayersBench {
    /// Rows per layer call: the candidates a decision scores.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub rows: u64,
    /// Hidden width (default: the agents' own).
    #[arg(long, default_value_t = paprl_agent::config::DEFAULT_HIDDEN, value_parser = parse_hidden)]
    pub hidden: usize,
    /// Timed repetitions per layer and kernel; the median is reported.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub repeats: u64,
}

fn parse_hidden(s: &str) -> Result<usize, String> {
    let max = paprl_core::model_file::MAX_HIDDEN;
    match s.parse::<usize>() {
        Ok(h) if (1..=max).contains(&h) => Ok(h),
        _ => Err(format!("must be a whole number in [1, {max}]")),
    }
}

#[derive(Args, Debug)]
pub struct ExperimentBench {
    /// The preset whose scene, schedule and configuration are run.
    #[arg(long, default_value = "fig3-two-rotating")]
    pub preset: String,
    /// Method of every object.
    #[arg(long, default_value = "pap-online")]
    pub method: paprl_lab::preset::ExpMethod,
    /// Episodes per transport (the preset's schedule is cut to them).
    #[arg(long, default_value_t = 1000)]
    pub episodes: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args, Debug)]
pub struct AgentBench {
    /// Timed decisions per transport.
    #[arg(long, default_value_t = 300)]
    pub decisions: u64,
    /// Candidate actions per decision.
    #[arg(long, default_value_t = 10_000)]
    pub candidates: usize,
    /// Hidden width (default: the agents' own).
    #[arg(long, default_value_t = paprl_agent::config::DEFAULT_HIDDEN)]
    pub hidden: usize,
    /// Members of the learner's own models (default 1, the paper's single model).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=paprl_agent::config::MAX_ENSEMBLE as u64))]
    pub ensemble: u64,
}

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

pub async fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Physics(b) => tokio::task::spawn_blocking(move || physics(b)).await?,
        BenchCmd::Agent(b) => agent(b).await,
        BenchCmd::Layers(b) => tokio::task::spawn_blocking(move || layers(b)).await?,
        BenchCmd::Experiment(b) => experiment(b).await,
    }
}

/// Times every layer of a decision's two MLPs on `rows` rows in the fast path's chunks, each
/// kernel in turn within every repetition (so that all see the same machine load), and checks
/// that the hand-written kernels agree bit for bit while it is at it.
fn layers(b: LayersBench) -> anyhow::Result<()> {
    use paprl_agent::kernel::{Dense, Kernel, fma_peak};
    use paprl_agent::model::FAST_CHUNK_ROWS;
    // Rounds of the register-only FMA loop after each timed pass: under 0.1 ms at these peaks.
    const PEAK_ROUNDS: usize = 10_000;

    let h = b.hidden;
    let rows = b.rows as usize;
    // (name, inputs, outputs, ReLU): the transition model with the state folded into the first
    // layer's bias (3 action columns), then the reward model on post-state ⊕ action.
    let shapes = [
        ("transition fc0", 3, h, true),
        ("transition fc1", h, h, true),
        ("transition fc2", h, 6, false),
        ("reward fc0", 9, h, true),
        ("reward fc1", h, h, true),
        ("reward fc2", h, 1, false),
    ];
    let kernels: Vec<Kernel> = Kernel::ALL.into_iter().filter(|k| k.available()).collect();
    let mut rng = seed::rng(7, seed::stream::BENCH, 1);
    println!(
        "dense layers of one decision: {rows} rows in chunks of {FAST_CHUNK_ROWS} (one buffer each way), hidden {h}, median of {} repetitions; kernel in use {}",
        b.repeats,
        Kernel::detect().name()
    );
    println!(
        "(% peak: of the same kernel's register-only FMA peak, measured right after each pass — on a shared VM the clock and the neighbours change it)"
    );
    println!("{:<16} {:>9} {:<9} {:>9} {:>9} {:>7}", "layer", "shape", "kernel", "p50 ms", "GFLOP/s", "% peak");
    let mut totals = vec![0.0; kernels.len()];
    let mut all_peaks: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::new()).collect();
    for (name, k, n, relu) in shapes {
        let w: Vec<f32> = (0..n * k).map(|_| rng.random_range(-0.3..0.3)).collect();
        let bias: Vec<f32> = (0..n).map(|_| rng.random_range(-0.1..0.1)).collect();
        let layer = Dense::new(w, &bias, k, n);
        // One chunk of inputs as the layer sees them (non-negative after a hidden layer's ReLU),
        // and one chunk of outputs: the fast path reuses both buffers for every chunk, so they
        // stay in cache as they do in a decision.
        let chunk = FAST_CHUNK_ROWS.min(rows);
        let src: Vec<f32> = (0..chunk * k).map(|_| rng.random_range(if k == h { 0.0 } else { -1.0 }..1.0)).collect();
        let mut outs: Vec<Vec<f32>> = kernels.iter().map(|_| vec![0.0; chunk * n]).collect();
        let mut times: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::with_capacity(b.repeats as usize)).collect();
        let mut peaks: Vec<Vec<f64>> = kernels.iter().map(|_| Vec::with_capacity(b.repeats as usize)).collect();
        for rep in 0..=b.repeats {
            for (ki, &kernel) in kernels.iter().enumerate() {
                let t0 = Instant::now();
                let mut start = 0;
                while start < rows {
                    let r = chunk.min(rows - start);
                    layer.forward(kernel, &src, k, &mut outs[ki], n, r, relu);
                    start += r;
                }
                // The first pass warms the caches and is not counted.
                if rep > 0 {
                    times[ki].push(t0.elapsed().as_secs_f64());
                    peaks[ki].extend(fma_peak(kernel, PEAK_ROUNDS));
                }
            }
        }
        let hand: Vec<usize> = (0..kernels.len()).filter(|&i| kernels[i] != Kernel::Portable).collect();
        if let Some(&first) = hand.first()
            && hand.iter().any(|&i| outs[i] != outs[first])
        {
            anyhow::bail!("{name}: the hand-written kernels disagree");
        }
        let gflop = 2.0 * (rows * k * n) as f64 / 1e9;
        for (ki, kernel) in kernels.iter().enumerate() {
            times[ki].sort_by(f64::total_cmp);
            peaks[ki].sort_by(f64::total_cmp);
            all_peaks[ki].extend(&peaks[ki]);
            let p50 = percentile(&times[ki], 0.5);
            totals[ki] += p50;
            let of_peak = if peaks[ki].is_empty() {
                "-".to_string()
            } else {
                format!("{:.0}", 100.0 * gflop / p50 / percentile(&peaks[ki], 0.5))
            };
            println!(
                "{name:<16} {:>9} {:<9} {:>9.3} {:>9.1} {of_peak:>7}",
                format!("{k}x{n}"),
                kernel.name(),
                p50 * 1e3,
                gflop / p50
            );
        }
    }
    for (ki, kernel) in kernels.iter().enumerate() {
        println!("{:<16} {:>9} {:<9} {:>9.3}", "all six", "", kernel.name(), totals[ki] * 1e3);
    }
    for (ki, kernel) in kernels.iter().enumerate() {
        let p = &mut all_peaks[ki];
        if !p.is_empty() {
            p.sort_by(f64::total_cmp);
            println!(
                "{:<16} {:>9} {:<9} {:>9} {:>9.1}  (register-only FMA loop; p10 {:.1}, p90 {:.1})",
                "FMA peak",
                "",
                kernel.name(),
                "",
                percentile(p, 0.5),
                percentile(p, 0.1),
                percentile(p, 0.9)
            );
        }
    }
    Ok(())
}

async fn experiment(b: ExperimentBench) -> anyhow::Result<()> {
    use paprl_lab::distributed::Placement;
    use paprl_lab::experiment::{RunInputs, run_in_process};
    let mut preset = paprl_lab::preset::Preset::builtin(&b.preset)?;
    preset.episodes = b.episodes;
    preset.schedule.retain(|c| c.after < b.episodes);
    let scene = SceneSpec::load(&preset.scene)?;
    let pretrained = std::collections::BTreeMap::new();
    let inputs = RunInputs { preset: &preset, scene: &scene, method: b.method, seed: b.seed, pretrained: &pretrained };
    // Each mode's whole run, and when its first and last episodes came in: the time to the first
    // includes starting the processes (distributed) or building the agents (in-process), and the
    // time after the last stopping them; a longer run spreads both over more episodes.
    let (mut first, mut last) = (None, None);
    let t0 = Instant::now();
    let local = run_in_process(&inputs, |_| {
        first.get_or_insert_with(Instant::now);
        last = Some(Instant::now());
    })
    .await?;
    let local_t = Timing::of(t0, first, last, local.len());
    let exe = std::env::current_exe()?;
    let distributed = async |placement: Placement| -> anyhow::Result<(Vec<_>, Timing)> {
        let dir = tempfile::tempdir()?;
        let (mut first, mut last) = (None, None);
        let t = Instant::now();
        let results = paprl_lab::distributed::run_distributed(&inputs, &exe, dir.path(), placement, |_| {
            first.get_or_insert_with(Instant::now);
            last = Some(Instant::now());
        })
        .await?;
        let timing = Timing::of(t, first, last, results.len());
        Ok((results, timing))
    };
    let (remote, remote_t) = distributed(Placement::Scheduler).await?;
    let (pinned, pinned_t) = distributed(Placement::PinAgents).await?;
    let same = local == remote && local == pinned;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "{} ({} objects at most), {}, {} episodes, seed {}, {cores} cores",
        preset.name,
        scene.slots.len(),
        b.method,
        b.episodes,
        b.seed
    );
    println!(
        "{:<20} {:>8} {:>12} {:>18} {:>22} {:>13}",
        "transport", "seconds", "episodes/s", "to first episode s", "episodes/s first-last", "after last s"
    );
    for (name, t) in [("in-process", &local_t), ("distributed", &remote_t), ("distributed, pinned", &pinned_t)] {
        println!(
            "{name:<20} {:>8.1} {:>12.0} {:>18.2} {:>22.0} {:>13.2}",
            t.seconds,
            t.rate(),
            t.to_first,
            t.steady_rate(),
            t.after_last()
        );
    }
    println!(
        "distributed / in-process: {:.2}, first to last episode {:.2}; pinned agents (--pin-agents): {:.2}, {:.2}  \
         (results identical: {same})",
        remote_t.rate() / local_t.rate(),
        remote_t.steady_rate() / local_t.steady_rate(),
        pinned_t.rate() / local_t.rate(),
        pinned_t.steady_rate() / local_t.steady_rate()
    );
    Ok(())
}

/// One transport's run in [`experiment`].
struct Timing {
    seconds: f64,
    to_first: f64,
    /// From the first episode's result to the last's.
    between: f64,
    episodes: usize,
}

impl Timing {
    fn of(start: Instant, first: Option<Instant>, last: Option<Instant>, episodes: usize) -> Timing {
        let seconds = start.elapsed().as_secs_f64();
        let to_first = first.map_or(seconds, |f| (f - start).as_secs_f64());
        let between = match (first, last) {
            (Some(f), Some(l)) => (l - f).as_secs_f64(),
            _ => 0.0,
        };
        Timing { seconds, to_first, between, episodes }
    }

    fn rate(&self) -> f64 {
        self.episodes as f64 / self.seconds
    }

    /// From the last episode's result to the end of the run (stopping the processes).
    fn after_last(&self) -> f64 {
        (self.seconds - self.to_first - self.between).max(0.0)
    }

    /// Episodes/s between the first episode's result and the last's (start-up and shutdown
    /// left out).
    fn steady_rate(&self) -> f64 {
        self.episodes.saturating_sub(1) as f64 / self.between
    }
}

fn physics(b: PhysicsBench) -> anyhow::Result<()> {
    let scenes: Vec<SceneSpec> = if b.scene == "all" {
        BUILTIN_NAMES.iter().map(|n| SceneSpec::load(n)).collect::<Result<_, _>>()?
    } else {
        vec![SceneSpec::load(&b.scene)?]
    };
    println!(
        "{:<16} {:>9} {:>12} {:>13} {:>12} {:>11} {:>8}",
        "scene", "episodes", "episodes/s", "steps/episode", "steps/s", "free steps", "basket"
    );
    for scene in scenes {
        let template = Template::new(&scene, &(0..scene.slots.len()).collect::<Vec<_>>());
        let mut pipeline = PhysicsPipeline::new();
        // Warm-up: page in code and data before timing.
        for e in 0..50 {
            let draw = BallDraw::for_episode(&scene, b.seed, e);
            run_episode(&template, &draw, &mut pipeline, |_, _| None);
        }
        let mut rates = Vec::with_capacity(b.repeats.max(1));
        let (mut steps, mut free, mut baskets) = (0u64, 0u64, 0u64);
        for _ in 0..b.repeats.max(1) {
            (steps, free, baskets) = (0, 0, 0);
            let t0 = Instant::now();
            for e in 0..b.episodes {
                let draw = BallDraw::for_episode(&scene, b.seed, e);
                let mut rng = seed::rng(b.seed, seed::stream::BENCH, e);
                let o = run_episode(&template, &draw, &mut pipeline, |k, _| {
                    Some(template.objects[k].class.action_box().sample(&mut rng))
                });
                steps += u64::from(o.steps);
                free += u64::from(o.free_steps);
                baskets += u64::from(o.in_basket());
            }
            rates.push(b.episodes as f64 / t0.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        let eps = rates[rates.len() / 2];
        let steps_per_episode = steps as f64 / b.episodes as f64;
        println!(
            "{:<16} {:>9} {:>12.0} {:>13.1} {:>12.0} {:>10.1}% {:>7.1}%",
            scene.name,
            b.episodes,
            eps,
            steps_per_episode,
            eps * steps_per_episode,
            100.0 * free as f64 / steps.max(1) as f64,
            100.0 * baskets as f64 / b.episodes as f64
        );
    }
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn pre_state(rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f64> {
    let mut s: Vec<f64> = (0..paprl_core::features::STATE_DIM).map(|_| rng.random_range(-3.0..3.0)).collect();
    s[6] = 0.6;
    s[7] = 0.6;
    s[8] = 15.0;
    s
}

async fn agent(b: AgentBench) -> anyhow::Result<()> {
    use paprl_agent::LearnConfig;
    use paprl_agent::agent::{Agent, AgentHandle};
    use paprl_agent::learner::{Learner, Scoring};
    use paprl_agent::policy::{Policy, Transition};
    use paprl_core::ClassName;
    use paprl_proto::v1::DecideRequest;

    let class = ClassName::RotatingWall;
    // Greedy from the first decision, so every timed call scores all candidates.
    let cfg = LearnConfig {
        candidates: b.candidates,
        hidden: b.hidden,
        ensemble: b.ensemble as usize,
        epsilon_start: 0.0,
        epsilon_end: 0.0,
        ..LearnConfig::default()
    };
    let mut learner = Learner::new(class, Scoring::RewardOfPrediction, 1, cfg)?;
    let mut rng = seed::rng(7, seed::stream::BENCH, 0);
    // Training throughput on synthetic interactions (4 minibatch updates of each model of each member per call).
    let warm = 64;
    let timed = 200;
    let mut t_train = 0.0;
    for e in 0..(warm + timed) {
        let pre = pre_state(&mut rng);
        let action = class.action_box().from_unit(&[rng.random(), rng.random(), rng.random()]);
        let post: Vec<f64> = (0..6).map(|i| pre[i] * 0.5 + action[2]).collect();
        let t = Transition { episode: e, pre_state: pre, action, post_state: post, reward: rng.random_range(0.0..1.0) };
        let t0 = Instant::now();
        learner.learn(&t);
        if e >= warm {
            t_train += t0.elapsed().as_secs_f64();
        }
    }
    let updates = timed as f64 * 4.0 * 2.0 * b.ensemble as f64;
    let handle = AgentHandle::new(Agent::new(class, Box::new(learner)));

    // The same agent behind its gRPC service on loopback, on a runtime of its own (as in its
    // own process), so the client's and the server's tasks do not share worker threads.
    let (tx, rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server_handle = handle.clone();
    // The secret the environment would send, so the timed calls pay for its check too.
    let secret = paprl_core::auth::new_secret();
    let slot = paprl_agent::service::SecretSlot::default();
    slot.set(Some(secret.clone()));
    let server = std::thread::spawn(move || -> anyhow::Result<()> {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        rt.block_on(async move {
            let (listener, addr) = paprl_core::server::bind("127.0.0.1:0", None).await?;
            let _ = tx.send(addr);
            let svc = paprl_proto::v1::object_agent_server::ObjectAgentServer::new(
                paprl_agent::service::AgentService::new(server_handle, addr.to_string(), slot),
            );
            tonic::transport::Server::builder()
                .add_service(svc)
                .serve_with_incoming_shutdown(paprl_core::server::incoming(listener), async move {
                    let _ = stop_rx.await;
                })
                .await?;
            Ok(())
        })
    });
    let addr = rx.recv()?;
    let mut client = paprl_proto::v1::object_agent_client::ObjectAgentClient::connect(format!("http://{addr}")).await?;
    // Alternating blocks of 25 decisions per transport: both see the same machine load
    // (timings here drift by ±15 %), and within a block the agent's buffers stay warm in the
    // cache of the core that serves it, as they would in an agent process of its own.
    const BLOCK: u64 = 25;
    let mut local = Vec::with_capacity(b.decisions as usize);
    let mut remote = Vec::with_capacity(b.decisions as usize);
    let mut episode = 0u64;
    for block in 0..(b.decisions.div_ceil(BLOCK) + 1) {
        let warm_up = block == 0;
        for _ in 0..BLOCK {
            let req = DecideRequest { object_id: 0, episode, pre_state: pre_state(&mut rng) };
            episode += 1;
            let t0 = Instant::now();
            let _ = handle.lock().decide(&req)?;
            if !warm_up {
                local.push(t0.elapsed().as_secs_f64());
            }
        }
        for _ in 0..BLOCK {
            let req = DecideRequest { object_id: 0, episode, pre_state: pre_state(&mut rng) };
            episode += 1;
            let t0 = Instant::now();
            let mut req = tonic::Request::new(req);
            paprl_core::auth::set_object_secret(req.metadata_mut(), &secret)?;
            client.decide(req).await?;
            if !warm_up {
                remote.push(t0.elapsed().as_secs_f64());
            }
        }
    }
    let _ = stop_tx.send(());
    let _ = server.join();
    local.sort_by(f64::total_cmp);
    remote.sort_by(f64::total_cmp);
    // Every member scores every candidate.
    let (h, n) = (b.hidden, b.candidates as f64 * b.ensemble as f64);
    // Nominal: both MLPs on full rows. Executed: the state enters the transition model's first
    // layer once per decision, so that layer multiplies 3 action columns, not 12.
    let macs = (12 * h + h * h + h * 6) + (9 * h + h * h + h);
    let executed = (3 * h + h * h + h * 6) + (9 * h + h * h + h);
    let gflop_nominal = 2.0 * macs as f64 * n / 1e9;
    let gflop = 2.0 * executed as f64 * n / 1e9;
    let ms = |x: f64| x * 1e3;
    println!(
        "PaP Decide, {} candidates, hidden {h}, {} member(s): {gflop_nominal:.3} GFLOP nominal, {gflop:.3} executed per decision; kernel {}",
        b.candidates,
        b.ensemble,
        paprl_agent::kernel::Kernel::detect().name()
    );
    println!("{:<12} {:>9} {:>9} {:>12}", "transport", "p50 ms", "p99 ms", "GFLOP/s p50");
    for (name, v) in [("in-process", &local), ("gRPC", &remote)] {
        let p50 = percentile(v, 0.5);
        println!("{name:<12} {:>9.3} {:>9.3} {:>12.1}", ms(p50), ms(percentile(v, 0.99)), gflop / p50);
    }
    println!("gRPC adds {:.3} ms at p50", ms(percentile(&remote, 0.5) - percentile(&local, 0.5)));
    println!(
        "training: {:.0} minibatch updates/s (batch 64; transition and reward model each count)",
        updates / t_train
    );
    Ok(())
}
