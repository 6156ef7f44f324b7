//! The agent core: one object's policy behind request validation, the once-per-episode
//! bookkeeping (an `EndEpisode` must match a decision this agent made, once), counters,
//! checkpoints and the publication cadence.
//! `AgentHandle` is shared by the gRPC service and the in-process [`LocalLink`], so the two
//! transports run exactly the same code.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use async_trait::async_trait;
use paprl_core::features::{ACTION_DIM, check_post_state, check_pre_state, check_vector};
use paprl_core::{ClassName, ObjectLink};
use paprl_proto::v1::{DecideRequest, DecideResponse, DescribeResponse, EndEpisodeRequest, RemovedRequest};
use tonic::Status;

use crate::error::AgentError;
use crate::policy::{Policy, PolicyState, Publication, Transition};
use crate::state::{AGENT_KEY, AgentCounters, POLICY_KEY, SCHEMA_KEY};

/// Decisions still waiting for their `EndEpisode` are kept up to this many (the oldest are
/// forgotten), so a caller that never ends episodes cannot grow the agent without bound.
pub const MAX_PENDING_DECISIONS: usize = 1024;

/// Where an agent offers its publications: (queue, min episodes, every how many episodes).
struct Publisher {
    queue: tokio::sync::mpsc::UnboundedSender<Publication>,
    after: u64,
    every: u64,
}

pub struct Agent {
    class: ClassName,
    /// Where checkpoints go, and every how many ended episodes.
    checkpoints: Option<(std::path::PathBuf, u64)>,
    publisher: Option<Publisher>,
    policy: Box<dyn Policy>,
    object_id: u64,
    pending: BTreeMap<u64, (Vec<f64>, Vec<f64>)>,
    last_action: Vec<f64>,
    model_in_use: String,
    trust_factor: f64,
    decisions: u64,
    episodes_ended: u64,
    rejected_end_episodes: u64,
    publications_pending: u64,
}

impl Agent {
    pub fn new(class: ClassName, policy: Box<dyn Policy>) -> Agent {
        Agent {
            class,
            checkpoints: None,
            publisher: None,
            policy,
            object_id: 0,
            pending: BTreeMap::new(),
            last_action: class.action_box().midpoint(),
            model_in_use: String::new(),
            trust_factor: 0.0,
            decisions: 0,
            episodes_ended: 0,
            rejected_end_episodes: 0,
            publications_pending: 0,
        }
    }

    /// The registry client answered one publication (delivered or failed).
    pub fn publication_answered(&mut self) {
        self.publications_pending = self.publications_pending.saturating_sub(1);
    }

    pub fn class(&self) -> ClassName {
        self.class
    }

    /// The checkpoint file inside a state directory.
    pub fn checkpoint_path(dir: &std::path::Path) -> std::path::PathBuf {
        dir.join("agent.safetensors")
    }

    /// Checkpoints into `dir` every `every` ended episodes (and on [`Agent::checkpoint`]);
    /// resumes from the checkpoint there if one exists. A checkpoint that does not fit this
    /// agent (other class, method, architecture, schema, or damaged) is refused, not half-loaded.
    pub fn with_state_dir(mut self, dir: std::path::PathBuf, every: u64) -> Result<Agent, AgentError> {
        let path = Self::checkpoint_path(&dir);
        if path.exists() {
            self.restore(&path).map_err(|e| e.at(&path))?;
            tracing::info!(path = %path.display(), episodes_ended = self.episodes_ended, "resumed from checkpoint");
        }
        self.checkpoints = Some((dir, every.max(1)));
        Ok(self)
    }

    fn counters(&self) -> AgentCounters {
        AgentCounters {
            class: self.class,
            method: self.policy.method().into(),
            decisions: self.decisions,
            episodes_ended: self.episodes_ended,
            rejected_end_episodes: self.rejected_end_episodes,
            last_action: self.last_action.clone(),
        }
    }

    /// Writes the checkpoint now (no-op without a state dir).
    pub fn checkpoint(&self) -> Result<(), AgentError> {
        let Some((dir, _)) = &self.checkpoints else { return Ok(()) };
        let json = |v: &AgentCounters| serde_json::to_string(v).map_err(|e| AgentError::Model(e.to_string()));
        let mut meta = std::collections::HashMap::new();
        let mut tensors = Vec::new();
        if let Some(state) = self.policy.checkpoint_state()? {
            tensors = state.tensors;
            meta.insert(POLICY_KEY.into(), state.meta_json);
        }
        meta.insert(AGENT_KEY.into(), json(&self.counters())?);
        meta.insert(SCHEMA_KEY.into(), paprl_core::features::SCHEMA_VERSION.to_string());
        let bytes = crate::checkpoint::encode(&tensors, meta)?;
        crate::checkpoint::write_atomic(&Self::checkpoint_path(dir), &bytes)
    }

    fn restore(&mut self, path: &std::path::Path) -> Result<(), AgentError> {
        let f = crate::checkpoint::read(path)?;
        let bad = |m: String| AgentError::Model(m);
        let schema = f.metadata.get(SCHEMA_KEY).map(String::as_str).unwrap_or("none");
        if schema != paprl_core::features::SCHEMA_VERSION.to_string() {
            return Err(bad(format!(
                "checkpoint has feature schema version {schema}; this agent uses {}",
                paprl_core::features::SCHEMA_VERSION
            )));
        }
        let counters: AgentCounters = serde_json::from_str(
            f.metadata.get(AGENT_KEY).ok_or_else(|| bad("checkpoint lacks agent counters".into()))?,
        )
        .map_err(|e| bad(format!("agent counters: {e}")))?;
        if counters.class != self.class || counters.method != self.policy.method() {
            return Err(bad(format!(
                "checkpoint holds a {} {} agent; this one is {} {}",
                counters.class,
                counters.method,
                self.class,
                self.policy.method()
            )));
        }
        if let Some(meta_json) = f.metadata.get(POLICY_KEY) {
            let tensors = f.tensors.into_values().collect();
            self.policy.restore_state(&PolicyState { tensors, meta_json: meta_json.clone() })?;
        } else if self.policy.checkpoint_state()?.is_some() {
            return Err(bad("checkpoint lacks the learner's state".into()));
        }
        self.decisions = counters.decisions;
        self.episodes_ended = counters.episodes_ended;
        self.rejected_end_episodes = counters.rejected_end_episodes;
        self.last_action = counters.last_action;
        Ok(())
    }

    pub fn policy(&self) -> &dyn Policy {
        self.policy.as_ref()
    }

    pub fn policy_mut(&mut self) -> &mut dyn Policy {
        self.policy.as_mut()
    }

    /// Offers the class a new model every `every` ended episodes once `after` were learned
    /// (only when the own model's trust factor is at least the class model's).
    pub fn publish_to(&mut self, queue: tokio::sync::mpsc::UnboundedSender<Publication>, after: u64, every: u64) {
        self.publisher = Some(Publisher { queue, after, every: every.max(1) });
    }

    /// The publication due now regardless of the cadence (when the object leaves).
    pub fn final_publication(&self) -> Option<Publication> {
        self.policy.publication(self.publisher.as_ref()?.after)
    }

    /// The id the environment gave this object (0 before it joined).
    ///
    /// The environment may ask for a decision before the Join answer reaches the agent's own
    /// task (the object takes part from the next episode, which can start at once); those
    /// decisions stay pending and get their EndEpisode. Only a new id after an earlier one (a
    /// rejoin) drops the decisions of the old object.
    pub fn set_object_id(&mut self, id: u64) {
        if self.object_id != 0 && self.object_id != id {
            self.pending.clear();
        }
        self.object_id = id;
    }

    fn check_object(&self, got: u64) -> Result<(), AgentError> {
        if self.object_id != 0 && got != self.object_id {
            return Err(AgentError::FailedPrecondition(format!(
                "object_id {got} is not this agent's object ({})",
                self.object_id
            )));
        }
        Ok(())
    }

    pub fn decide(&mut self, req: &DecideRequest) -> Result<DecideResponse, AgentError> {
        self.check_object(req.object_id)?;
        check_pre_state("pre_state", &req.pre_state)?;
        if self.pending.contains_key(&req.episode) {
            return Err(AgentError::FailedPrecondition(format!(
                "already decided for episode {}; an object acts at most once per episode",
                req.episode
            )));
        }
        let d = self.policy.act(req.episode, &req.pre_state);
        if self.pending.len() >= MAX_PENDING_DECISIONS {
            self.pending.pop_first();
        }
        self.pending.insert(req.episode, (req.pre_state.clone(), d.action.clone()));
        self.decisions += 1;
        self.last_action = d.action.clone();
        self.model_in_use = d.model_in_use.clone();
        self.trust_factor = d.trust_factor;
        Ok(DecideResponse { action: d.action, model_in_use: d.model_in_use, trust_factor: d.trust_factor })
    }

    pub fn end_episode(&mut self, req: &EndEpisodeRequest) -> Result<(), AgentError> {
        let r = self.validate_end(req);
        if r.is_err() {
            self.rejected_end_episodes += 1;
            return r;
        }
        self.pending.remove(&req.episode);
        self.policy.learn(&Transition {
            episode: req.episode,
            pre_state: req.pre_state.clone(),
            action: req.action.clone(),
            post_state: req.post_state.clone(),
            reward: req.reward,
        });
        self.episodes_ended += 1;
        self.model_in_use = self.policy.model_in_use();
        self.trust_factor = self.policy.trust_factor_now();
        if let Some(p) = &self.publisher
            && self.episodes_ended.is_multiple_of(p.every)
            && let Some(publication) = self.policy.publication(p.after)
            && p.queue.send(publication).is_ok()
        {
            self.publications_pending += 1;
        }
        if let Some((_, every)) = &self.checkpoints
            && self.episodes_ended.is_multiple_of(*every)
            && let Err(e) = self.checkpoint()
        {
            tracing::error!(error = %e, "checkpoint failed");
        }
        Ok(())
    }

    fn validate_end(&self, req: &EndEpisodeRequest) -> Result<(), AgentError> {
        self.check_object(req.object_id)?;
        check_pre_state("pre_state", &req.pre_state)?;
        check_vector("action", &req.action, ACTION_DIM)?;
        check_post_state("post_state", &req.post_state)?;
        if !(req.reward.is_finite() && (0.0..=1.0).contains(&req.reward)) {
            return Err(AgentError::InvalidArgument(format!("reward = {} is outside [0, 1]", req.reward)));
        }
        let Some((pre, action)) = self.pending.get(&req.episode) else {
            return Err(AgentError::FailedPrecondition(format!(
                "episode {} has no pending decision of this agent (never decided, or already ended)",
                req.episode
            )));
        };
        if *pre != req.pre_state || *action != req.action {
            return Err(AgentError::InvalidArgument(format!(
                "pre_state/action of episode {} differ from what this agent decided",
                req.episode
            )));
        }
        Ok(())
    }

    pub fn describe(&self) -> DescribeResponse {
        // Before the first decision, say which model the policy will use.
        let model_in_use =
            if self.model_in_use.is_empty() { self.policy.model_in_use() } else { self.model_in_use.clone() };
        DescribeResponse {
            object_id: self.object_id,
            class_name: self.class.as_str().into(),
            method: self.policy.method().into(),
            attributes: self.last_action.clone(),
            action_space: self.class.action_box().to_proto(),
            model_in_use,
            trust_factor: self.trust_factor,
            model_switches: self.policy.switches(),
            decisions: self.decisions,
            episodes_ended: self.episodes_ended,
            rejected_end_episodes: self.rejected_end_episodes,
            schema: Some(paprl_core::features::schema()),
            endpoint: String::new(),
            class_model: self.policy.class_model(),
            publications_pending: self.publications_pending,
        }
    }
}

/// An agent shared by its transports, with the channel that reports its removal.
pub struct AgentHandle {
    agent: Mutex<Agent>,
    removed: tokio::sync::watch::Sender<Option<RemovedRequest>>,
}

impl AgentHandle {
    pub fn new(agent: Agent) -> Arc<AgentHandle> {
        let (removed, _) = tokio::sync::watch::channel(None);
        Arc::new(AgentHandle { agent: Mutex::new(agent), removed })
    }

    /// The agent, locked. Policies compute under this std mutex: a decision is short CPU work
    /// with no await inside, and one object serves one decision at a time anyway.
    pub fn lock(&self) -> std::sync::MutexGuard<'_, Agent> {
        self.agent.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn notify_removed(&self, notice: RemovedRequest) {
        self.removed.send_replace(Some(notice));
    }

    /// Fires when the environment says this object was removed.
    pub fn removed(&self) -> tokio::sync::watch::Receiver<Option<RemovedRequest>> {
        self.removed.subscribe()
    }
}

/// The in-process side of [`ObjectLink`]: the episode loop calls the agent directly.
pub struct LocalLink {
    pub handle: Arc<AgentHandle>,
}

#[async_trait]
impl ObjectLink for LocalLink {
    async fn decide(&self, req: DecideRequest) -> Result<DecideResponse, Status> {
        Ok(self.handle.lock().decide(&req)?)
    }

    async fn end_episode(&self, req: EndEpisodeRequest) -> Result<(), Status> {
        Ok(self.handle.lock().end_episode(&req)?)
    }

    async fn removed(&self, notice: RemovedRequest) {
        self.handle.notify_removed(notice);
    }

    fn endpoint(&self) -> String {
        "in-process".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::RandomPolicy;
    use paprl_core::features::{EXAMPLE_POST_STATE, EXAMPLE_PRE_STATE};

    fn agent() -> Agent {
        Agent::new(ClassName::RotatingWall, Box::new(RandomPolicy::new(ClassName::RotatingWall, 1)))
    }

    fn decide(a: &mut Agent, episode: u64) -> DecideResponse {
        a.decide(&DecideRequest { object_id: 1, episode, pre_state: EXAMPLE_PRE_STATE.to_vec() }).unwrap()
    }

    fn end(episode: u64, action: Vec<f64>) -> EndEpisodeRequest {
        EndEpisodeRequest {
            object_id: 1,
            episode,
            pre_state: EXAMPLE_PRE_STATE.to_vec(),
            action,
            post_state: EXAMPLE_POST_STATE.to_vec(),
            reward: 0.5,
            in_basket: false,
        }
    }

    #[test]
    fn once_per_episode_on_both_sides() {
        let mut a = agent();
        let d = decide(&mut a, 3);
        assert!(matches!(
            a.decide(&DecideRequest { object_id: 1, episode: 3, pre_state: EXAMPLE_PRE_STATE.to_vec() }),
            Err(AgentError::FailedPrecondition(_))
        ));
        a.end_episode(&end(3, d.action.clone())).unwrap();
        assert!(matches!(a.end_episode(&end(3, d.action)), Err(AgentError::FailedPrecondition(_))));
        assert_eq!(a.describe().episodes_ended, 1);
        assert_eq!(a.describe().rejected_end_episodes, 1);
    }

    #[test]
    fn a_decision_made_before_the_join_answer_arrives_still_ends() {
        // The env may start the object's first episode before the agent has stored its id.
        let mut a = agent();
        let d = decide(&mut a, 0);
        a.set_object_id(1);
        a.end_episode(&end(0, d.action.clone())).unwrap();
        // A rejoin under a new id forgets the old object's pending decisions.
        let d = decide(&mut a, 1);
        a.set_object_id(2);
        let mut r = end(1, d.action);
        r.object_id = 2;
        assert!(matches!(a.end_episode(&r), Err(AgentError::FailedPrecondition(_))));
    }

    #[test]
    fn bad_input_is_refused_and_changes_nothing() {
        let mut a = agent();
        let d = decide(&mut a, 0);
        let before = a.describe();
        let bad_dims = DecideRequest { object_id: 1, episode: 1, pre_state: vec![0.0; 3] };
        assert!(a.decide(&bad_dims).unwrap_err().to_string().contains("pre_state has 3 values; expected 9"));
        let nan =
            DecideRequest { object_id: 1, episode: 1, pre_state: vec![f64::NAN; paprl_core::features::STATE_DIM] };
        assert!(a.decide(&nan).unwrap_err().to_string().contains("not finite"));
        let mut r = end(0, d.action.clone());
        r.reward = 1.5;
        assert!(a.end_episode(&r).unwrap_err().to_string().contains("reward = 1.5 is outside [0, 1]"));
        let mut r = end(0, d.action.clone());
        r.post_state.pop();
        assert!(a.end_episode(&r).unwrap_err().to_string().contains("post_state"));
        assert!(matches!(a.end_episode(&end(99, d.action.clone())), Err(AgentError::FailedPrecondition(_))));
        let after = a.describe();
        assert_eq!((before.decisions, before.episodes_ended), (after.decisions, after.episodes_ended));
        // The genuine outcome is still accepted.
        a.end_episode(&end(0, d.action)).unwrap();
    }
}
