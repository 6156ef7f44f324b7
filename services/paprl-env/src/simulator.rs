//! The reward-free simulator of one class (PaP-offline): the object alone at the centre of an
//! empty world, balls thrown at it with random attributes, velocity and spin, a random action
//! each, headless and parallel over threads; every interaction `(pre-state, action,
//! post-state)` is kept for training the class transition model (in `paprl-agent`).

use paprl_core::features::{POST_STATE_DIM, STATE_DIM};
use paprl_core::{ClassName, seed};
use rapier2d::prelude::PhysicsPipeline;

use crate::ball::BallDraw;
use crate::episode::run_episode;
use crate::scene::{Basket, SceneSpec, SlotSpec, Spawn};
use crate::template::Template;

/// Where the object stands in the simulator's empty world, metres.
pub const CENTRE_M: (f64, f64) = (10.0, 10.0);

/// The default size of a class's object: wall length 5 m, arc radius 2 m (the built-in scenes').
pub fn default_size(class: ClassName) -> f64 {
    match class {
        ClassName::RotatingWall => 5.0,
        ClassName::ArcWall => 2.0,
    }
}

/// The object alone, balls from above it with random velocity and spin; the basket is a corner
/// nobody aims for (the simulator has no reward).
pub fn solo_scene(class: ClassName, size: f64) -> SceneSpec {
    let (cx, cy) = CENTRE_M;
    SceneSpec::standard(
        &format!("pretrain-{class}"),
        Basket { x0: 0.0, x1: 0.5, y0: 0.0, y1: 0.5 },
        Spawn {
            x: [cx - size, cx + size],
            y: [cy + 2.5, cy + 6.0],
            vx: [-3.0, 3.0],
            vy: [-3.0, 1.0],
            omega: [-3.0, 3.0],
        },
        vec![SlotSpec { class, x: cx, y: cy, size, default: None }],
    )
}

/// Interactions collected by [`simulate`]: rows of `x = pre-state ⊕ action` (12) and
/// `y = post-state` (6), in f32 as the models take them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Interactions {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    /// Physics steps simulated, for throughput figures.
    pub steps: u64,
}

impl Interactions {
    pub fn len(&self) -> usize {
        self.y.len() / POST_STATE_DIM
    }

    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }
}

/// Runs `episodes` episodes of `scene` (one slot) on `threads` threads. Episode `e` depends only
/// on `(seed, e)`, and the threads' results are joined in episode order, so the interactions do
/// not depend on the thread count.
pub fn simulate(scene: &SceneSpec, seed_value: u64, episodes: u64, threads: usize) -> Interactions {
    let template = Template::new(scene, &[0]);
    let class = scene.slots[0].class;
    let threads = threads.max(1) as u64;
    // Each thread takes a contiguous block of episodes, so concatenating keeps episode order.
    let per = episodes.div_ceil(threads);
    let parts: Vec<Interactions> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let template = &template;
                s.spawn(move || {
                    let mut pipeline = PhysicsPipeline::new();
                    let mut out = Interactions::default();
                    for e in (t * per)..((t + 1) * per).min(episodes) {
                        let draw = BallDraw::for_episode(scene, seed_value, e);
                        let mut rng = seed::rng(seed_value, seed::stream::PRETRAIN_ACTION, e);
                        let action = class.action_box().sample(&mut rng);
                        let o = run_episode(template, &draw, &mut pipeline, |_, _| Some(action.clone()));
                        out.steps += u64::from(o.steps);
                        let it = &o.interactions[0];
                        if let (Some(pre), Some(post), Some(a)) = (it.pre_state, it.post_state, &it.action) {
                            out.x.extend(pre.iter().chain(a).map(|&v| v as f32));
                            out.y.extend(post.iter().map(|&v| v as f32));
                        }
                    }
                    out
                })
            })
            .collect();
        // A panicking worker is a bug in the physics code; surface it rather than hide it.
        handles.into_iter().map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    let mut all = Interactions::default();
    for p in parts {
        all.x.extend(p.x);
        all.y.extend(p.y);
        all.steps += p.steps;
    }
    debug_assert_eq!(all.x.len() / (STATE_DIM + 3), all.len());
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interactions_do_not_depend_on_the_thread_count() {
        let scene = solo_scene(ClassName::ArcWall, 2.0);
        let one = simulate(&scene, 3, 200, 1);
        let three = simulate(&scene, 3, 200, 3);
        assert!(one.len() > 50, "balls hardly reach the arc: {}", one.len());
        assert_eq!(one, three);
    }
}
