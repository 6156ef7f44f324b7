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
    let dims = &action_box.dims;
    let mut candidates = vec![0.0f32; n * dims.len()];
    if dims.is_empty() {
        return candidates;
    }
    // Each value is `min + u · (max − min)` with `u` rand's `StandardUniform` f64 — the top 53
    // bits of one `next_u64`, times 2⁻⁵³ — drawn a block of words at a time: ChaCha's `fill`
    // hands out the same words in the same order as one `next_u64` per value (rand_core's
    // `BlockRng`), so the candidates keep their bits, and one value at a time cost a quarter of
    // a decision's time outside the kernel (`perf record` on `paprl bench agent`).
    const BLOCK: usize = 256;
    let per = BLOCK * dims.len();
    let tile =
        |f: fn(&paprl_core::class::ActionDim) -> f64| -> Vec<f64> { dims.iter().map(f).cycle().take(per).collect() };
    let (lo, span) = (tile(|d| d.min), tile(|d| d.max - d.min));
    let mut words = vec![0u64; per];
    for block in candidates.chunks_mut(per) {
        let words = &mut words[..block.len()];
        rng.fill(words);
        for (((c, &w), &lo), &span) in block.iter_mut().zip(words.iter()).zip(&lo).zip(&span) {
            let u = UNIT * (w >> 11) as f64;
            *c = (lo + u * span) as f32;
        }
    }
    candidates
}

/// rand's `StandardUniform` f64: 53 random bits times this.
const UNIT: f64 = 1.0 / (1u64 << 53) as f64;

/// Index of the highest score; the first maximum wins ties and NaN never beats a number (when
/// every score is NaN, the last index).
pub fn argmax(scores: &[f32]) -> usize {
    // The best score kept in a register: reading `scores[best]` each step chained every
    // comparison to the one before through a load (about a tenth of a decision outside the
    // kernel). Same rule, same index.
    let mut best = 0;
    let Some(&first) = scores.first() else { return 0 };
    let mut best_q = first;
    for (i, &q) in scores.iter().enumerate() {
        if q > best_q || best_q.is_nan() {
            best = i;
            best_q = q;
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

    /// The definition `sample` keeps: one `StandardUniform` draw per value, in row order.
    fn one_at_a_time(action_box: &ActionBox, n: usize, agent_seed: u64, episode: u64) -> Vec<f32> {
        let mut rng = seed::rng(agent_seed, seed::stream::CANDIDATES, episode);
        let mut out = Vec::new();
        for _ in 0..n {
            for d in &action_box.dims {
                out.push((d.min + rng.random::<f64>() * (d.max - d.min)) as f32);
            }
        }
        out
    }

    #[test]
    fn drawing_in_blocks_gives_the_bits_of_one_draw_at_a_time() {
        // Block edges (256 rows), a partial last block, none at all, and the decision's 10,000.
        for class in [ClassName::ArcWall, ClassName::RotatingWall] {
            let b = class.action_box();
            for n in [0, 1, 2, 255, 256, 257, 1000, 10_000] {
                for (s, e) in [(0, 0), (3, 7), (u64::MAX, 12_345)] {
                    let (got, want) = (sample(&b, n, s, e), one_at_a_time(&b, n, s, e));
                    assert_eq!(got.len(), want.len());
                    assert!(
                        got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()),
                        "{class:?} n={n} seed={s} episode={e}"
                    );
                }
            }
        }
    }

    #[test]
    fn argmax_takes_the_first_maximum_and_skips_nan() {
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2]), 1);
        assert_eq!(argmax(&[f32::NAN, 0.3, f32::NAN, 0.2]), 1);
        assert_eq!(argmax(&[f32::NAN, f32::NAN]), 1);
        assert_eq!(argmax(&[]), 0);
        // Against the rule as first written (re-reading the best score each step), on scores
        // with ties, NaNs and infinities in many places.
        let rule = |s: &[f32]| {
            let mut best = 0;
            for (i, &q) in s.iter().enumerate() {
                if q > s[best] || s[best].is_nan() {
                    best = i;
                }
            }
            best
        };
        let mut rng = seed::rng(1, 2, 3);
        let pick = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 0.25, 0.5];
        for n in 1..40 {
            for _ in 0..50 {
                let s: Vec<f32> = (0..n).map(|_| pick[rng.random_range(0..pick.len())]).collect();
                assert_eq!(argmax(&s), rule(&s), "{s:?}");
            }
        }
    }
}
