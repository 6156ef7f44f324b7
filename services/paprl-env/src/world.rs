//! The world: the table of joined objects, the join/leave-at-episode-boundary rule, and the
//! wait-and-see episode loop that asks objects to decide through [`ObjectLink`] and tells them
//! the outcome. The same loop runs behind the gRPC server and in-process experiments, so both
//! produce the same numbers for the same seed and the same agent behaviour.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use paprl_core::server::Secret;
use paprl_core::{ClassName, ObjectLink};
use paprl_proto::v1::{
    DecideRequest, EndEpisodeRequest, EpisodeResult, ObjectInfo, ObjectOutcome, RemovedRequest, SlotInfo, Vec2,
};
use rapier2d::prelude::PhysicsPipeline;
use tokio::sync::broadcast;

use crate::ball::BallDraw;
use crate::episode::{Advance, Episode, Frames};
use crate::error::EnvError;
use crate::scene::{SLOT_MATCH_TOLERANCE_M, SceneSpec};
use crate::template::Template;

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
    /// Record the ball and the objects' rotations every this many physics steps, for the
    /// viewer (`None`: no frames are recorded).
    pub frame_every: Option<u32>,
}

impl WorldConfig {
    /// For a world whose agents are called in-process: deadlines no decision on a loaded machine
    /// could miss (an in-process call cannot hang, but a slow one must never be cut short, or
    /// the run would depend on the machine's load).
    pub fn in_process() -> Self {
        WorldConfig {
            decide_timeout: Duration::from_secs(600),
            end_episode_timeout: Duration::from_secs(600),
            ..WorldConfig::default()
        }
    }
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
            frame_every: None,
        }
    }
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
    /// What the object's own agent presents on Heartbeat and Leave (`None` in-process).
    secret: Option<Secret>,
    /// The membership lease (`None`: the object never lapses, as in-process).
    lease: Option<Duration>,
    last_heartbeat: Instant,
    /// Why a `Leaving` object goes (left, lease lapsed).
    leave_reason: String,
    phase: Phase,
    decisions: u64,
    failures: u64,
    consecutive_failures: u32,
    model_in_use: String,
    trust_factor: f64,
}

impl Entry {
    /// Whether `presented` is this object's secret (one joined in-process has none: never).
    fn presents_secret(&self, presented: Option<&str>) -> bool {
        match (&self.secret, presented) {
            (Some(s), Some(p)) => paprl_core::auth::constant_time_eq(p, s.expose()),
            _ => false,
        }
    }
}

struct State {
    objects: BTreeMap<u64, Entry>,
    next_id: u64,
    next_episode: u64,
    /// Why recently removed objects were removed, for their agents' heartbeats (bounded: the
    /// oldest are forgotten; an id below `next_id` that is not here was removed long ago).
    removed: BTreeMap<u64, String>,
}

/// Removal reasons kept for heartbeats.
const REMEMBERED_REMOVALS: usize = 4096;

impl State {
    fn remember_removal(&mut self, id: u64, reason: &str) {
        self.removed.insert(id, reason.to_string());
        while self.removed.len() > REMEMBERED_REMOVALS {
            self.removed.pop_first();
        }
    }
}

/// What a heartbeat learns about an object's membership.
#[derive(Clone, Debug, PartialEq)]
pub enum Membership {
    Active,
    Removed(String),
    Unknown,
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
    /// The object's secret, for its Heartbeat and Leave (`None` in-process).
    pub secret: Option<Secret>,
    /// The membership lease (`None` in-process: a direct call cannot lapse).
    pub lease: Option<Duration>,
}

impl JoinSpec {
    /// An object whose agent lives in this process: no secret, no lease.
    pub fn in_process(
        class: ClassName,
        position: Option<(f64, f64)>,
        method: String,
        link: Arc<dyn ObjectLink>,
    ) -> Self {
        JoinSpec { class, position, method, link, secret: None, lease: None }
    }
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

/// What the world publishes after each episode, to `WatchEpisodes` watchers and the viewer
/// alike: the result and, when the world records frames, the episode's sampled frames and the
/// slot of each object (in the result's object order).
#[derive(Debug)]
pub struct Published {
    pub result: EpisodeResult,
    pub frames: Option<Frames>,
    pub slots: Vec<u32>,
    /// `result` encoded, made by the first watcher that sends it and shared by all.
    encoded: std::sync::OnceLock<bytes::Bytes>,
}

impl Published {
    pub fn new(result: EpisodeResult, frames: Option<Frames>, slots: Vec<u32>) -> Published {
        Published { result, frames, slots, encoded: std::sync::OnceLock::new() }
    }

    /// The result's protobuf encoding (computed once; a clone is a reference count).
    pub fn encoded_result(&self) -> bytes::Bytes {
        self.encoded.get_or_init(|| prost::Message::encode_to_vec(&self.result).into()).clone()
    }
}

pub struct World {
    scene: SceneSpec,
    cfg: WorldConfig,
    state: Mutex<State>,
    runner: Arc<tokio::sync::Mutex<Runner>>,
    watch: broadcast::Sender<Arc<Published>>,
    membership: tokio::sync::Notify,
}

/// A call the transport ended at its own deadline (the gRPC timeout the link sets equals ours).
fn is_timeout(s: &tonic::Status) -> bool {
    s.code() == tonic::Code::DeadlineExceeded
        || (s.code() == tonic::Code::Cancelled && s.message().contains("Timeout expired"))
}

/// A removal to announce to an agent, outside the state lock.
type Notice = (Arc<dyn ObjectLink>, RemovedRequest);

/// Takes an object out of the table, remembering why (for its heartbeats).
fn take_out(st: &mut State, id: u64, reason: String) -> Option<Notice> {
    let e = st.objects.remove(&id)?;
    st.remember_removal(id, &reason);
    Some((e.link, RemovedRequest { object_id: id, reason, environment_stopping: false }))
}

/// Sends each notice from a task of its own and returns the tasks (which end within 2 s).
fn notify_removed(notices: Vec<Notice>) -> Vec<tokio::task::JoinHandle<()>> {
    notices
        .into_iter()
        .map(|(link, notice)| {
            tracing::info!(object_id = notice.object_id, reason = %notice.reason, "object removed");
            // Best effort: a gone agent must not hold anything up.
            tokio::spawn(async move {
                let _ = tokio::time::timeout(Duration::from_secs(2), link.removed(notice)).await;
            })
        })
        .collect()
}

impl World {
    pub fn new(scene: SceneSpec, cfg: WorldConfig) -> Arc<World> {
        let (watch, _) = broadcast::channel(cfg.watch_buffer.max(1));
        Arc::new(World {
            scene,
            cfg,
            state: Mutex::new(State {
                objects: BTreeMap::new(),
                next_id: 1,
                next_episode: 0,
                removed: BTreeMap::new(),
            }),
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
    pub fn join(&self, spec: JoinSpec) -> Result<Joined, EnvError> {
        let joined = {
            let mut st = self.state();
            if st.objects.len() >= self.cfg.max_objects {
                return Err(EnvError::ResourceExhausted(format!(
                    "the world holds {} objects, the limit (--max-objects) is {}",
                    st.objects.len(),
                    self.cfg.max_objects
                )));
            }
            let taken = |slot: usize, st: &State| st.objects.values().any(|e| e.slot == slot);
            let of_class: Vec<usize> =
                (0..self.scene.slots.len()).filter(|&i| self.scene.slots[i].class == spec.class).collect();
            if of_class.is_empty() {
                return Err(EnvError::FailedPrecondition(format!(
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
                        return Err(EnvError::InvalidArgument(format!(
                            "position: no {} slot within {SLOT_MATCH_TOLERANCE_M} m of ({x}, {y}); its slots are at {}",
                            spec.class,
                            centres.join(", ")
                        )));
                    };
                    if taken(i, &st) {
                        return Err(EnvError::FailedPrecondition(format!(
                            "slot {i} at ({x}, {y}) is taken (an object that leaves frees it at the next episode boundary)"
                        )));
                    }
                    i
                }
                None => of_class.iter().copied().find(|&i| !taken(i, &st)).ok_or_else(|| {
                    EnvError::FailedPrecondition(format!(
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
                    secret: spec.secret,
                    lease: spec.lease,
                    last_heartbeat: Instant::now(),
                    leave_reason: "left".into(),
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
    pub fn leave(&self, object_id: u64) -> Result<(), EnvError> {
        self.remove_at_boundary(object_id, "left")
    }

    /// Removes an object at the next episode boundary for `reason` (its agent hears it).
    pub fn leave_because(&self, object_id: u64, reason: &str) -> Result<(), EnvError> {
        self.remove_at_boundary(object_id, reason)
    }

    /// Takes an object out at the next episode boundary (at once if it never took part), telling
    /// its agent `reason`.
    fn remove_at_boundary(&self, object_id: u64, reason: &str) -> Result<(), EnvError> {
        {
            let mut st = self.state();
            let Some(e) = st.objects.get_mut(&object_id) else {
                return Err(EnvError::NotFound(format!("object_id {object_id} is not in this world")));
            };
            match e.phase {
                // It never took part: nothing to wait for.
                Phase::Joining => {
                    let notice = take_out(&mut st, object_id, reason.to_string());
                    drop(st);
                    let _ = notify_removed(notice.into_iter().collect());
                    self.membership.notify_waiters();
                    return Ok(());
                }
                Phase::Active => {
                    e.phase = Phase::Leaving;
                    e.leave_reason = reason.to_string();
                }
                Phase::Leaving => {}
            }
        }
        self.boundary_if_idle();
        self.membership.notify_waiters();
        Ok(())
    }

    /// Whether `presented` is the secret object `object_id` joined with (`NotFound` when it is
    /// not in the world). An object joined in-process has none and matches nothing.
    pub fn secret_matches(&self, object_id: u64, presented: Option<&str>) -> Result<bool, EnvError> {
        let st = self.state();
        let Some(e) = st.objects.get(&object_id) else {
            return Err(EnvError::NotFound(format!("object_id {object_id} is not in this world")));
        };
        Ok(e.presents_secret(presented))
    }

    /// An object's agent renews its lease. A removed object learns why; an id this world never
    /// gave out (the environment restarted since) is `Unknown`. A member must present its secret.
    pub fn heartbeat(&self, object_id: u64, presented: Option<&str>) -> Result<Membership, EnvError> {
        let mut st = self.state();
        if let Some(e) = st.objects.get_mut(&object_id) {
            if !e.presents_secret(presented) {
                return Err(EnvError::Unauthenticated(format!(
                    "Heartbeat for object {object_id} needs that object's secret as {} metadata",
                    paprl_core::auth::OBJECT_SECRET_HEADER
                )));
            }
            e.last_heartbeat = Instant::now();
            // A leaving object is a member until the boundary: it still gets the EndEpisode of
            // the episode it is in, and hears of its removal once that is over.
            return Ok(Membership::Active);
        }
        if let Some(reason) = st.removed.get(&object_id) {
            return Ok(Membership::Removed(reason.clone()));
        }
        if object_id > 0 && object_id < st.next_id {
            return Ok(Membership::Removed("removed".into()));
        }
        Ok(Membership::Unknown)
    }

    /// Removes every object whose lease lapsed (no heartbeat for its lease); returns their ids.
    pub fn expire_leases(&self) -> Vec<u64> {
        let now = Instant::now();
        let lapsed: Vec<(u64, Duration)> = self
            .state()
            .objects
            .values()
            .filter(|e| e.phase != Phase::Leaving)
            .filter_map(|e| e.lease.filter(|&l| now.duration_since(e.last_heartbeat) > l).map(|l| (e.id, l)))
            .collect();
        for (id, lease) in &lapsed {
            let reason = format!("lease lapsed: no heartbeat for {} ms (--lease-ms)", lease.as_millis());
            tracing::warn!(object_id = id, %reason, "removing the object");
            let _ = self.remove_at_boundary(*id, &reason);
        }
        lapsed.into_iter().map(|(id, _)| id).collect()
    }

    /// When no episode is running, now is a boundary: apply pending joins and leaves at once.
    /// Called after every join and leave, and by whoever stops running episodes (a finished or
    /// cancelled `RunEpisodes`), so that a change made during the last episode is not left
    /// waiting for an episode that may never come.
    pub fn boundary_if_idle(&self) {
        if let Ok(_guard) = self.runner.try_lock() {
            let notices = Self::apply_boundary(&mut self.state());
            let _ = notify_removed(notices);
        }
    }

    fn apply_boundary(st: &mut State) -> Vec<Notice> {
        let leaving: Vec<(u64, String)> =
            st.objects.values().filter(|e| e.phase == Phase::Leaving).map(|e| (e.id, e.leave_reason.clone())).collect();
        let mut notices = Vec::new();
        for (id, reason) in leaving {
            notices.extend(take_out(st, id, reason));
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

    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Published>> {
        self.watch.subscribe()
    }

    /// Every publication from now on, each with how many this watcher missed before it (a
    /// watcher that falls more than `watch_buffer` behind skips ahead; the world never waits).
    /// Ends when `shutdown` is cancelled.
    pub fn watch(
        &self,
        shutdown: tokio_util::sync::CancellationToken,
    ) -> impl futures::Stream<Item = (Arc<Published>, u64)> + Send + use<> {
        futures::stream::unfold((self.subscribe(), shutdown), |(mut rx, shutdown)| async move {
            let mut dropped = 0u64;
            loop {
                tokio::select! {
                    _ = shutdown.cancelled() => return None,
                    r = rx.recv() => match r {
                        Ok(p) => return Some(((p, dropped), (rx, shutdown))),
                        Err(broadcast::error::RecvError::Lagged(n)) => dropped += n,
                        Err(broadcast::error::RecvError::Closed) => return None,
                    },
                }
            }
        })
    }

    /// Exclusive right to run episodes; `None` while another caller holds it.
    pub fn try_runner(&self) -> Option<tokio::sync::OwnedMutexGuard<Runner>> {
        self.runner.clone().try_lock_owned().ok()
    }

    /// Applies pending joins and leaves now; the runner proves no episode is running.
    pub fn boundary(&self, _runner: &mut Runner) {
        let notices = Self::apply_boundary(&mut self.state());
        let _ = notify_removed(notices);
    }

    pub async fn runner(&self) -> tokio::sync::OwnedMutexGuard<Runner> {
        self.runner.clone().lock_owned().await
    }

    /// Removes every object because the environment stops, telling each agent so (it waits
    /// for the environment to come back and joins again).
    /// Returns the tasks sending the `Removed` notices, for a caller that wants to see them off.
    pub fn remove_all(&self, reason: &str) -> Vec<tokio::task::JoinHandle<()>> {
        let notices: Vec<Notice> = {
            let mut st = self.state();
            let ids: Vec<u64> = st.objects.keys().copied().collect();
            ids.into_iter().filter_map(|id| take_out(&mut st, id, reason.to_string())).collect()
        };
        let stopping =
            notices.into_iter().map(|(l, n)| (l, RemovedRequest { environment_stopping: true, ..n })).collect();
        notify_removed(stopping)
    }

    /// Runs one episode: applies the boundary, runs the wait-and-see loop, delivers every
    /// `EndEpisode`, updates the table and publishes the result to watchers.
    pub async fn run_episode(&self, runner: &mut Runner) -> EpisodeResult {
        let (participants, episode) = self.begin_episode();
        let template = runner.template(&self.scene, &participants);
        let draw = BallDraw::for_episode(&self.scene, self.cfg.seed, episode);
        let mut ep = Episode::new(&template, &draw);
        if let Some(every) = self.cfg.frame_every {
            ep.record_frames(every);
        }
        let mut outcomes: Vec<ObjectOutcome> = participants
            .iter()
            .map(|p| ObjectOutcome { object_id: p.id, class_name: p.class.as_str().into(), ..Default::default() })
            .collect();
        while let Advance::Decide { index, pre_state } = ep.advance(&mut runner.pipeline) {
            let action = self.decide(&participants[index], episode, &pre_state, &mut outcomes[index]).await;
            ep.apply(action.as_deref());
        }
        // advance() returned Done, so the outcome exists.
        let outcome = ep.outcome().expect("episode finished");
        for (out, it) in outcomes.iter_mut().zip(&outcome.interactions) {
            if let Some(post) = it.post_state {
                out.post_state = post.to_vec();
            }
        }
        self.deliver_end_episodes(&participants, &mut outcomes, episode, outcome.reward, outcome.in_basket()).await;
        let removed = self.settle(&outcomes);
        let result = EpisodeResult {
            episode,
            seed: paprl_core::seed::derive(self.cfg.seed, paprl_core::seed::stream::EPISODE, episode),
            reward: outcome.reward,
            in_basket: outcome.in_basket(),
            outcome: outcome.termination.as_str().into(),
            steps: outcome.steps,
            min_distance: outcome.min_distance,
            objects: outcomes,
            removed,
        };
        tracing::debug!(episode, reward = result.reward, in_basket = result.in_basket, "episode finished");
        // No watcher is fine.
        let slots = participants.iter().map(|p| p.slot as u32).collect();
        let _ = self.watch.send(Arc::new(Published::new(result.clone(), ep.take_frames(), slots)));
        result
    }

    /// The episode boundary: pending joins and leaves take effect, and the episode index is
    /// taken. Returns the objects that take part, in ascending id (the trigger service order).
    fn begin_episode(&self) -> (Vec<Participant>, u64) {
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
        let _ = notify_removed(notices);
        (participants, episode)
    }

    /// Asks one object for its action under the Decide deadline; records the answer (or the
    /// failure) in `out`. `None` means the object keeps its defaults.
    async fn decide(
        &self,
        p: &Participant,
        episode: u64,
        pre_state: &[f64],
        out: &mut ObjectOutcome,
    ) -> Option<Vec<f64>> {
        out.triggered = true;
        out.pre_state = pre_state.to_vec();
        let req = DecideRequest { object_id: p.id, episode, pre_state: pre_state.to_vec() };
        let answer = match tokio::time::timeout(self.cfg.decide_timeout, p.link.decide(req)).await {
            Err(_) => Err(format!("Decide missed its deadline of {:?}", self.cfg.decide_timeout)),
            Ok(Err(status)) if is_timeout(&status) => {
                Err(format!("Decide missed its deadline of {:?}", self.cfg.decide_timeout))
            }
            Ok(Err(status)) => Err(format!("Decide failed: {}: {}", status.code(), status.message())),
            Ok(Ok(resp)) => match p.class.action_box().validate(p.class, &resp.action) {
                Ok(()) => Ok(resp),
                Err(e) => Err(format!("Decide returned an invalid action: {e}")),
            },
        };
        match answer {
            Ok(resp) => {
                out.acted = true;
                out.action = resp.action.clone();
                out.model_in_use = resp.model_in_use;
                out.trust_factor = resp.trust_factor;
                Some(resp.action)
            }
            Err(reason) => {
                tracing::warn!(object_id = p.id, episode, %reason, "decision failed; the object keeps its defaults");
                out.failed = true;
                out.failure = reason;
                None
            }
        }
    }

    /// Every object that acted gets exactly one EndEpisode, all at once, each under its
    /// deadline; the next episode waits for all. A failed delivery is recorded in the object's
    /// outcome (`failed`, `failure`): it counts as the failure it is.
    async fn deliver_end_episodes(
        &self,
        participants: &[Participant],
        outcomes: &mut [ObjectOutcome],
        episode: u64,
        reward: f64,
        in_basket: bool,
    ) {
        let deadline = self.cfg.end_episode_timeout;
        let deliveries = participants.iter().zip(outcomes.iter()).filter(|(_, o)| o.acted).map(|(p, o)| {
            let req = EndEpisodeRequest {
                object_id: p.id,
                episode,
                pre_state: o.pre_state.clone(),
                action: o.action.clone(),
                post_state: o.post_state.clone(),
                reward,
                in_basket,
            };
            let link = p.link.clone();
            async move {
                match tokio::time::timeout(deadline, link.end_episode(req)).await {
                    Err(_) => Err(format!("EndEpisode missed its deadline of {deadline:?}")),
                    Ok(Err(s)) if is_timeout(&s) => Err(format!("EndEpisode missed its deadline of {deadline:?}")),
                    Ok(Err(s)) => Err(format!("EndEpisode failed: {}: {}", s.code(), s.message())),
                    Ok(Ok(())) => Ok(()),
                }
            }
        });
        let delivered: Vec<Result<(), String>> = futures::future::join_all(deliveries).await;
        for (out, r) in outcomes.iter_mut().filter(|o| o.acted).zip(delivered) {
            if let Err(reason) = r {
                tracing::warn!(object_id = out.object_id, episode, %reason, "EndEpisode not delivered");
                out.failed = true;
                out.failure = reason;
            }
        }
    }

    /// Updates the table from the episode's outcomes: counters, model in use, failures; removes
    /// objects past `max_consecutive_failures` (telling their agents) and returns their ids.
    fn settle(&self, outcomes: &[ObjectOutcome]) -> Vec<u64> {
        let mut removed = Vec::new();
        let notices = {
            let mut st = self.state();
            let mut notices = Vec::new();
            for out in outcomes {
                let Some(e) = st.objects.get_mut(&out.object_id) else { continue };
                if out.acted {
                    e.decisions += 1;
                    e.model_in_use = out.model_in_use.clone();
                    e.trust_factor = out.trust_factor;
                }
                if out.failed {
                    e.failures += 1;
                    e.consecutive_failures += 1;
                } else if out.acted {
                    e.consecutive_failures = 0;
                }
                if e.consecutive_failures >= self.cfg.max_consecutive_failures {
                    let reason = format!(
                        "{} consecutive failed calls (--max-failures {})",
                        e.consecutive_failures, self.cfg.max_consecutive_failures
                    );
                    removed.push(out.object_id);
                    notices.extend(take_out(&mut st, out.object_id, reason));
                }
            }
            notices
        };
        let _ = notify_removed(notices);
        removed
    }
}

impl Runner {
    /// The world for this set of participants: built once per membership, then reused.
    fn template(&mut self, scene: &SceneSpec, participants: &[Participant]) -> Arc<Template> {
        let slots: Vec<usize> = participants.iter().map(|p| p.slot).collect();
        match &self.cache {
            Some((key, t)) if *key == slots => t.clone(),
            _ => {
                let t = Arc::new(Template::new(scene, &slots));
                self.cache = Some((slots, t.clone()));
                t
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use async_trait::async_trait;
    use paprl_proto::v1::DecideResponse;
    use std::sync::atomic::{AtomicU64, Ordering};
    use tonic::Status;

    /// An agent in a test: answers with the box's centre (or fails), counts EndEpisodes.
    struct Stub {
        class: ClassName,
        fail_decide: bool,
        fail_end: bool,
        ends: AtomicU64,
        removed: Mutex<Option<String>>,
    }

    impl Stub {
        fn new(class: ClassName, fail_decide: bool, fail_end: bool) -> Arc<Stub> {
            Arc::new(Stub { class, fail_decide, fail_end, ends: AtomicU64::new(0), removed: Mutex::new(None) })
        }
    }

    #[async_trait]
    impl ObjectLink for Stub {
        async fn decide(&self, _req: DecideRequest) -> Result<DecideResponse, Status> {
            if self.fail_decide {
                return Err(Status::unavailable("stub down"));
            }
            Ok(DecideResponse {
                action: self.class.action_box().midpoint(),
                model_in_use: "stub".into(),
                trust_factor: 0.5,
            })
        }
        async fn end_episode(&self, _req: EndEpisodeRequest) -> Result<(), Status> {
            self.ends.fetch_add(1, Ordering::SeqCst);
            if self.fail_end { Err(Status::unavailable("stub gone")) } else { Ok(()) }
        }
        async fn removed(&self, notice: RemovedRequest) {
            *self.removed.lock().unwrap() = Some(notice.reason);
        }
        fn endpoint(&self) -> String {
            "stub".into()
        }
    }

    fn world(scene: &str, max_failures: u32) -> Arc<World> {
        let cfg = WorldConfig { seed: 3, max_consecutive_failures: max_failures, ..WorldConfig::default() };
        World::new(crate::scene::builtin(scene).unwrap(), cfg)
    }

    fn spec(class: ClassName, link: Arc<Stub>) -> JoinSpec {
        JoinSpec::in_process(class, None, "stub".into(), link)
    }

    #[tokio::test]
    async fn joins_and_leaves_take_effect_at_the_boundary_and_slots_fill_in_order() {
        let w = world("two-rotating", 3);
        let a = w.join(spec(ClassName::RotatingWall, Stub::new(ClassName::RotatingWall, false, false))).unwrap();
        let b = w.join(spec(ClassName::RotatingWall, Stub::new(ClassName::RotatingWall, false, false))).unwrap();
        assert_eq!((a.object_id, a.slot, b.object_id, b.slot), (1, 0, 2, 1));
        assert!(matches!(
            w.join(spec(ClassName::RotatingWall, Stub::new(ClassName::RotatingWall, false, false))),
            Err(EnvError::FailedPrecondition(_))
        ));
        let mut runner = w.runner().await;
        let r = w.run_episode(&mut runner).await;
        assert_eq!(r.objects.iter().map(|o| o.object_id).collect::<Vec<_>>(), vec![1, 2]);
        // A leave while the runner is held waits for the next boundary.
        w.leave(1).unwrap();
        assert_eq!(w.object_count(), 2);
        let r = w.run_episode(&mut runner).await;
        assert_eq!(r.objects.iter().map(|o| o.object_id).collect::<Vec<_>>(), vec![2]);
        assert_eq!(w.object_count(), 1);
        drop(runner);
        // Ids are never reused; the freed slot is taken again.
        let c = w.join(spec(ClassName::RotatingWall, Stub::new(ClassName::RotatingWall, false, false))).unwrap();
        assert_eq!((c.object_id, c.slot), (3, 0));
    }

    #[tokio::test]
    async fn remove_all_hands_back_tasks_that_end_once_every_notice_is_delivered() {
        let w = world("two-rotating", 3);
        let stubs = [0, 1].map(|_| Stub::new(ClassName::RotatingWall, false, false));
        for s in &stubs {
            w.join(spec(ClassName::RotatingWall, s.clone())).unwrap();
        }
        let tasks = w.remove_all("environment shutting down");
        assert_eq!(tasks.len(), 2, "one notice per object");
        // What the server awaits (bounded) before it exits, instead of sleeping.
        tokio::time::timeout(Duration::from_secs(30), futures::future::join_all(tasks)).await.unwrap();
        for s in &stubs {
            assert_eq!(s.removed.lock().unwrap().as_deref(), Some("environment shutting down"));
        }
        assert_eq!(w.object_count(), 0);
        assert!(w.remove_all("again").is_empty(), "nothing left to notify, nothing to wait for");
    }

    #[tokio::test]
    async fn each_acting_object_gets_one_end_episode_and_failures_remove_it() {
        let w = world("single-rotating", 2);
        let stub = Stub::new(ClassName::RotatingWall, false, true);
        w.join(spec(ClassName::RotatingWall, stub.clone())).unwrap();
        let mut runner = w.runner().await;
        let first = w.run_episode(&mut runner).await;
        let o = &first.objects[0];
        assert!(o.acted && o.failed, "a failed EndEpisode is reported: {o:?}");
        assert!(o.failure.contains("EndEpisode failed"), "{}", o.failure);
        assert_eq!(stub.ends.load(Ordering::SeqCst), 1);
        let second = w.run_episode(&mut runner).await;
        assert_eq!(second.removed, vec![1], "removed after --max-failures consecutive failures");
        assert_eq!(stub.ends.load(Ordering::SeqCst), 2, "exactly one EndEpisode per acted episode");
        assert_eq!(w.object_count(), 0);
        drop(runner);
    }

    #[tokio::test]
    async fn a_failed_decide_keeps_the_defaults_and_gets_no_end_episode() {
        let w = world("single-rotating", 10);
        let down = Stub::new(ClassName::RotatingWall, true, false);
        w.join(spec(ClassName::RotatingWall, down.clone())).unwrap();
        let mut runner = w.runner().await;
        for _ in 0..3 {
            let r = w.run_episode(&mut runner).await;
            let o = &r.objects[0];
            assert!(o.triggered && !o.acted && o.failed && o.action.is_empty(), "{o:?}");
        }
        assert_eq!(down.ends.load(Ordering::SeqCst), 0);
        assert_eq!(w.list_objects()[0].consecutive_failures, 3);
    }
}
