//! The world: the table of joined objects (`membership.rs`) under one lock, and the
//! wait-and-see episode loop that asks objects to decide through [`ObjectLink`] and tells them
//! the outcome. The same loop runs behind the gRPC server and in-process experiments, so both
//! produce the same numbers for the same seed and the same agent behaviour.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use paprl_proto::v1::{DecideRequest, EndEpisodeRequest, EpisodeResult, ObjectInfo, ObjectOutcome, SlotInfo};
use rapier2d::prelude::PhysicsPipeline;
use tokio::sync::broadcast;

use crate::ball::BallDraw;
use crate::episode::{Advance, Episode, Frames};
use crate::error::EnvError;
use crate::membership::{CallFaults, Participant, Table, notify_removed};
pub use crate::membership::{JoinSpec, Joined, Membership};
use crate::scene::SceneSpec;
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
            end_episode_timeout: Duration::from_millis(1000),
            max_consecutive_failures: 3,
            max_objects: 16,
            max_episodes_per_call: 100_000,
            watch_buffer: 1024,
            frame_every: None,
        }
    }
}

/// Physics workspace and the template of the current membership; owned by whoever runs
/// episodes, one at a time.
pub struct Runner {
    pipeline: PhysicsPipeline,
    cache: Option<(Vec<usize>, Arc<Template>)>,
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
    /// Shared with the background health probes of unresponsive objects.
    state: Arc<Mutex<Table>>,
    runner: Arc<tokio::sync::Mutex<Runner>>,
    watch: broadcast::Sender<Arc<Published>>,
    membership: tokio::sync::Notify,
}

/// A call the transport ended at its own deadline (the gRPC timeout the link sets equals ours).
fn is_timeout(s: &tonic::Status) -> bool {
    s.code() == tonic::Code::DeadlineExceeded
        || (s.code() == tonic::Code::Cancelled && s.message().contains("Timeout expired"))
}

impl World {
    pub fn new(scene: SceneSpec, cfg: WorldConfig) -> Arc<World> {
        let (watch, _) = broadcast::channel(cfg.watch_buffer.max(1));
        Arc::new(World {
            scene,
            cfg,
            state: Arc::new(Mutex::new(Table::new())),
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

    fn state(&self) -> std::sync::MutexGuard<'_, Table> {
        // A panic while holding this lock would be a bug in this file; the table stays usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Adds an object; it takes part from the next episode on.
    pub fn join(&self, spec: JoinSpec) -> Result<Joined, EnvError> {
        let class = spec.class;
        let joined = self.state().admit(&self.scene, self.cfg.max_objects, spec)?;
        tracing::info!(object_id = joined.object_id, %class, slot = joined.slot, "object joined");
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
        let now = self.state().mark_leaving(object_id, reason)?;
        match now {
            Some(notice) => {
                let _ = notify_removed(vec![notice]);
            }
            None => self.boundary_if_idle(),
        }
        self.membership.notify_waiters();
        Ok(())
    }

    /// Whether `presented` is the secret object `object_id` joined with (`NotFound` when it is
    /// not in the world). An object joined in-process has none and matches nothing.
    pub fn secret_matches(&self, object_id: u64, presented: Option<&str>) -> Result<bool, EnvError> {
        self.state().secret_matches(object_id, presented)
    }

    /// An object's agent renews its lease. A removed object learns why; an id this world never
    /// gave out (the environment restarted since) is `Unknown`. A member must present its secret.
    pub fn heartbeat(&self, object_id: u64, presented: Option<&str>) -> Result<Membership, EnvError> {
        self.state().heartbeat(object_id, presented)
    }

    /// Removes every object whose lease lapsed (no heartbeat for its lease); returns their ids.
    pub fn expire_leases(&self) -> Vec<u64> {
        let lapsed = self.state().lapsed(Instant::now());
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
            let notices = self.state().apply_boundary();
            let _ = notify_removed(notices);
        }
    }

    pub fn list_objects(&self) -> Vec<ObjectInfo> {
        self.state().list(&self.scene)
    }

    pub fn slots(&self) -> Vec<SlotInfo> {
        self.state().slots(&self.scene)
    }

    pub fn next_episode(&self) -> u64 {
        self.state().next_episode()
    }

    pub fn object_count(&self) -> usize {
        self.state().len()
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
        let notices = self.state().apply_boundary();
        let _ = notify_removed(notices);
    }

    pub async fn runner(&self) -> tokio::sync::OwnedMutexGuard<Runner> {
        self.runner.clone().lock_owned().await
    }

    /// Removes every object because the environment stops, telling each agent so (it waits
    /// for the environment to come back and joins again).
    /// Returns the tasks sending the `Removed` notices, for a caller that wants to see them off.
    pub fn remove_all(&self, reason: &str) -> Vec<tokio::task::JoinHandle<()>> {
        let notices = self.state().remove_all(reason);
        notify_removed(notices)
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
        let mut faults = CallFaults::default();
        while let Advance::Decide { index, pre_state } = ep.advance(&mut runner.pipeline) {
            let action =
                self.decide(&participants[index], episode, &pre_state, &mut outcomes[index], &mut faults).await;
            ep.apply(action.as_deref());
        }
        // advance() returned Done, so the outcome exists.
        let outcome = ep.outcome().expect("episode finished");
        for (out, it) in outcomes.iter_mut().zip(&outcome.interactions) {
            if let Some(post) = it.post_state {
                out.post_state = post.to_vec();
            }
        }
        self.deliver_end_episodes(
            &participants,
            &mut outcomes,
            &mut faults,
            episode,
            outcome.reward,
            outcome.in_basket(),
        )
        .await;
        let removed = self.settle(&outcomes, &faults, episode);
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
        let (participants, episode, notices) = self.state().begin_episode();
        let _ = notify_removed(notices);
        (participants, episode)
    }

    /// Asks one object for its action under the Decide deadline; records the answer (or the
    /// failure) in `out`, a missed deadline in `faults`. An unresponsive object is not asked.
    /// `None` means the object keeps its defaults.
    async fn decide(
        &self,
        p: &Participant,
        episode: u64,
        pre_state: &[f64],
        out: &mut ObjectOutcome,
        faults: &mut CallFaults,
    ) -> Option<Vec<f64>> {
        out.triggered = true;
        out.pre_state = pre_state.to_vec();
        if let Some(since) = p.unresponsive_since {
            out.failed = true;
            out.failure = format!(
                "not asked: its agent missed a deadline in episode {since} and has not answered its health check since"
            );
            faults.skipped.push(p.id);
            return None;
        }
        let req = DecideRequest { object_id: p.id, episode, pre_state: pre_state.to_vec() };
        // A failure's reason, and whether it was a missed deadline (what makes it unresponsive).
        let missed = || (format!("Decide missed its deadline of {:?}", self.cfg.decide_timeout), true);
        let answer = match tokio::time::timeout(self.cfg.decide_timeout, p.link.decide(req)).await {
            Err(_) => Err(missed()),
            Ok(Err(status)) if is_timeout(&status) => Err(missed()),
            Ok(Err(status)) => Err((format!("Decide failed: {}: {}", status.code(), status.message()), false)),
            Ok(Ok(resp)) => match p.class.action_box().validate(p.class, &resp.action) {
                Ok(()) => Ok(resp),
                Err(e) => Err((format!("Decide returned an invalid action: {e}"), false)),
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
            Err((reason, missed_deadline)) => {
                tracing::warn!(object_id = p.id, episode, %reason, "decision failed; the object keeps its defaults");
                if missed_deadline {
                    faults.missed_deadline.push(p.id);
                }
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
        faults: &mut CallFaults,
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
                let missed = || (format!("EndEpisode missed its deadline of {deadline:?}"), true);
                match tokio::time::timeout(deadline, link.end_episode(req)).await {
                    Err(_) => Err(missed()),
                    Ok(Err(s)) if is_timeout(&s) => Err(missed()),
                    Ok(Err(s)) => Err((format!("EndEpisode failed: {}: {}", s.code(), s.message()), false)),
                    Ok(Ok(())) => Ok(()),
                }
            }
        });
        let delivered: Vec<Result<(), (String, bool)>> = futures::future::join_all(deliveries).await;
        for (out, r) in outcomes.iter_mut().filter(|o| o.acted).zip(delivered) {
            if let Err((reason, missed_deadline)) = r {
                tracing::warn!(object_id = out.object_id, episode, %reason, "EndEpisode not delivered");
                if missed_deadline {
                    faults.missed_deadline.push(out.object_id);
                }
                out.failed = true;
                out.failure = reason;
            }
        }
    }

    /// Updates the table from the episode's outcomes: counters, model in use, failures; removes
    /// objects past `max_consecutive_failures` (telling their agents) and returns their ids.
    /// An object that missed a deadline is probed in the background (see [`probe`]).
    fn settle(&self, outcomes: &[ObjectOutcome], faults: &CallFaults, episode: u64) -> Vec<u64> {
        let max = self.cfg.max_consecutive_failures;
        let (removed, notices, to_probe) = self.state().settle(outcomes, faults, episode, max);
        let _ = notify_removed(notices);
        for (id, link) in to_probe {
            tracing::warn!(
                object_id = id,
                episode,
                "the agent missed a deadline: going on without it while probing its health"
            );
            tokio::spawn(probe(self.state.clone(), id, link, self.cfg.decide_timeout, max));
        }
        removed
    }
}

/// Asks an unresponsive object's agent for its health, each check under `deadline`, until it
/// answers (it is asked again from the next episode) or fails checks up to `max_failures`
/// consecutive failures in all (the next episode's settlement removes it). The world never waits
/// on this: a frozen agent costs it the one deadline it missed.
async fn probe(state: Arc<Mutex<Table>>, id: u64, link: Arc<dyn paprl_core::ObjectLink>, deadline: Duration, max: u32) {
    loop {
        // The link's check has the deadline too; this bounds a link that ignores it.
        let answered = matches!(tokio::time::timeout(deadline, link.probe(deadline)).await, Ok(Ok(())));
        let mut table = state.lock().unwrap_or_else(|p| p.into_inner());
        if answered {
            table.resume(id);
            return;
        }
        if !table.check_failed(id, max) {
            return;
        }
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
    use paprl_core::{ClassName, ObjectLink};
    use paprl_proto::v1::DecideResponse;
    use paprl_proto::v1::RemovedRequest;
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

    /// An agent whose Decide never answers (frozen), and whose health check answers or not as
    /// `healthy` says; counts Decides and checks.
    struct Frozen {
        healthy: std::sync::atomic::AtomicBool,
        decides: AtomicU64,
        checks: AtomicU64,
    }

    #[async_trait]
    impl ObjectLink for Frozen {
        async fn decide(&self, _req: DecideRequest) -> Result<DecideResponse, Status> {
            self.decides.fetch_add(1, Ordering::SeqCst);
            std::future::pending().await
        }
        async fn end_episode(&self, _req: EndEpisodeRequest) -> Result<(), Status> {
            Ok(())
        }
        async fn removed(&self, _notice: RemovedRequest) {}
        fn endpoint(&self) -> String {
            "frozen".into()
        }
        fn probes(&self) -> bool {
            true
        }
        async fn probe(&self, _deadline: Duration) -> Result<(), Status> {
            self.checks.fetch_add(1, Ordering::SeqCst);
            if !self.healthy.load(Ordering::SeqCst) {
                // Frozen: the world's own timeout ends the check.
                std::future::pending::<()>().await;
            }
            Ok(())
        }
    }

    fn frozen_world(healthy: bool, max_failures: u32) -> (Arc<World>, Arc<Frozen>) {
        let cfg = WorldConfig {
            seed: 3,
            max_consecutive_failures: max_failures,
            decide_timeout: Duration::from_millis(50),
            ..WorldConfig::default()
        };
        let w = World::new(crate::scene::builtin("single-rotating").unwrap(), cfg);
        let f = Arc::new(Frozen {
            healthy: std::sync::atomic::AtomicBool::new(healthy),
            decides: AtomicU64::new(0),
            checks: AtomicU64::new(0),
        });
        w.join(JoinSpec::in_process(ClassName::RotatingWall, None, "frozen".into(), f.clone())).unwrap();
        (w, f)
    }

    #[tokio::test]
    async fn a_frozen_agent_costs_one_deadline_then_is_skipped_and_removed_by_its_health_checks() {
        let (w, f) = frozen_world(false, 3);
        let mut runner = w.runner().await;
        let mut results = Vec::new();
        // Bounded: the probe's checks take 50 ms each; the world runs on meanwhile.
        for _ in 0..100_000 {
            let r = w.run_episode(&mut runner).await;
            let gone = !r.removed.is_empty();
            results.push(r);
            if gone {
                break;
            }
            tokio::task::yield_now().await;
        }
        assert_eq!(results.last().unwrap().removed, vec![1], "removed by rule");
        assert_eq!(f.decides.load(Ordering::SeqCst), 1, "asked once, then never again while unresponsive");
        assert_eq!(f.checks.load(Ordering::SeqCst), 2, "then two failed checks: 3 failures in all");
        let outs: Vec<&ObjectOutcome> = results.iter().map(|r| &r.objects[0]).collect();
        assert!(outs[0].failure.contains("missed its deadline"), "{:?}", outs[0]);
        assert!(outs[1..].iter().all(|o| o.failed && !o.acted && o.failure.starts_with("not asked")), "{outs:?}");
        assert_eq!(w.object_count(), 0);
    }

    #[tokio::test]
    async fn an_agent_that_missed_one_deadline_but_answers_its_health_check_is_asked_again() {
        let (w, f) = frozen_world(true, 3);
        let mut runner = w.runner().await;
        let first = w.run_episode(&mut runner).await;
        assert!(first.objects[0].failure.contains("missed its deadline"));
        // Bounded: the probe answers at once; until it has, the object is skipped.
        let mut asked_again = false;
        for _ in 0..10_000 {
            w.run_episode(&mut runner).await;
            if f.decides.load(Ordering::SeqCst) == 2 {
                asked_again = true;
                break;
            }
            tokio::task::yield_now().await;
        }
        assert!(asked_again, "never asked again after a health check it answered");
        assert_eq!(f.checks.load(Ordering::SeqCst), 1);
        // Its second miss counts on top of the first (nothing in between succeeded), but it stays.
        assert_eq!(w.list_objects()[0].consecutive_failures, 2);
        assert_eq!(w.object_count(), 1);
    }
}
