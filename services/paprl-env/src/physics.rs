//! The rapier2d wrapper: every part of a rapier world that an episode mutates, one pipeline step,
//! and the exact free-flight step that skips the pipeline while nothing can touch the ball.
//! Rapier runs in `f32` (its `Real`). Building worlds is `template.rs`; running episodes is
//! `episode.rs`.

use rapier2d::prelude::*;

/// Physics time step, seconds.
pub const DT_S: f64 = 1.0 / 60.0;
/// Episodes end after this many steps.
pub const STEP_CAP: u32 = 600;
/// Free-flight fast path: extra clearance beyond one step of travel, metres — twice rapier's
/// default prediction distance (0.02 m), within which alone its narrow phase makes contacts.
pub const FREE_FLIGHT_MARGIN_M: f64 = 0.04;
/// Speed gained from gravity within a step, bounded generously, m/s.
pub const FREE_FLIGHT_GRAVITY_SLACK_M_S: f64 = 0.5;

/// Every part of a rapier world that an episode mutates; `Clone` so that episodes (and the
/// oracle's branches) start from an identical state. The pipeline is a reusable workspace and
/// lives outside.
#[derive(Clone)]
pub struct Physics {
    pub params: IntegrationParameters,
    pub gravity: Vector,
    pub islands: IslandManager,
    pub broad_phase: BroadPhaseBvh,
    pub narrow_phase: NarrowPhase,
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    pub impulse_joints: ImpulseJointSet,
    pub multibody_joints: MultibodyJointSet,
    pub soft_bodies: SoftBodySet,
    pub ccd: CCDSolver,
}

impl Physics {
    pub fn new(gravity: f64) -> Self {
        let params = IntegrationParameters { dt: DT_S as Real, ..IntegrationParameters::default() };
        Physics {
            params,
            gravity: Vector::new(0.0, gravity as Real),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
        }
    }

    /// Advances the world by one step while nothing touches the ball, with rapier's own
    /// recurrences and without running the pipeline: `k` substeps (`h = dt/k`) of
    /// `v += g·h; x += v·h` for the ball, and of the linearised rotation update for each
    /// spinning kinematic body. Tested bit-identical to `PhysicsPipeline::step` for the ball's
    /// position and velocity and the arcs' rotation (`free_flight_matches_rapier`). The ball's own
    /// orientation is left as it is: a ball's contacts do not depend on it.
    pub fn free_step(&mut self, ball: RigidBodyHandle, kinematic: &[RigidBodyHandle]) {
        let substeps = self.params.num_solver_iterations.max(1);
        let h = self.params.dt / substeps as Real;
        let g = self.gravity;
        for &k in kinematic {
            if let Some(b) = self.bodies.get_mut(k) {
                let w = b.angvel();
                if w == 0.0 {
                    continue;
                }
                let mut r = *b.rotation();
                for _ in 0..substeps {
                    let d = w * h;
                    let (c, s) = (r.re - d * r.im, r.im + d * r.re);
                    r = Rotation::from_cos_sin_unchecked(c, s);
                    r.normalize_mut();
                }
                b.set_rotation(r, false);
            }
        }
        if let Some(b) = self.bodies.get_mut(ball) {
            // The velocity increment exactly as rapier forms it: force = g·m·scale, then
            // force·m⁻¹·h (not g·h, which rounds differently for most masses).
            let inv_mass = b.mass_properties().effective_inv_mass;
            let mass = inv_mass.map(|x| if x == 0.0 { 0.0 } else { 1.0 / x });
            let force = Vector::ZERO + g * mass * b.gravity_scale();
            let incr = force * inv_mass * h;
            let (mut x, mut v) = (b.translation(), b.linvel());
            for _ in 0..substeps {
                v += incr;
                x += v * h;
            }
            b.set_linvel(v, false);
            b.set_translation(x, false);
        }
    }

    pub fn step(&mut self, pipeline: &mut PhysicsPipeline) {
        pipeline.step(
            self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }
}
