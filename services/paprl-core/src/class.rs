//! Active-object classes and the attributes each may set (its action box), with the paper's
//! ranges and the units used on the wire.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::CoreError;

/// Friction and restitution range shared by every class, from the paper.
pub const COEFF_RANGE: (f64, f64) = (0.4, 0.9);
/// Rotating wall pose range, radians (±π/10).
pub const WALL_THETA_RANGE_RAD: (f64, f64) = (-std::f64::consts::PI / 10.0, std::f64::consts::PI / 10.0);
/// Arc wall angular velocity range, **degrees per second** (the paper's [−50, 50]; at that many
/// rad/s a 2 m arc's rim would move at 100 m/s; see docs/design.md).
pub const ARC_OMEGA_RANGE_DEG_S: (f64, f64) = (-50.0, 50.0);

/// A class of active object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClassName {
    /// A straight wall that takes a pose θ for the episode (it does not spin).
    RotatingWall,
    /// A half ring opening upward that rests until it acts, then spins at ω.
    ArcWall,
}

impl ClassName {
    pub const ALL: [ClassName; 2] = [ClassName::RotatingWall, ClassName::ArcWall];

    pub fn as_str(self) -> &'static str {
        match self {
            ClassName::RotatingWall => "rotating-wall",
            ClassName::ArcWall => "arc-wall",
        }
    }

    /// The attributes this class may set, in the order of its action vector.
    pub fn action_box(self) -> ActionBox {
        let (c0, c1) = COEFF_RANGE;
        match self {
            ClassName::RotatingWall => ActionBox {
                dims: vec![
                    ActionDim::new("friction", "1", c0, c1),
                    ActionDim::new("restitution", "1", c0, c1),
                    ActionDim::new("theta", "rad", WALL_THETA_RANGE_RAD.0, WALL_THETA_RANGE_RAD.1),
                ],
            },
            ClassName::ArcWall => ActionBox {
                dims: vec![
                    ActionDim::new("friction", "1", c0, c1),
                    ActionDim::new("restitution", "1", c0, c1),
                    ActionDim::new("omega", "deg/s", ARC_OMEGA_RANGE_DEG_S.0, ARC_OMEGA_RANGE_DEG_S.1),
                ],
            },
        }
    }
}

impl fmt::Display for ClassName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // `pad`, not `write_str`, so that a width such as `{:<12}` in a table applies.
        f.pad(self.as_str())
    }
}

impl FromStr for ClassName {
    type Err = CoreError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rotating-wall" => Ok(ClassName::RotatingWall),
            "arc-wall" => Ok(ClassName::ArcWall),
            other => Err(CoreError::UnknownClass(other.to_string())),
        }
    }
}

/// One attribute an object may set, with its closed range.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionDim {
    pub name: &'static str,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
}

impl ActionDim {
    const fn new(name: &'static str, unit: &'static str, min: f64, max: f64) -> Self {
        ActionDim { name, unit, min, max }
    }
}

/// The box of allowed actions of a class.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionBox {
    pub dims: Vec<ActionDim>,
}

impl ActionBox {
    pub fn len(&self) -> usize {
        self.dims.len()
    }

    pub fn is_empty(&self) -> bool {
        self.dims.is_empty()
    }

    /// The centre of the box.
    pub fn midpoint(&self) -> Vec<f64> {
        self.dims.iter().map(|d| 0.5 * (d.min + d.max)).collect()
    }

    /// A uniform draw from the box (one `f64` from `rng` per dimension, in order).
    pub fn sample(&self, rng: &mut impl rand::Rng) -> Vec<f64> {
        self.dims.iter().map(|d| d.min + rng.random::<f64>() * (d.max - d.min)).collect()
    }

    /// Maps `u ∈ [0, 1]^n` to the box.
    pub fn from_unit(&self, u: &[f64]) -> Vec<f64> {
        self.dims.iter().zip(u).map(|(d, &u)| d.min + u * (d.max - d.min)).collect()
    }

    /// Checks length, finiteness and range of an action of `class`.
    pub fn validate(&self, class: ClassName, action: &[f64]) -> Result<(), CoreError> {
        if action.len() != self.dims.len() {
            return Err(CoreError::ActionLength {
                class: class.as_str(),
                got: action.len(),
                expected: self.dims.len(),
                names: self.dims.iter().map(|d| d.name).collect::<Vec<_>>().join(", "),
            });
        }
        for (index, (d, &value)) in self.dims.iter().zip(action).enumerate() {
            if !value.is_finite() {
                return Err(CoreError::ActionNotFinite { index, name: d.name, value });
            }
            if value < d.min || value > d.max {
                return Err(CoreError::ActionOutOfRange {
                    index,
                    name: d.name,
                    value,
                    min: d.min,
                    max: d.max,
                    unit: d.unit,
                });
            }
        }
        Ok(())
    }

    /// The box as protocol messages.
    pub fn to_proto(&self) -> Vec<paprl_proto::v1::ActionDim> {
        self.dims
            .iter()
            .map(|d| paprl_proto::v1::ActionDim { name: d.name.into(), unit: d.unit.into(), min: d.min, max: d.max })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for c in ClassName::ALL {
            assert_eq!(c.as_str().parse::<ClassName>().unwrap(), c);
        }
        assert!("wall".parse::<ClassName>().unwrap_err().to_string().contains("rotating-wall"));
        // Tables pad names to a width; Display must honour it.
        assert_eq!(format!("{:<15}|{:>9}", ClassName::ArcWall, ClassName::ArcWall), "arc-wall       | arc-wall");
    }

    #[test]
    fn validate_names_the_field_and_range() {
        let b = ClassName::ArcWall.action_box();
        assert!(b.validate(ClassName::ArcWall, &[0.5, 0.5, 50.0]).is_ok());
        let e = b.validate(ClassName::ArcWall, &[0.5, 0.5, 51.0]).unwrap_err();
        assert!(e.to_string().contains("omega") && e.to_string().contains("[-50, 50] deg/s"), "{e}");
        assert!(matches!(
            b.validate(ClassName::ArcWall, &[f64::NAN, 0.5, 0.0]),
            Err(CoreError::ActionNotFinite { .. })
        ));
        assert!(matches!(b.validate(ClassName::ArcWall, &[0.5]), Err(CoreError::ActionLength { .. })));
    }
}
