//! The candidate search behind `argmax_a Q(·, a)`: N actions drawn uniformly from the class's
//! box (the paper follows PHYRE's DQN and samples 10,000), scored by the caller, and the best
//! one picked. The draws of episode `e` come from the seed stream `(seed, CANDIDATES, e)`, so
//! a decision does not depend on how many came before.

use paprl_core::features::ACTION_DIM;
use paprl_core::{ActionBox, seed};
use rand::Rng;

/// `n` candidates for `episode`, row-major `[n, ACTION_DIM]`, in f32 as the models take them.
pub fn sample(action_box: &ActionBox, n: usize, agent_seed: u64, episode: u64) -> Vec<f32> {
    let mut rng = seed::rng(agent_seed, seed::stream::CANDIDATES, episode);
    let mut candidates = Vec::with_capacity(n * ACTION_DIM);
    for _ in 0..n {
        for d in &action_box.dims {
            candidates.push((d.min + rng.random::<f64>() * (d.max - d.min)) as f32);
        }
    }
    candidates
}

/// Index of the highest score; the first maximum wins ties and NaN never beats a number (when
/// every score is NaN, the last index).
pub fn argmax(scores: &[f32]) -> usize {
    let mut best = 0;
    for (i, &q) in scores.iter().enumerate() {
        if q > scores[best] || scores[best].is_nan() {
            best = i;
        }
    }
    best
}

/// Candidate `index` as an action in f64, inside the box: candidates were drawn inside it, but
/// the f32 round trip may land a hair outside.
pub fn action(action_box: &ActionBox, candidates: &[f32], index: usize) -> Vec<f64> {
    let a = &candidates[index * ACTION_DIM..(index + 1) * ACTION_DIM];
    a.iter().zip(&action_box.dims).map(|(&x, d)| f64::from(x).clamp(d.min, d.max)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use paprl_core::ClassName;

    #[test]
    fn candidates_lie_in_the_box_and_depend_on_seed_and_episode() {
        let b = ClassName::ArcWall.action_box();
        let c = sample(&b, 500, 3, 7);
        assert_eq!(c.len(), 500 * ACTION_DIM);
        for i in 0..500 {
            b.validate(ClassName::ArcWall, &action(&b, &c, i)).unwrap();
        }
        assert_eq!(sample(&b, 500, 3, 7), c);
        assert_ne!(sample(&b, 500, 3, 8), c);
        assert_ne!(sample(&b, 500, 4, 7), c);
    }

    #[test]
    fn argmax_takes_the_first_maximum_and_skips_nan() {
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2]), 1);
        assert_eq!(argmax(&[f32::NAN, 0.3, f32::NAN, 0.2]), 1);
        assert_eq!(argmax(&[f32::NAN, f32::NAN]), 1);
    }
}
