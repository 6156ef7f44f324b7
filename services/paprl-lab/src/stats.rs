//! Statistics of learning curves across seeds, following Agarwal et al. (2021, "Deep RL at the
//! edge of the statistical precipice", the `rliable` recommendations): point estimates with 95 %
//! bootstrap intervals over seeds (runs), the interquartile mean, the probability of improvement
//! of one method over another, and scores normalised between a random and an oracle reference.
//! The bootstrap draws from a seeded RNG, so the same inputs give the same intervals.

use paprl_core::seed;
use rand::Rng;

/// Bootstrap resamples behind every interval.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;
/// The interval's coverage.
pub const CONFIDENCE: f64 = 0.95;

/// A point estimate with its 95 % bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

/// The `p`-quantile of sorted values (nearest rank).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

/// The interquartile mean: the mean of the middle 50 % of the values, with the values at the
/// quartile boundaries weighted by the fraction of them inside (so it is defined for any n ≥ 1
/// and equals the median for n = 1 or 2 values alike).
pub fn iqm(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    let (lo, hi) = (0.25 * n, 0.75 * n);
    let mut sum = 0.0;
    for (i, &x) in v.iter().enumerate() {
        // The overlap of [i, i + 1) with [lo, hi).
        let w = ((i as f64 + 1.0).min(hi) - (i as f64).max(lo)).max(0.0);
        sum += w * x;
    }
    sum / (hi - lo)
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted values, linearly interpolated.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos - pos.floor());
    if i + 1 < sorted.len() { sorted[i] * (1.0 - f) + sorted[i + 1] * f } else { sorted[i] }
}

/// `stat` of `x` with a percentile-bootstrap interval: `x` resampled with replacement.
pub fn bootstrap(x: &[f64], stat: impl Fn(&[f64]) -> f64, rng_seed: u64) -> Estimate {
    let value = stat(x);
    if x.len() < 2 {
        return Estimate { value, lo: value, hi: value };
    }
    let mut rng = seed::rng(rng_seed, seed::stream::BOOTSTRAP, 0);
    let mut sample = vec![0.0; x.len()];
    let mut stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = x[rng.random_range(0..x.len())];
            }
            stat(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let a = (1.0 - CONFIDENCE) / 2.0;
    Estimate { value, lo: quantile(&stats, a), hi: quantile(&stats, 1.0 - a) }
}

/// P(X > Y) from samples: the chance a random run of X beats a random run of Y, ties counted
/// half (the Mann–Whitney statistic over n·m pairs).
pub fn probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    if x.is_empty() || y.is_empty() {
        return f64::NAN;
    }
    let mut wins = 0.0;
    for &a in x {
        for &b in y {
            wins += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (x.len() * y.len()) as f64
}

/// [`probability_of_improvement`] with an interval: both samples resampled independently (the
/// bootstrap stratified by method).
pub fn probability_of_improvement_ci(x: &[f64], y: &[f64], rng_seed: u64) -> Estimate {
    let value = probability_of_improvement(x, y);
    if x.len() < 2 || y.len() < 2 {
        return Estimate { value, lo: value, hi: value };
    }
    let mut rng = seed::rng(rng_seed, seed::stream::BOOTSTRAP, 1);
    let (mut sx, mut sy) = (vec![0.0; x.len()], vec![0.0; y.len()]);
    let mut stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            sx.iter_mut().for_each(|s| *s = x[rng.random_range(0..x.len())]);
            sy.iter_mut().for_each(|s| *s = y[rng.random_range(0..y.len())]);
            probability_of_improvement(&sx, &sy)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let a = (1.0 - CONFIDENCE) / 2.0;
    Estimate { value, lo: quantile(&stats, a), hi: quantile(&stats, 1.0 - a) }
}

/// `(score − random) / (oracle − random)`: 0 is the random policy, 1 the oracle.
pub fn normalised(score: f64, random: f64, oracle: f64) -> f64 {
    (score - random) / (oracle - random)
}

/// Mean of each window of `w` consecutive values ending at each index (shorter at the start).
pub fn moving_average(x: &[f64], w: usize) -> Vec<f64> {
    let w = w.max(1);
    let mut out = Vec::with_capacity(x.len());
    let mut sum = 0.0;
    for i in 0..x.len() {
        sum += x[i];
        if i >= w {
            sum -= x[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

/// The first episode (1-based count of episodes played) at which the `w`-episode moving average
/// reaches `target`, once a full window exists; `None` if it never does.
pub fn episodes_to_reach(x: &[f64], w: usize, target: f64) -> Option<usize> {
    let ma = moving_average(x, w);
    (w.max(1) - 1..x.len()).find(|&i| ma[i] >= target).map(|i| i + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_is_the_mean_of_the_middle_half() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0]), 2.5);
        // Eight values: the middle four.
        assert_eq!(iqm(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]), 3.5);
        // Five values: 2.5 of them in the middle — 0.75·x₁ + x₂ + 0.75·x₃ over 2.5.
        assert!((iqm(&[0.0, 1.0, 2.0, 3.0, 1000.0]) - 2.0).abs() < 1e-12);
        assert_eq!(iqm(&[7.0]), 7.0);
    }

    #[test]
    fn the_bootstrap_interval_has_the_textbook_width() {
        // 200 values of a known spread: the mean's 95 % interval is mean ± 1.96 σ/√n.
        let x: Vec<f64> = (0..200).map(|i| (i % 20) as f64).collect();
        let (m, sd) = (mean(&x), (x.iter().map(|v| (v - 9.5f64).powi(2)).sum::<f64>() / 200.0).sqrt());
        let e = bootstrap(&x, mean, 1);
        let half = 1.96 * sd / (200f64).sqrt();
        assert_eq!(e.value, m);
        assert!((e.lo - (m - half)).abs() < 0.12 && (e.hi - (m + half)).abs() < 0.12, "{e:?} vs ±{half}");
        // Identical values: no spread, a point interval.
        let c = bootstrap(&[0.4; 5], mean, 1);
        assert_eq!((c.lo, c.hi), (0.4, 0.4));
        assert_eq!(bootstrap(&x, mean, 1), e, "the same inputs give the same interval");
    }

    #[test]
    fn probability_of_improvement_counts_wins_and_half_ties() {
        assert_eq!(probability_of_improvement(&[3.0, 4.0], &[1.0, 2.0]), 1.0);
        assert_eq!(probability_of_improvement(&[1.0, 2.0], &[3.0, 4.0]), 0.0);
        assert_eq!(probability_of_improvement(&[1.0, 3.0], &[2.0, 2.0]), 0.5);
        assert_eq!(probability_of_improvement(&[2.0], &[2.0]), 0.5);
        let e = probability_of_improvement_ci(&[0.9, 0.8, 0.85], &[0.1, 0.2, 0.15], 3);
        assert_eq!((e.value, e.lo, e.hi), (1.0, 1.0, 1.0));
    }

    #[test]
    fn moving_average_and_time_to_target() {
        assert_eq!(moving_average(&[1.0, 3.0, 5.0, 7.0], 2), vec![1.0, 2.0, 4.0, 6.0]);
        let x = [0.0, 0.0, 1.0, 1.0, 1.0];
        assert_eq!(episodes_to_reach(&x, 2, 1.0), Some(4));
        assert_eq!(episodes_to_reach(&x, 2, 2.0), None);
        assert!((normalised(0.5, 0.2, 0.8) - 0.5).abs() < 1e-12);
    }
}
