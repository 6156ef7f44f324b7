//! A layer's bias and ReLU for training, as one candle custom op with its own backward pass.
//!
//! Written as candle writes it — `h.broadcast_add(b)?.relu()?` — a layer's backward pass sums
//! the bias gradient with candle's generic reduction, which pays an integer division per
//! element when it reduces over the batch (the first) dimension, and builds the ReLU mask as a
//! comparison, a cast and a product, each a new tensor — a sizeable share of a training step
//! (the profile is in docs/benchmarks.md, Training). [`bias_relu`] computes the same thing in
//! two passes over plain slices.
//!
//! It computes the same bits as candle's composition, not merely close ones, because the
//! committed results are reproduced bit for bit (docs/guide.md, Determinism): the forward pass is
//! `(h + b).max(0)` per element, as candle's `broadcast_add` and `relu` compute it; the gradient
//! of the pre-activation is `0 + g·m` with `m` 1 where `h + b ≥ 0` and 0 elsewhere, candle's
//! `zeros + grad * ge(x, 0)`; the bias gradient adds the rows in row order from 0, the order of
//! candle's reduction over the first dimension. A test compares both ways bit for bit, values
//! and gradients, on inputs with exact zeros, negative zeros and pre-activations of exactly 0.
//!
//! The arithmetic lives in three slice functions ([`bias_act`], [`bias_act_grad`], [`row_sum`]):
//! the op calls them, and so does training's written-out backward pass (`Mlp::gradients`),
//! which needs no candle graph; the op remains `Mlp::forward`, the autograd form the tests
//! hold that backward pass to.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Error, Layout, Result, Shape, Tensor};

/// `relu(h + b)` (or `h + b` without `relu`) for `h: [rows, n]`, `b: [n]`, with a backward pass.
pub fn bias_relu(h: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
    h.contiguous()?.apply_op2(&b.contiguous()?, BiasAct { relu })
}

/// The forward op: `h + b` per row, then ReLU if `relu`.
struct BiasAct {
    relu: bool,
}

/// The pre-activation's gradient, from `h`, `b` and the output's gradient `g`.
struct BiasActGrad {
    relu: bool,
}

/// The sum of a `[rows, n]` tensor's rows, `[n]`, added in row order from 0.
struct RowSum;

/// The contiguous f32 data of an argument, or an error naming the op.
fn f32s<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        return Err(Error::Msg(format!("{op}: expects f32 tensors")));
    };
    let (start, end) = l.contiguous_offsets().ok_or_else(|| Error::Msg(format!("{op}: expects contiguous tensors")))?;
    Ok(&v[start..end])
}

/// `(rows, n)` of a `[rows, n]` argument whose bias has `n` entries.
fn dims2(l: &Layout, b: &Layout, op: &str) -> Result<(usize, usize)> {
    match (l.dims(), b.dims()) {
        (&[rows, n], &[m]) if m == n => Ok((rows, n)),
        (h, b) => Err(Error::Msg(format!("{op}: expects [rows, n] and [n], got {h:?} and {b:?}"))),
    }
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, n) = dims2(l1, l2, self.name())?;
        let (h, b) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        Ok((CpuStorage::F32(bias_act(h, b, self.relu)), Shape::from((rows, n))))
    }

    fn bwd(&self, h: &Tensor, b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let pre_grad = h.apply_op3_no_bwd(b, &grad.contiguous()?, &BiasActGrad { relu: self.relu })?;
        let bias_grad = pre_grad.apply_op1_no_bwd(&RowSum)?;
        Ok((Some(pre_grad), Some(bias_grad)))
    }
}

impl CustomOp3 for BiasActGrad {
    fn name(&self) -> &'static str {
        "bias-act-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, n) = dims2(l1, l2, self.name())?;
        if l3.dims() != l1.dims() {
            return Err(Error::Msg(format!("{}: gradient {:?} for output {:?}", self.name(), l3.dims(), l1.dims())));
        }
        let (h, b, g) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?, f32s(s3, l3, self.name())?);
        Ok((CpuStorage::F32(bias_act_grad(h, b, g, self.relu)), Shape::from((rows, n))))
    }
}

impl CustomOp1 for RowSum {
    fn name(&self) -> &'static str {
        "row-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let &[_, n] = l.dims() else {
            return Err(Error::Msg(format!("{}: expects [rows, n], got {:?}", self.name(), l.dims())));
        };
        Ok((CpuStorage::F32(row_sum(f32s(s, l, self.name())?, n)), Shape::from(n)))
    }
}

/// The forward arithmetic on slices: `h` is `[rows, b.len()]` row-major.
pub(crate) fn bias_act(h: &[f32], b: &[f32], relu: bool) -> Vec<f32> {
    if b.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(h.len());
    for row in h.chunks_exact(b.len()) {
        if relu {
            // `max(0f32)`: candle's ReLU on f32, the same call.
            out.extend(row.iter().zip(b).map(|(&x, &c)| (x + c).max(0f32)));
        } else {
            out.extend(row.iter().zip(b).map(|(&x, &c)| x + c));
        }
    }
    out
}

/// The pre-activation's gradient on slices, from `h`, `b` and the output's gradient `g`
/// (`h` and `g` `[rows, b.len()]`).
pub(crate) fn bias_act_grad(h: &[f32], b: &[f32], g: &[f32], relu: bool) -> Vec<f32> {
    let n = b.len();
    if n == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(h.len());
    for (hr, gr) in h.chunks_exact(n).zip(g.chunks_exact(n)) {
        if relu {
            // Candle's ReLU gradient: the mask `x ≥ 0` as 1.0 or 0.0, multiplied in, and
            // the product added to a zero gradient.
            out.extend(hr.iter().zip(b).zip(gr).map(|((&x, &c), &g)| {
                let mask = if x + c >= 0.0 { 1f32 } else { 0f32 };
                0f32 + g * mask
            }));
        } else {
            out.extend(gr.iter().map(|&g| 0f32 + g));
        }
    }
    out
}

/// The sum of the rows of `x` (`[rows, n]`), added in row order from 0.
pub(crate) fn row_sum(x: &[f32], n: usize) -> Vec<f32> {
    let mut sum = vec![0f32; n];
    if n == 0 {
        return sum;
    }
    for row in x.chunks_exact(n) {
        sum.iter_mut().zip(row).for_each(|(s, &v)| *s += v);
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(f32::to_bits).collect()
    }

    /// Values, gradients of both inputs, both kinds of layer, against candle's composition.
    #[test]
    fn equals_candles_broadcast_add_and_relu_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (rows, n) in [(1, 1), (64, 32), (7, 6), (33, 1)] {
            let mut h: Vec<f32> = (0..rows * n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let mut b: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            // Exact zeros, a negative zero, and pre-activations of exactly 0 (the mask's edge).
            h[0] = -0.0;
            b[0] = 0.0;
            if rows * n > 3 {
                h[1] = 0.0;
                h[2] = -b[2 % n];
            }
            let upstream: Vec<f32> =
                (0..rows * n).map(|i| if i % 5 == 0 { -0.0 } else { rng.random_range(-1.0..1.0) }).collect();
            for relu in [false, true] {
                let run = |fused: bool| {
                    let hv = Var::from_vec(h.clone(), (rows, n), &Device::Cpu).unwrap();
                    let bv = Var::from_vec(b.clone(), n, &Device::Cpu).unwrap();
                    let y = if fused {
                        bias_relu(hv.as_tensor(), bv.as_tensor(), relu).unwrap()
                    } else {
                        let y = hv.as_tensor().broadcast_add(bv.as_tensor()).unwrap();
                        if relu { y.relu().unwrap() } else { y }
                    };
                    // A weighted sum, so that each output's gradient is its upstream weight.
                    let w = Tensor::from_vec(upstream.clone(), (rows, n), &Device::Cpu).unwrap();
                    let loss = (&y * &w).unwrap().sum_all().unwrap();
                    let grads = loss.backward().unwrap();
                    (bits(&y), bits(grads.get(&hv).unwrap()), bits(grads.get(&bv).unwrap()))
                };
                assert_eq!(run(true), run(false), "{rows} × {n}, relu {relu}");
            }
        }
    }

    #[test]
    fn wrong_shapes_are_errors_not_panics() {
        let h = Tensor::zeros((4, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
        let b = Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap();
        let e = bias_relu(&h, &b, true).unwrap_err().to_string();
        assert!(e.contains("expects [rows, n] and [n]"), "{e}");
        let d = Tensor::zeros(3, candle_core::DType::F64, &Device::Cpu).unwrap();
        assert!(bias_relu(&h, &d, false).is_err());
    }
}
