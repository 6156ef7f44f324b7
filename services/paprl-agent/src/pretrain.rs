//! PaP-offline training: a class transition model `p(s, a) → s'` fitted to interactions from
//! the reward-free simulator (which lives in `paprl-env`), 90 % to train and the last 10 % held
//! out, scored as mean squared error in output-standard-deviation units (1.0 = predicting the
//! mean).

use paprl_core::{ModelKind, seed};
use rand::Rng;

use crate::error::AgentError;
use crate::model::{Arch, Mlp, Normalizer, Scratch};

/// Minibatch size of offline training.
pub const BATCH: usize = 256;
/// Adam learning rate of offline training.
pub const LR: f64 = 1e-3;

/// How the offline model did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainReport {
    pub train_interactions: usize,
    pub held_out_interactions: usize,
    pub train_mse: f64,
    pub held_out_mse: f64,
    /// The held-out error of each output, same units.
    pub held_out_per_output: Vec<f64>,
}

/// Mean squared error of `m` on raw rows `x` → `y`, per output, in `m`'s output-std units
/// (1.0 = as far off as predicting the training mean).
pub fn per_output_mse(m: &Mlp, x: &[f32], y: &[f32]) -> Vec<f64> {
    let dout = m.arch.output;
    let mut rows = x.to_vec();
    let mut out = Vec::new();
    m.predict(&mut rows, &mut out, &mut Scratch::default());
    let mut sum = vec![0.0; dout];
    for (p, t) in out.chunks_exact(dout).zip(y.chunks_exact(dout)) {
        for j in 0..dout {
            let d = f64::from((p[j] - t[j]) / m.output_norm.std[j]);
            sum[j] += d * d;
        }
    }
    let n = (out.len() / dout.max(1)).max(1) as f64;
    sum.into_iter().map(|s| s / n).collect()
}

/// [`per_output_mse`] averaged over the outputs.
pub fn normalised_mse(m: &Mlp, x: &[f32], y: &[f32]) -> f64 {
    let per = per_output_mse(m, x, y);
    per.iter().sum::<f64>() / per.len().max(1) as f64
}

/// Trains a transition model of width `hidden` for `epochs` passes over `x` (`[n, 12]`, pre-state
/// ⊕ action) → `y` (`[n, 6]`, post-state); `on_epoch` is called after each pass.
pub fn train_transition(
    x: &[f32],
    y: &[f32],
    hidden: usize,
    epochs: usize,
    seed_value: u64,
    on_epoch: impl FnMut(),
) -> Result<(Mlp, TrainReport), AgentError> {
    let kind = ModelKind::Transition;
    let arch = Arch { input: kind.input_dim(), hidden, output: kind.output_dim() };
    train_offline(x, y, arch, epochs, seed_value, on_epoch)
}

/// Fits an MLP of `arch` to raw rows `x` → `y` offline: the first 90 % train (normalisers fitted
/// on them), the last 10 % are held out; minibatches of [`BATCH`], Adam at [`LR`].
pub fn train_offline(
    x: &[f32],
    y: &[f32],
    arch: Arch,
    epochs: usize,
    seed_value: u64,
    mut on_epoch: impl FnMut(),
) -> Result<(Mlp, TrainReport), AgentError> {
    let (din, dout) = (arch.input, arch.output);
    let n = y.len() / dout;
    if n < 10 || x.len() != n * din {
        return Err(AgentError::Config(format!(
            "offline training needs at least 10 interactions of {din} inputs and {dout} outputs; got {n}"
        )));
    }
    let n_train = n * 9 / 10;
    let (x_train, x_test) = x.split_at(n_train * din);
    let (y_train, y_test) = y.split_at(n_train * dout);
    let mut rng = seed::rng(seed_value, seed::stream::PRETRAIN_TRAIN, 0);
    let mut model = Mlp::new(arch, LR, &mut rng)?;
    model.input_norm = Normalizer::fit(x_train, din);
    model.output_norm = Normalizer::fit(y_train, dout);
    for _ in 0..epochs {
        for _ in 0..n_train.div_ceil(BATCH) {
            let idx: Vec<usize> = (0..BATCH).map(|_| rng.random_range(0..n_train)).collect();
            let bx: Vec<f32> = idx.iter().flat_map(|&i| x_train[i * din..(i + 1) * din].iter().copied()).collect();
            let by: Vec<f32> = idx.iter().flat_map(|&i| y_train[i * dout..(i + 1) * dout].iter().copied()).collect();
            model.train_raw(&bx, &by)?;
        }
        on_epoch();
    }
    let report = TrainReport {
        train_interactions: n_train,
        held_out_interactions: n - n_train,
        train_mse: normalised_mse(&model, x_train, y_train),
        held_out_mse: normalised_mse(&model, x_test, y_test),
        held_out_per_output: per_output_mse(&model, x_test, y_test),
    };
    Ok((model, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_learnable_map_is_learned_and_scored_on_held_out_rows() {
        let mut rng = seed::rng(1, 0, 0);
        let x: Vec<f32> = (0..600 * 12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> = x.chunks_exact(12).flat_map(|r| (0..6).map(|j| r[j] - 0.5 * r[j + 6])).collect();
        let mut epochs = 0;
        let (_, r) = train_transition(&x, &y, 32, 300, 0, || epochs += 1).unwrap();
        assert_eq!((epochs, r.train_interactions, r.held_out_interactions), (300, 540, 60));
        assert!(r.held_out_mse < 0.2, "held-out MSE {} on a linear map", r.held_out_mse);
        assert!(train_transition(&x[..12], &y[..6], 8, 1, 0, || {}).is_err());
    }
}
