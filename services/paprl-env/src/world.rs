//! The world: the table of joined objects, the join/leave-at-episode-boundary rule, and the
//! wait-and-see episode loop that asks objects to decide through [`ObjectLink`] and tells them
//! the outcome. The same loop runs behind the gRPC server and in-process experiments, so both
//! produce the same numbers for the same seed and the same agent behaviour.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use paprl_core::{ClassName, ObjectLink};
use paprl_proto::v1::{DecideRequest, EndEpisodeRequest, EpisodeResult, ObjectInfo, ObjectOutcome, SlotInfo, Vec2};
use rapier2d::prelude::PhysicsPipeline;
use tokio::sync::broadcast;

use crate::physics::{Advance, BallDraw, Episode, Template};
use crate::scene::{SLOT_MATCH_TOLERANCE_M, SceneSpec};

/// Limits and deadlines of a world; every one is a server flag.
#[derive(Clone, Debug)]
pub struct WorldConfig {
    pub seed: u64,
    pub decide_timeout: Duration,
    pub end_episode_timeout: Duration,
    /// Consecutive failed `Decide`/`EndEpisode` calls after which an object is removed.
    pub max_consecutive_failures: u32,
    pub max_objects: usize,
    pub max_episodes_per_call: u32,
    pub watch_buffer: usize,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            seed: 0,
            decide_timeout: Duration::from_millis(1000),
            end_episode_timeout: Duration::from_millis(5000),
            max_consecutive_failures: 3,
            max_objects: 16,
            max_episodes_per_call: 100_000,
            watch_buffer: 1024,
        }
    }
}

/// Why the world refused a request; `service.rs` maps each to a gRPC status.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("{0}")]
    ResourceExhausted(String),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Joining,
    Active,
    Leaving,
}

impl Phase {
    fn as_str(self) -> &'static str {
        match self {
            Phase::Joining => "joining",
            Phase::Active => "active",
            Phase::Leaving => "leaving",
        }
    }
}

struct Entry {
    id: u64,
    class: ClassName,
    slot: usize,
    method: String,
    link: Arc<dyn ObjectLink>,
    phase: Phase,
    decisions: u64,
    failures: u64,
    consecutive_failures: u32,
    model_in_use: String,
    trust_factor: f64,
}

struct State {
    objects: BTreeMap<u64, Entry>,
    next_id: u64,
    next_episode: u64,
}

/// Physics workspace and the template of the current membership; owned by whoever runs
/// episodes, one at a time.
pub struct Runner {
    pipeline: PhysicsPipeline,
    cache: Option<(Vec<usize>, Arc<Template>)>,
}

/// What a caller asks of `join`.
pub struct JoinSpec {
    pub class: ClassName,
    pub position: Option<(f64, f64)>,
    pub method: String,
    pub link: Arc<dyn ObjectLink>,
}

/// What a successful `join` returns.
#[derive(Clone, Debug)]
pub struct Joined {
    pub object_id: u64,
    pub slot: usize,
    pub position: (f64, f64),
    pub effective_from_episode: u64,
    pub default_action: Vec<f64>,
}

/// One object taking part in an episode.
struct Participant {
    id: u64,
    class: ClassName,
    slot: usize,
    link: Arc<dyn ObjectLink>,
}

pub struct World {
    scene: SceneSpec,
    cfg: WorldConfig,
    state: Mutex<State>,
    runner: Arc<tokio::sync::Mutex<Runner>>,
    watch: broadcast::Sender<EpisodeResult>,
    membership: tokio::sync::Notify,
}

/// A removal to announce to an agent, outside the state lock.
type Notice = (Arc<dyn ObjectLink>, u64, String);

fn notify_removed(notices: Vec<Notice>) {
    for (link, id, reason) in notices {
        tracing::info!(object_id = id, %reason, "object removed");
        // Best effort: a gone agent must not hold anything up.
        tokio::spawn(async move {
            let _ = tokio::time::timeout(Duration::from_secs(2), link.removed(id, &reason)).await;
        });
    }
}

impl World {
    pub fn new(scene: SceneSpec, cfg: WorldConfig) -> Arc<World> {
        let (watch, _) = broadcast::channel(cfg.watch_buffer.max(1));
        Arc::new(World {
            scene,
            cfg,
            state: Mutex::new(State { objects: BTreeMap::new(), next_id: 1, next_episode: 0 }),
            runner: Arc::new(tokio::sync::Mutex::new(Runner { pipeline: PhysicsPipeline::new(), cache: None })),
            watch,
            membership: tokio::sync::Notify::new(),
        })
    }

    pub fn scene(&self) -> &SceneSpec {
        &self.scene
    }

    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic while holding this lock would be a bug in this file; the table stays usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Adds an object; it takes part from the next episode on.
    pub fn join(&self, spec: JoinSpec) -> Result<Joined, WorldError> {
        let joined = {
            let mut st = self.state();
            if st.objects.len() >= self.cfg.max_objects {
                return Err(WorldError::ResourceExhausted(format!(
                    "the world holds {} objects, the limit (--max-objects) is {}",
                    st.objects.len(),
                    self.cfg.max_objects
                )));
            }
            let taken = |slot: usize, st: &State| st.objects.values().any(|e| e.slot == slot);
            let of_class: Vec<usize> =
                (0..self.scene.slots.len()).filter(|&i| self.scene.slots[i].class == spec.class).collect();
            if of_class.is_empty() {
                return Err(WorldError::FailedPrecondition(format!(
                    "scene {} has no {} slot",
                    self.scene.name, spec.class
                )));
            }
            let slot = match spec.position {
                Some((x, y)) => {
                    let found = of_class.iter().copied().find(|&i| {
                        let s = &self.scene.slots[i];
                        ((s.x - x).powi(2) + (s.y - y).powi(2)).sqrt() <= SLOT_MATCH_TOLERANCE_M
                    });
                    let Some(i) = found else {
                        let centres: Vec<String> = of_class
                            .iter()
                            .map(|&i| format!("({}, {})", self.scene.slots[i].x, self.scene.slots[i].y))
                            .collect();
                        return Err(WorldError::InvalidArgument(format!(
                            "position: no {} slot within {SLOT_MATCH_TOLERANCE_M} m of ({x}, {y}); its slots are at {}",
                            spec.class,
                            centres.join(", ")
                        )));
                    };
                    if taken(i, &st) {
                        return Err(WorldError::FailedPrecondition(format!(
                            "slot {i} at ({x}, {y}) is taken (an object that leaves frees it at the next episode boundary)"
                        )));
                    }
                    i
                }
                None => of_class.iter().copied().find(|&i| !taken(i, &st)).ok_or_else(|| {
                    WorldError::FailedPrecondition(format!(
                        "every {} slot of scene {} is taken ({} slots)",
                        spec.class,
                        self.scene.name,
                        of_class.len()
                    ))
                })?,
            };
            let id = st.next_id;
            st.next_id += 1;
            st.objects.insert(
                id,
                Entry {
                    id,
                    class: spec.class,
                    slot,
                    method: spec.method,
                    link: spec.link,
                    phase: Phase::Joining,
                    decisions: 0,
                    failures: 0,
                    consecutive_failures: 0,
                    model_in_use: String::new(),
                    trust_factor: 0.0,
                },
            );
            let s = &self.scene.slots[slot];
            Joined {
                object_id: id,
                slot,
                position: (s.x, s.y),
                effective_from_episode: st.next_episode,
                default_action: s.default_action(),
            }
        };
        tracing::info!(object_id = joined.object_id, class = %spec.class, slot = joined.slot, "object joined");
        self.boundary_if_idle();
        self.membership.notify_waiters();
        Ok(joined)
    }

    /// Removes an object at the next episode boundary.
    pub fn leave(&self, object_id: u64) -> Result<(), WorldError> {
        {
            let mut st = self.state();
            let Some(e) = st.objects.get_mut(&object_id) else {
                return Err(WorldError::NotFound(format!("object_id {object_id} is not in this world")));
            };
            e.phase = match e.phase {
                // It never took part: nothing to wait for.
                Phase::Joining => {
                    let e = st.objects.remove(&object_id).expect("present");
                    drop(st);
                    notify_removed(vec![(e.link, object_id, "left".into())]);
                    self.membership.notify_waiters();
                    return Ok(());
                }
                Phase::Active | Phase::Leaving => Phase::Leaving,
            };
        }
        self.boundary_if_idle();
        self.membership.notify_waiters();
        Ok(())
    }

    /// When no episode is running, now is a boundary: apply pending joins and leaves at once.
    /// Called after every join and leave, and by whoever stops running episodes (a finished or
    /// cancelled `RunEpisodes`), so that a change made during the last episode is not left
    /// waiting for an episode that may never come.
    pub fn boundary_if_idle(&self) {
        if let Ok(_guard) = self.runner.try_lock() {
            let notices = Self::apply_boundary(&mut self.state());
            notify_removed(notices);
        }
    }

    fn apply_boundary(st: &mut State) -> Vec<Notice> {
        let leaving: Vec<u64> = st.objects.values().filter(|e| e.phase == Phase::Leaving).map(|e| e.id).collect();
        let mut notices = Vec::new();
        for id in leaving {
            if let Some(e) = st.objects.remove(&id) {
                notices.push((e.link, id, "left".to_string()));
            }
        }
        for e in st.objects.values_mut() {
            if e.phase == Phase::Joining {
                e.phase = Phase::Active;
            }
        }
        notices
    }

    pub fn list_objects(&self) -> Vec<ObjectInfo> {
        let st = self.state();
        st.objects
            .values()
            .map(|e| {
                let s = &self.scene.slots[e.slot];
                ObjectInfo {
                    object_id: e.id,
                    class_name: e.class.as_str().into(),
                    slot: e.slot as u32,
                    position: Some(Vec2 { x: s.x, y: s.y }),
                    endpoint: e.link.endpoint(),
                    method: e.method.clone(),
                    state: e.phase.as_str().into(),
                    decisions: e.decisions,
                    failures: e.failures,
                    consecutive_failures: e.consecutive_failures,
                    model_in_use: e.model_in_use.clone(),
                    trust_factor: e.trust_factor,
                }
            })
            .collect()
    }

    pub fn slots(&self) -> Vec<SlotInfo> {
        let st = self.state();
        self.scene
            .slots
            .iter()
            .enumerate()
            .map(|(i, s)| SlotInfo {
                slot: i as u32,
                class_name: s.class.as_str().into(),
                position: Some(Vec2 { x: s.x, y: s.y }),
                size: s.size,
                default_action: s.default_action(),
                object_id: st.objects.values().find(|e| e.slot == i).map_or(0, |e| e.id),
            })
            .collect()
    }

    pub fn next_episode(&self) -> u64 {
        self.state().next_episode
    }

    pub fn object_count(&self) -> usize {
        self.state().objects.len()
    }

    /// Resolves when an object joins or leaves (for `--autorun`).
    pub async fn membership_changed(&self) {
        self.membership.notified().await
    }

    pub fn subscribe(&self) -> broadcast::Receiver<EpisodeResult> {
        self.watch.subscribe()
    }

    /// Exclusive right to run episodes; `None` while another caller holds it.
    pub fn try_runner(&self) -> Option<tokio::sync::OwnedMutexGuard<Runner>> {
        self.runner.clone().try_lock_owned().ok()
    }

    pub async fn runner(&self) -> tokio::sync::OwnedMutexGuard<Runner> {
        self.runner.clone().lock_owned().await
    }

    /// Removes every object (at shutdown), telling each agent.
    pub fn remove_all(&self, reason: &str) {
        let notices: Vec<Notice> = {
            let mut st = self.state();
            std::mem::take(&mut st.objects).into_values().map(|e| (e.link, e.id, reason.to_string())).collect()
        };
        notify_removed(notices);
    }

    /// Runs one episode: applies the boundary, runs the wait-and-see loop, delivers every
    /// `EndEpisode`, updates the table and publishes the result to watchers.
    pub async fn run_episode(&self, runner: &mut Runner) -> EpisodeResult {
        let (participants, episode, notices) = {
            let mut st = self.state();
            let notices = Self::apply_boundary(&mut st);
            let participants: Vec<Participant> = st
                .objects
                .values()
                .map(|e| Participant { id: e.id, class: e.class, slot: e.slot, link: e.link.clone() })
                .collect();
            let episode = st.next_episode;
            st.next_episode += 1;
            (participants, episode, notices)
        };
        notify_removed(notices);

        let slots: Vec<usize> = participants.iter().map(|p| p.slot).collect();
        let template = match &runner.cache {
            Some((key, t)) if *key == slots => t.clone(),
            _ => {
                let t = Arc::new(Template::new(&self.scene, &slots));
                runner.cache = Some((slots, t.clone()));
                t
            }
        };
        let episode_seed = paprl_core::seed::derive(self.cfg.seed, paprl_core::seed::stream::EPISODE, episode);
        let draw = BallDraw::for_episode(&self.scene, self.cfg.seed, episode);
        let mut ep = Episode::new(&template, &draw);
        let mut outcomes: Vec<ObjectOutcome> = participants
            .iter()
            .map(|p| ObjectOutcome { object_id: p.id, class_name: p.class.as_str().into(), ..Default::default() })
            .collect();

        while let Advance::Decide { index, pre_state } = ep.advance(&mut runner.pipeline) {
            let p = &participants[index];
            let out = &mut outcomes[index];
            out.triggered = true;
            out.pre_state = pre_state.to_vec();
            let req = DecideRequest { object_id: p.id, episode, pre_state: pre_state.to_vec() };
            let answer = match tokio::time::timeout(self.cfg.decide_timeout, p.link.decide(req)).await {
                Err(_) => Err(format!("Decide missed its deadline of {:?}", self.cfg.decide_timeout)),
                Ok(Err(status)) => Err(format!("Decide failed: {}: {}", status.code(), status.message())),
                Ok(Ok(resp)) => match p.class.action_box().validate(p.class, &resp.action) {
                    Ok(()) => Ok(resp),
                    Err(e) => Err(format!("Decide returned an invalid action: {e}")),
                },
            };
            match answer {
                Ok(resp) => {
                    ep.apply(Some(&resp.action));
                    out.acted = true;
                    out.action = resp.action;
                    out.model_in_use = resp.model_in_use;
                    out.trust_factor = resp.trust_factor;
                }
                Err(reason) => {
                    tracing::warn!(object_id = p.id, episode, %reason, "decision failed; the object keeps its defaults");
                    ep.apply(None);
                    out.failed = true;
                    out.failure = reason;
                }
            }
        }
        // advance() returned Done, so the outcome exists.
        let outcome = ep.outcome().expect("episode finished");
        for (out, it) in outcomes.iter_mut().zip(&outcome.interactions) {
            if let Some(post) = it.post_state {
                out.post_state = post.to_vec();
            }
        }

        // Every object that acted gets exactly one EndEpisode; the next episode waits for all.
        let in_basket = outcome.in_basket();
        let deliveries = participants.iter().zip(&outcomes).filter(|(_, o)| o.acted).map(|(p, o)| {
            let req = EndEpisodeRequest {
                object_id: p.id,
                episode,
                pre_state: o.pre_state.clone(),
                action: o.action.clone(),
                post_state: o.post_state.clone(),
                reward: outcome.reward,
                in_basket,
            };
            let link = p.link.clone();
            let deadline = self.cfg.end_episode_timeout;
            async move {
                match tokio::time::timeout(deadline, link.end_episode(req)).await {
                    Err(_) => Err(format!("EndEpisode missed its deadline of {deadline:?}")),
                    Ok(Err(s)) => Err(format!("EndEpisode failed: {}: {}", s.code(), s.message())),
                    Ok(Ok(())) => Ok(()),
                }
            }
        });
        let delivered: Vec<Result<(), String>> = futures::future::join_all(deliveries).await;
        let mut end_failures: BTreeMap<u64, String> = BTreeMap::new();
        for ((p, _), r) in participants.iter().zip(&outcomes).filter(|(_, o)| o.acted).zip(delivered) {
            if let Err(reason) = r {
                tracing::warn!(object_id = p.id, episode, %reason, "EndEpisode not delivered");
                end_failures.insert(p.id, reason);
            }
        }

        let mut removed = Vec::new();
        let notices = {
            let mut st = self.state();
            let mut notices = Vec::new();
            for out in &outcomes {
                let Some(e) = st.objects.get_mut(&out.object_id) else { continue };
                if out.acted {
                    e.decisions += 1;
                    e.model_in_use = out.model_in_use.clone();
                    e.trust_factor = out.trust_factor;
                }
                let failed = out.failed || end_failures.contains_key(&out.object_id);
                if failed {
                    e.failures += 1;
                    e.consecutive_failures += 1;
                } else if out.acted {
                    e.consecutive_failures = 0;
                }
                if e.consecutive_failures >= self.cfg.max_consecutive_failures {
                    let e = st.objects.remove(&out.object_id).expect("present");
                    removed.push(e.id);
                    notices.push((
                        e.link,
                        e.id,
                        format!(
                            "{} consecutive failed calls (--max-failures {})",
                            e.consecutive_failures, self.cfg.max_consecutive_failures
                        ),
                    ));
                }
            }
            notices
        };
        notify_removed(notices);

        let result = EpisodeResult {
            episode,
            seed: episode_seed,
            reward: outcome.reward,
            in_basket,
            outcome: outcome.termination.as_str().into(),
            steps: outcome.steps,
            min_distance: outcome.min_distance,
            objects: outcomes,
            removed,
        };
        tracing::debug!(episode, reward = result.reward, in_basket, "episode finished");
        // No watcher is fine.
        let _ = self.watch.send(result.clone());
        result
    }
}
