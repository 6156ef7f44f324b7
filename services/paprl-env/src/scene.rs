//! Scene descriptions: the world's bounds, the basket, the ball's spawn region and the slots
//! where active objects may stand, in a small TOML format, plus the built-in scenes of the
//! paper's set-ups. A scene says *where* things can be; which slots are filled is decided at
//! run time by the objects that join.

use paprl_core::ClassName;
use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// Default world size, metres.
pub const WORLD_SIZE_M: f64 = 20.0;
pub const GRAVITY_M_S2: f64 = -9.81;
pub const BALL_RADIUS_M: f64 = 0.3;
pub const WALL_THICKNESS_M: f64 = 0.05;
pub const ARC_SEGMENTS: u32 = 16;
pub const BASKET_HEIGHT_M: f64 = 1.5;
/// Largest spawn speed (each axis) and spin a scene may ask for.
pub const MAX_SPAWN_SPEED: f64 = 100.0;
pub const MAX_SPAWN_SPIN: f64 = 1000.0;
/// Largest world side, metres.
pub const MAX_WORLD_SIZE_M: f64 = 1000.0;

/// How close a `Join` position must be to a slot's centre to take that slot.
pub const SLOT_MATCH_TOLERANCE_M: f64 = 0.25;

/// A scene, as read from TOML or built in.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub name: String,
    #[serde(default = "world_size")]
    pub width: f64,
    #[serde(default = "world_size")]
    pub height: f64,
    #[serde(default = "gravity")]
    pub gravity: f64,
    #[serde(default = "ball_radius")]
    pub ball_radius: f64,
    #[serde(default = "wall_thickness")]
    pub wall_thickness: f64,
    #[serde(default = "arc_segments")]
    pub arc_segments: u32,
    pub basket: Basket,
    pub spawn: Spawn,
    /// Fixed segments (ground pieces, deflectors) that no object controls.
    #[serde(default)]
    pub statics: Vec<StaticSegment>,
    #[serde(default)]
    pub slots: Vec<SlotSpec>,
}

/// The basket region; the ball is in the basket when its centre is inside it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Basket {
    pub x0: f64,
    pub x1: f64,
    #[serde(default)]
    pub y0: f64,
    #[serde(default = "basket_height")]
    pub y1: f64,
}

impl Basket {
    pub fn centre(&self) -> (f64, f64) {
        (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

/// Ranges the ball's start is drawn from, uniformly, each episode.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Spawn {
    pub x: [f64; 2],
    #[serde(default = "spawn_y")]
    pub y: [f64; 2],
    /// m/s
    #[serde(default = "spawn_v")]
    pub vx: [f64; 2],
    /// m/s
    #[serde(default = "spawn_v")]
    pub vy: [f64; 2],
    /// rad/s
    #[serde(default = "spawn_omega")]
    pub omega: [f64; 2],
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StaticSegment {
    pub a: [f64; 2],
    pub b: [f64; 2],
}

/// A place where an object of `class` may stand.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlotSpec {
    pub class: ClassName,
    pub x: f64,
    pub y: f64,
    /// Rotating wall: length, m. Arc wall: radius, m.
    pub size: f64,
    /// The attributes the object has when it does not act; the class box's centre by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub default: Option<Vec<f64>>,
}

impl SlotSpec {
    pub fn default_action(&self) -> Vec<f64> {
        self.default.clone().unwrap_or_else(|| self.class.action_box().midpoint())
    }
}

fn world_size() -> f64 {
    WORLD_SIZE_M
}
fn gravity() -> f64 {
    GRAVITY_M_S2
}
fn ball_radius() -> f64 {
    BALL_RADIUS_M
}
fn wall_thickness() -> f64 {
    WALL_THICKNESS_M
}
fn arc_segments() -> u32 {
    ARC_SEGMENTS
}
fn basket_height() -> f64 {
    BASKET_HEIGHT_M
}
fn spawn_y() -> [f64; 2] {
    [17.5, 19.0]
}
fn spawn_v() -> [f64; 2] {
    [-0.5, 0.5]
}
fn spawn_omega() -> [f64; 2] {
    [-1.0, 1.0]
}

pub const BUILTIN_NAMES: [&str; 6] = ["single-rotating", "single-arc", "two-rotating", "two-arc", "mixed", "wide-arc"];

impl SceneSpec {
    /// A built-in scene by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<SceneSpec, EnvError> {
        if let Some(s) = builtin(name_or_path) {
            return Ok(s);
        }
        let path = std::path::Path::new(name_or_path);
        if !path.exists() {
            // A name with a path separator or an extension was meant as a file.
            let looks_like_file = name_or_path.contains(std::path::MAIN_SEPARATOR) || path.extension().is_some();
            return Err(if looks_like_file {
                EnvError::NoSuchSceneFile(name_or_path.into(), &BUILTIN_NAMES)
            } else {
                EnvError::UnknownScene(name_or_path.into(), &BUILTIN_NAMES)
            });
        }
        let text =
            std::fs::read_to_string(path).map_err(|source| EnvError::SceneIo { path: name_or_path.into(), source })?;
        let spec = SceneSpec::from_toml(&text)
            .map_err(|source| EnvError::SceneParse { path: name_or_path.into(), source: Box::new(source) })?;
        spec.validate()?;
        Ok(spec)
    }

    pub fn from_toml(text: &str) -> Result<SceneSpec, toml::de::Error> {
        toml::from_str(text)
    }

    pub fn to_toml(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every number is finite and every part lies where it can work.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |field: &str, reason: String| EnvError::SceneInvalid {
            scene: self.name.clone(),
            field: field.into(),
            reason,
        };
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(bad(field, format!("{v} must be finite and > 0"))) }
        };
        pos("width", self.width)?;
        pos("height", self.height)?;
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v > MAX_WORLD_SIZE_M {
                return Err(bad(field, format!("{v} is above {MAX_WORLD_SIZE_M} m")));
            }
        }
        pos("ball_radius", self.ball_radius)?;
        pos("wall_thickness", self.wall_thickness)?;
        if !(self.gravity.is_finite() && self.gravity < 0.0) {
            return Err(bad("gravity", format!("{} must be finite and < 0 (m/s², downward)", self.gravity)));
        }
        if !(4..=128).contains(&self.arc_segments) {
            return Err(bad("arc_segments", format!("{} is outside [4, 128]", self.arc_segments)));
        }
        let inside_x = |v: f64| v.is_finite() && (0.0..=self.width).contains(&v);
        let inside_y = |v: f64| v.is_finite() && (0.0..=self.height).contains(&v);
        let b = &self.basket;
        if !(inside_x(b.x0) && inside_x(b.x1) && b.x0 < b.x1) {
            return Err(bad(
                "basket.x0/x1",
                format!("[{}, {}] must be ordered and inside [0, {}]", b.x0, b.x1, self.width),
            ));
        }
        if !(inside_y(b.y0) && inside_y(b.y1) && b.y0 < b.y1) {
            return Err(bad(
                "basket.y0/y1",
                format!("[{}, {}] must be ordered and inside [0, {}]", b.y0, b.y1, self.height),
            ));
        }
        let range = |field: &str, r: [f64; 2], ok: &dyn Fn(f64) -> bool| {
            if ok(r[0]) && ok(r[1]) && r[0] <= r[1] {
                Ok(())
            } else {
                Err(bad(field, format!("[{}, {}] must be finite, ordered and within the world", r[0], r[1])))
            }
        };
        let s = &self.spawn;
        range("spawn.x", s.x, &|v| inside_x(v))?;
        range("spawn.y", s.y, &|v| inside_y(v))?;
        // Bounded, not merely finite: a draw from [-1e308, 1e308] overflows the sampler (found by
        // the property test below), and no ball in a world of metres moves that fast.
        let limited = |field: &str, r: [f64; 2], max: f64, unit: &str| {
            if r.iter().all(|v| v.is_finite() && v.abs() <= max) && r[0] <= r[1] {
                Ok(())
            } else {
                Err(bad(field, format!("[{}, {}] must be ordered and within [-{max}, {max}] {unit}", r[0], r[1])))
            }
        };
        limited("spawn.vx", s.vx, MAX_SPAWN_SPEED, "m/s")?;
        limited("spawn.vy", s.vy, MAX_SPAWN_SPEED, "m/s")?;
        limited("spawn.omega", s.omega, MAX_SPAWN_SPIN, "rad/s")?;
        for (i, seg) in self.statics.iter().enumerate() {
            if !seg.a.iter().chain(&seg.b).all(|v| v.is_finite()) {
                return Err(bad(&format!("statics[{i}]"), "coordinates must be finite".into()));
            }
        }
        for (i, slot) in self.slots.iter().enumerate() {
            if !(inside_x(slot.x) && inside_y(slot.y)) {
                return Err(bad(
                    &format!("slots[{i}]"),
                    format!("centre ({}, {}) is outside the world", slot.x, slot.y),
                ));
            }
            if !(slot.size.is_finite() && slot.size > 0.0 && slot.size <= self.width.max(self.height)) {
                return Err(bad(
                    &format!("slots[{i}].size"),
                    format!("{} must be in (0, {}]", slot.size, self.width.max(self.height)),
                ));
            }
            let class = slot.class;
            if let Some(d) = &slot.default {
                class
                    .action_box()
                    .validate(class, d)
                    .map_err(|e| bad(&format!("slots[{i}].default"), e.to_string()))?;
            }
        }
        Ok(())
    }
}

fn slot(class: ClassName, x: f64, y: f64, size: f64) -> SlotSpec {
    SlotSpec { class, x, y, size, default: None }
}

impl SceneSpec {
    /// A scene in the standard world (size, gravity, ball, walls, arcs as the defaults above),
    /// with no fixed segments.
    pub fn standard(name: &str, basket: Basket, spawn: Spawn, slots: Vec<SlotSpec>) -> SceneSpec {
        SceneSpec {
            name: name.into(),
            width: WORLD_SIZE_M,
            height: WORLD_SIZE_M,
            gravity: GRAVITY_M_S2,
            ball_radius: BALL_RADIUS_M,
            wall_thickness: WALL_THICKNESS_M,
            arc_segments: ARC_SEGMENTS,
            basket,
            spawn,
            statics: Vec::new(),
            slots,
        }
    }
}

fn scene(name: &str, spawn_x: [f64; 2], basket_x: [f64; 2], slots: Vec<SlotSpec>) -> SceneSpec {
    SceneSpec::standard(
        name,
        Basket { x0: basket_x[0], x1: basket_x[1], y0: 0.0, y1: BASKET_HEIGHT_M },
        Spawn { x: spawn_x, y: spawn_y(), vx: spawn_v(), vy: spawn_v(), omega: spawn_omega() },
        slots,
    )
}

/// Most objects a generated `crowd-N` scene holds.
pub const MAX_CROWD: usize = 512;

/// `crowd-N`: `single-rotating` (its wall, spawn and basket, so the oracle's bar holds for its
/// episodes) with the world widened to the right and `N − 1` more rotating walls there, three
/// rows to a 5 m column beyond x = 25 m: a world of many objects at a constant density, where
/// the ball meets only the few near it. For measuring what a step costs as objects are added
/// (`paprl bench objects`); not one of the paper's set-ups.
pub fn crowd(n: usize) -> Option<SceneSpec> {
    if !(1..=MAX_CROWD).contains(&n) {
        return None;
    }
    let extra = n - 1;
    let columns = extra.div_ceil(3);
    let mut slots = vec![slot(ClassName::RotatingWall, 8.0, 11.0, 5.0)];
    for k in 0..extra {
        let (col, row) = (k / 3, k % 3);
        slots.push(slot(ClassName::RotatingWall, 27.5 + 5.0 * col as f64, 4.0 + 6.0 * row as f64, 4.0));
    }
    let mut s = scene(&format!("crowd-{n}"), [6.0, 10.0], [16.0, 17.0], slots);
    if columns > 0 {
        s.width = 30.0 + 5.0 * columns as f64;
    }
    Some(s)
}

/// Largest N of a `cascade-N` scene: eight walls fill the standard world's height.
pub const MAX_CASCADE: usize = 8;

/// `cascade-N`, N from 1 to [`MAX_CASCADE`]: N rotating walls of length 2.6 m in a staircase
/// down and to the right (the first at (4, 16), each 1.7 m right of and 1.9 m below the one
/// before), the ball spawned above the first and the basket, 1 m wide, just beyond the last
/// wall's right end. A ball that rolls down the staircase meets every wall, each of which can
/// send it on or off it, so that every object takes part — unlike `crowd-N`, whose added walls
/// no ball reaches. Checked solvable but not trivial by `paprl oracle` for every N (the test
/// `every_cascade_is_solvable_but_not_trivial`); with random actions a ball meets about 2.5 of 8.
pub fn cascade(n: usize) -> Option<SceneSpec> {
    // Wall length; each wall's offset from the one before; the first wall's centre.
    const LENGTH: f64 = 2.6;
    const DX: f64 = 1.7;
    const DY: f64 = 1.9;
    const X0: f64 = 4.0;
    const TOP: f64 = 16.0;
    if !(1..=MAX_CASCADE).contains(&n) {
        return None;
    }
    let slots: Vec<SlotSpec> =
        (0..n).map(|k| slot(ClassName::RotatingWall, X0 + DX * k as f64, TOP - DY * k as f64, LENGTH)).collect();
    let last_end = X0 + DX * (n - 1) as f64 + LENGTH / 2.0;
    Some(scene(&format!("cascade-{n}"), [X0 - 0.6, X0 + 0.6], [last_end + 0.8, last_end + 1.8], slots))
}

/// The built-in scenes (the layout measured solvable in a pymunk prototype, checked in rapier by
/// `paprl oracle`), and the generated `crowd-N` ([`crowd`]) and `cascade-N` ([`cascade`]).
pub fn builtin(name: &str) -> Option<SceneSpec> {
    use ClassName::{ArcWall as Arc, RotatingWall as Wall};
    if let Some(n) = name.strip_prefix("crowd-") {
        return n.parse().ok().and_then(crowd);
    }
    if let Some(n) = name.strip_prefix("cascade-") {
        return n.parse().ok().and_then(cascade);
    }
    Some(match name {
        "single-rotating" => scene(name, [6.0, 10.0], [16.0, 17.0], vec![slot(Wall, 8.0, 11.0, 5.0)]),
        "single-arc" => scene(name, [8.6, 11.4], [5.0, 6.0], vec![slot(Arc, 10.0, 9.0, 2.0)]),
        "two-rotating" => {
            scene(name, [6.0, 8.0], [15.0, 16.0], vec![slot(Wall, 7.0, 14.0, 4.0), slot(Wall, 12.0, 8.0, 5.0)])
        }
        "two-arc" => scene(name, [5.6, 8.4], [13.0, 14.5], vec![slot(Arc, 7.0, 13.5, 1.8), slot(Arc, 10.5, 7.0, 2.0)]),
        "mixed" => scene(
            name,
            [4.0, 6.0],
            [16.5, 17.5],
            vec![slot(Wall, 5.0, 15.0, 3.5), slot(Arc, 10.0, 10.0, 1.8), slot(Wall, 14.0, 5.0, 4.0)],
        ),
        // Beyond the paper's set-ups: `single-arc` with the arc's radius doubled (and the spawn
        // range with it, ±0.7 radii about the centre as there). Chosen on tuning seeds as the
        // radius where the learners gain most (docs/results.md, "A wider arc").
        "wide-arc" => scene(name, [7.2, 12.8], [5.0, 6.0], vec![slot(Arc, 10.0, 9.0, 4.0)]),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The byte ranges of the numeric literals in a TOML text (digits with sign, point, exponent).
    fn numbers(text: &str) -> Vec<(usize, usize)> {
        let b = text.as_bytes();
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            let starts =
                (b[i].is_ascii_digit() || b[i] == b'-') && (i == 0 || matches!(b[i - 1], b' ' | b'[' | b'=' | b','));
            if starts {
                let j = (i + 1..b.len())
                    .find(|&j| !(b[j].is_ascii_digit() || matches!(b[j], b'.' | b'e' | b'E' | b'-' | b'+')))
                    .unwrap_or(b.len());
                out.push((i, j));
                i = j;
            } else {
                i += 1;
            }
        }
        out
    }

    /// Values a hostile or careless scene file may hold, as TOML literals.
    fn literal() -> impl Strategy<Value = String> {
        prop_oneof![
            (-50.0f64..50.0).prop_map(|v| format!("{v:?}")),
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-inf".to_string()),
            Just("1e308".to_string()),
            Just("-1e308".to_string()),
            Just("0".to_string()),
            Just("1e-300".to_string()),
            (0u64..1_000_000).prop_map(|v| v.to_string()),
        ]
    }

    proptest! {
        #![proptest_config(paprl_core::testing::fixed_cases(2000))]

        /// Whatever text arrives, parsing answers (Ok or Err) and never panics.
        #[test]
        fn any_text_parses_or_is_refused(text in "\\PC{0,400}") {
            let _ = SceneSpec::from_toml(&text).map(|s| s.validate());
        }

        /// A built-in scene with some numbers replaced: either refused by `validate`, or a world
        /// that builds and runs an episode to its end without panicking.
        #[test]
        fn a_validated_scene_always_simulates(
            scene in prop::sample::select(BUILTIN_NAMES.to_vec()),
            picks in prop::collection::vec((any::<prop::sample::Index>(), literal()), 1..6),
            seed in 0u64..1000,
        ) {
            let text = builtin(scene).unwrap().to_toml();
            let spans = numbers(&text);
            let mut replaced: std::collections::BTreeMap<usize, (usize, String)> = Default::default();
            for (ix, lit) in picks {
                let (a, z) = spans[ix.index(spans.len())];
                replaced.insert(a, (z, lit));
            }
            let mut mutated = String::new();
            let mut at = 0;
            for (a, (z, lit)) in replaced {
                mutated.push_str(&text[at..a]);
                mutated.push_str(&lit);
                at = z;
            }
            mutated.push_str(&text[at..]);
            if let Ok(spec) = SceneSpec::from_toml(&mutated)
                && spec.validate().is_ok()
            {
                let all: Vec<usize> = (0..spec.slots.len()).collect();
                let template = crate::template::Template::new(&spec, &all);
                let draw = crate::ball::BallDraw::for_episode(&spec, seed, 0);
                let outcome = crate::oracle::replay(&template, &draw, &vec![None; all.len()]);
                prop_assert!(outcome.reward.is_finite() && (0.0..=1.0).contains(&outcome.reward));
            }
        }
    }

    #[test]
    fn crowds_are_valid_worlds_of_n_objects_around_single_rotating() {
        for n in [1, 2, 4, 64, 256, MAX_CROWD] {
            let s = builtin(&format!("crowd-{n}")).unwrap();
            s.validate().unwrap();
            assert_eq!(s.slots.len(), n);
            // Its first wall, spawn and basket are single-rotating's.
            let one = builtin("single-rotating").unwrap();
            assert_eq!((&s.slots[0], &s.spawn, &s.basket), (&one.slots[0], &one.spawn, &one.basket));
        }
        assert_eq!(builtin("crowd-1").unwrap().width, WORLD_SIZE_M);
        for bad in ["crowd-0", "crowd-513", "crowd-x", "crowd-"] {
            assert!(builtin(bad).is_none(), "{bad}");
        }
    }

    #[test]
    fn cascades_are_valid_staircases_of_n_walls() {
        for n in 1..=MAX_CASCADE {
            let s = builtin(&format!("cascade-{n}")).unwrap();
            s.validate().unwrap();
            assert_eq!(s.slots.len(), n);
            // Each wall is right of and below the one before; the basket lies beyond the last.
            for w in s.slots.windows(2) {
                assert!(w[1].x > w[0].x && w[1].y < w[0].y);
            }
            let last = &s.slots[n - 1];
            assert!(s.basket.x0 > last.x + last.size / 2.0 && last.y > s.basket.y1);
        }
        for bad in ["cascade-0", "cascade-9", "cascade-x", "cascade-"] {
            assert!(builtin(bad).is_none(), "{bad}");
        }
    }

    #[test]
    fn builtins_are_valid_and_round_trip_through_toml() {
        for name in BUILTIN_NAMES {
            let s = builtin(name).unwrap();
            s.validate().unwrap();
            let back = SceneSpec::from_toml(&s.to_toml()).unwrap();
            assert_eq!(back, s, "{name}");
        }
    }

    #[test]
    fn minimal_toml_takes_defaults() {
        let s = SceneSpec::from_toml(
            r#"
            name = "mine"
            basket = { x0 = 16.0, x1 = 17.0 }
            spawn = { x = [6.0, 10.0] }
            [[slots]]
            class = "rotating-wall"
            x = 8.0
            y = 11.0
            size = 5.0
            "#,
        )
        .unwrap();
        s.validate().unwrap();
        assert_eq!(s.width, WORLD_SIZE_M);
        assert_eq!(s.basket.y1, BASKET_HEIGHT_M);
        assert_eq!(s.slots[0].default_action(), vec![0.65, 0.65, 0.0]);
    }

    #[test]
    fn invalid_scenes_name_the_field() {
        let mut s = builtin("single-arc").unwrap();
        s.basket.x1 = 30.0;
        assert!(s.validate().unwrap_err().to_string().contains("basket.x0/x1"));
        // Found by the property test: finite but huge spawn speeds overflowed the sampler.
        let mut s = builtin("single-arc").unwrap();
        s.spawn.vx = [-1e308, 1e308];
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("spawn.vx") && e.contains("within [-100, 100] m/s"), "{e}");
        let mut s = builtin("single-arc").unwrap();
        s.width = 1e308;
        assert!(s.validate().unwrap_err().to_string().contains("above 1000 m"));
        let mut s = builtin("single-arc").unwrap();
        s.slots[0].default = Some(vec![0.5, 0.5, 90.0]);
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("slots[0].default") && e.contains("omega"), "{e}");
        let mut s = builtin("single-arc").unwrap();
        s.slots[0].size = f64::NAN;
        assert!(s.validate().is_err());
        assert!(matches!(SceneSpec::load("no-such-scene"), Err(EnvError::UnknownScene(..))));
        let e = SceneSpec::load("scenes/missing.toml").unwrap_err();
        assert!(e.to_string().starts_with("no such scene file scenes/missing.toml"), "{e}");
    }
}
