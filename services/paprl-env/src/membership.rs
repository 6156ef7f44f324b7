//! The table of joined objects: admission to the scene's slots, the join / leave-at-the-
//! episode-boundary phases, membership leases and object secrets, failure counts, and why
//! recently removed objects went (for their agents' heartbeats). `world.rs` holds it under one
//! lock and runs the episodes over it.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use paprl_core::server::Secret;
use paprl_core::{ClassName, ObjectLink};
use paprl_proto::v1::{ObjectInfo, ObjectOutcome, RemovedRequest, SlotInfo, Vec2};

use crate::error::EnvError;
use crate::scene::{SLOT_MATCH_TOLERANCE_M, SceneSpec};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Standing {
    Joining,
    Active,
    Leaving,
}

impl Standing {
    fn as_str(self) -> &'static str {
        match self {
            Standing::Joining => "joining",
            Standing::Active => "active",
            Standing::Leaving => "leaving",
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
    phase: Standing,
    decisions: u64,
    failures: u64,
    consecutive_failures: u32,
    /// The episode in which its agent missed a deadline, while the world goes on without it
    /// and probes its health in the background (`None`: it is asked as usual).
    unresponsive_since: Option<u64>,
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

pub(crate) struct Table {
    objects: BTreeMap<u64, Entry>,
    next_id: u64,
    next_episode: u64,
    /// Why recently removed objects were removed, for their agents' heartbeats (bounded: the
    /// oldest are forgotten; an id below `next_id` that is not here was removed long ago).
    removed: BTreeMap<u64, String>,
}

/// Removal reasons kept for heartbeats.
const REMEMBERED_REMOVALS: usize = 4096;

impl Table {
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
pub(crate) struct Participant {
    pub(crate) id: u64,
    pub(crate) class: ClassName,
    pub(crate) slot: usize,
    pub(crate) link: Arc<dyn ObjectLink>,
    /// The episode its agent missed a deadline in, if it has not answered a health check since:
    /// it is not asked this episode (it keeps its defaults).
    pub(crate) unresponsive_since: Option<u64>,
}

/// What an episode's calls did besides their outcomes: which objects missed a deadline, and
/// which were not asked because they were unresponsive.
#[derive(Default)]
pub(crate) struct CallFaults {
    pub(crate) missed_deadline: Vec<u64>,
    pub(crate) skipped: Vec<u64>,
}

/// A removal to announce to an agent, outside the state lock.
pub(crate) type Notice = (Arc<dyn ObjectLink>, RemovedRequest);

/// What settling an episode yields: the ids removed, their notices, and the unresponsive
/// objects to probe.
pub(crate) type Settled = (Vec<u64>, Vec<Notice>, Vec<(u64, Arc<dyn ObjectLink>)>);

/// Sends each notice from a task of its own and returns the tasks (which end within 2 s).
pub(crate) fn notify_removed(notices: Vec<Notice>) -> Vec<tokio::task::JoinHandle<()>> {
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

impl Table {
    pub(crate) fn new() -> Table {
        Table { objects: BTreeMap::new(), next_id: 1, next_episode: 0, removed: BTreeMap::new() }
    }

    /// Takes an object out of the table, remembering why (for its heartbeats).
    fn take_out(&mut self, id: u64, reason: String) -> Option<Notice> {
        let e = self.objects.remove(&id)?;
        self.remember_removal(id, &reason);
        Some((e.link, RemovedRequest { object_id: id, reason, environment_stopping: false }))
    }

    /// Gives the object of `spec` a slot of `scene` (the one at its position, or the next free
    /// one of its class); it takes part from the next boundary on.
    pub(crate) fn admit(&mut self, scene: &SceneSpec, max_objects: usize, spec: JoinSpec) -> Result<Joined, EnvError> {
        if self.objects.len() >= max_objects {
            return Err(EnvError::ResourceExhausted(format!(
                "the world holds {} objects, the limit (--max-objects) is {}",
                self.objects.len(),
                max_objects
            )));
        }
        let taken = |slot: usize, st: &Table| st.objects.values().any(|e| e.slot == slot);
        let of_class: Vec<usize> = (0..scene.slots.len()).filter(|&i| scene.slots[i].class == spec.class).collect();
        if of_class.is_empty() {
            return Err(EnvError::FailedPrecondition(format!("scene {} has no {} slot", scene.name, spec.class)));
        }
        let slot = match spec.position {
            Some((x, y)) => {
                let found = of_class.iter().copied().find(|&i| {
                    let s = &scene.slots[i];
                    ((s.x - x).powi(2) + (s.y - y).powi(2)).sqrt() <= SLOT_MATCH_TOLERANCE_M
                });
                let Some(i) = found else {
                    let centres: Vec<String> =
                        of_class.iter().map(|&i| format!("({}, {})", scene.slots[i].x, scene.slots[i].y)).collect();
                    return Err(EnvError::InvalidArgument(format!(
                        "position: no {} slot within {SLOT_MATCH_TOLERANCE_M} m of ({x}, {y}); its slots are at {}",
                        spec.class,
                        centres.join(", ")
                    )));
                };
                if taken(i, self) {
                    return Err(EnvError::FailedPrecondition(format!(
                        "slot {i} at ({x}, {y}) is taken (an object that leaves frees it at the next episode boundary)"
                    )));
                }
                i
            }
            None => of_class.iter().copied().find(|&i| !taken(i, self)).ok_or_else(|| {
                EnvError::FailedPrecondition(format!(
                    "every {} slot of scene {} is taken ({} slots)",
                    spec.class,
                    scene.name,
                    of_class.len()
                ))
            })?,
        };
        let id = self.next_id;
        self.next_id += 1;
        self.objects.insert(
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
                phase: Standing::Joining,
                decisions: 0,
                failures: 0,
                consecutive_failures: 0,
                unresponsive_since: None,
                model_in_use: String::new(),
                trust_factor: 0.0,
            },
        );
        let s = &scene.slots[slot];
        Ok(Joined {
            object_id: id,
            slot,
            position: (s.x, s.y),
            effective_from_episode: self.next_episode,
            default_action: s.default_action(),
        })
    }

    /// Marks an object to leave at the next boundary for `reason`; one that never took part is
    /// taken out at once (its notice returned).
    pub(crate) fn mark_leaving(&mut self, object_id: u64, reason: &str) -> Result<Option<Notice>, EnvError> {
        let Some(e) = self.objects.get_mut(&object_id) else {
            return Err(EnvError::NotFound(format!("object_id {object_id} is not in this world")));
        };
        match e.phase {
            // It never took part: nothing to wait for.
            Standing::Joining => return Ok(self.take_out(object_id, reason.to_string())),
            Standing::Active => {
                e.phase = Standing::Leaving;
                e.leave_reason = reason.to_string();
            }
            Standing::Leaving => {}
        }
        Ok(None)
    }

    /// Whether `presented` is the secret object `object_id` joined with (`NotFound` when it is
    /// not in the world). An object joined in-process has none and matches nothing.
    pub(crate) fn secret_matches(&self, object_id: u64, presented: Option<&str>) -> Result<bool, EnvError> {
        let Some(e) = self.objects.get(&object_id) else {
            return Err(EnvError::NotFound(format!("object_id {object_id} is not in this world")));
        };
        Ok(e.presents_secret(presented))
    }

    /// An object's agent renews its lease. A removed object learns why; an id this world never
    /// gave out (the environment restarted since) is `Unknown`. A member must present its secret.
    pub(crate) fn heartbeat(&mut self, object_id: u64, presented: Option<&str>) -> Result<Membership, EnvError> {
        if let Some(e) = self.objects.get_mut(&object_id) {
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
        if let Some(reason) = self.removed.get(&object_id) {
            return Ok(Membership::Removed(reason.clone()));
        }
        if object_id > 0 && object_id < self.next_id {
            return Ok(Membership::Removed("removed".into()));
        }
        Ok(Membership::Unknown)
    }

    /// The objects (not already leaving) whose lease lapsed by `now`, with their lease.
    pub(crate) fn lapsed(&self, now: Instant) -> Vec<(u64, Duration)> {
        self.objects
            .values()
            .filter(|e| e.phase != Standing::Leaving)
            .filter_map(|e| e.lease.filter(|&l| now.duration_since(e.last_heartbeat) > l).map(|l| (e.id, l)))
            .collect()
    }

    /// The boundary: leaving objects go (their notices returned), joining ones become active.
    pub(crate) fn apply_boundary(&mut self) -> Vec<Notice> {
        let leaving: Vec<(u64, String)> = self
            .objects
            .values()
            .filter(|e| e.phase == Standing::Leaving)
            .map(|e| (e.id, e.leave_reason.clone()))
            .collect();
        let mut notices = Vec::new();
        for (id, reason) in leaving {
            notices.extend(self.take_out(id, reason));
        }
        for e in self.objects.values_mut() {
            if e.phase == Standing::Joining {
                e.phase = Standing::Active;
            }
        }
        notices
    }

    /// Applies the boundary and takes the next episode's index; returns the objects that take
    /// part, in ascending id (the trigger service order), and the removal notices.
    pub(crate) fn begin_episode(&mut self) -> (Vec<Participant>, u64, Vec<Notice>) {
        let notices = self.apply_boundary();
        let participants: Vec<Participant> = self
            .objects
            .values()
            .map(|e| Participant {
                id: e.id,
                class: e.class,
                slot: e.slot,
                link: e.link.clone(),
                unresponsive_since: e.unresponsive_since,
            })
            .collect();
        let episode = self.next_episode;
        self.next_episode += 1;
        (participants, episode, notices)
    }

    /// Updates counters, model in use and failures from episode `episode`'s outcomes; takes out
    /// the objects past `max_failures` consecutive failures. An object that missed a deadline,
    /// and whose link can probe, becomes unresponsive: the world goes on without it (a skipped
    /// turn is not a failure) while a probe asks its health (each failed check is one), see
    /// [`resume`](Table::resume) and [`check_failed`](Table::check_failed). Returns the ids taken
    /// out, their notices, and the objects to probe.
    pub(crate) fn settle(
        &mut self,
        outcomes: &[ObjectOutcome],
        faults: &CallFaults,
        episode: u64,
        max_failures: u32,
    ) -> Settled {
        let (mut removed, mut notices, mut probe) = (Vec::new(), Vec::new(), Vec::new());
        for out in outcomes {
            let Some(e) = self.objects.get_mut(&out.object_id) else { continue };
            if out.acted {
                e.decisions += 1;
                e.model_in_use = out.model_in_use.clone();
                e.trust_factor = out.trust_factor;
            }
            if faults.skipped.contains(&out.object_id) {
                // Not asked: its health checks count, not its turns.
            } else if out.failed {
                e.failures += 1;
                e.consecutive_failures += 1;
            } else if out.acted {
                e.consecutive_failures = 0;
            }
            if e.consecutive_failures >= max_failures {
                let reason = match e.unresponsive_since {
                    Some(since) => format!(
                        "its agent missed a deadline in episode {since} and did not answer its health check since: \
                         {} consecutive failures (--max-failures {max_failures})",
                        e.consecutive_failures
                    ),
                    None => {
                        format!("{} consecutive failed calls (--max-failures {max_failures})", e.consecutive_failures)
                    }
                };
                removed.push(out.object_id);
                notices.extend(self.take_out(out.object_id, reason));
            } else if faults.missed_deadline.contains(&out.object_id)
                && e.unresponsive_since.is_none()
                && e.link.probes()
            {
                e.unresponsive_since = Some(episode);
                probe.push((e.id, e.link.clone()));
            }
        }
        (removed, notices, probe)
    }

    /// The object's agent answered its health check: it is asked again from the next episode.
    pub(crate) fn resume(&mut self, object_id: u64) {
        if let Some(e) = self.objects.get_mut(&object_id)
            && let Some(since) = e.unresponsive_since.take()
        {
            tracing::info!(object_id, since, "the agent answers again: asking it from the next episode");
        }
    }

    /// The object's agent failed a health check: one more consecutive failure (the next episode's
    /// settlement removes it at `max_failures`). Returns whether to go on probing.
    pub(crate) fn check_failed(&mut self, object_id: u64, max_failures: u32) -> bool {
        let Some(e) = self.objects.get_mut(&object_id).filter(|e| e.unresponsive_since.is_some()) else {
            return false;
        };
        e.failures += 1;
        e.consecutive_failures += 1;
        e.consecutive_failures < max_failures
    }

    /// Takes every object out (the environment stops); their notices say so.
    pub(crate) fn remove_all(&mut self, reason: &str) -> Vec<Notice> {
        let ids: Vec<u64> = self.objects.keys().copied().collect();
        ids.into_iter()
            .filter_map(|id| self.take_out(id, reason.to_string()))
            .map(|(l, n)| (l, RemovedRequest { environment_stopping: true, ..n }))
            .collect()
    }

    pub(crate) fn list(&self, scene: &SceneSpec) -> Vec<ObjectInfo> {
        self.objects
            .values()
            .map(|e| {
                let s = &scene.slots[e.slot];
                ObjectInfo {
                    object_id: e.id,
                    class_name: e.class.as_str().into(),
                    slot: e.slot as u32,
                    position: Some(Vec2 { x: s.x, y: s.y }),
                    endpoint: e.link.endpoint(),
                    method: e.method.clone(),
                    state: if e.unresponsive_since.is_some() { "unresponsive".into() } else { e.phase.as_str().into() },
                    decisions: e.decisions,
                    failures: e.failures,
                    consecutive_failures: e.consecutive_failures,
                    model_in_use: e.model_in_use.clone(),
                    trust_factor: e.trust_factor,
                }
            })
            .collect()
    }

    pub(crate) fn slots(&self, scene: &SceneSpec) -> Vec<SlotInfo> {
        scene
            .slots
            .iter()
            .enumerate()
            .map(|(i, s)| SlotInfo {
                slot: i as u32,
                class_name: s.class.as_str().into(),
                position: Some(Vec2 { x: s.x, y: s.y }),
                size: s.size,
                default_action: s.default_action(),
                object_id: self.objects.values().find(|e| e.slot == i).map_or(0, |e| e.id),
            })
            .collect()
    }

    pub(crate) fn next_episode(&self) -> u64 {
        self.next_episode
    }

    pub(crate) fn len(&self) -> usize {
        self.objects.len()
    }
}
