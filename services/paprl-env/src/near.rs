//! Which objects can matter to the ball where it is: a uniform grid over the world, each cell
//! listing the objects whose bounding disk, widened by the farthest any test looks, meets the
//! cell. The trigger test and the free-flight clearance test of a step then look only at the
//! ball's cell's objects, so a step costs what the objects near the ball cost, not what all of
//! them do. Exact, not approximate: an object left out is provably farther than either test
//! could see at the ball's speed (for speeds up to [`NEAR_MAX_SPEED`]; a faster ball, or one
//! outside the grid, is tested against every object), so every episode is the same as without it.

use crate::physics::{DT_S, FREE_FLIGHT_GRAVITY_SLACK_M_S, FREE_FLIGHT_MARGIN_M};
use crate::template::PlacedObject;
use crate::trigger;

/// Fastest ball (m/s) the grid answers for; a faster one is tested against every object.
pub const NEAR_MAX_SPEED: f64 = 40.0;
/// Room above the exact bound, against rounding at the edges of the disks.
const SLACK_M: f64 = 0.1;
/// Cells per side at the most (a larger world gets larger cells).
const MAX_CELLS_PER_SIDE: f64 = 256.0;

#[derive(Clone, Debug)]
pub struct Near {
    cell: f64,
    cols: usize,
    rows: usize,
    /// Cell `i`'s objects are `items[starts[i]..starts[i + 1]]`, ascending.
    starts: Vec<u32>,
    items: Vec<u32>,
    /// Every object, ascending: the answer off the grid or above the speed bound.
    all: Vec<u32>,
}

impl Near {
    /// The grid of a `width × height` world holding `objects`.
    pub fn new(objects: &[PlacedObject], width: f64, height: f64) -> Near {
        let all: Vec<u32> = (0..objects.len() as u32).collect();
        // How far from an object's geometry either test looks at the bound speed: the trigger
        // (reach + one step's margin) and the clearance (reach + one step of travel).
        let look = |o: &PlacedObject| {
            let margin = trigger::margin(NEAR_MAX_SPEED, DT_S);
            let travel = (NEAR_MAX_SPEED + FREE_FLIGHT_GRAVITY_SLACK_M_S) * DT_S + FREE_FLIGHT_MARGIN_M;
            o.reach + margin.max(travel) + SLACK_M
        };
        let cell = 2.0f64.max(width.max(height) / MAX_CELLS_PER_SIDE);
        let cols = (width / cell).ceil().max(1.0) as usize;
        let rows = (height / cell).ceil().max(1.0) as usize;
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); cols * rows];
        for (k, o) in objects.iter().enumerate() {
            // Every place the object can be lies within its half length (a wall, any pose) or
            // radius (an arc, at rest or spinning) of its centre.
            let r = o.half_size_or_radius + look(o);
            let (cx, cy) = o.centre;
            let c0 = (((cx - r) / cell).floor().max(0.0) as usize).min(cols - 1);
            let c1 = (((cx + r) / cell).floor().max(0.0) as usize).min(cols - 1);
            let r0 = (((cy - r) / cell).floor().max(0.0) as usize).min(rows - 1);
            let r1 = (((cy + r) / cell).floor().max(0.0) as usize).min(rows - 1);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    // The cell's nearest point to the centre.
                    let nx = cx.clamp(col as f64 * cell, (col + 1) as f64 * cell);
                    let ny = cy.clamp(row as f64 * cell, (row + 1) as f64 * cell);
                    if (nx - cx).hypot(ny - cy) <= r {
                        lists[row * cols + col].push(k as u32);
                    }
                }
            }
        }
        let mut starts = Vec::with_capacity(lists.len() + 1);
        let mut items = Vec::new();
        for l in &lists {
            starts.push(items.len() as u32);
            items.extend(l);
        }
        starts.push(items.len() as u32);
        Near { cell, cols, rows, starts, items, all }
    }

    /// The objects, ascending, that a ball at `(x, y)` moving at `speed` m/s may trigger or not be
    /// clear of; every other object it can do neither with.
    pub fn around(&self, x: f64, y: f64, speed: f64) -> &[u32] {
        // NaN fails every comparison and lands on the safe side.
        if !(speed <= NEAR_MAX_SPEED && x >= 0.0 && y >= 0.0) {
            return &self.all;
        }
        let (col, row) = ((x / self.cell) as usize, (y / self.cell) as usize);
        if col >= self.cols || row >= self.rows {
            return &self.all;
        }
        let i = row * self.cols + col;
        &self.items[self.starts[i] as usize..self.starts[i + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::scene::{BUILTIN_NAMES, builtin, crowd};
    use crate::template::Template;

    /// Every object the grid leaves out, at any point and any speed up to the bound, is out of
    /// the trigger's reach and clear for a free step, whether it is at rest or (an arc) spinning:
    /// the grid can change no episode.
    #[test]
    fn an_object_left_out_can_neither_trigger_nor_touch_the_ball() {
        let mut scenes: Vec<_> = BUILTIN_NAMES.iter().map(|n| builtin(n).unwrap()).collect();
        scenes.extend([crowd(64).unwrap(), crowd(300).unwrap()]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut left_out = 0u64;
        for s in &scenes {
            let t = Template::new(s, &(0..s.slots.len()).collect::<Vec<_>>());
            for _ in 0..20_000 {
                let (x, y) = (rng.random_range(0.0..s.width), rng.random_range(0.0..s.height));
                let speed = rng.random_range(0.0..=NEAR_MAX_SPEED);
                let near = t.near.around(x, y, speed);
                let travel = (speed + FREE_FLIGHT_GRAVITY_SLACK_M_S) * DT_S + FREE_FLIGHT_MARGIN_M;
                for (k, o) in t.objects.iter().enumerate() {
                    if near.contains(&(k as u32)) {
                        continue;
                    }
                    left_out += 1;
                    assert!(!o.in_zone(x, y, speed), "{}: object {k} left out at ({x}, {y}) but in its zone", s.name);
                    let rho = (x - o.centre.0).hypot(y - o.centre.1);
                    let spinning = (rho - o.half_size_or_radius).abs();
                    for d in [o.zone_distance(x, y), spinning] {
                        assert!(d - o.reach > travel, "{}: object {k} left out at ({x}, {y}) but not clear", s.name);
                    }
                }
                assert!(near.windows(2).all(|w| w[0] < w[1]), "ascending");
            }
        }
        assert!(left_out > 1_000_000, "the grid left too few objects out to test anything ({left_out})");
    }

    #[test]
    fn off_the_grid_or_too_fast_every_object_is_tested() {
        let s = crowd(16).unwrap();
        let t = Template::new(&s, &(0..16).collect::<Vec<_>>());
        for (x, y, v) in
            [(-0.1, 5.0, 1.0), (5.0, s.height + 1.0, 1.0), (5.0, 5.0, NEAR_MAX_SPEED + 1.0), (f64::NAN, 1.0, 1.0)]
        {
            assert_eq!(t.near.around(x, y, v).len(), 16, "({x}, {y}) at {v} m/s");
        }
        // Far from every object, nothing is tested.
        assert!(t.near.around(s.width - 0.5, 19.9, 1.0).is_empty());
    }
}
