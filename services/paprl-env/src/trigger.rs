//! The interaction trigger (docs/design.md, decision 5): whether the ball is close enough to an object
//! that the object must decide now. It is computed from geometry the action cannot change —
//! the union of every pose a rotating wall may take, and an arc at rest — so the trajectory up
//! to a decision is the same whatever the agent will choose.

use std::f64::consts::PI;

use paprl_core::class::WALL_THETA_RANGE_RAD;

/// Extra distance, beyond one step of travel, so that the ball cannot close the gap in one step.
pub const TRIGGER_SLACK_M: f64 = 0.02;
/// Speed slack, m/s, added to the ball's speed when sizing the one-step margin.
pub const TRIGGER_SPEED_SLACK_M_S: f64 = 0.5;

/// The margin for a ball moving at `speed` with time step `dt`: `(|v| + 0.5)·dt + 0.02`.
pub fn margin(speed: f64, dt: f64) -> f64 {
    (speed + TRIGGER_SPEED_SLACK_M_S) * dt + TRIGGER_SLACK_M
}

/// Distance from `p` to a segment from `a` to `b`.
pub fn point_segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (abx, aby) = (b.0 - a.0, b.1 - a.1);
    let (apx, apy) = (p.0 - a.0, p.1 - a.1);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 { ((apx * abx + apy * aby) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (dx, dy) = (apx - t * abx, apy - t * aby);
    (dx * dx + dy * dy).sqrt()
}

/// Distance from `p` (relative to the wall's centre) to the set swept by a wall of half-length
/// `half_len` over every pose θ ∈ [−π/10, π/10]: two opposite circular sectors.
pub fn rotating_wall_distance(p: (f64, f64), half_len: f64) -> f64 {
    let theta_max = WALL_THETA_RANGE_RAD.1;
    // The swept set is symmetric under p → −p; fold onto the right half-plane.
    let (x, y) = if p.0 < 0.0 { (-p.0, -p.1) } else { p };
    let rho = (x * x + y * y).sqrt();
    let phi = y.atan2(x); // in [−π/2, π/2] after folding
    if phi.abs() <= theta_max {
        return (rho - half_len).max(0.0);
    }
    let alpha = theta_max.copysign(phi);
    let u = (alpha.cos() * half_len, alpha.sin() * half_len);
    point_segment_distance((x, y), (-u.0, -u.1), u)
}

/// Distance from `p` (relative to the arc's centre) to the lower half circle of `radius`,
/// the arc at rest (opening upward).
pub fn arc_distance(p: (f64, f64), radius: f64) -> f64 {
    let (x, y) = p;
    if y <= 0.0 {
        ((x * x + y * y).sqrt() - radius).abs()
    } else {
        let d1 = ((x - radius).powi(2) + y * y).sqrt();
        let d2 = ((x + radius).powi(2) + y * y).sqrt();
        d1.min(d2)
    }
}

/// How far the chords of an arc built from `segments` straight pieces lie inside its circle.
pub fn arc_sagitta(radius: f64, segments: u32) -> f64 {
    radius * (1.0 - (PI / (2.0 * f64::from(segments))).cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_distance_covers_every_pose() {
        let h = 2.5;
        // On the axis, beyond the tip.
        assert!((rotating_wall_distance((3.0, 0.0), h) - 0.5).abs() < 1e-12);
        // Inside the swept sector: zero.
        assert_eq!(rotating_wall_distance((2.0, 2.0_f64 * (PI / 20.0).tan()), h), 0.0);
        // Straight above the centre: the distance to the most tilted pose.
        let d = rotating_wall_distance((0.0, 1.0), h);
        assert!((d - (PI / 2.0 - PI / 10.0).sin()).abs() < 1e-12, "{d}");
        // Symmetric.
        assert_eq!(rotating_wall_distance((-1.0, 1.3), h), rotating_wall_distance((1.0, -1.3), h));
        // Any pose's points are within the set: sample points on the wall at random poses.
        for i in 0..50 {
            let th = -PI / 10.0 + (i as f64) / 49.0 * PI / 5.0;
            for s in [-1.0, -0.3, 0.0, 0.7, 1.0] {
                let p = (s * h * th.cos(), s * h * th.sin());
                assert!(rotating_wall_distance(p, h) < 1e-9);
            }
        }
    }

    #[test]
    fn arc_distance_is_to_the_lower_half() {
        assert!((arc_distance((0.0, -3.0), 2.0) - 1.0).abs() < 1e-12);
        assert!((arc_distance((0.0, 0.0), 2.0) - 2.0).abs() < 1e-12);
        // Above the rim: distance to the nearer tip.
        assert!((arc_distance((2.0, 1.0), 2.0) - 1.0).abs() < 1e-12);
        assert!(arc_sagitta(2.0, 16) > 0.0 && arc_sagitta(2.0, 16) < 0.01);
    }

    #[test]
    fn margin_exceeds_one_step_of_travel() {
        let dt = 1.0 / 60.0;
        for v in [0.0, 5.0, 20.0] {
            assert!(margin(v, dt) > v * dt);
        }
    }
}
