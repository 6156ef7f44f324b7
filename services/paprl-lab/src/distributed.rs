//! The distributed transport of an experiment run: a registry, an environment and one agent
//! process per object (each re-executing a `paprl` binary: `paprl serve …`), driven over gRPC.
//! It plays the same schedule as the in-process runner and, for the same seed, produces the same
//! episode results bit for bit: every process gets the same seeds and configuration, the world
//! gets deadlines no call misses, and before a newcomer joins (or after an object leaves) the
//! driver waits until every publication due has landed in the registry, which is where the
//! in-process class store has them too.
//!
//! One ordering is not pinned: two objects publishing in the same stretch of episodes land in
//! the registry in arrival order, while the in-process store numbers them by object id. Results
//! are identical whenever at most one object publishes between two joins (the equality test's
//! case, and the paper's schedules for pap with a single object per class before each join).

use std::path::Path;
use std::time::{Duration, Instant};

use futures::StreamExt;
use paprl_agent::class_models::{ModelRecord, publish_model};
use paprl_agent::registry_client::connect;
use paprl_proto::v1::object_agent_client::ObjectAgentClient;
use paprl_proto::v1::{DescribeRequest, EpisodeResult, LeaveRequest, RunEpisodesRequest};
use tonic::transport::Channel;

use crate::error::LabError;
use crate::experiment::in_process::RunInputs;
use crate::harness::agent_seed;
use crate::launch::{self, AgentSpec, LocalWorld};
use crate::preset::ExpMethod;

/// Deadlines of the world's calls: no decision or training step may be cut short, or the run
/// would depend on the machine's load.
const NO_DEADLINE_MS: &str = "600000";
/// How long the driver waits for a publication to land or an agent to leave.
const SETTLE_TIMEOUT: Duration = Duration::from_secs(60);

fn status(what: &str) -> impl FnOnce(tonic::Status) -> LabError + '_ {
    move |s| LabError::Process(format!("{what}: {}: {}", s.code(), s.message()))
}

/// `msg` carrying the environment's token (the driver is its operator).
fn with_token<T>(msg: T, token: &paprl_core::server::Secret) -> Result<tonic::Request<T>, LabError> {
    let mut r = tonic::Request::new(msg);
    paprl_core::auth::set_bearer(r.metadata_mut(), token).map_err(status("token"))?;
    Ok(r)
}

/// One object of the run: the child `name`, and a client of its agent.
struct Object {
    object_id: u64,
    name: String,
    client: ObjectAgentClient<Channel>,
}

async fn agent_client(addr: &str) -> Result<ObjectAgentClient<Channel>, LabError> {
    ObjectAgentClient::connect(paprl_core::server::to_uri(addr))
        .await
        .map_err(|e| LabError::Process(format!("connecting to the agent at {addr}: {e}")))
}

/// Polls every `Describe` until `done` holds for it, bounded by `timeout`.
async fn wait_agents(
    objects: &mut [&mut Object],
    what: &str,
    timeout: Duration,
    done: impl Fn(&paprl_proto::v1::DescribeResponse) -> bool,
) -> Result<(), LabError> {
    let deadline = Instant::now() + timeout;
    for o in objects.iter_mut() {
        loop {
            let d = o.client.describe(DescribeRequest {}).await.map_err(status("Describe"))?.into_inner();
            if done(&d) {
                break;
            }
            if Instant::now() > deadline {
                return Err(LabError::Process(format!("{what}: not within {timeout:?} (object {})", o.object_id)));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    Ok(())
}

/// Where the agent processes of a distributed run may run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Placement {
    /// Wherever the kernel's scheduler puts them.
    #[default]
    Scheduler,
    /// The agent of slot `k` on the `k`-th CPU this process may use (modulo their number); the
    /// registry and the environment stay free. The environment asks every object that acted for
    /// its `EndEpisode` at once, and the scheduler sometimes wakes two agents on one CPU, where
    /// the second waits for the first to finish training; pinned, they train side by side.
    /// Results are the same either way.
    PinAgents,
}

/// Runs one (method, seed) over processes on loopback, re-executing `exe`; logs and the
/// registry's store go to `dir`. `on_episode` sees every result.
pub async fn run_distributed(
    inputs: &RunInputs<'_>,
    exe: &Path,
    dir: &Path,
    placement: Placement,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Vec<EpisodeResult>, LabError> {
    let RunInputs { preset, scene, method, seed, pretrained } = *inputs;
    preset.check_against(scene.slots.len())?;
    if preset.inherit_from.is_some() {
        return Err(LabError::Preset(format!(
            "{}: [inherit_from] (a source world played before episode 0) runs in process only; drop --distributed",
            preset.name
        )));
    }
    let cpus = match placement {
        Placement::Scheduler => Vec::new(),
        Placement::PinAgents => launch::allowed_cpus()?,
    };
    // The driver is the operator: only it may run episodes or make objects leave. The token
    // goes in the children's environment, not on their command lines.
    let env_token = paprl_core::auth::new_secret();
    let token_var = [("PAPRL_ENV_TOKEN".to_string(), env_token.expose().to_string())];
    let mut world = LocalWorld::new(exe, dir).with_vars(&token_var);
    let outcome = async {
        let reg_addr = world.start_registry(&dir.join("registry-store"), None).await?;
        if method == ExpMethod::PapOffline {
            let mut c = connect(&reg_addr).await?;
            for (&class, tensors) in pretrained {
                let record = ModelRecord::pretrained_transition(class, preset.learn.hidden);
                publish_model(&mut c, None, &record, tensors).await?;
            }
        }
        let env_args: Vec<String> = [
            "--scene",
            &preset.scene,
            "--seed",
            &seed.to_string(),
            "--decide-timeout-ms",
            NO_DEADLINE_MS,
            "--end-episode-timeout-ms",
            NO_DEADLINE_MS,
            "--max-episodes-per-call",
            &preset.episodes.to_string(),
            // A lease that lapsed on a loaded machine would change the run: none.
            "--lease-ms",
            "0",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        world.start_env(&env_args).await?;
        let mut envc = world.env_client().expect("the environment was just started");

        let mut objects: std::collections::BTreeMap<usize, Object> = Default::default();
        let mut joins = 0usize;
        let mut next_id = 1u64;
        let mut start = async |slot: usize, newcomer: bool, world: &mut LocalWorld| -> Result<Object, LabError> {
            let s = &scene.slots[slot];
            let agent_seed = if newcomer { agent_seed(seed, 1000 + joins) } else { agent_seed(seed, slot) };
            joins += usize::from(newcomer);
            let mut spec = AgentSpec::new(s.class.as_str(), method.agent_method().as_str(), agent_seed);
            spec.at = Some((s.x, s.y));
            spec.join_timeout_s = 30;
            spec.publish = Some((preset.publish_every, preset.publish_every));
            if method.inherits() || (method == ExpMethod::PapFresh && !newcomer) {
                spec.registry = Some(reg_addr.clone());
            }
            spec.extra = preset.learn.to_args();
            spec.cpu = (!cpus.is_empty()).then(|| cpus[slot % cpus.len()]);
            let name = format!("agent-{slot}-{next_id}");
            let object_id = world.start_agent(&name, &spec).await?;
            // Objects join one at a time, so ids follow the order of the schedule: the in-process
            // runner numbers them the same way.
            if object_id != next_id {
                return Err(LabError::Process(format!("{name} joined as object {object_id}, not {next_id}")));
            }
            next_id += 1;
            let addr = world.service(&name).map(|s| s.addr.clone()).unwrap_or_default();
            Ok(Object { object_id, name, client: agent_client(&addr).await? })
        };
        for slot in preset.initial_slots(scene.slots.len()) {
            let o = start(slot, false, &mut world).await?;
            objects.insert(slot, o);
        }
        let mut results = Vec::with_capacity(preset.episodes as usize);
        let mut boundaries: Vec<u64> = preset.schedule.iter().map(|c| c.after).collect();
        boundaries.push(preset.episodes);
        let mut done = 0u64;
        for end in boundaries {
            if end > done {
                let mut stream = envc
                    .run_episodes(with_token(RunEpisodesRequest { episodes: (end - done) as u32 }, &env_token)?)
                    .await
                    .map_err(status("RunEpisodes"))?
                    .into_inner();
                while let Some(r) = stream.next().await {
                    let r = r.map_err(status("RunEpisodes"))?;
                    on_episode(&r);
                    results.push(r);
                }
                done = end;
            }
            // Everything published so far lands before membership changes.
            let mut all: Vec<&mut Object> = objects.values_mut().collect();
            wait_agents(&mut all, "publications to land", SETTLE_TIMEOUT, |d| d.publications_pending == 0).await?;
            for change in preset.schedule.iter().filter(|c| c.after == end) {
                for slot in &change.leave {
                    if let Some(o) = objects.remove(slot) {
                        envc.leave(with_token(LeaveRequest { object_id: o.object_id }, &env_token)?)
                            .await
                            .map_err(status("Leave"))?;
                        // The agent is told, publishes what it learned on leaving, and exits.
                        world.wait_exit(&o.name, SETTLE_TIMEOUT).await?;
                    }
                }
                for &slot in &change.join {
                    let o = start(slot, true, &mut world).await?;
                    objects.insert(slot, o);
                }
            }
        }
        Ok(results)
    }
    .await;
    world.stop().await;
    outcome
}
