//! `paprl bench agent`: a PaP agent's Decide latency in-process and over loopback gRPC (the
//! agent process's own server), in alternating blocks, and its training updates/s.

use std::io::Write;
use std::time::Instant;

use clap::Args;
use paprl_core::seed;
use rand::Rng;

use crate::error::LabError;
use crate::stats::percentile;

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

/// A synthetic pre-interaction state: the ball near the object, its attributes mid-range.
fn pre_state(rng: &mut impl Rng) -> Vec<f64> {
    let mut s: Vec<f64> = (0..paprl_core::features::STATE_DIM).map(|_| rng.random_range(-3.0..3.0)).collect();
    s[6] = 0.6;
    s[7] = 0.6;
    s[8] = 15.0;
    s
}

pub async fn agent(b: &AgentBench, out: &mut impl Write) -> Result<(), LabError> {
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

    // The same agent behind the agent process's own server on loopback, on a runtime of its
    // own (as in its own process), so the client's and the server's tasks do not share worker
    // threads.
    let (tx, rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server_handle = handle.clone();
    // The secret the environment would send, so the timed calls pay for its check too.
    let secret = paprl_core::auth::new_secret();
    let slot = paprl_agent::service::SecretSlot::default();
    slot.set(Some(secret.clone()));
    let server = std::thread::spawn(move || -> Result<(), LabError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(LabError::io("starting the server's runtime"))?;
        rt.block_on(async move {
            let (listener, addr) = paprl_core::server::bind("127.0.0.1:0", None)
                .await
                .map_err(|e| LabError::Bench(format!("binding the agent's port: {e}")))?;
            let _ = tx.send(addr);
            let service = paprl_agent::service::AgentService::new(server_handle, addr.to_string(), slot);
            paprl_agent::server::serve_agent(listener, service, Default::default(), async move {
                let _ = stop_rx.await;
            })
            .await?;
            Ok(())
        })
    });
    let addr = rx.recv().map_err(|_| LabError::Bench("the agent's server did not start".into()))?;
    let mut client = paprl_proto::v1::object_agent_client::ObjectAgentClient::connect(format!("http://{addr}"))
        .await
        .map_err(|e| LabError::Bench(format!("connecting to the agent at {addr}: {e}")))?;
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
            paprl_core::auth::set_object_secret(req.metadata_mut(), &secret)
                .map_err(|s| LabError::Bench(s.message().to_string()))?;
            client.decide(req).await.map_err(|s| LabError::Bench(format!("Decide: {}: {}", s.code(), s.message())))?;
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
    writeln!(
        out,
        "PaP Decide, {} candidates, hidden {h}, {} member(s): {gflop_nominal:.3} GFLOP nominal, {gflop:.3} executed per decision; kernel {}",
        b.candidates,
        b.ensemble,
        paprl_agent::kernel::Kernel::detect().name()
    )?;
    writeln!(out, "{:<12} {:>9} {:>9} {:>12}", "transport", "p50 ms", "p99 ms", "GFLOP/s p50")?;
    for (name, v) in [("in-process", &local), ("gRPC", &remote)] {
        let p50 = percentile(v, 0.5);
        writeln!(out, "{name:<12} {:>9.3} {:>9.3} {:>12.1}", ms(p50), ms(percentile(v, 0.99)), gflop / p50)?;
    }
    writeln!(out, "gRPC adds {:.3} ms at p50", ms(percentile(&remote, 0.5) - percentile(&local, 0.5)))?;
    writeln!(
        out,
        "training: {:.0} minibatch updates/s (batch 64; transition and reward model each count)",
        updates / t_train
    )?;
    Ok(())
}
