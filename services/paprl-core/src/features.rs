//! The feature layout exchanged between the environment and the agents (docs/design.md,
//! "Features"): ball state before and after an interaction, and the ball's attribute ranges.

use crate::error::CoreError;

/// Version of the layout below; bump when an index changes meaning.
pub const SCHEMA_VERSION: u32 = 1;

/// Pre-interaction ball state: `[x, y, vx, vy, ω, θ, f, e, m]`, world axes, SI units, `x, y`
/// relative to the object's centre, `θ = atan2(vy, vx)`.
pub const STATE_DIM: usize = 9;
pub const STATE_NAMES: [&str; STATE_DIM] = ["x", "y", "vx", "vy", "omega", "theta", "f", "e", "m"];

/// The index of the pre-state entry called `name` in [`STATE_NAMES`] (flags name entries so).
pub fn state_index(name: &str) -> Option<usize> {
    STATE_NAMES.iter().position(|n| *n == name)
}

/// Post-interaction ball state: `[vx', vy', ω', θ', x', y']`, taken when the interaction ends.
pub const POST_STATE_DIM: usize = 6;
pub const POST_STATE_NAMES: [&str; POST_STATE_DIM] = ["vx", "vy", "omega", "theta", "x", "y"];

/// Every class's action has three attributes (`[f, e, θ]` or `[f, e, ω]`).
pub const ACTION_DIM: usize = 3;

/// Ball friction and restitution range (paper).
pub const BALL_COEFF_RANGE: (f64, f64) = (0.4, 0.9);
/// Ball mass range, kg (paper).
pub const BALL_MASS_RANGE_KG: (f64, f64) = (5.0, 25.0);

/// Largest |position| an object can see the ball at, metres: twice the largest world (a scene is
/// at most 1,000 m a side, and positions are relative to the object).
pub const MAX_RELATIVE_POSITION_M: f64 = 2000.0;
/// Largest |velocity component| accepted, m/s: far above what a spawn (≤ 100 m/s) and a fall
/// across the largest world (≈ 140 m/s) give, so only values no physics produces are refused.
pub const MAX_SPEED_M_S: f64 = 1000.0;
/// Largest |spin| accepted, rad/s (a spawn gives at most 1,000).
pub const MAX_SPIN_RAD_S: f64 = 10_000.0;

/// Bounds of each entry of the pre-state: (name, min, max, unit). Angles may exceed ±π by a hair
/// of rounding; the ball's attributes keep the paper's ranges.
pub fn pre_state_bounds() -> [(&'static str, f64, f64, &'static str); STATE_DIM] {
    let p = MAX_RELATIVE_POSITION_M;
    let (c0, c1) = BALL_COEFF_RANGE;
    let (m0, m1) = BALL_MASS_RANGE_KG;
    let pi = std::f64::consts::PI + 1e-9;
    [
        ("x", -p, p, "m"),
        ("y", -p, p, "m"),
        ("vx", -MAX_SPEED_M_S, MAX_SPEED_M_S, "m/s"),
        ("vy", -MAX_SPEED_M_S, MAX_SPEED_M_S, "m/s"),
        ("omega", -MAX_SPIN_RAD_S, MAX_SPIN_RAD_S, "rad/s"),
        ("theta", -pi, pi, "rad"),
        ("f", c0, c1, ""),
        ("e", c0, c1, ""),
        ("m", m0, m1, "kg"),
    ]
}

/// Bounds of each entry of the post-state, in its order: (name, min, max, unit).
pub fn post_state_bounds() -> [(&'static str, f64, f64, &'static str); POST_STATE_DIM] {
    let pre = pre_state_bounds();
    [pre[2], pre[3], pre[4], pre[5], pre[0], pre[1]]
}

fn check_bounds(field: &str, v: &[f64], bounds: &[(&'static str, f64, f64, &'static str)]) -> Result<(), CoreError> {
    check_vector(field, v, bounds.len())?;
    for (index, (&value, &(name, min, max, unit))) in v.iter().zip(bounds).enumerate() {
        if !(min..=max).contains(&value) {
            return Err(CoreError::Implausible { field: field.into(), index, name, value, min, max, unit });
        }
    }
    Ok(())
}

/// A pre-interaction state as the environment measures it: the right length, finite, and each
/// entry within what a ball of any valid scene can have (a mass of −1 kg or a speed of 1e308 m/s
/// is refused, since a model fed it would learn or act on nonsense).
pub fn check_pre_state(field: &str, v: &[f64]) -> Result<(), CoreError> {
    check_bounds(field, v, &pre_state_bounds())
}

/// [`check_pre_state`] for a post-interaction state `[vx', vy', ω', θ', x', y']`.
pub fn check_post_state(field: &str, v: &[f64]) -> Result<(), CoreError> {
    check_bounds(field, v, &post_state_bounds())
}

pub use crate::text::compact;

/// A pre-state and a post-state that pass the checks above, for tests, probes and examples.
pub const EXAMPLE_PRE_STATE: [f64; STATE_DIM] = [0.5, -0.2, 1.0, -3.0, 0.0, -1.25, 0.7, 0.7, 12.0];
pub const EXAMPLE_POST_STATE: [f64; POST_STATE_DIM] = [2.0, -1.0, 0.5, -0.46, 1.0, -0.8];

/// The schema as the protocol message.
pub fn schema() -> paprl_proto::v1::Schema {
    paprl_proto::v1::Schema {
        version: SCHEMA_VERSION,
        state_dim: STATE_DIM as u32,
        post_state_dim: POST_STATE_DIM as u32,
        action_dim: ACTION_DIM as u32,
    }
}

/// Checks a vector's length and finiteness; `field` names it in the message.
pub fn check_vector(field: &str, v: &[f64], expected: usize) -> Result<(), CoreError> {
    if v.len() != expected {
        return Err(CoreError::WrongLength { field: field.into(), got: v.len(), expected });
    }
    if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(CoreError::NotFinite { field: field.into(), index, value });
    }
    Ok(())
}

#[cfg(test)]
mod bounds_tests {
    use super::*;

    #[test]
    fn states_no_ball_can_have_are_refused_with_the_entry_and_its_range() {
        check_pre_state("pre_state", &EXAMPLE_PRE_STATE).unwrap();
        check_post_state("post_state", &EXAMPLE_POST_STATE).unwrap();
        let with = |i: usize, v: f64| {
            let mut s = EXAMPLE_PRE_STATE;
            s[i] = v;
            check_pre_state("pre_state", &s).unwrap_err().to_string()
        };
        assert_eq!(
            with(2, 1e308),
            "pre_state[2] (vx) = 1e308 is outside [-1000, 1000] m/s; no ball of this world has it"
        );
        assert!(with(8, -1.0).contains("pre_state[8] (m) = -1 is outside [5, 25] kg"));
        assert!(with(5, 4.0).contains("(theta) = 4 is outside"));
        assert!(with(0, f64::NAN).contains("not finite"));
        let mut post = EXAMPLE_POST_STATE;
        post[4] = -1e6;
        assert!(
            check_post_state("post_state", &post)
                .unwrap_err()
                .to_string()
                .contains("post_state[4] (x) = -1e6 is outside")
        );
    }
}
