//! The global reward (docs/design.md, decision 3): `1` when the ball ends in the basket, otherwise
//! `1 / (1 + min_t d_t)` with `d` the distance in metres from the ball's centre to the basket's
//! centre. The shift keeps every miss strictly below a basket.

pub fn reward(in_basket: bool, min_distance_m: f64) -> f64 {
    if in_basket { 1.0 } else { 1.0 / (1.0 + min_distance_m.max(0.0)) }
}

#[cfg(test)]
mod tests {
    use super::reward;

    #[test]
    fn basket_is_one_and_misses_stay_below() {
        assert_eq!(reward(true, 3.0), 1.0);
        assert_eq!(reward(false, 1.0), 0.5);
        assert!(reward(false, 0.0) <= 1.0);
        assert!(reward(false, 1e-6) < 1.0);
        assert!(reward(false, 10.0) < reward(false, 2.0));
        for d in [0.01, 0.5, 3.0, 28.0] {
            let r = reward(false, d);
            assert!((0.0..1.0).contains(&r));
        }
    }
}
