//! What every way of joining shares (`Join`, and `Attach` in `attach.rs`): the checks of a
//! `JoinRequest` that do not depend on how the agent is reached, and the `JoinResponse`.

use paprl_core::{ClassName, features};
use paprl_proto::v1::{JoinRequest, JoinResponse, Vec2};
use tonic::Status;

use crate::world::Joined;

/// Longest accepted `method`, in bytes.
pub const MAX_METHOD_LEN: usize = 32;

/// Longest accepted `class_name`, bytes (the classes' names are far shorter).
const MAX_CLASS_LEN: usize = 64;

/// The checks every way of joining shares: the class, the method's length, the schema, the
/// position. Returns the class and the position asked for.
pub fn validate_placement(req: &JoinRequest) -> Result<(ClassName, Option<(f64, f64)>), Status> {
    if req.class_name.is_empty() {
        return Err(Status::invalid_argument("class_name is required; expected one of: rotating-wall, arc-wall"));
    }
    if req.class_name.len() > MAX_CLASS_LEN {
        return Err(Status::invalid_argument(format!(
            "class_name is {} bytes; expected one of: rotating-wall, arc-wall",
            req.class_name.len()
        )));
    }
    let class: ClassName = req
        .class_name
        .parse()
        .map_err(|e: paprl_core::CoreError| Status::invalid_argument(format!("class_name: {e}")))?;
    if req.method.len() > MAX_METHOD_LEN {
        return Err(Status::invalid_argument(format!(
            "method is {} bytes; at most {MAX_METHOD_LEN}",
            req.method.len()
        )));
    }
    let Some(schema) = &req.schema else {
        return Err(Status::invalid_argument(format!(
            "schema is required; this environment uses version {} with state_dim {}, post_state_dim {}, action_dim {}",
            features::SCHEMA_VERSION,
            features::STATE_DIM,
            features::POST_STATE_DIM,
            features::ACTION_DIM
        )));
    };
    let ours = features::schema();
    for (field, got, want) in [
        ("schema.version", schema.version, ours.version),
        ("schema.state_dim", schema.state_dim, ours.state_dim),
        ("schema.post_state_dim", schema.post_state_dim, ours.post_state_dim),
        ("schema.action_dim", schema.action_dim, ours.action_dim),
    ] {
        if got != want {
            return Err(Status::invalid_argument(format!("{field} = {got}; this environment requires {want}")));
        }
    }
    let position = match &req.position {
        None => None,
        Some(p) => {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(Status::invalid_argument(format!("position ({}, {}) must be finite", p.x, p.y)));
            }
            Some((p.x, p.y))
        }
    };
    Ok((class, position))
}

/// The answer to a successful join of a `class` object.
pub fn response(
    class: ClassName,
    j: Joined,
    object_secret: String,
    lease_ms: u32,
    env_instance: String,
) -> JoinResponse {
    JoinResponse {
        object_id: j.object_id,
        slot: j.slot as u32,
        position: Some(Vec2 { x: j.position.0, y: j.position.1 }),
        effective_from_episode: j.effective_from_episode,
        action_space: class.action_box().to_proto(),
        default_action: j.default_action,
        object_secret,
        lease_ms,
        env_instance,
    }
}
