//! The feature layout exchanged between the environment and the agents (docs/design.md,
//! "Features"): ball state before and after an interaction, and the ball's attribute ranges.

use crate::error::CoreError;

/// Version of the layout below; bump when an index changes meaning.
pub const SCHEMA_VERSION: u32 = 1;

/// Pre-interaction ball state: `[x, y, vx, vy, ω, θ, f, e, m]`, world axes, SI units, `x, y`
/// relative to the object's centre, `θ = atan2(vy, vx)`.
pub const STATE_DIM: usize = 9;
pub const STATE_NAMES: [&str; STATE_DIM] = ["x", "y", "vx", "vy", "omega", "theta", "f", "e", "m"];

/// Post-interaction ball state: `[vx', vy', ω', θ', x', y']`, taken when the interaction ends.
pub const POST_STATE_DIM: usize = 6;
pub const POST_STATE_NAMES: [&str; POST_STATE_DIM] = ["vx", "vy", "omega", "theta", "x", "y"];

/// Every class's action has three attributes (`[f, e, θ]` or `[f, e, ω]`).
pub const ACTION_DIM: usize = 3;

/// Ball friction and restitution range (paper).
pub const BALL_COEFF_RANGE: (f64, f64) = (0.4, 0.9);
/// Ball mass range, kg (paper).
pub const BALL_MASS_RANGE_KG: (f64, f64) = (5.0, 25.0);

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
