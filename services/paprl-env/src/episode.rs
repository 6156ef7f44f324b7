//! One episode as a state machine that pauses whenever an object must decide: the trigger test
//! before each step, the free-flight fast path or a pipeline step, the end of interactions, the
//! closest distance and the termination, and the outcome with its reward. The episode loop
//! (`world.rs`), the oracle, the reward-free simulator and the benchmark all drive [`Episode`];
//! it knows nothing of agents or gRPC. Features leave as `f64`.

use paprl_core::ClassName;
use paprl_core::features::{POST_STATE_DIM, STATE_DIM};
use rapier2d::prelude::*;

use crate::ball::BallDraw;
use crate::physics::{DT_S, FREE_FLIGHT_GRAVITY_SLACK_M_S, FREE_FLIGHT_MARGIN_M, Physics, STEP_CAP};
use crate::reward;
use crate::template::{PlacedObject, Template};
use crate::trigger;

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Termination {
    Basket,
    OutOfBounds,
    StepCap,
}

impl Termination {
    pub fn as_str(self) -> &'static str {
        match self {
            Termination::Basket => "basket",
            Termination::OutOfBounds => "out-of-bounds",
            Termination::StepCap => "step-cap",
        }
    }
}

/// One object's interaction this episode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Interaction {
    pub triggered: bool,
    pub pre_state: Option<[f64; STATE_DIM]>,
    /// `Some` when the object acted; the attributes it set.
    pub action: Option<Vec<f64>>,
    pub post_state: Option<[f64; POST_STATE_DIM]>,
    active: bool,
}

/// What an episode needs next.
#[derive(Debug, PartialEq)]
pub enum Advance {
    /// Object `index` (into `Template::objects`) must decide from this pre-interaction state;
    /// call [`Episode::apply`] before advancing again.
    Decide {
        index: usize,
        pre_state: [f64; STATE_DIM],
    },
    Done,
}

/// The result of a finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub termination: Termination,
    pub reward: f64,
    pub min_distance: f64,
    pub steps: u32,
    /// Of `steps`, those taken by the free-flight fast path.
    pub free_steps: u32,
    pub interactions: Vec<Interaction>,
}

impl Outcome {
    pub fn in_basket(&self) -> bool {
        self.termination == Termination::Basket
    }
}

/// The ball and every object's rotation at one step.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    pub step: u32,
    /// Ball centre, metres.
    pub ball: [f32; 2],
    /// Per object (in the episode's object order): its body's rotation, radians.
    pub angles: Vec<f32>,
}

/// Frames sampled every `every` physics steps (plus the first and the last).
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    pub every: u32,
    pub frames: Vec<Frame>,
}

/// One episode in progress. `Clone` lets a search branch at a decision point.
#[derive(Clone)]
pub struct Episode {
    physics: Physics,
    ball: RigidBodyHandle,
    ball_collider: ColliderHandle,
    objects: std::sync::Arc<[PlacedObject]>,
    /// Which objects each step tests (`near.rs`): exact, so episodes are as without it.
    near: std::sync::Arc<crate::near::Near>,
    scene_bounds: (f64, f64),
    basket: crate::scene::Basket,
    steps: u32,
    min_distance: f64,
    interactions: Vec<Interaction>,
    /// Next object to test for a trigger before the next physics step.
    next_check: usize,
    awaiting: Option<usize>,
    termination: Option<Termination>,
    /// Positions of the ball after every step, when recording (tests and replay checks).
    trace: Option<Vec<[f32; 5]>>,
    /// Sampled frames for viewers and recordings, when recording.
    frames: Option<Frames>,
    /// Fixed segments, for the free-flight clearance test.
    statics: Vec<((f64, f64), (f64, f64))>,
    /// Bodies that move by themselves (arcs), advanced by the free-flight path too.
    kinematic: Vec<RigidBodyHandle>,
    /// Per object: an arc that was set spinning this episode.
    spinning: Vec<bool>,
    ball_radius: f64,
    free_steps: u32,
    fast_forward: bool,
    /// How many interactions are open (most steps have none to end).
    active: usize,
}

impl Episode {
    pub fn new(template: &Template, draw: &BallDraw) -> Episode {
        let mut physics = template.physics.clone();
        let scene = &template.scene;
        if let Some(c) = physics.colliders.get_mut(template.ball_collider) {
            c.set_friction(draw.friction as Real);
            c.set_restitution(draw.restitution as Real);
            let area = std::f64::consts::PI * scene.ball_radius * scene.ball_radius;
            c.set_density((draw.mass / area) as Real);
        }
        if let Some(b) = physics.bodies.get_mut(template.ball) {
            // Mass properties now, not at the first pipeline step: a free-flight step may come first.
            b.recompute_mass_properties_from_colliders(&physics.colliders);
            b.set_translation(Vector::new(draw.x as Real, draw.y as Real), true);
            b.set_linvel(Vector::new(draw.vx as Real, draw.vy as Real), true);
            b.set_angvel(draw.omega as Real, true);
        }
        let mut ep = Episode {
            physics,
            ball: template.ball,
            ball_collider: template.ball_collider,
            objects: template.objects.clone(),
            near: template.near.clone(),
            scene_bounds: (scene.width, scene.height),
            basket: scene.basket.clone(),
            steps: 0,
            min_distance: f64::INFINITY,
            interactions: vec![Interaction::default(); template.objects.len()],
            next_check: 0,
            awaiting: None,
            termination: None,
            trace: None,
            frames: None,
            statics: scene.statics.iter().map(|g| ((g.a[0], g.a[1]), (g.b[0], g.b[1]))).collect(),
            spinning: template
                .objects
                .iter()
                .map(|o| o.class == ClassName::ArcWall && o.default_action[2] != 0.0)
                .collect(),
            kinematic: template.objects.iter().filter(|o| o.class == ClassName::ArcWall).map(|o| o.body).collect(),
            ball_radius: scene.ball_radius,
            free_steps: 0,
            fast_forward: true,
            active: 0,
        };
        ep.observe();
        ep
    }

    /// Records the ball's `[x, y, vx, vy, ω]` (as rapier holds them) after every step.
    pub fn record_trace(&mut self) {
        self.trace = Some(Vec::new());
    }

    pub fn trace(&self) -> Option<&[[f32; 5]]> {
        self.trace.as_deref()
    }

    /// Records a [`Frame`] now, every `every` steps after, and at the end (for the viewer and
    /// `paprl record`; the physics is the same with or without it).
    pub fn record_frames(&mut self, every: u32) {
        let mut f = Frames { every: every.max(1), frames: Vec::new() };
        f.frames.push(self.frame());
        self.frames = Some(f);
    }

    /// The frames recorded so far (empty unless [`Episode::record_frames`] was called).
    pub fn take_frames(&mut self) -> Option<Frames> {
        self.frames.take()
    }

    fn frame(&self) -> Frame {
        let (p, _, _) = self.ball_raw();
        Frame {
            step: self.steps,
            ball: [p.x, p.y],
            angles: (0..self.objects.len()).map(|k| self.object_angle(k)).collect(),
        }
    }

    fn record_frame(&mut self, last: bool) {
        let due = self.frames.as_ref().is_some_and(|f| {
            (last || self.steps.is_multiple_of(f.every)) && f.frames.last().is_none_or(|x| x.step != self.steps)
        });
        if due {
            let frame = self.frame();
            if let Some(f) = &mut self.frames {
                f.frames.push(frame);
            }
        }
    }

    fn ball_raw(&self) -> (Vector, Vector, Real) {
        let b = &self.physics.bodies[self.ball];
        (b.translation(), b.linvel(), b.angvel())
    }

    /// The ball's pre-interaction features relative to object `index`.
    fn pre_state(&self, index: usize) -> [f64; STATE_DIM] {
        let (p, v, w) = self.ball_raw();
        let c = &self.physics.colliders[self.ball_collider];
        let o = &self.objects[index];
        let (vx, vy) = (f64::from(v.x), f64::from(v.y));
        [
            f64::from(p.x) - o.centre.0,
            f64::from(p.y) - o.centre.1,
            vx,
            vy,
            f64::from(w),
            vy.atan2(vx),
            f64::from(c.friction()),
            f64::from(c.restitution()),
            f64::from(c.mass()),
        ]
    }

    fn post_state(&self, index: usize) -> [f64; POST_STATE_DIM] {
        let (p, v, w) = self.ball_raw();
        let o = &self.objects[index];
        let (vx, vy) = (f64::from(v.x), f64::from(v.y));
        [vx, vy, f64::from(w), vy.atan2(vx), f64::from(p.x) - o.centre.0, f64::from(p.y) - o.centre.1]
    }

    /// Updates the closest distance and the termination from the ball's current position.
    fn observe(&mut self) {
        let (p, _, _) = self.ball_raw();
        let (x, y) = (f64::from(p.x), f64::from(p.y));
        let (bx, by) = self.basket.centre();
        self.min_distance = self.min_distance.min(((x - bx).powi(2) + (y - by).powi(2)).sqrt());
        if self.basket.contains(x, y) {
            self.termination = Some(Termination::Basket);
        } else if x < 0.0 || y < 0.0 || x > self.scene_bounds.0 || y > self.scene_bounds.1 {
            self.termination = Some(Termination::OutOfBounds);
        } else if self.steps >= STEP_CAP {
            self.termination = Some(Termination::StepCap);
        }
    }

    fn ball_touching_anything(&self) -> bool {
        self.physics.narrow_phase.contact_pairs_with(self.ball_collider).any(|p| p.has_any_active_contact())
    }

    /// Runs until an object must decide or the episode is over.
    pub fn advance(&mut self, pipeline: &mut PhysicsPipeline) -> Advance {
        assert!(self.awaiting.is_none(), "Episode::advance called before apply() for a pending decision");
        loop {
            if self.termination.is_some() {
                self.close_interactions();
                self.record_frame(true);
                return Advance::Done;
            }
            let (p, v, _) = self.ball_raw();
            let (x, y) = (f64::from(p.x), f64::from(p.y));
            let speed = f64::from(v.length());
            // Only the objects near the ball can trigger (ascending, as the serve order wants).
            let near = self.near.clone();
            let candidates = near.around(x, y, speed);
            let from = candidates.partition_point(|&k| (k as usize) < self.next_check);
            for &k in &candidates[from..] {
                let k = k as usize;
                if !self.interactions[k].triggered && self.objects[k].in_zone(x, y, speed) {
                    self.next_check = k + 1;
                    let pre_state = self.pre_state(k);
                    let it = &mut self.interactions[k];
                    it.triggered = true;
                    it.active = true;
                    self.active += 1;
                    it.pre_state = Some(pre_state);
                    self.awaiting = Some(k);
                    return Advance::Decide { index: k, pre_state };
                }
            }
            self.next_check = self.objects.len();
            let free = self.fast_forward && self.is_free(x, y, speed, candidates);
            if free {
                self.physics.free_step(self.ball, &self.kinematic);
                self.free_steps += 1;
            } else {
                self.physics.step(pipeline);
            }
            self.steps += 1;
            self.next_check = 0;
            if let Some(trace) = &mut self.trace {
                let (p, v, w) = (
                    self.physics.bodies[self.ball].translation(),
                    self.physics.bodies[self.ball].linvel(),
                    self.physics.bodies[self.ball].angvel(),
                );
                trace.push([p.x, p.y, v.x, v.y, w]);
            }
            self.record_frame(false);
            self.end_finished_interactions(free);
            self.observe();
        }
    }

    /// Whether nothing can touch the ball during the next step: its clearance from every
    /// object (every pose a wall may take; an arc at rest, or the full circle a spinning arc
    /// sweeps) and every static segment exceeds one step of travel plus twice rapier's
    /// prediction distance, so a pipeline step would generate no contact and reduce to free
    /// flight.
    /// Only `near`'s objects are tested: every other one is provably clear (`near.rs`).
    fn is_free(&self, x: f64, y: f64, speed: f64, near: &[u32]) -> bool {
        let travel = (speed + FREE_FLIGHT_GRAVITY_SLACK_M_S) * DT_S + FREE_FLIGHT_MARGIN_M;
        let objects_clear = near.iter().all(|&k| {
            let (o, spinning) = (&self.objects[k as usize], self.spinning[k as usize]);
            let d = if spinning {
                let rho = ((x - o.centre.0).powi(2) + (y - o.centre.1).powi(2)).sqrt();
                (rho - o.half_size_or_radius).abs()
            } else {
                o.zone_distance(x, y)
            };
            d - o.reach > travel
        });
        let r = self.ball_radius;
        objects_clear && self.statics.iter().all(|&(a, b)| trigger::point_segment_distance((x, y), a, b) - r > travel)
    }

    /// Disables the free-flight fast path (every step through rapier), for comparisons.
    pub fn set_fast_forward(&mut self, on: bool) {
        self.fast_forward = on;
    }

    /// The rotation angle (rad) of object `index`'s body.
    pub fn object_angle(&self, index: usize) -> f32 {
        self.physics.bodies[self.objects[index].body].rotation().angle()
    }

    /// Whether the ball touches anything now (as of the last pipeline step).
    pub fn ball_in_contact(&self) -> bool {
        self.ball_touching_anything()
    }

    /// Steps taken by the free-flight fast path so far.
    pub fn free_steps(&self) -> u32 {
        self.free_steps
    }

    /// An interaction ends when the ball is outside the object's zone and touching nothing —
    /// and, for an arc that spins, when its free flight does not bring it back within reach
    /// of the arc. The last condition is ours (see docs/design.md): without it a ball that
    /// bounces up out of an arc's bowl ends the interaction in mid-air and falls back into the
    /// spinning bowl, whose pose by then is in no feature, so the post-state says nothing of
    /// where the ball finally leaves — on 300 random-action episodes of `single-arc`, the
    /// ball came back after 99 % of the post-states taken that way (the test below). A wall
    /// stands still once it has acted, so what follows its post-state is fixed by `s'` and
    /// the action, and its rule stays the plain one.
    fn end_finished_interactions(&mut self, free: bool) {
        if self.active == 0 {
            return;
        }
        let (p, v, _) = self.ball_raw();
        let (x, y, speed) = (f64::from(p.x), f64::from(p.y), f64::from(v.length()));
        let (vx, vy) = (f64::from(v.x), f64::from(v.y));
        let g = f64::from(self.physics.gravity.y);
        // After a free step the narrow phase is stale, but the clearance test proved no contact.
        let touching = !free && self.ball_touching_anything();
        for k in 0..self.objects.len() {
            let outside = self.interactions[k].active && !touching && !self.objects[k].in_zone(x, y, speed);
            // Tested only when the rest holds: it follows the ball's free flight until it falls below the arc.
            let on_its_way_back =
                || self.spinning[k] && self.objects[k].ball_comes_back((x, y), (vx, vy), g, self.scene_bounds);
            if outside && !on_its_way_back() {
                let post = self.post_state(k);
                let it = &mut self.interactions[k];
                it.active = false;
                it.post_state = Some(post);
                self.active -= 1;
            }
        }
    }

    fn close_interactions(&mut self) {
        for k in 0..self.objects.len() {
            if self.interactions[k].active {
                let post = self.post_state(k);
                let it = &mut self.interactions[k];
                it.active = false;
                it.post_state = Some(post);
                self.active -= 1;
            }
        }
    }

    /// Answers the pending decision: `Some(action)` sets the object's attributes (already
    /// validated against its class box), `None` keeps its defaults (a failed decision).
    pub fn apply(&mut self, action: Option<&[f64]>) {
        let Some(k) = self.awaiting.take() else { return };
        let Some(action) = action else { return };
        let o = &self.objects[k];
        for &h in &o.colliders {
            if let Some(c) = self.physics.colliders.get_mut(h) {
                c.set_friction(action[0] as Real);
                c.set_restitution(action[1] as Real);
            }
        }
        if let Some(b) = self.physics.bodies.get_mut(o.body) {
            match o.class {
                ClassName::RotatingWall => b.set_rotation(Rotation::from_angle(action[2] as Real), true),
                ClassName::ArcWall => {
                    b.set_angvel(action[2].to_radians() as Real, true);
                    self.spinning[k] = action[2] != 0.0;
                }
            }
        }
        self.interactions[k].action = Some(action.to_vec());
    }

    /// The outcome; `None` until [`Advance::Done`].
    pub fn outcome(&self) -> Option<Outcome> {
        let termination = self.termination?;
        let reward = reward::reward(termination == Termination::Basket, self.min_distance);
        Some(Outcome {
            termination,
            reward,
            min_distance: self.min_distance,
            steps: self.steps,
            free_steps: self.free_steps,
            interactions: self.interactions.clone(),
        })
    }

    pub fn steps(&self) -> u32 {
        self.steps
    }
}

/// Runs a whole episode with a synchronous policy `(object index, pre_state) -> Option<action>`.
pub fn run_episode(
    template: &Template,
    draw: &BallDraw,
    pipeline: &mut PhysicsPipeline,
    policy: impl FnMut(usize, &[f64; STATE_DIM]) -> Option<Vec<f64>>,
) -> Outcome {
    drive(Episode::new(template, draw), pipeline, policy).0
}

/// [`run_episode`], keeping every `every`-th frame of the ball and the objects (what the viewer
/// and `paprl record` draw); the outcome is the same as without frames.
pub fn run_episode_with_frames(
    template: &Template,
    draw: &BallDraw,
    pipeline: &mut PhysicsPipeline,
    every: u32,
    policy: impl FnMut(usize, &[f64; STATE_DIM]) -> Option<Vec<f64>>,
) -> (Outcome, Frames) {
    let mut ep = Episode::new(template, draw);
    ep.record_frames(every);
    let (outcome, frames) = drive(ep, pipeline, policy);
    (outcome, frames.expect("frames were recorded"))
}

/// The one loop of a synchronous episode: advance to each decision, apply the policy's answer.
fn drive(
    mut ep: Episode,
    pipeline: &mut PhysicsPipeline,
    mut policy: impl FnMut(usize, &[f64; STATE_DIM]) -> Option<Vec<f64>>,
) -> (Outcome, Option<Frames>) {
    while let Advance::Decide { index, pre_state } = ep.advance(pipeline) {
        let a = policy(index, &pre_state);
        ep.apply(a.as_deref());
    }
    // advance() returned Done, so the termination is set.
    (ep.outcome().expect("episode finished"), ep.take_frames())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{SceneSpec, builtin};
    use paprl_core::seed;

    fn all_slots(s: &SceneSpec) -> Template {
        Template::new(s, &(0..s.slots.len()).collect::<Vec<_>>())
    }

    fn random_action(t: &Template, k: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f64> {
        t.objects[k].class.action_box().sample(rng)
    }

    /// Runs with a trace, fast path on or off, with actions from `seed`.
    fn traced(t: &Template, draw: &BallDraw, fast: bool, seed_value: u64) -> (Outcome, Vec<[f32; 5]>) {
        let mut pipeline = PhysicsPipeline::new();
        let mut rng = seed::rng(seed_value, 99, 0);
        let mut ep = Episode::new(t, draw);
        ep.set_fast_forward(fast);
        ep.record_trace();
        while let Advance::Decide { index, .. } = ep.advance(&mut pipeline) {
            let a = random_action(t, index, &mut rng);
            ep.apply(Some(&a));
        }
        (ep.outcome().unwrap(), ep.trace().unwrap().to_vec())
    }

    /// The interaction-end rule (`end_finished_interactions`): once an arc's interaction has
    /// ended, the ball does not come back to the arc's rim — with the plain "outside the zone
    /// and touching nothing" it came back after 99 % of `single-arc` interactions, because the
    /// first bounce in the bowl already left the zone.
    #[test]
    fn after_an_interaction_the_ball_does_not_come_back() {
        for name in ["single-arc", "two-arc", "mixed"] {
            let spec = builtin(name).unwrap();
            let t = all_slots(&spec);
            let mut pipeline = PhysicsPipeline::new();
            let (mut ended, mut back) = (vec![0u32; t.objects.len()], vec![0u32; t.objects.len()]);
            for e in 0..300 {
                let draw = BallDraw::for_episode(&spec, 100, e);
                let mut rng = seed::rng(100, 99, e);
                let mut ep = Episode::new(&t, &draw);
                ep.record_trace();
                while let Advance::Decide { index, .. } = ep.advance(&mut pipeline) {
                    let a = random_action(&t, index, &mut rng);
                    ep.apply(Some(&a));
                }
                let out = ep.outcome().unwrap();
                let trace = ep.trace().unwrap();
                for (k, it) in out.interactions.iter().enumerate() {
                    let o = &t.objects[k];
                    let (Some(post), Some(_), ClassName::ArcWall) = (it.post_state, &it.action, o.class) else {
                        continue;
                    };
                    let (px, py) = (post[4] + o.centre.0, post[5] + o.centre.1);
                    let end = trace
                        .iter()
                        .position(|s| (f64::from(s[0]) - px).abs() < 1e-5 && (f64::from(s[1]) - py).abs() < 1e-5)
                        .expect("the post-state is a state of the trace");
                    ended[k] += 1;
                    let rim = o.half_size_or_radius;
                    let returns = trace[end + 1..].iter().any(|s| {
                        let rho = (f64::from(s[0]) - o.centre.0).hypot(f64::from(s[1]) - o.centre.1);
                        (rho - rim).abs() < o.reach + 0.05
                    });
                    back[k] += u32::from(returns);
                }
            }
            for (k, (&n, &b)) in ended.iter().zip(&back).enumerate() {
                if t.objects[k].class != ClassName::ArcWall {
                    continue;
                }
                let share = f64::from(b) / f64::from(n.max(1));
                eprintln!("{name} arc {k}: the ball came back after {b} of {n} interactions ({:.1} %)", 100.0 * share);
                assert!(n >= 50, "{name} arc {k}: only {n} interactions with an action");
                assert!(share <= 0.05, "{name} arc {k}: the ball came back after {b} of {n} interactions");
            }
        }
    }

    #[test]
    fn free_flight_matches_rapier() {
        // An arc spinning by default far from a ball that falls straight out of the world:
        // every step is free flight, and the fast path must equal rapier bit for bit.
        let mut s = builtin("single-arc").unwrap();
        s.slots[0].x = 3.0;
        s.slots[0].y = 3.0;
        s.slots[0].size = 1.0;
        s.slots[0].default = Some(vec![0.6, 0.6, 40.0]);
        s.spawn.x = [15.0, 15.5];
        let t = all_slots(&s);
        let mut pipeline = PhysicsPipeline::new();
        for e in 0..40 {
            let draw = BallDraw::for_episode(&s, 3, e);
            let mut fast = Episode::new(&t, &draw);
            let mut slow = Episode::new(&t, &draw);
            slow.set_fast_forward(false);
            fast.record_trace();
            slow.record_trace();
            assert_eq!(fast.advance(&mut pipeline), Advance::Done);
            assert_eq!(slow.advance(&mut pipeline), Advance::Done);
            assert!(fast.free_steps() > 50, "fast path unused: {}", fast.free_steps());
            assert_eq!(slow.free_steps(), 0);
            assert_eq!(fast.trace(), slow.trace(), "episode {e}: ball trajectories differ");
            assert_eq!(fast.object_angle(0).to_bits(), slow.object_angle(0).to_bits(), "arc rotation differs");
            assert_eq!(fast.outcome().unwrap().reward, slow.outcome().unwrap().reward);
        }
    }

    #[test]
    fn recording_frames_changes_nothing_and_samples_evenly() {
        for name in ["single-rotating", "two-arc"] {
            let s = builtin(name).unwrap();
            let t = all_slots(&s);
            for e in 0..5 {
                let draw = BallDraw::for_episode(&s, 5, e);
                let (plain, trace) = traced(&t, &draw, true, e);
                let mut pipeline = PhysicsPipeline::new();
                let mut rng = seed::rng(e, 99, 0);
                let mut ep = Episode::new(&t, &draw);
                ep.record_frames(3);
                ep.record_trace();
                while let Advance::Decide { index, .. } = ep.advance(&mut pipeline) {
                    let a = random_action(&t, index, &mut rng);
                    ep.apply(Some(&a));
                }
                assert_eq!(ep.outcome().unwrap(), plain, "{name} {e}: frames changed the outcome");
                assert_eq!(ep.trace().unwrap(), &trace[..], "{name} {e}: frames changed the trajectory");
                let f = ep.take_frames().unwrap();
                assert_eq!(f.frames.first().unwrap().step, 0);
                assert_eq!(f.frames.last().unwrap().step, plain.steps, "the last frame is the last step");
                for w in f.frames.windows(2) {
                    assert!(w[1].step > w[0].step && w[1].step - w[0].step <= 3, "{:?}", (w[0].step, w[1].step));
                }
                for fr in &f.frames[1..f.frames.len() - 1] {
                    assert_eq!(fr.step % 3, 0);
                    let [x, y, ..] = trace[fr.step as usize - 1];
                    assert_eq!(fr.ball, [x, y], "a frame's ball is the trajectory's at that step");
                    assert_eq!(fr.angles.len(), t.objects.len());
                }
            }
        }
    }

    #[test]
    fn same_seed_same_actions_same_trajectory() {
        for name in crate::scene::BUILTIN_NAMES {
            let s = builtin(name).unwrap();
            let t = all_slots(&s);
            for e in 0..10 {
                let draw = BallDraw::for_episode(&s, 11, e);
                let (o1, t1) = traced(&t, &draw, true, e);
                let (o2, t2) = traced(&t, &draw, true, e);
                assert_eq!(o1, o2, "{name} episode {e}");
                assert_eq!(t1, t2, "{name} episode {e}");
                assert_eq!(o1.reward.to_bits(), o2.reward.to_bits());
            }
        }
        // Different seeds do differ.
        let s = builtin("single-rotating").unwrap();
        assert_ne!(BallDraw::for_episode(&s, 1, 0), BallDraw::for_episode(&s, 2, 0));
    }

    #[test]
    fn a_branch_cloned_at_a_decision_equals_a_straight_run() {
        let s = builtin("two-rotating").unwrap();
        let t = all_slots(&s);
        let mut pipeline = PhysicsPipeline::new();
        let draw = BallDraw::for_episode(&s, 5, 1);
        let mut ep = Episode::new(&t, &draw);
        let Advance::Decide { index, .. } = ep.advance(&mut pipeline) else { panic!("no decision") };
        let a = t.objects[index].class.action_box().midpoint();
        let mut branch = ep.clone();
        branch.apply(Some(&a));
        while let Advance::Decide { .. } = branch.advance(&mut pipeline) {
            branch.apply(None);
        }
        let straight = run_episode(&t, &draw, &mut pipeline, |k, _| (k == index).then(|| a.clone()));
        assert_eq!(branch.outcome().unwrap(), straight);
    }

    #[test]
    fn trigger_fires_before_contact_and_independently_of_the_action() {
        let mut pipeline = PhysicsPipeline::new();
        for name in crate::scene::BUILTIN_NAMES {
            let s = builtin(name).unwrap();
            let t = all_slots(&s);
            let mut decided = 0;
            for e in 0..40 {
                let draw = BallDraw::for_episode(&s, 2, e);
                // The same episode with opposite extreme actions: every pre-state is the same up
                // to the first decision, and at each decision the ball touches nothing.
                let mut firsts = Vec::new();
                for extreme in [0.0, 1.0] {
                    let mut ep = Episode::new(&t, &draw);
                    let mut first = None;
                    while let Advance::Decide { index, pre_state } = ep.advance(&mut pipeline) {
                        assert!(!ep.ball_in_contact(), "{name} e{e}: ball already touching at the trigger");
                        let o = &t.objects[index];
                        let d = o.zone_distance(pre_state[0] + o.centre.0, pre_state[1] + o.centre.1);
                        assert!(d > o.reach, "{name} e{e}: ball within reach of a pose at the trigger");
                        first.get_or_insert((index, pre_state));
                        let a = o.class.action_box().from_unit(&[extreme; 3]);
                        ep.apply(Some(&a));
                        decided += 1;
                    }
                    firsts.push(first);
                }
                assert_eq!(firsts[0], firsts[1], "{name} e{e}: first decision depends on the action");
            }
            assert!(decided > 40, "{name}: objects were hardly ever triggered ({decided})");
        }
    }

    #[test]
    fn each_object_decides_at_most_once_per_episode() {
        let mut pipeline = PhysicsPipeline::new();
        for name in crate::scene::BUILTIN_NAMES {
            let s = builtin(name).unwrap();
            let t = all_slots(&s);
            for e in 0..60 {
                let draw = BallDraw::for_episode(&s, 4, e);
                let mut counts = vec![0; t.objects.len()];
                let o = run_episode(&t, &draw, &mut pipeline, |k, _| {
                    counts[k] += 1;
                    None
                });
                assert!(counts.iter().all(|&c| c <= 1), "{name} e{e}: {counts:?}");
                for (c, it) in counts.iter().zip(&o.interactions) {
                    assert_eq!(*c == 1, it.triggered);
                    // Every interaction that started has ended with a post-state.
                    assert_eq!(it.pre_state.is_some(), it.post_state.is_some());
                }
            }
        }
    }

    #[test]
    fn empty_slots_are_not_in_the_world() {
        let s = builtin("single-rotating").unwrap();
        let empty = Template::new(&s, &[]);
        let full = all_slots(&s);
        assert!(empty.objects.is_empty());
        let mut pipeline = PhysicsPipeline::new();
        let mut differ = 0;
        for e in 0..20 {
            let draw = BallDraw::for_episode(&s, 1, e);
            let a = run_episode(&empty, &draw, &mut pipeline, |_, _| panic!("nothing to decide"));
            // With nothing to hit the ball falls out of the world.
            assert_eq!(a.termination, Termination::OutOfBounds);
            let b = run_episode(&full, &draw, &mut pipeline, |_, _| None);
            differ += usize::from(a.steps != b.steps);
        }
        assert!(differ > 10, "the wall changed only {differ} of 20 episodes");
    }

    #[test]
    fn actions_change_the_outcome_and_reward_follows_the_formula() {
        let s = builtin("single-rotating").unwrap();
        let t = all_slots(&s);
        let mut pipeline = PhysicsPipeline::new();
        let draw = BallDraw::for_episode(&s, 0, 0);
        let lo = run_episode(&t, &draw, &mut pipeline, |k, _| {
            Some(t.objects[k].class.action_box().from_unit(&[0.5, 0.5, 0.0]))
        });
        let hi = run_episode(&t, &draw, &mut pipeline, |k, _| {
            Some(t.objects[k].class.action_box().from_unit(&[0.5, 0.5, 1.0]))
        });
        assert_ne!(lo.min_distance, hi.min_distance);
        for o in [lo, hi] {
            assert_eq!(o.reward, reward::reward(o.in_basket(), o.min_distance));
        }
    }
}
