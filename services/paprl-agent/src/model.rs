//! Small MLPs in candle: `in → hidden → hidden → out` with ReLU, trained with MSE by Adam, on
//! normalised inputs and outputs.
//!
//! Shapes: `forward` takes `[batch, in]` and returns `[batch, out]` (normalised units);
//! [`Mlp::predict`] takes raw rows and returns raw outputs. Variable names (`fc0.weight`
//! `[hidden, in]`, `fc0.bias` `[hidden]`, `fc1.*`, `fc2.*`, `norm.*`) are the file-format
//! contract of `paprl_core::model_file`: the tensor names in checkpoints and in the registry.
//!
//! One concept a file: the normaliser (`model/normalizer.rs`), the optimiser
//! (`model/adam.rs`), the inference copy (`model/fast.rs`); the MLP itself, its training step
//! and its file I/O here.
//!
//! Three details are ours rather than candle-nn's, each for a reason:
//! - weights are initialised from our seeded RNG, because candle's CPU RNG cannot be seeded;
//! - Adam is written out (`model/adam.rs`), because candle-nn's `AdamW` keeps its moments
//!   private and a checkpoint must carry them; its decoupled weight decay is the same update as
//!   candle-nn's: `θ ← θ·(1 − lr·λ) − lr·m̂/(√v̂ + ε)`;
//! - the training step's backward pass is written out (`Mlp::gradients`) around candle's
//!   own matmuls, because on minibatches of 64 autograd's bookkeeping is a sizeable share of
//!   a step; it computes autograd's bits, and a test holds it to them.
//!
//! Inference over thousands of candidates runs through [`FastMlp`], the same weights through
//! the dense kernels of `kernel.rs` (AVX-512 or AVX2 + FMA where the CPU has them,
//! matrixmultiply's sgemm otherwise) on cache-sized chunks with bias and ReLU fused —
//! idiomatic candle spends most of its time on element-wise temporaries there. Every kernel is
//! tested equal to candle's forward within 1e-5.

use candle_core::{Device, Tensor, Var};
use paprl_core::model_file;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::bias_op::{bias_act, bias_act_grad, bias_relu, row_sum};
use crate::error::AgentError;
use crate::kernel::Dense;

mod adam;
mod fast;
mod normalizer;

use adam::Adam;
pub use fast::{FAST_CHUNK_ROWS, FastMlp, Scratch};
pub use normalizer::Normalizer;
use normalizer::per_column;

pub type Result<T> = std::result::Result<T, candle_core::Error>;

/// A named tensor in plain form, for checkpoints and model files.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The architecture of an [`Mlp`]; travels with its weights.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Arch {
    pub input: usize,
    pub hidden: usize,
    pub output: usize,
}

impl Arch {
    fn dims(&self) -> [usize; 4] {
        [self.input, self.hidden, self.hidden, self.output]
    }
}

/// An MLP with its optimiser and normalisers.
pub struct Mlp {
    pub arch: Arch,
    /// `[w0, b0, w1, b1, w2, b2]`, the order of the `fc{i}.{weight,bias}` names.
    vars: Vec<Var>,
    adam: Adam,
    pub input_norm: Normalizer,
    pub output_norm: Normalizer,
    fast: FastMlp,
}

/// A tensor's values in row-major order. A contiguous CPU tensor's are one slice of its
/// storage, copied straight out: `flatten_all` would first build a reshaped tensor (a shape,
/// a layout and a reference count per call, a few percent of a training step's time).
fn tensor_to_vec(t: &Tensor) -> Result<Vec<f32>> {
    {
        let (storage, layout) = t.storage_and_layout();
        if let (candle_core::Storage::Cpu(cpu), Some((start, end))) = (&*storage, layout.contiguous_offsets()) {
            return Ok(cpu.as_slice::<f32>()?[start..end].to_vec());
        }
    }
    t.flatten_all()?.to_vec1::<f32>()
}

impl Mlp {
    /// Kaiming-uniform weights and small uniform biases, drawn from `rng`.
    pub fn new(arch: Arch, lr: f64, rng: &mut ChaCha8Rng) -> Result<Self> {
        let dims = arch.dims();
        let mut vars = Vec::with_capacity(6);
        for l in 0..3 {
            let (fan_in, fan_out) = (dims[l], dims[l + 1]);
            let bound = (6.0 / fan_in as f64).sqrt();
            let w: Vec<f32> = (0..fan_in * fan_out).map(|_| rng.random_range(-bound..bound) as f32).collect();
            let bb = 1.0 / (fan_in as f64).sqrt();
            let b: Vec<f32> = (0..fan_out).map(|_| rng.random_range(-bb..bb) as f32).collect();
            vars.push(Var::from_vec(w, (fan_out, fan_in), &Device::Cpu)?);
            vars.push(Var::from_vec(b, fan_out, &Device::Cpu)?);
        }
        let adam = Adam::new(&vars, lr);
        let mut m = Mlp {
            input_norm: Normalizer::identity(arch.input),
            output_norm: Normalizer::identity(arch.output),
            fast: FastMlp::default(),
            arch,
            vars,
            adam,
        };
        m.refresh_fast()?;
        Ok(m)
    }

    /// The same model trained with decoupled weight decay `weight_decay` (λ ≥ 0, `lr·λ < 1`,
    /// checked by `LearnConfig::validate`): every step also shrinks each weight and bias by
    /// the factor `1 − lr·λ`, pulling the fitted function toward a smoother one.
    pub fn with_weight_decay(mut self, weight_decay: f64) -> Mlp {
        self.adam.weight_decay = weight_decay;
        self
    }

    /// Candle forward pass on normalised rows `[batch, in]` → `[batch, out]`. Each layer's bias
    /// and ReLU is one op with its own backward pass (`bias_op`), the same bits as candle's
    /// `broadcast_add` and `relu` at a fraction of their cost in training.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for l in 0..3 {
            let z = h.matmul(&self.vars[2 * l].as_tensor().t()?)?;
            h = bias_relu(&z, self.vars[2 * l + 1].as_tensor(), l < 2)?;
        }
        Ok(h)
    }

    /// One Adam step on MSE between `forward(x)` and `y` (both normalised); returns the loss.
    /// The gradients come from [`gradients`](Self::gradients), candle's autograd written out.
    pub fn train_step(&mut self, x: &Tensor, y: &Tensor) -> Result<f32> {
        let (loss, grads) = self.gradients(x, y)?;
        self.adam.apply(&self.vars, &grads)?;
        self.refresh_fast()?;
        Ok(loss)
    }

    /// The MSE loss of `forward(x)` against `y` and its gradient for each variable, in the
    /// order of `vars`: the bits that `loss.backward()` computes through
    /// [`forward`](Self::forward), without building and walking its graph: a node, a hash-map
    /// entry and a zero tensor per op, and a product for the input's gradient that nothing
    /// reads, each small on a batch of 64 but together enough that whole runs took 0.85 of
    /// their time without them (docs/benchmarks.md). The products are candle's own `matmul` on
    /// the layouts autograd gives it (`g·W` for a layer's input, `hᵀ·g` for its weight), so
    /// they are summed in its order; everything between them is element-wise, spelled as
    /// candle's backward ops compute it: the loss `sum(d²)·(1/N)` gives each output
    /// `((d·c)·2 + 0) + 0` with `c = f32(1/N)`, where `+ 0` is autograd adding a gradient to a
    /// zero tensor (which makes −0 +0); each layer's bias and ReLU go backward as `bias_op`
    /// computes them. A test compares every weight and moment after many steps with candle's
    /// autograd bit for bit.
    fn gradients(&self, x: &Tensor, y: &Tensor) -> Result<(f32, Vec<Option<Vec<f32>>>)> {
        let dims = self.arch.dims();
        let rows = x.dim(0)?;
        let w: Vec<Tensor> = (0..3).map(|l| self.vars[2 * l].as_tensor().detach()).collect();
        let b: Vec<Vec<f32>> =
            (0..3).map(|l| tensor_to_vec(self.vars[2 * l + 1].as_tensor())).collect::<Result<_>>()?;
        // Forward, keeping each layer's input (as a tensor, for `hᵀ·g`) and pre-activation.
        let mut inputs = vec![x.detach()];
        let mut pre = Vec::with_capacity(3);
        for l in 0..3 {
            let z = tensor_to_vec(&inputs[l].matmul(&w[l].t()?)?)?;
            let h = bias_act(&z, &b[l], l < 2);
            pre.push(z);
            inputs.push(Tensor::from_vec(h, (rows, dims[l + 1]), &Device::Cpu)?);
        }
        let out = inputs.pop().ok_or_else(|| candle_core::Error::Msg("a forward pass without layers".into()))?;
        let loss = candle_nn::loss::mse(&out, y)?.to_scalar::<f32>()?;
        let c = 1f32 * (1.0 / out.elem_count() as f64) as f32 + 0.0;
        let mut g: Vec<f32> = tensor_to_vec(&out)?
            .iter()
            .zip(tensor_to_vec(y)?)
            .map(|(&o, t)| (((o - t) * c) * 2.0 + 0.0) + 0.0)
            .collect();
        let mut grads = vec![None; 6];
        for l in (0..3).rev() {
            let (n_in, n_out) = (dims[l], dims[l + 1]);
            let g_pre = bias_act_grad(&pre[l], &b[l], &g, l < 2);
            grads[2 * l + 1] = Some(row_sum(&g_pre, n_out).into_iter().map(|v| v + 0.0).collect());
            let g_pre =
                Tensor::from_vec(g_pre.into_iter().map(|v| v + 0.0).collect::<Vec<_>>(), (rows, n_out), &Device::Cpu)?;
            // `(W ᵀ)`'s gradient `hᵀ·g` is `[in, out]`; the weight's is its transpose.
            let g_wt = tensor_to_vec(&inputs[l].t()?.matmul(&g_pre)?)?;
            let mut g_w = vec![0f32; n_in * n_out];
            for (i, row) in g_wt.chunks_exact(n_out).enumerate() {
                for (o, &v) in row.iter().enumerate() {
                    g_w[o * n_in + i] = (v + 0.0) + 0.0;
                }
            }
            grads[2 * l] = Some(g_w);
            if l > 0 {
                g = tensor_to_vec(&g_pre.matmul(&w[l])?)?.into_iter().map(|v| v + 0.0).collect();
            }
        }
        Ok((loss, grads))
    }

    /// One step through candle's autograd with another forward pass or optimiser step: the
    /// tests compare [`train_step`](Self::train_step) with candle's compositions this way.
    #[cfg(test)]
    fn train_step_with(
        &mut self,
        x: &Tensor,
        y: &Tensor,
        forward: fn(&Self, &Tensor) -> Result<Tensor>,
        step: fn(&mut Adam, &[Var], &candle_core::backprop::GradStore) -> Result<()>,
    ) -> Result<f32> {
        let loss = candle_nn::loss::mse(&forward(self, x)?, y)?;
        let grads = loss.backward()?;
        step(&mut self.adam, &self.vars, &grads)?;
        self.refresh_fast()?;
        loss.to_scalar::<f32>()
    }

    /// Trains on raw rows: normalises inputs and targets with the current normalisers.
    pub fn train_raw(&mut self, x: &[f32], y: &[f32]) -> Result<f32> {
        let n = x.len() / self.arch.input;
        let mut xn = x.to_vec();
        self.input_norm.apply_rows(&mut xn);
        let mut yn = y.to_vec();
        self.output_norm.apply_rows(&mut yn);
        let xt = Tensor::from_vec(xn, (n, self.arch.input), &Device::Cpu)?;
        let yt = Tensor::from_vec(yn, (n, self.arch.output), &Device::Cpu)?;
        self.train_step(&xt, &yt)
    }

    /// Raw rows in, raw outputs out, through the fast path (normalisers applied in place).
    pub fn predict(&self, rows: &mut [f32], out: &mut Vec<f32>, scratch: &mut Scratch) {
        self.input_norm.apply_rows(rows);
        self.fast.forward(rows, out, scratch);
        self.output_norm.invert_rows(out);
    }

    /// [`predict`](Self::predict) for rows whose first `prefix.len()` inputs all equal `prefix`
    /// (raw); `rest` holds the other columns of every row (raw, normalised in place).
    pub fn predict_with_prefix(&self, prefix: &[f32], rest: &mut [f32], out: &mut Vec<f32>, scratch: &mut Scratch) {
        let p = prefix.len();
        let mut pre = prefix.to_vec();
        per_column(&mut pre, &self.input_norm.mean[..p], &self.input_norm.std[..p], |x, m, s| (x - m) / s);
        per_column(rest, &self.input_norm.mean[p..], &self.input_norm.std[p..], |x, m, s| (x - m) / s);
        self.fast.forward_with_prefix(&pre, rest, out, scratch);
        self.output_norm.invert_rows(out);
    }

    fn refresh_fast(&mut self) -> Result<()> {
        let d = self.arch.dims();
        let mut layers = Vec::with_capacity(3);
        for l in 0..3 {
            let w = tensor_to_vec(self.vars[2 * l].as_tensor())?;
            let b = tensor_to_vec(self.vars[2 * l + 1].as_tensor())?;
            layers.push(Dense::new(w, &b, d[l], d[l + 1]));
        }
        self.fast = FastMlp::new(layers);
        Ok(())
    }

    fn names(prefix: &str) -> Vec<String> {
        model_file::layer_names(prefix)
    }

    /// Weights (and, with `with_optimizer`, Adam's moments) as named tensors under `prefix`.
    pub fn export(&self, prefix: &str, with_optimizer: bool) -> Result<Vec<NamedTensor>> {
        let mut out = Vec::new();
        for (name, var) in Self::names(prefix).into_iter().zip(&self.vars) {
            out.push(NamedTensor {
                name,
                shape: var.as_tensor().dims().to_vec(),
                data: tensor_to_vec(var.as_tensor())?,
            });
        }
        let norm = |name: String, v: &[f32]| NamedTensor { name, shape: vec![v.len()], data: v.to_vec() };
        let [im, is, om, os] = model_file::norm_names(prefix);
        out.push(norm(im, &self.input_norm.mean));
        out.push(norm(is, &self.input_norm.std));
        out.push(norm(om, &self.output_norm.mean));
        out.push(norm(os, &self.output_norm.std));
        if with_optimizer {
            for (i, name) in Self::names(prefix).into_iter().enumerate() {
                let shape = self.vars[i].as_tensor().dims().to_vec();
                for (kind, t) in [("m", &self.adam.m[i]), ("v", &self.adam.v[i])] {
                    out.push(NamedTensor {
                        name: format!("{name}.adam_{kind}"),
                        shape: shape.clone(),
                        data: t.clone(),
                    });
                }
            }
            out.push(NamedTensor { name: format!("{prefix}adam.t"), shape: vec![1], data: vec![self.adam.t as f32] });
        }
        Ok(out)
    }

    /// Sets the first layer's weights on input columns `cols` to 0, so the model's output does
    /// not depend on those inputs whatever a caller feeds there; fed 0 there, those weights
    /// also get no gradient and stay 0 through training (the state-feature mask, `learner.rs`).
    pub fn zero_input_columns(&mut self, cols: &[usize]) -> Result<()> {
        if cols.is_empty() {
            return Ok(());
        }
        let (rows, input) = (self.arch.hidden, self.arch.input);
        let mut w = tensor_to_vec(self.vars[0].as_tensor())?;
        for r in 0..rows {
            for &c in cols.iter().filter(|&&c| c < input) {
                w[r * input + c] = 0.0;
            }
        }
        self.vars[0].set(&Tensor::from_vec(w, (rows, input), &Device::Cpu)?)?;
        self.refresh_fast()
    }

    /// Loads what [`export`](Self::export) wrote; every tensor must be present with its shape
    /// and finite, or nothing changes.
    pub fn import(
        &mut self,
        prefix: &str,
        tensors: &std::collections::HashMap<String, NamedTensor>,
        with_optimizer: bool,
    ) -> std::result::Result<(), AgentError> {
        let get = |name: &str, shape: &[usize]| -> std::result::Result<Vec<f32>, AgentError> {
            let t = tensors.get(name).ok_or_else(|| AgentError::Model(format!("missing tensor {name}")))?;
            if t.shape != shape || t.data.len() != shape.iter().product::<usize>() {
                return Err(AgentError::Model(format!("tensor {name} has shape {:?}; expected {shape:?}", t.shape)));
            }
            if let Some(x) = t.data.iter().find(|x| !x.is_finite()) {
                return Err(AgentError::Model(format!("tensor {name} holds a non-finite value ({x})")));
            }
            Ok(t.data.clone())
        };
        let names = Self::names(prefix);
        let shapes: Vec<Vec<usize>> = self.vars.iter().map(|v| v.as_tensor().dims().to_vec()).collect();
        let weights: Vec<Vec<f32>> =
            names.iter().zip(&shapes).map(|(n, s)| get(n, s)).collect::<std::result::Result<_, _>>()?;
        let (i, o) = (self.arch.input, self.arch.output);
        let [im, is, om, os] = model_file::norm_names(prefix);
        let norms = [get(&im, &[i])?, get(&is, &[i])?, get(&om, &[o])?, get(&os, &[o])?];
        // A zero or negative standard deviation would divide by zero or flip every feature.
        for (name, v) in [(&is, &norms[1]), (&os, &norms[3])] {
            if let Some(x) = v.iter().find(|&&x| x <= 0.0) {
                return Err(AgentError::Model(format!("tensor {name} holds a standard deviation of {x}; must be > 0")));
            }
        }
        let moments = if with_optimizer {
            let mut ms = Vec::new();
            for (n, s) in names.iter().zip(&shapes) {
                ms.push((get(&format!("{n}.adam_m"), s)?, get(&format!("{n}.adam_v"), s)?));
            }
            Some((ms, get(&format!("{prefix}adam.t"), &[1])?[0] as u64))
        } else {
            None
        };
        // Everything parsed and checked: now apply.
        let set = |var: &Var, data: Vec<f32>, shape: &[usize]| -> std::result::Result<(), AgentError> {
            Ok(var.set(&Tensor::from_vec(data, shape, &Device::Cpu)?)?)
        };
        for ((var, data), shape) in self.vars.iter().zip(weights).zip(&shapes) {
            set(var, data, shape)?;
        }
        let [im, is, om, os] = norms;
        self.input_norm = Normalizer { mean: im, std: is };
        self.output_norm = Normalizer { mean: om, std: os };
        if let Some((ms, t)) = moments {
            // `get` checked each moment's shape against its variable's.
            for (k, (m, v)) in ms.into_iter().enumerate() {
                (self.adam.m[k], self.adam.v[k]) = (m, v);
            }
            self.adam.t = t;
        }
        Ok(self.refresh_fast()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::Kernel;
    use rand::SeedableRng;

    fn mlp(seed: u64) -> Mlp {
        Mlp::new(Arch { input: 12, hidden: 64, output: 6 }, 1e-3, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap()
    }

    #[test]
    fn row_wise_normalisers_give_the_bits_of_one_row_at_a_time() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for dim in [1, 3, 6, 9, 12] {
            let rows: Vec<f32> = (0..50 * dim).map(|_| rng.random_range(-3.0..3.0)).collect();
            let norm = Normalizer::fit(&rows, dim);
            // Block edges (16 rows), a partial block, and two values of a partial row past the
            // last whole one (left alone, as a row-by-row loop leaves them).
            for n in [0, 1, 15, 16, 17, 33, 1000] {
                let mut x: Vec<f32> = (0..n * dim + 2).map(|_| rng.random_range(-1e3..1e3)).collect();
                x[0] = -0.0;
                let (mut want_a, mut want_i) = (x.clone(), x.clone());
                want_a.chunks_exact_mut(dim).for_each(|r| norm.apply(r));
                want_i.chunks_exact_mut(dim).for_each(|r| norm.invert(r));
                let (mut got_a, mut got_i) = (x.clone(), x);
                norm.apply_rows(&mut got_a);
                norm.invert_rows(&mut got_i);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got_a), bits(&want_a), "apply, dim {dim}, {n} rows");
                assert_eq!(bits(&got_i), bits(&want_i), "invert, dim {dim}, {n} rows");
            }
        }
    }

    #[test]
    fn tensor_values_come_out_row_major_from_any_layout() {
        let t = Tensor::from_vec((0..12).map(|i| i as f32).collect::<Vec<_>>(), (3, 4), &Device::Cpu).unwrap();
        let rows = |t: &Tensor| t.to_vec2::<f32>().unwrap().concat();
        // Contiguous, contiguous at an offset into its storage, and transposed (strided).
        for view in [t.clone(), t.narrow(0, 1, 2).unwrap(), t.t().unwrap()] {
            assert_eq!(tensor_to_vec(&view).unwrap(), rows(&view));
        }
        assert_eq!(tensor_to_vec(&t.narrow(0, 1, 2).unwrap()).unwrap(), (4..12).map(|i| i as f32).collect::<Vec<_>>());
    }

    #[test]
    fn normalisers_fitted_side_by_side_equal_one_fitted_on_the_joined_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // Magnitudes far apart, so that the sums round: summing a column in f32 instead of
        // f64 fails this test. (Summing the rows backwards does not: the f64 sums differ in
        // their last bits at most, and the statistics are rounded to f32.)
        let n = 1001;
        let wide = |rng: &mut ChaCha8Rng| rng.random_range(-1.0..1.0f32) * 10f32.powi(rng.random_range(-6..9));
        let a: Vec<f32> = (0..n * 6).map(|i| if i % 6 == 2 { 0.25 } else { wide(&mut rng) }).collect();
        let b: Vec<f32> = (0..n * 3).map(|_| wide(&mut rng)).collect();
        let joined: Vec<f32> =
            a.chunks_exact(6).zip(b.chunks_exact(3)).flat_map(|(x, y)| x.iter().chain(y)).copied().collect();
        let whole = Normalizer::fit(&joined, 9);
        let parts = Normalizer::fit(&a, 6).beside(&Normalizer::fit(&b, 3));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&parts.mean), bits(&whole.mean));
        assert_eq!(bits(&parts.std), bits(&whole.std));
        // Each width's unrolled loop gives the generic loop's bits.
        for (rows, dim) in [(&joined, 9), (&a, 6), (&b, 3), (&b, 1), (&a, 12)] {
            let (fixed, any) = (Normalizer::fit(rows, dim), Normalizer::fit_any(rows, dim));
            assert_eq!((bits(&fixed.mean), bits(&fixed.std)), (bits(&any.mean), bits(&any.std)), "width {dim}");
        }
        // The constant column keeps std 1, and the fit is not the identity.
        assert_eq!(parts.std[2], 1.0);
        assert!(parts.mean.iter().any(|&m| m != 0.0));
    }

    #[test]
    fn fast_path_equals_candle_forward() {
        let m = mlp(1);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let rows = 1500; // spans several chunks and a partial one
        let x: Vec<f32> = (0..rows * 12).map(|_| rng.random_range(-2.0..2.0)).collect();
        let xt = Tensor::from_vec(x.clone(), (rows, 12), &Device::Cpu).unwrap();
        let want = m.forward(&xt).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
            let mut got = Vec::new();
            m.fast.forward_with(kernel, &x, &mut got, &mut Scratch::default());
            assert_eq!(got.len(), want.len());
            let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{kernel:?}: max |fast − candle| = {worst}");
        }
    }

    /// Candle's own composition of a layer, which `forward` replaced with `bias_op`'s fused op.
    fn candle_forward(m: &Mlp, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for l in 0..3 {
            h = h.matmul(&m.vars[2 * l].as_tensor().t()?)?.broadcast_add(m.vars[2 * l + 1].as_tensor())?;
            if l < 2 {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// The Adam step as candle tensor arithmetic, the form `Adam::step` replaced.
    fn candle_adam_step(a: &mut Adam, vars: &[Var], grads: &candle_core::backprop::GradStore) -> Result<()> {
        a.t += 1;
        let bc1 = 1.0 - Adam::B1.powi(a.t as i32);
        let bc2 = 1.0 - Adam::B2.powi(a.t as i32);
        for (i, var) in vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let shape = var.as_tensor().shape();
            let m0 = Tensor::from_vec(a.m[i].clone(), shape, &Device::Cpu)?;
            let v0 = Tensor::from_vec(a.v[i].clone(), shape, &Device::Cpu)?;
            let m = ((&m0 * Adam::B1)? + (g * (1.0 - Adam::B1))?)?;
            let v = ((&v0 * Adam::B2)? + (g.sqr()? * (1.0 - Adam::B2))?)?;
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + Adam::EPS)?)?;
            let theta = if a.weight_decay > 0.0 {
                (var.as_tensor() * (1.0 - a.lr * a.weight_decay))?
            } else {
                var.as_tensor().clone()
            };
            var.set(&(theta - (update * a.lr)?)?)?;
            (a.m[i], a.v[i]) = (tensor_to_vec(&m)?, tensor_to_vec(&v)?);
        }
        Ok(())
    }

    #[test]
    fn training_through_the_fused_layers_and_adam_equals_candles_composition_bit_for_bit() {
        // The committed results depend on it: every weight and Adam moment after many steps,
        // at the default width and the paper's, with and without weight decay — the fused
        // layers and the one-pass Adam step against candle's ops for both.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for (hidden, decay) in [(32, 0.0), (64, 0.3)] {
            let arch = Arch { input: 12, hidden, output: 6 };
            let new =
                || Mlp::new(arch.clone(), 1e-3, &mut ChaCha8Rng::seed_from_u64(6)).unwrap().with_weight_decay(decay);
            let (mut written, mut autograd, mut plain) = (new(), new(), new());
            // Two masked input columns, as the state-feature mask feeds them: zero weights and
            // inputs of 0 and −0, so some gradients are sums of signed zeros.
            for m in [&mut written, &mut autograd, &mut plain] {
                m.zero_input_columns(&[3, 7]).unwrap();
            }
            for step in 0..60 {
                let mut x: Vec<f32> = (0..64 * 12).map(|_| rng.random_range(-2.0..2.0)).collect();
                for row in x.chunks_exact_mut(12) {
                    (row[3], row[7]) = (0.0, -0.0);
                }
                let y: Vec<f32> = (0..64 * 6).map(|_| rng.random_range(-1.0..1.0)).collect();
                let xt = Tensor::from_vec(x, (64, 12), &Device::Cpu).unwrap();
                let yt = Tensor::from_vec(y, (64, 6), &Device::Cpu).unwrap();
                let a = written.train_step(&xt, &yt).unwrap();
                let b = autograd.train_step_with(&xt, &yt, Mlp::forward, Adam::step).unwrap();
                let c = plain.train_step_with(&xt, &yt, candle_forward, candle_adam_step).unwrap();
                assert_eq!(a.to_bits(), c.to_bits(), "loss, width {hidden}, step {step}");
                assert_eq!(b.to_bits(), c.to_bits(), "loss through autograd, width {hidden}, step {step}");
            }
            let want = plain.export("", true).unwrap();
            assert_eq!(written.export("", true).unwrap(), want, "written-out backward pass, width {hidden}");
            assert_eq!(autograd.export("", true).unwrap(), want, "fused layers through autograd, width {hidden}");
            // And the test is not comparing a model with itself: training moved the weights.
            assert_ne!(written.export("", false).unwrap(), new().export("", false).unwrap());
        }
    }

    #[test]
    fn fixed_prefix_path_equals_the_full_rows() {
        let mut m = mlp(4);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let rows_raw: Vec<f32> = (0..40 * 12).map(|_| rng.random_range(-2.0..2.0)).collect();
        m.input_norm = Normalizer::fit(&rows_raw, 12);
        let prefix: Vec<f32> = (0..9).map(|i| i as f32 * 0.3 - 1.0).collect();
        let rest: Vec<f32> = (0..1100 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut full: Vec<f32> =
            rest.chunks_exact(3).flat_map(|a| prefix.iter().chain(a).copied().collect::<Vec<_>>()).collect();
        let (mut want, mut got) = (Vec::new(), Vec::new());
        m.predict(&mut full, &mut want, &mut Scratch::default());
        m.predict_with_prefix(&prefix, &mut rest.clone(), &mut got, &mut Scratch::default());
        let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "max difference {worst}");
    }

    #[test]
    fn weight_decay_shrinks_the_weights_and_zero_is_plain_adam() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x: Vec<f32> = (0..256 * 12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> =
            x.chunks_exact(12).flat_map(|r| (0..6).map(|j| r[j] - r[j + 6]).collect::<Vec<_>>()).collect();
        let (mut plain, mut zero, mut decayed) = (mlp(5), mlp(5).with_weight_decay(0.0), mlp(5).with_weight_decay(2.0));
        for _ in 0..100 {
            plain.train_raw(&x, &y).unwrap();
            zero.train_raw(&x, &y).unwrap();
            decayed.train_raw(&x, &y).unwrap();
        }
        assert_eq!(
            plain.export("", true).unwrap(),
            zero.export("", true).unwrap(),
            "λ = 0 must be plain Adam, bit for bit"
        );
        let norm = |m: &Mlp| -> f64 {
            m.vars
                .iter()
                .map(|v| tensor_to_vec(v.as_tensor()).unwrap().iter().map(|w| f64::from(*w).powi(2)).sum::<f64>())
                .sum()
        };
        let (p, d) = (norm(&plain), norm(&decayed));
        // 100 steps at lr 1e-3 and λ = 2 multiply the weights by (1 − 0.002)¹⁰⁰ ≈ 0.82 (their
        // squared norm by 0.67) on top of Adam's steps; without the decay nothing pulls them in.
        assert!(d < 0.95 * p, "squared norm {d} with decay, {p} without");
        let (mut out, mut rows) = (Vec::new(), x[..12].to_vec());
        decayed.predict(&mut rows, &mut out, &mut Scratch::default());
        assert!(out.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn training_reduces_the_loss_and_is_deterministic() {
        let target = |x: &[f32]| -> Vec<f32> { (0..6).map(|j| x[j] * 0.5 - x[j + 6]).collect() };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x: Vec<f32> = (0..256 * 12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> = x.chunks_exact(12).flat_map(target).collect();
        let (mut a, mut b) = (mlp(5), mlp(5));
        let first = a.train_raw(&x, &y).unwrap();
        b.train_raw(&x, &y).unwrap();
        let mut last = first;
        for _ in 0..200 {
            last = a.train_raw(&x, &y).unwrap();
            b.train_raw(&x, &y).unwrap();
        }
        assert!(last < first * 0.2, "loss {first} → {last}");
        assert_eq!(a.export("", true).unwrap(), b.export("", true).unwrap(), "same data, same seed, different weights");
    }

    #[test]
    fn export_import_round_trips_and_rejects_bad_tensors() {
        let mut a = mlp(7);
        a.input_norm = Normalizer::fit(&[1.0; 24], 12);
        let saved: std::collections::HashMap<_, _> =
            a.export("q.", true).unwrap().into_iter().map(|t| (t.name.clone(), t)).collect();
        let mut b = mlp(8);
        b.import("q.", &saved, true).unwrap();
        assert_eq!(a.export("", true).unwrap(), b.export("", true).unwrap());
        let before = b.export("", true).unwrap();
        let mut bad = saved.clone();
        bad.get_mut("q.fc1.weight").unwrap().shape = vec![3, 3];
        assert!(b.import("q.", &bad, true).unwrap_err().to_string().contains("q.fc1.weight"));
        let mut bad = saved.clone();
        bad.get_mut("q.fc2.bias").unwrap().data[0] = f32::NAN;
        assert!(b.import("q.", &bad, true).unwrap_err().to_string().contains("non-finite"));
        let mut bad = saved.clone();
        bad.get_mut("q.norm.input_std").unwrap().data[3] = 0.0;
        assert!(b.import("q.", &bad, true).unwrap_err().to_string().contains("standard deviation of 0"));
        let mut bad = saved;
        bad.remove("q.norm.input_std");
        assert!(b.import("q.", &bad, true).is_err());
        assert_eq!(b.export("", true).unwrap(), before, "a refused import changed the model");
    }
}
