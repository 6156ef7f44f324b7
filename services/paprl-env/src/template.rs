//! Building a rapier world from a scene and the set of occupied slots: fixed rotating walls,
//! arcs as one compound collider on a kinematic body, static segments, and the ball. Episodes
//! start from clones of a [`Template`] built once per membership, so nothing of one episode
//! (contact caches, broad-phase state) can leak into the next.

use paprl_core::ClassName;
use rapier2d::prelude::*;

use crate::physics::{DT_S, Physics, STEP_CAP};
use crate::scene::SceneSpec;
use crate::trigger;

/// An occupied slot as it stands in the physics world.
#[derive(Clone, Debug)]
pub struct PlacedObject {
    pub slot: usize,
    pub class: ClassName,
    pub centre: (f64, f64),
    /// Rotating wall: half length. Arc: radius.
    pub half_size_or_radius: f64,
    pub body: RigidBodyHandle,
    pub colliders: Vec<ColliderHandle>,
    /// Distance from the object's zone geometry within which (plus the one-step margin) the
    /// ball triggers it: ball radius + half thickness (+ chord sagitta for arcs).
    pub reach: f64,
    pub default_action: Vec<f64>,
}

impl PlacedObject {
    /// Distance from the ball's centre to the object's action-independent zone geometry.
    pub(crate) fn zone_distance(&self, x: f64, y: f64) -> f64 {
        let p = (x - self.centre.0, y - self.centre.1);
        match self.class {
            ClassName::RotatingWall => trigger::rotating_wall_distance(p, self.half_size_or_radius),
            ClassName::ArcWall => trigger::arc_distance(p, self.half_size_or_radius),
        }
    }

    pub(crate) fn in_zone(&self, x: f64, y: f64, speed: f64) -> bool {
        self.zone_distance(x, y) <= self.reach + trigger::margin(speed, DT_S)
    }

    /// Distance from the ball's centre to every place the object can be once it has acted: a
    /// wall's zone already covers every pose; a spinning arc sweeps its whole circle.
    fn swept_distance(&self, x: f64, y: f64) -> f64 {
        match self.class {
            ClassName::RotatingWall => self.zone_distance(x, y),
            ClassName::ArcWall => {
                let rho = ((x - self.centre.0).powi(2) + (y - self.centre.1).powi(2)).sqrt();
                (rho - self.half_size_or_radius).abs()
            }
        }
    }

    /// Whether a ball in free flight at `(x, y)` with velocity `(vx, vy)` under gravity `g`
    /// (m/s², negative down) comes back within reach of any place the object can be before it
    /// falls below it or leaves the `width × height` world. This is what keeps a ball that
    /// bounces up out of a spinning arc's bowl and falls back into it in one interaction (see
    /// `Episode`).
    pub(crate) fn ball_comes_back(
        &self,
        (x, y): (f64, f64),
        (vx, vy): (f64, f64),
        g: f64,
        (width, height): (f64, f64),
    ) -> bool {
        let bottom = self.centre.1 - self.half_size_or_radius - self.reach;
        for i in 1..=STEP_CAP {
            let t = f64::from(i) * DT_S;
            let (px, py) = (x + vx * t, y + vy * t + 0.5 * g * t * t);
            let vyt = vy + g * t;
            if px < 0.0 || px > width || py < 0.0 || py > height || (py < bottom && vyt <= 0.0) {
                return false;
            }
            if self.swept_distance(px, py) <= self.reach + trigger::margin(vx.hypot(vyt), DT_S) {
                return true;
            }
        }
        false
    }
}

/// A world ready to run episodes for one set of occupied slots.
#[derive(Clone)]
pub struct Template {
    pub scene: SceneSpec,
    pub(crate) physics: Physics,
    pub(crate) ball: RigidBodyHandle,
    pub(crate) ball_collider: ColliderHandle,
    /// In the order triggers are served (ascending object id); shared by every episode.
    pub objects: std::sync::Arc<[PlacedObject]>,
    /// Which objects a step must test, by where the ball is (shared by every episode).
    pub(crate) near: std::sync::Arc<crate::near::Near>,
}

fn coeff_collider(builder: ColliderBuilder, friction: f64, restitution: f64) -> ColliderBuilder {
    builder
        .friction(friction as Real)
        .restitution(restitution as Real)
        .friction_combine_rule(CoefficientCombineRule::Multiply)
        .restitution_combine_rule(CoefficientCombineRule::Multiply)
}

impl Template {
    /// Builds the world with the given slots occupied, listed in trigger-service order.
    pub fn new(scene: &SceneSpec, occupied: &[usize]) -> Template {
        let mut physics = Physics::new(scene.gravity);
        let th = scene.wall_thickness;
        for seg in &scene.statics {
            let body = physics.bodies.insert(RigidBodyBuilder::fixed());
            let c = coeff_collider(
                ColliderBuilder::segment(
                    Vector::new(seg.a[0] as Real, seg.a[1] as Real),
                    Vector::new(seg.b[0] as Real, seg.b[1] as Real),
                ),
                0.65,
                0.65,
            );
            physics.colliders.insert_with_parent(c, body, &mut physics.bodies);
        }
        let mut objects = Vec::with_capacity(occupied.len());
        for &slot_index in occupied {
            let slot = &scene.slots[slot_index];
            let default_action = slot.default_action();
            let (f, e) = (default_action[0], default_action[1]);
            let centre = Vector::new(slot.x as Real, slot.y as Real);
            let (body, colliders, half, reach) = match slot.class {
                ClassName::RotatingWall => {
                    let body = physics
                        .bodies
                        .insert(RigidBodyBuilder::fixed().translation(centre).rotation(default_action[2] as Real));
                    let c =
                        coeff_collider(ColliderBuilder::cuboid((slot.size / 2.0) as Real, (th / 2.0) as Real), f, e);
                    let h = physics.colliders.insert_with_parent(c, body, &mut physics.bodies);
                    (body, vec![h], slot.size / 2.0, scene.ball_radius + th / 2.0)
                }
                ClassName::ArcWall => {
                    let r = slot.size;
                    let n = scene.arc_segments;
                    let body = physics.bodies.insert(
                        RigidBodyBuilder::kinematic_velocity_based()
                            .translation(centre)
                            // Explicit mass properties centred on the origin: otherwise the body
                            // turns about the half ring's centroid and swings off its centre.
                            .additional_mass_properties(MassProperties::new(Vector::ZERO, 1.0, 1.0))
                            .angvel(default_action[2].to_radians() as Real),
                    );
                    // One compound collider of `n` thin boxes along the lower half ring: one
                    // broad-phase entry instead of `n` (about 2x faster arc scenes).
                    let mut parts = Vec::with_capacity(n as usize);
                    for i in 0..n {
                        // Lower half ring: angles from π to 2π.
                        let a0 = std::f64::consts::PI * (1.0 + f64::from(i) / f64::from(n));
                        let a1 = std::f64::consts::PI * (1.0 + f64::from(i + 1) / f64::from(n));
                        let (x0, y0) = (r * a0.cos(), r * a0.sin());
                        let (x1, y1) = (r * a1.cos(), r * a1.sin());
                        let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
                        let angle = (y1 - y0).atan2(x1 - x0);
                        let pose =
                            Pose::new(Vector::new((0.5 * (x0 + x1)) as Real, (0.5 * (y0 + y1)) as Real), angle as Real);
                        parts.push((pose, SharedShape::cuboid((len / 2.0) as Real, (th / 2.0) as Real)));
                    }
                    // Zero density: the colliders add no mass, so the body's centre of mass stays
                    // the one set above, at the arc's centre.
                    let c = coeff_collider(ColliderBuilder::compound(parts), f, e).density(0.0);
                    let hs = vec![physics.colliders.insert_with_parent(c, body, &mut physics.bodies)];
                    (body, hs, r, scene.ball_radius + th / 2.0 + trigger::arc_sagitta(r, n))
                }
            };
            objects.push(PlacedObject {
                slot: slot_index,
                class: slot.class,
                centre: (slot.x, slot.y),
                half_size_or_radius: half,
                body,
                colliders,
                reach,
                default_action,
            });
        }
        // The ball is parked where the spawn region starts; each episode places it.
        let ball = physics.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(scene.spawn.x[0] as Real, scene.spawn.y[0] as Real))
                .can_sleep(false),
        );
        let ball_collider = physics.colliders.insert_with_parent(
            coeff_collider(ColliderBuilder::ball(scene.ball_radius as Real), 0.65, 0.65),
            ball,
            &mut physics.bodies,
        );
        let near = std::sync::Arc::new(crate::near::Near::new(&objects, scene.width, scene.height));
        Template { scene: scene.clone(), physics, ball, ball_collider, objects: objects.into(), near }
    }
}
