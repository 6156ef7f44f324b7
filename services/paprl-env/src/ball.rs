//! The neutral ball's draw for one episode — its start and its attributes — from the world seed
//! and the episode index alone, so that an episode's randomness does not depend on what ran
//! before (50 + 50 episodes equal 100).

use paprl_core::features::{BALL_COEFF_RANGE, BALL_MASS_RANGE_KG};
use paprl_core::seed;
use rand::Rng;

use crate::scene::SceneSpec;

/// The ball's draw for one episode: start and attributes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BallDraw {
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub omega: f64,
    pub friction: f64,
    pub restitution: f64,
    pub mass: f64,
}

impl BallDraw {
    /// The draw for `(world seed, episode index)`.
    pub fn for_episode(scene: &SceneSpec, world_seed: u64, episode: u64) -> BallDraw {
        let mut rng = seed::rng(world_seed, seed::stream::EPISODE, episode);
        let s = &scene.spawn;
        let mut u = |r: [f64; 2]| if r[0] < r[1] { rng.random_range(r[0]..=r[1]) } else { r[0] };
        BallDraw {
            x: u(s.x),
            y: u(s.y),
            vx: u(s.vx),
            vy: u(s.vy),
            omega: u(s.omega),
            friction: u([BALL_COEFF_RANGE.0, BALL_COEFF_RANGE.1]),
            restitution: u([BALL_COEFF_RANGE.0, BALL_COEFF_RANGE.1]),
            mass: u([BALL_MASS_RANGE_KG.0, BALL_MASS_RANGE_KG.1]),
        }
    }
}
