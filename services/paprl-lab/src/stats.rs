//! Statistics of learning curves across seeds, following Agarwal et al. (2021, "Deep RL at the
//! edge of the statistical precipice", the `rliable` recommendations): point estimates with 95 %
//! percentile-bootstrap intervals over seeds (runs), the interquartile mean as rliable computes
//! it, the probability of improvement of one method over another, the paired difference of two
//! methods on the same world seeds, and scores normalised between a random and an oracle
//! reference. The bootstrap draws from a seeded RNG, so the same inputs give the same intervals.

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

/// The interquartile mean as rliable computes it (`scipy.stats.trim_mean(x, 0.25)`): sorted,
/// `⌊n/4⌋` values cut from each end, the rest averaged. With fewer than four values nothing is
/// cut (the mean); with five or ten values the middle three or six.
pub fn iqm(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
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

/// The paired comparison of two methods run on the same world seeds: `x[i] − y[i]` per seed,
/// its mean with a percentile-bootstrap interval (the seeds resampled, each keeping its pair).
/// Sharing a seed shares the world's episodes, so the pair's difference removes what the
/// seed's episodes alone decide; resampling the two samples apart would count that twice.
pub fn paired_difference(x: &[f64], y: &[f64], rng_seed: u64) -> Estimate {
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    bootstrap(&d, mean, rng_seed)
}

/// [`probability_of_improvement`] with an interval: both samples resampled independently (the
/// bootstrap stratified by method).
pub fn probability_of_improvement_ci(x: &[f64], y: &[f64], rng_seed: u64) -> Estimate {
    two_sample_bootstrap(x, y, probability_of_improvement, rng_seed)
}

/// `mean(x) − mean(y)` for two samples that share nothing (other worlds, other seeds), with an
/// interval that resamples each sample on its own.
pub fn difference_of_means(x: &[f64], y: &[f64], rng_seed: u64) -> Estimate {
    two_sample_bootstrap(x, y, |a, b| mean(a) - mean(b), rng_seed)
}

/// `stat(x, y)` with a percentile-bootstrap interval, `x` and `y` resampled independently.
fn two_sample_bootstrap(x: &[f64], y: &[f64], stat: impl Fn(&[f64], &[f64]) -> f64, rng_seed: u64) -> Estimate {
    let value = stat(x, y);
    if x.len() < 2 || y.len() < 2 {
        return Estimate { value, lo: value, hi: value };
    }
    let mut rng = seed::rng(rng_seed, seed::stream::BOOTSTRAP, 1);
    let (mut sx, mut sy) = (vec![0.0; x.len()], vec![0.0; y.len()]);
    let mut stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            sx.iter_mut().for_each(|s| *s = x[rng.random_range(0..x.len())]);
            sy.iter_mut().for_each(|s| *s = y[rng.random_range(0..y.len())]);
            stat(&sx, &sy)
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

/// [`episodes_to_reach`] censored at the curve's length, and whether the target was reached:
/// a curve that never gets there counts all of its episodes.
pub fn episodes_to_reach_censored(x: &[f64], w: usize, target: f64) -> (f64, bool) {
    episodes_to_reach(x, w, target).map_or((x.len() as f64, false), |t| (t as f64, true))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_is_the_mean_of_the_middle_half() {
        // The values `scipy.stats.trim_mean(x, 0.25)` gives (rliable's IQM).
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0]), 2.5);
        // Eight values: the middle four.
        assert_eq!(iqm(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]), 3.5);
        // Five values: one cut from each end, the middle three.
        assert_eq!(iqm(&[0.0, 1.0, 2.0, 6.0, 1000.0]), 3.0);
        // Ten values: two cut from each end, the middle six.
        let ten: Vec<f64> = (0..10).map(|i| if i == 9 { 1e6 } else { (i * i) as f64 }).collect();
        assert_eq!(iqm(&ten), (4.0 + 9.0 + 16.0 + 25.0 + 36.0 + 49.0) / 6.0);
        // Three values or fewer: nothing cut.
        assert_eq!(iqm(&[7.0]), 7.0);
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), 4.0);
    }

    /// Two independent samples: the difference of their means with an interval about as wide
    /// as the textbook's `1.96 √(σx²/n + σy²/m)`, and one that excludes zero only when the
    /// samples differ.
    #[test]
    fn the_difference_of_two_means_resamples_each_sample() {
        let x: Vec<f64> = (0..100).map(|i| (i % 10) as f64).collect();
        let y: Vec<f64> = (0..100).map(|i| (i % 10) as f64 + 2.0).collect();
        let e = difference_of_means(&y, &x, 3);
        assert_eq!(e.value, 2.0);
        let half = 1.96 * (2.0 * 8.25f64 / 100.0).sqrt();
        assert!((e.hi - e.lo - 2.0 * half).abs() < 0.25, "{e:?} vs ±{half}");
        assert!(e.lo > 0.0);
        let same = difference_of_means(&x, &x, 3);
        assert!(same.lo < 0.0 && same.hi > 0.0, "{same:?}");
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
    fn the_paired_difference_sees_what_the_unpaired_comparison_cannot() {
        // Seeds that differ a lot from each other, one method a constant 0.01 ahead on each:
        // P(X > Y) between the samples is near a coin toss, the paired difference exact.
        let y: Vec<f64> = (0..10).map(|i| 0.1 * i as f64).collect();
        let x: Vec<f64> = y.iter().map(|v| v + 0.01).collect();
        assert!(probability_of_improvement(&x, &y) < 0.6);
        let d = paired_difference(&x, &y, 5);
        assert!((d.value - 0.01).abs() < 1e-12 && (d.lo - 0.01).abs() < 1e-12 && (d.hi - 0.01).abs() < 1e-12, "{d:?}");
        // Differences of both signs: an interval around their mean that holds zero.
        let d = paired_difference(&[1.0, 0.0, 1.0, 0.0], &[0.0, 1.0, 0.0, 1.0], 5);
        assert_eq!(d.value, 0.0);
        assert!(d.lo < 0.0 && d.hi > 0.0, "{d:?}");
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
