//! The inference copy of an MLP: the same weights run through the dense kernels of `kernel.rs`
//! on cache-sized chunks, with bias and ReLU fused (idiomatic candle spends most of its time on
//! element-wise temporaries there). Tested equal to candle's forward within 1e-5.

use crate::kernel::{Dense, Kernel};

/// Rows per layer call in the fast path: 1024 × 64 f32 activations (256 KiB) stay in L2, and
/// the portable kernel packs the weights 10 times per 10,000 candidates instead of 20
/// (measured fastest of 256, 512, 1024, 2048 and 10,000 with `paprl bench agent`, with the
/// portable kernel; the AVX-512 one packs nothing and was not re-measured).
pub const FAST_CHUNK_ROWS: usize = 1024;

/// Reusable activation buffers of the fast path.
#[derive(Default)]
pub struct Scratch {
    pub(crate) a: Vec<f32>,
    pub(crate) b: Vec<f32>,
}

/// The inference copy of an MLP's weights, one [`Dense`] per layer, run by the kernel this CPU
/// is fastest with.
#[derive(Default, Clone)]
pub struct FastMlp {
    pub(crate) layers: Vec<Dense>,
}

impl FastMlp {
    pub(crate) fn new(layers: Vec<Dense>) -> FastMlp {
        FastMlp { layers }
    }

    /// `x` is `[rows, in]` normalised; `out` becomes `[rows, out]` normalised.
    pub fn forward(&self, x: &[f32], out: &mut Vec<f32>, scratch: &mut Scratch) {
        Self::run(Kernel::detect(), &self.layers[0], &self.layers[1..], x, out, scratch);
    }

    /// [`forward`](Self::forward) with a chosen kernel (to compare the two).
    pub fn forward_with(&self, kernel: Kernel, x: &[f32], out: &mut Vec<f32>, scratch: &mut Scratch) {
        Self::run(kernel, &self.layers[0], &self.layers[1..], x, out, scratch);
    }

    /// The first layer with its first `p` inputs fixed to `prefix` (normalised): the bias
    /// absorbs `W[:, ..p] · prefix`, the weights keep the other columns. For scoring many
    /// candidate actions against one state this skips 9 of every 12 input columns.
    pub(crate) fn first_layer_with_prefix(&self, prefix: &[f32]) -> Dense {
        let first = &self.layers[0];
        let (w, k, n) = (first.weights(), first.k, first.n);
        let p = prefix.len();
        let mut w2 = Vec::with_capacity(n * (k - p));
        let mut b2 = first.bias().to_vec();
        for j in 0..n {
            let row = &w[j * k..(j + 1) * k];
            b2[j] += row[..p].iter().zip(prefix).map(|(a, x)| a * x).sum::<f32>();
            w2.extend_from_slice(&row[p..]);
        }
        Dense::new(w2, &b2, k - p, n)
    }

    /// Like [`forward`](Self::forward) with the first `prefix.len()` inputs of every row equal
    /// to `prefix`; `rest` holds the remaining columns, `[rows, in − p]`.
    pub fn forward_with_prefix(&self, prefix: &[f32], rest: &[f32], out: &mut Vec<f32>, scratch: &mut Scratch) {
        let first = self.first_layer_with_prefix(prefix);
        Self::run(Kernel::detect(), &first, &self.layers[1..], rest, out, scratch);
    }

    pub(crate) fn run(
        kernel: Kernel,
        first: &Dense,
        rest_layers: &[Dense],
        x: &[f32],
        out: &mut Vec<f32>,
        scratch: &mut Scratch,
    ) {
        let input = first.k;
        let output = rest_layers.last().unwrap_or(first).n;
        let rows = x.len() / input.max(1);
        out.clear();
        out.resize(rows * output, 0.0);
        // Hidden activations keep rows `n_pad` apart, whole registers each.
        let widest = std::iter::once(first).chain(rest_layers).map(|l| l.n_pad).max().unwrap_or(0);
        let mut cur = std::mem::take(&mut scratch.a);
        let mut next = std::mem::take(&mut scratch.b);
        cur.resize(FAST_CHUNK_ROWS * widest, 0.0);
        next.resize(FAST_CHUNK_ROWS * widest, 0.0);
        let depth = 1 + rest_layers.len();
        let mut start = 0;
        while start < rows {
            let r = FAST_CHUNK_ROWS.min(rows - start);
            let mut stride = input;
            for (li, layer) in std::iter::once(first).chain(rest_layers).enumerate() {
                let last = li + 1 == depth;
                let src: &[f32] = if li == 0 { &x[start * input..] } else { &cur };
                if last {
                    layer.forward(kernel, src, stride, &mut out[start * output..], output, r, false);
                } else {
                    layer.forward(kernel, src, stride, &mut next, layer.n_pad, r, true);
                    std::mem::swap(&mut cur, &mut next);
                    stride = layer.n_pad;
                }
            }
            start += r;
        }
        scratch.a = cur;
        scratch.b = next;
    }
}
