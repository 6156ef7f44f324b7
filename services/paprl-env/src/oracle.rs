//! The oracle: for each episode, search every object's action with the true simulator and keep
//! the best reachable reward. It is the upper bound learning curves are compared against, and
//! together with uniform-random actions it is how the built-in scenes are checked to be
//! solvable but not trivial.
//!
//! The search is nested: at each decision point it branches over `n` random actions, each
//! branch continuing from a clone of the paused episode, so the shared prefix is simulated
//! once. With `k` objects, `n = ⌈budget^(1/k)⌉`. The best branch is confirmed by replaying its
//! actions from the episode start.

use paprl_core::seed;
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::PhysicsPipeline;

use crate::ball::BallDraw;
use crate::episode::{Advance, Episode, Outcome, run_episode};
use crate::template::Template;

/// The best actions found for one episode.
#[derive(Clone, Debug)]
pub struct Found {
    pub reward: f64,
    pub in_basket: bool,
    /// Per object index: the action it took on the best branch (`None`: never triggered).
    pub actions: Vec<Option<Vec<f64>>>,
    /// Complete episodes' worth of branches explored.
    pub leaves: usize,
}

/// The random policy's action for object `index`: uniform over its class's box. [`evaluate`]
/// draws it from the episode's oracle stream after the search, so that anyone replaying the
/// reference (the experiment's single-pass references) draws the same actions.
pub fn random_action(template: &Template, index: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    template.objects[index].class.action_box().sample(rng)
}

/// Branching factor per decision level for a budget of whole episodes.
pub fn branching(budget: usize, objects: usize) -> usize {
    if objects == 0 {
        return 1;
    }
    let n = (budget.max(1) as f64).powf(1.0 / objects as f64).ceil() as usize;
    n.max(2)
}

fn explore(
    template: &Template,
    mut ep: Episode,
    n: usize,
    pipeline: &mut PhysicsPipeline,
    rng: &mut ChaCha8Rng,
    actions: &mut Vec<Option<Vec<f64>>>,
    best: &mut Found,
) {
    match ep.advance(pipeline) {
        Advance::Done => {
            best.leaves += 1;
            let o = ep.outcome().expect("done");
            if o.reward > best.reward {
                best.reward = o.reward;
                best.in_basket = o.in_basket();
                best.actions = actions.clone();
            }
        }
        Advance::Decide { index, .. } => {
            for _ in 0..n {
                if best.in_basket {
                    return; // nothing beats a basket
                }
                let a = random_action(template, index, rng);
                let mut branch = ep.clone();
                branch.apply(Some(&a));
                actions[index] = Some(a);
                explore(template, branch, n, pipeline, rng, actions, best);
                actions[index] = None;
            }
        }
    }
}

/// Searches one episode with about `budget` episodes' worth of branches.
pub fn search(template: &Template, draw: &BallDraw, budget: usize, rng: &mut ChaCha8Rng) -> Found {
    let mut pipeline = PhysicsPipeline::new();
    let n = branching(budget, template.objects.len());
    let mut best =
        Found { reward: f64::NEG_INFINITY, in_basket: false, actions: vec![None; template.objects.len()], leaves: 0 };
    let mut actions = vec![None; template.objects.len()];
    explore(template, Episode::new(template, draw), n, &mut pipeline, rng, &mut actions, &mut best);
    best
}

/// Replays `actions` from the episode start; the oracle's result must equal it.
pub fn replay(template: &Template, draw: &BallDraw, actions: &[Option<Vec<f64>>]) -> Outcome {
    let mut pipeline = PhysicsPipeline::new();
    run_episode(template, draw, &mut pipeline, |k, _| actions[k].clone())
}

/// Summary of the oracle and the random policy over a run of episodes.
#[derive(Clone, Debug, Default)]
pub struct Report {
    pub episodes: usize,
    pub oracle_basket: usize,
    pub oracle_reward_sum: f64,
    pub random_basket: usize,
    pub random_reward_sum: f64,
    pub defaults_basket: usize,
    pub leaves: usize,
    /// Episodes whose replay did not reproduce the search's reward (must stay 0).
    pub replay_mismatches: usize,
}

impl Report {
    pub fn oracle_rate(&self) -> f64 {
        self.oracle_basket as f64 / self.episodes.max(1) as f64
    }
    pub fn random_rate(&self) -> f64 {
        self.random_basket as f64 / self.episodes.max(1) as f64
    }
    pub fn oracle_mean(&self) -> f64 {
        self.oracle_reward_sum / self.episodes.max(1) as f64
    }
    pub fn random_mean(&self) -> f64 {
        self.random_reward_sum / self.episodes.max(1) as f64
    }
    fn merge(&mut self, o: &Report) {
        self.episodes += o.episodes;
        self.oracle_basket += o.oracle_basket;
        self.oracle_reward_sum += o.oracle_reward_sum;
        self.random_basket += o.random_basket;
        self.random_reward_sum += o.random_reward_sum;
        self.defaults_basket += o.defaults_basket;
        self.leaves += o.leaves;
        self.replay_mismatches += o.replay_mismatches;
    }
}

/// Runs the oracle and the random policy on episodes `0..episodes` of `seed`, over `threads`
/// threads (episodes are independent; the result does not depend on the thread count).
/// `progress` is called once per finished episode.
pub fn evaluate(
    template: &Template,
    seed_value: u64,
    episodes: u64,
    budget: usize,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Report {
    evaluate_range(template, seed_value, 0..episodes, budget, threads, progress)
}

/// [`evaluate`] on the episodes `range` of `seed`.
pub fn evaluate_range(
    template: &Template,
    seed_value: u64,
    range: std::ops::Range<u64>,
    budget: usize,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Report {
    let threads = threads.max(1) as u64;
    let (first, episodes) = (range.start, range.end);
    let parts: Vec<Report> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut r = Report::default();
                    let mut pipeline = PhysicsPipeline::new();
                    let mut e = first + t;
                    while e < episodes {
                        let draw = BallDraw::for_episode(&template.scene, seed_value, e);
                        let mut rng = seed::rng(seed_value, seed::stream::ORACLE, e);
                        let found = search(template, &draw, budget, &mut rng);
                        let check = replay(template, &draw, &found.actions);
                        if check.reward != found.reward {
                            r.replay_mismatches += 1;
                        }
                        let random = run_episode(template, &draw, &mut pipeline, |k, _| {
                            Some(random_action(template, k, &mut rng))
                        });
                        let defaults = run_episode(template, &draw, &mut pipeline, |_, _| None);
                        r.episodes += 1;
                        r.leaves += found.leaves;
                        r.oracle_basket += usize::from(found.in_basket);
                        r.oracle_reward_sum += found.reward;
                        r.random_basket += usize::from(random.in_basket());
                        r.random_reward_sum += random.reward;
                        r.defaults_basket += usize::from(defaults.in_basket());
                        progress();
                        e += threads;
                    }
                    r
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("oracle worker panicked")).collect()
    });
    let mut total = Report::default();
    for p in &parts {
        total.merge(p);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{BUILTIN_NAMES, builtin};

    /// The bar of docs/design.md, on every built-in scene: the oracle puts the ball in the basket in at least
    /// 60 % of episodes, uniform-random actions in at most 15 %; and every best branch replays
    /// to the same reward from the episode start. (Seeded, so the figures are exact, not noisy.)
    #[test]
    fn every_builtin_scene_is_solvable_but_not_trivial() {
        for name in BUILTIN_NAMES {
            let s = builtin(name).unwrap();
            let t = Template::new(&s, &(0..s.slots.len()).collect::<Vec<_>>());
            let r = evaluate(&t, 1, 100, 300, 2, &|| {});
            assert_eq!(r.episodes, 100);
            assert_eq!(r.replay_mismatches, 0, "{name}: the oracle's best branch did not replay");
            assert!(r.oracle_rate() >= 0.60, "{name}: oracle {:.2}", r.oracle_rate());
            assert!(r.random_rate() <= 0.15, "{name}: random {:.2}", r.random_rate());
            assert!(r.oracle_mean() > r.random_mean());
        }
    }

    /// The generated staircases are worlds where every wall matters and learning has something
    /// to find: the oracle lands at least 60 % of balls, random actions at most 15 %.
    #[test]
    fn every_cascade_is_solvable_but_not_trivial() {
        for n in [1, 2, 4, 8] {
            let s = builtin(&format!("cascade-{n}")).unwrap();
            let t = Template::new(&s, &(0..s.slots.len()).collect::<Vec<_>>());
            let r = evaluate(&t, 1, 100, 300, 2, &|| {});
            assert_eq!(r.replay_mismatches, 0, "cascade-{n}: the oracle's best branch did not replay");
            eprintln!("cascade-{n}: oracle {:.2}, random {:.2}", r.oracle_rate(), r.random_rate());
            assert!(r.oracle_rate() >= 0.60, "cascade-{n}: oracle {:.2}", r.oracle_rate());
            assert!(r.random_rate() <= 0.15, "cascade-{n}: random {:.2}", r.random_rate());
        }
    }

    #[test]
    fn branching_spends_the_budget_over_the_objects() {
        assert_eq!(branching(300, 1), 300);
        assert_eq!(branching(300, 2), 18);
        assert_eq!(branching(300, 3), 7);
        assert_eq!(branching(300, 0), 1);
    }
}
