//! The replay buffer: every interaction an object observed, `(pre-state, action, post-state,
//! reward)`, as flat f32 rows in a ring that overwrites the oldest once full.

use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, STATE_DIM};

use crate::error::AgentError;
use crate::model::NamedTensor;
use crate::policy::Transition;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replay {
    capacity: usize,
    /// The row the next push writes once the buffer is full.
    next: usize,
    pub pre: Vec<f32>,
    pub action: Vec<f32>,
    pub post: Vec<f32>,
    pub reward: Vec<f32>,
}

/// Tensor names of the replay in a checkpoint, with their row widths.
const TENSORS: [(&str, usize); 4] =
    [("replay.pre", STATE_DIM), ("replay.action", ACTION_DIM), ("replay.post", POST_STATE_DIM), ("replay.reward", 1)];

impl Replay {
    pub fn new(capacity: usize) -> Self {
        Replay { capacity, ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    pub fn next(&self) -> usize {
        self.next
    }

    pub fn push(&mut self, t: &Transition) {
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let (pre, a, post) = (f(&t.pre_state), f(&t.action), f(&t.post_state));
        if self.len() < self.capacity {
            self.pre.extend(pre);
            self.action.extend(a);
            self.post.extend(post);
            self.reward.push(t.reward as f32);
        } else {
            let i = self.next;
            self.pre[i * STATE_DIM..(i + 1) * STATE_DIM].copy_from_slice(&pre);
            self.action[i * ACTION_DIM..(i + 1) * ACTION_DIM].copy_from_slice(&a);
            self.post[i * POST_STATE_DIM..(i + 1) * POST_STATE_DIM].copy_from_slice(&post);
            self.reward[i] = t.reward as f32;
        }
        self.next = (self.next + 1) % self.capacity.max(1);
    }

    /// Rows `[a ⊕ b]` for the given indices, `a` and `b` flat columns of widths `a.1`, `b.1`.
    pub fn rows(idx: &[usize], a: (&[f32], usize), b: (&[f32], usize)) -> Vec<f32> {
        let mut out = Vec::with_capacity(idx.len() * (a.1 + b.1));
        for &i in idx {
            out.extend_from_slice(&a.0[i * a.1..(i + 1) * a.1]);
            out.extend_from_slice(&b.0[i * b.1..(i + 1) * b.1]);
        }
        out
    }

    /// `[pre ⊕ action]` rows: the transition model's inputs (and dqn's Q inputs).
    pub fn pre_action(&self, idx: &[usize]) -> Vec<f32> {
        Self::rows(idx, (&self.pre, STATE_DIM), (&self.action, ACTION_DIM))
    }

    /// `[post ⊕ action]` rows: the PaP reward model's inputs.
    pub fn post_action(&self, idx: &[usize]) -> Vec<f32> {
        Self::rows(idx, (&self.post, POST_STATE_DIM), (&self.action, ACTION_DIM))
    }

    /// The rows `idx` of one flat column of width `width`.
    fn gather(idx: &[usize], column: &[f32], width: usize) -> Vec<f32> {
        idx.iter().flat_map(|&i| column[i * width..(i + 1) * width].iter().copied()).collect()
    }

    pub fn posts(&self, idx: &[usize]) -> Vec<f32> {
        Self::gather(idx, &self.post, POST_STATE_DIM)
    }

    pub fn actions(&self, idx: &[usize]) -> Vec<f32> {
        Self::gather(idx, &self.action, ACTION_DIM)
    }

    pub fn rewards(&self, idx: &[usize]) -> Vec<f32> {
        idx.iter().map(|&i| self.reward[i]).collect()
    }

    /// The buffer as checkpoint tensors.
    pub fn export(&self) -> Vec<NamedTensor> {
        let n = self.len();
        let cols = [&self.pre, &self.action, &self.post, &self.reward];
        TENSORS
            .iter()
            .zip(cols)
            .map(|(&(name, w), data)| NamedTensor { name: name.into(), shape: vec![n, w], data: data.clone() })
            .collect()
    }

    /// Restores what [`export`](Self::export) wrote, checking every shape, that the columns
    /// agree on the row count, that it fits `capacity`, and that `next` lies inside the ring.
    pub fn import(
        capacity: usize,
        next: usize,
        tensors: &std::collections::HashMap<String, NamedTensor>,
    ) -> Result<Replay, AgentError> {
        let mut cols = Vec::with_capacity(TENSORS.len());
        for (name, w) in TENSORS {
            let t = tensors.get(name).ok_or_else(|| AgentError::Model(format!("missing tensor {name}")))?;
            if t.shape.len() != 2 || t.shape[1] != w || t.data.len() != t.shape[0] * w {
                return Err(AgentError::Model(format!("tensor {name} has shape {:?}; expected [n, {w}]", t.shape)));
            }
            cols.push(t.data.clone());
        }
        let rows = cols[3].len();
        if cols.iter().zip(TENSORS).any(|(c, (_, w))| c.len() != rows * w) {
            return Err(AgentError::Model("replay tensors disagree on the number of interactions".into()));
        }
        if rows > capacity || next >= capacity.max(1) || (rows < capacity && next != rows % capacity.max(1)) {
            return Err(AgentError::Model(format!(
                "replay of {rows} interactions with next row {next} does not fit --replay {capacity}"
            )));
        }
        let [pre, action, post, reward]: [Vec<f32>; 4] = cols.try_into().expect("four columns");
        Ok(Replay { capacity, next, pre, action, post, reward })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(i: u64) -> Transition {
        Transition {
            episode: i,
            pre_state: vec![i as f64; STATE_DIM],
            action: vec![0.5; ACTION_DIM],
            post_state: vec![-(i as f64); POST_STATE_DIM],
            reward: 0.1,
        }
    }

    #[test]
    fn the_ring_overwrites_the_oldest_and_round_trips() {
        let mut r = Replay::new(3);
        for i in 0..5 {
            r.push(&t(i));
        }
        assert_eq!(r.len(), 3);
        // Rows 0 and 1 were overwritten by interactions 3 and 4.
        assert_eq!(r.pre[0], 3.0);
        assert_eq!(r.pre[STATE_DIM], 4.0);
        assert_eq!(r.pre[2 * STATE_DIM], 2.0);
        let map = r.export().into_iter().map(|t| (t.name.clone(), t)).collect();
        assert_eq!(Replay::import(3, r.next(), &map).unwrap(), r);
        assert!(Replay::import(2, r.next(), &map).is_err(), "more rows than capacity");
        assert!(Replay::import(3, 7, &map).is_err(), "next outside the ring");
    }
}
