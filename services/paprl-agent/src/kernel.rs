//! The dense layer of the inference fast path, `dst = src · wᵀ + b` with ReLU, in three kernels:
//! an AVX-512 one and an AVX2 + FMA one written for the shapes a decision has (thousands of
//! rows, a layer of at most a few dozen outputs whose transposed weights, 16 KiB at 64 × 64,
//! stay in L1), and matrixmultiply's sgemm everywhere else.
//!
//! Why kernels of our own: at these shapes (k ≤ 64) matrixmultiply's packing and separate bias
//! pass leave much of a core's arithmetic unused (62 GFLOP/s and Decide 3.1 ms at 10,000
//! candidates on a Sapphire Rapids Xeon; 44 GFLOP/s and 4.2 ms on a Zen 3 EPYC). The AVX-512
//! kernel keeps 6 rows × 64 outputs in 24 registers, the AVX2 one 6 rows × 16 outputs in 12;
//! both broadcast one input at a time, fuse bias and ReLU into the store, and pack nothing. For
//! a narrow layer (a decision's output layers have 6 outputs and 1) they put rows along the
//! register instead — 16 rows for up to 16 outputs (AVX-512), 8 for up to 4 (AVX2) —
//! transposing the rows' inputs in registers, so that no lane idles.
//!
//! Benchmarks compare a layer's rate with a register-only FMA loop run beside it
//! ([`fma_peak`]).
//!
//! Which kernel runs is decided once per process from the CPU ([`Kernel::detect`]). Every
//! output is the bias followed by one fused multiply-add per input, in input order, in both
//! hand-written kernels, so they give the same bits as each other — an AVX2 machine reproduces
//! an AVX-512 machine's decisions — and a row's bits do not depend on the block it falls in
//! (a decision does not depend on how many candidates were scored with it; in-process and
//! served agents agree). matrixmultiply sums in another order and differs in the last bits.

use std::sync::OnceLock;

/// The implementation behind [`Dense::forward`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// matrixmultiply's sgemm, then bias and ReLU in a second pass: any x86-64 or other CPU.
    Portable,
    /// The hand-written AVX2 + FMA kernel (x86-64 with `avx2` and `fma`).
    Avx2,
    /// The hand-written AVX-512F kernel (x86-64 with `avx512f` only).
    Avx512,
}

impl Kernel {
    /// Every kernel, the slowest first.
    pub const ALL: [Kernel; 3] = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512];

    /// The fastest kernel this CPU runs, unless `PAPRL_KERNEL` names another one it runs
    /// (`portable`, `avx2`, `avx512`: to compare results or speed across kernels on one machine).
    pub fn detect() -> Kernel {
        static CHOSEN: OnceLock<Kernel> = OnceLock::new();
        *CHOSEN.get_or_init(|| {
            let best = Kernel::ALL.into_iter().rev().find(|k| k.available()).unwrap_or(Kernel::Portable);
            match std::env::var("PAPRL_KERNEL") {
                Ok(v) => match Kernel::ALL.into_iter().find(|k| k.flag().eq_ignore_ascii_case(v.trim())) {
                    Some(k) if k.available() => k,
                    _ => {
                        tracing::warn!(
                            requested = %v,
                            using = best.flag(),
                            "PAPRL_KERNEL is not one of portable, avx2, avx512 that this CPU runs"
                        );
                        best
                    }
                },
                Err(_) => best,
            }
        })
    }

    /// Whether this CPU can run `self`.
    pub fn available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2 | Kernel::Avx512 => false,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "matrixmultiply sgemm",
            Kernel::Avx2 => "avx2+fma",
            Kernel::Avx512 => "avx512",
        }
    }

    /// The value of `PAPRL_KERNEL` that selects `self`.
    pub fn flag(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }
}

/// The arithmetic peak this core reaches right now with `kernel`'s instructions: `iters` rounds of
/// independent fused multiply-adds on registers only (24 chains with AVX-512, 12 with AVX2, no
/// loads or stores), in GFLOP/s. For benchmarks: a layer's GFLOP/s next to this, measured between its repetitions,
/// says how much of the core the kernel uses under the same clock and the same neighbours (on a
/// shared VM both change from one second to the next). `None` for the portable kernel, or a
/// kernel this CPU does not run.
pub fn fma_peak(kernel: Kernel, iters: usize) -> Option<f64> {
    if !kernel.available() {
        return None;
    }
    let t0 = std::time::Instant::now();
    // Multiply-adds per round: chains × lanes.
    let per_round = match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU runs the kernel (checked above).
        Kernel::Avx512 => {
            std::hint::black_box(unsafe { avx512::fma_loop(iters) });
            avx512::PEAK_CHAINS * LANES
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Kernel::Avx2 => {
            std::hint::black_box(unsafe { avx2::fma_loop(iters) });
            avx2::PEAK_CHAINS * LANES / 2
        }
        _ => return None,
    };
    let secs = t0.elapsed().as_secs_f64();
    Some((2 * iters * per_round) as f64 / 1e9 / secs.max(1e-9))
}

/// Outputs per AVX-512 register, and the unit `n_pad` rounds to (two AVX2 registers).
const LANES: usize = 16;

/// One layer's weights in both kernels' layouts.
#[derive(Clone, Debug, Default)]
pub struct Dense {
    /// `[n, k]` row-major, as candle stores it (the portable kernel reads it transposed).
    w: Vec<f32>,
    /// `[k, n_pad]`: column `j` of row `i` is `w[j, i]`, zero past `n`.
    wt: Vec<f32>,
    /// `[n_pad]`, zero past `n`.
    b: Vec<f32>,
    pub k: usize,
    pub n: usize,
    /// `n` rounded up to whole registers: the row stride of this layer's activations.
    pub n_pad: usize,
}

impl Dense {
    /// From candle's layout: `w` `[n, k]` row-major, `b` `[n]`.
    pub fn new(w: Vec<f32>, b: &[f32], k: usize, n: usize) -> Dense {
        assert!(w.len() == n * k && b.len() == n, "layer shape: w {} for [{n}, {k}], b {}", w.len(), b.len());
        let n_pad = n.div_ceil(LANES) * LANES;
        let mut wt = vec![0.0; k * n_pad];
        for j in 0..n {
            for i in 0..k {
                wt[i * n_pad + j] = w[j * k + i];
            }
        }
        let mut bp = vec![0.0; n_pad];
        bp[..n].copy_from_slice(b);
        Dense { w, wt, b: bp, k, n, n_pad }
    }

    pub fn weights(&self) -> &[f32] {
        &self.w
    }

    pub fn bias(&self) -> &[f32] {
        &self.b[..self.n]
    }

    /// `dst[r, ..n] = relu?(src[r, ..k] · wᵀ + b)` for `rows` rows; rows of `src` are
    /// `src_stride` apart and rows of `dst` `dst_stride` apart (`dst` columns `n..dst_stride`
    /// are left alone).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        kernel: Kernel,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) {
        if rows == 0 {
            return;
        }
        assert!(
            src_stride >= self.k && dst_stride >= self.n,
            "strides {src_stride}/{dst_stride} for [{}, {}]",
            self.n,
            self.k
        );
        assert!(src.len() >= (rows - 1) * src_stride + self.k, "src holds {} floats for {rows} rows", src.len());
        assert!(dst.len() >= (rows - 1) * dst_stride + self.n, "dst holds {} floats for {rows} rows", dst.len());
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 if Kernel::Avx512.available() => {
                // SAFETY: the CPU has avx512f (checked just above); the asserts bound every
                // element the kernel reads or writes.
                unsafe { avx512::dense(self, src, src_stride, dst, dst_stride, rows, relu) }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 if Kernel::Avx2.available() => {
                // SAFETY: the CPU has avx2 and fma (checked just above); the asserts bound every
                // element the kernel reads or writes.
                unsafe { avx2::dense(self, src, src_stride, dst, dst_stride, rows, relu) }
            }
            _ => self.forward_portable(src, src_stride, dst, dst_stride, rows, relu),
        }
    }

    fn forward_portable(
        &self,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) {
        let (k, n) = (self.k, self.n);
        // SAFETY: `forward`'s asserts bound every element these strides reach.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                k,
                n,
                1.0,
                src.as_ptr(),
                src_stride as isize,
                1,
                self.w.as_ptr(),
                1,
                k as isize,
                0.0,
                dst.as_mut_ptr(),
                dst_stride as isize,
                1,
            );
        }
        for r in 0..rows {
            let row = &mut dst[r * dst_stride..r * dst_stride + n];
            for (y, bias) in row.iter_mut().zip(&self.b) {
                *y += bias;
                if relu && *y < 0.0 {
                    *y = 0.0;
                }
            }
        }
    }
}

/// The row loop both hand-written kernels share, for output columns `col .. col + V` registers:
/// rows `0..rows` of `src` and `dst` in blocks of six, then one shorter block of the rest,
/// calling `$micro::<V, R>` with `R` a constant so that its accumulators stay in registers, and
/// each row's sums run in the same order whichever block it falls in. A macro, not a function,
/// so that the loop is compiled inside each kernel's `#[target_feature]` function (whose caller
/// checked the CPU) and the micro-kernel inlines.
#[cfg(target_arch = "x86_64")]
macro_rules! row_blocks {
    ($micro:ident::<$v:tt>($layer:expr, $src:expr, $src_stride:expr, $dst:expr, $dst_stride:expr, $rows:expr, $relu:expr, $col:expr)) => {{
        let (x, out, rows) = ($src.as_ptr(), $dst.as_mut_ptr(), $rows);
        let (ss, ds) = ($src_stride, $dst_stride);
        let mut r0 = 0;
        // SAFETY (every call): the CPU runs the kernel (checked by `Dense::forward`, which also
        // asserted that rows `r0..r0 + R` of `src`, k floats each, and of `dst`, n floats each,
        // exist).
        unsafe {
            while r0 + 6 <= rows {
                $micro::<$v, 6>($layer, x.add(r0 * ss), ss, out.add(r0 * ds), ds, $relu, $col);
                r0 += 6;
            }
            let (xs, os) = (x.add(r0 * ss), out.add(r0 * ds));
            match rows - r0 {
                1 => $micro::<$v, 1>($layer, xs, ss, os, ds, $relu, $col),
                2 => $micro::<$v, 2>($layer, xs, ss, os, ds, $relu, $col),
                3 => $micro::<$v, 3>($layer, xs, ss, os, ds, $relu, $col),
                4 => $micro::<$v, 4>($layer, xs, ss, os, ds, $relu, $col),
                5 => $micro::<$v, 5>($layer, xs, ss, os, ds, $relu, $col),
                _ => {}
            }
        }
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Dense, LANES};

    // Blocks of 6 rows (`row_blocks!`): 6 rows × 4 registers of outputs = 24 accumulators, plus
    // 4 weight registers and a broadcast, of the 32 AVX-512 has.

    /// Independent chains in [`fma_loop`]: as many as the layer kernel's accumulators.
    pub(super) const PEAK_CHAINS: usize = 24;

    /// [`super::fma_peak`]'s loop.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fma_loop(iters: usize) -> f32 {
        let mut acc = [_mm512_setzero_ps(); PEAK_CHAINS];
        let (x, w) = (_mm512_set1_ps(1e-3), _mm512_set1_ps(0.999));
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(x, w, *a);
            }
        }
        // One sum of all the chains, reduced once: reducing each chain as it went kept the
        // compiler from holding the chains in registers (it moved them through the stack).
        _mm512_reduce_add_ps(acc.iter().fold(_mm512_setzero_ps(), |s, a| _mm512_add_ps(s, *a)))
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn dense(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) {
        if layer.n_pad == LANES {
            // SAFETY: as for this function.
            let done = unsafe { narrow(layer, src, src_stride, dst, dst_stride, rows, relu) };
            if done < rows {
                // `done ≤ rows − 1`, so both offsets are inside the rows `forward` checked.
                let (src, dst) = (&src[done * src_stride..], &mut dst[done * dst_stride..]);
                row_blocks!(micro::<1>(layer, src, src_stride, dst, dst_stride, rows - done, relu, 0));
            }
            return;
        }
        let mut col = 0;
        // Four registers (64 outputs) at a time, then whatever is left of n_pad.
        while col < layer.n_pad {
            let left = (layer.n_pad - col) / LANES;
            match left {
                1 => row_blocks!(micro::<1>(layer, src, src_stride, dst, dst_stride, rows, relu, col)),
                2 => row_blocks!(micro::<2>(layer, src, src_stride, dst, dst_stride, rows, relu, col)),
                3 => row_blocks!(micro::<3>(layer, src, src_stride, dst, dst_stride, rows, relu, col)),
                _ => row_blocks!(micro::<4>(layer, src, src_stride, dst, dst_stride, rows, relu, col)),
            }
            col += left.min(4) * LANES;
        }
    }

    /// A layer of at most 16 outputs (a decision's output layers have 6 and 1) with the rows
    /// along the register instead of the outputs, which would leave 10 or 15 of 16 lanes idle:
    /// each block of 16 rows' inputs is transposed in registers, then one accumulator holds one
    /// output of 16 rows. Every output is still the bias and then one fused multiply-add per
    /// input in input order — the same bits as [`micro`]. Returns how many rows it did (whole
    /// blocks); the caller does the rest with [`micro`].
    #[target_feature(enable = "avx512f")]
    unsafe fn narrow(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) -> usize {
        // `N` outputs in `B` blocks of 16 rows: 2 blocks up to 8 outputs, so that at least two
        // multiply-add chains interleave (the output layer of 1 is otherwise one long chain).
        macro_rules! by_outputs {
            ($($n:literal => $b:literal),*) => {
                match layer.n {
                    // SAFETY: as for this function.
                    $($n => unsafe { narrow_blocks::<$n, $b>(layer, src, src_stride, dst, dst_stride, rows, relu) },)*
                    _ => 0,
                }
            };
        }
        by_outputs!(1 => 2, 2 => 2, 3 => 2, 4 => 2, 5 => 2, 6 => 2, 7 => 2, 8 => 2,
            9 => 1, 10 => 1, 11 => 1, 12 => 1, 13 => 1, 14 => 1, 15 => 1, 16 => 1)
    }

    #[inline(always)]
    unsafe fn narrow_blocks<const N: usize, const B: usize>(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) -> usize {
        let k = layer.k;
        let block = B * LANES;
        let (x, out) = (src.as_ptr(), dst.as_mut_ptr());
        let mut r0 = 0;
        // SAFETY: rows `r0 .. r0 + block ≤ rows` of `src` (k floats each) and `dst` (n floats
        // each) exist (`Dense::forward` asserted it); `wt` is `[k, 16]` (n_pad = 16), `b` `[16]`.
        unsafe {
            let wt = layer.wt.as_ptr();
            let mut bias = [_mm512_setzero_ps(); N];
            for (j, a) in bias.iter_mut().enumerate() {
                *a = _mm512_set1_ps(layer.b[j]);
            }
            while r0 + block <= rows {
                // Two named sets of accumulators, not an array indexed by block: indexed at run
                // time, the compiler kept them on the stack.
                let (mut acc0, mut acc1) = (bias, bias);
                let mut c = 0;
                while c < k {
                    let m = (k - c).min(LANES);
                    tile_fma(x.add(r0 * src_stride + c), src_stride, m, wt.add(c * LANES), &mut acc0);
                    if B == 2 {
                        tile_fma(x.add((r0 + LANES) * src_stride + c), src_stride, m, wt.add(c * LANES), &mut acc1);
                    }
                    c += LANES;
                }
                store_columns(&acc0, out.add(r0 * dst_stride), dst_stride, relu);
                if B == 2 {
                    store_columns(&acc1, out.add((r0 + LANES) * dst_stride), dst_stride, relu);
                }
                r0 += block;
            }
        }
        r0
    }

    /// One 16-input tile of 16 rows into `acc` (output `o` of the 16 rows in `acc[o]`): the tile
    /// is transposed into registers, then input `j` of every row meets weight `wt[j, o]` — one
    /// fused multiply-add per input, in input order, as in `micro`.
    #[inline(always)]
    unsafe fn tile_fma<const N: usize>(x: *const f32, stride: usize, m: usize, wt: *const f32, acc: &mut [__m512; N]) {
        // SAFETY: as `tile_transposed`; `wt` holds `m` rows of 16 weights.
        unsafe {
            let cols = tile_transposed(x, stride, m);
            // Spelled out so that `cols` is indexed by constants and stays in registers.
            macro_rules! input {
                ($($j:literal)*) => {$(
                    if $j < m {
                        for (o, a) in acc.iter_mut().enumerate() {
                            // x · w, as `micro` multiplies it (the same product either way round).
                            *a = _mm512_fmadd_ps(cols[$j], _mm512_set1_ps(*wt.add($j * LANES + o)), *a);
                        }
                    }
                )*};
            }
            input!(0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15);
        }
    }

    /// `acc[o]` (output `o` of 16 rows) into rows `stride` apart, ReLU first if asked.
    #[inline(always)]
    unsafe fn store_columns<const N: usize>(acc: &[__m512; N], out: *mut f32, stride: usize, relu: bool) {
        // SAFETY: the caller passes 16 rows of at least N floats.
        unsafe {
            let zero = _mm512_setzero_ps();
            let mut lanes = [[0.0f32; LANES]; N];
            for (a, l) in acc.iter().zip(lanes.iter_mut()) {
                let y = if relu { _mm512_max_ps(*a, zero) } else { *a };
                _mm512_storeu_ps(l.as_mut_ptr(), y);
            }
            for r in 0..LANES {
                for (j, l) in lanes.iter().enumerate() {
                    *out.add(r * stride + j) = l[r];
                }
            }
        }
    }

    /// Columns `0..m` (m ≤ 16) of 16 rows `stride` apart, transposed: `out[j]` is column `j`
    /// (lanes past `m` of a short tile are zero and unused).
    #[inline(always)]
    unsafe fn tile_transposed(x: *const f32, stride: usize, m: usize) -> [__m512; LANES] {
        // SAFETY: the caller passes 16 rows of at least m floats; masked lanes are neither read
        // nor faulted on.
        unsafe {
            let mut r = [_mm512_setzero_ps(); LANES];
            if m == LANES {
                for (i, v) in r.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(x.add(i * stride));
                }
            } else {
                let mask: __mmask16 = ((1u32 << m) - 1) as u16;
                for (i, v) in r.iter_mut().enumerate() {
                    *v = _mm512_maskz_loadu_ps(mask, x.add(i * stride));
                }
            }
            transpose16(&r)
        }
    }

    /// `out[j][i] = r[i][j]` for a 16 × 16 tile: unpack pairs of rows, then regroup 4-float
    /// quarters (64 shuffles, no memory and no gather instruction).
    #[inline(always)]
    unsafe fn transpose16(r: &[__m512; LANES]) -> [__m512; LANES] {
        // SAFETY: the caller runs with avx512f (every caller is inside `dense`).
        unsafe {
            let zero = _mm512_setzero_ps();
            // t[2p], t[2p+1]: rows 2p and 2p+1 interleaved (their columns 4q, 4q+1 / 4q+2, 4q+3 in quarter q).
            let mut t = [zero; LANES];
            for p in 0..8 {
                t[2 * p] = _mm512_unpacklo_ps(r[2 * p], r[2 * p + 1]);
                t[2 * p + 1] = _mm512_unpackhi_ps(r[2 * p], r[2 * p + 1]);
            }
            // u[4g + c], quarter q: column 4q + c of rows 4g .. 4g + 3.
            let mut u = [zero; LANES];
            for g in 0..4 {
                let b = 4 * g;
                u[b] = _mm512_shuffle_ps::<0x44>(t[b], t[b + 2]);
                u[b + 1] = _mm512_shuffle_ps::<0xEE>(t[b], t[b + 2]);
                u[b + 2] = _mm512_shuffle_ps::<0x44>(t[b + 1], t[b + 3]);
                u[b + 3] = _mm512_shuffle_ps::<0xEE>(t[b + 1], t[b + 3]);
            }
            // Quarters of columns c, 4 + c, 8 + c, 12 + c from the four row groups.
            let mut out = [zero; LANES];
            for c in 0..4 {
                let v = _mm512_shuffle_f32x4::<0x88>(u[c], u[4 + c]);
                let v2 = _mm512_shuffle_f32x4::<0xDD>(u[c], u[4 + c]);
                let w = _mm512_shuffle_f32x4::<0x88>(u[8 + c], u[12 + c]);
                let w2 = _mm512_shuffle_f32x4::<0xDD>(u[8 + c], u[12 + c]);
                out[c] = _mm512_shuffle_f32x4::<0x88>(v, w);
                out[8 + c] = _mm512_shuffle_f32x4::<0xDD>(v, w);
                out[4 + c] = _mm512_shuffle_f32x4::<0x88>(v2, w2);
                out[12 + c] = _mm512_shuffle_f32x4::<0xDD>(v2, w2);
            }
            out
        }
    }

    /// `R` rows × `V` registers of outputs. Both are constants, so the loops unroll and the
    /// accumulators live in registers.
    #[inline(always)]
    unsafe fn micro<const V: usize, const R: usize>(
        layer: &Dense,
        x: *const f32,
        src_stride: usize,
        out: *mut f32,
        dst_stride: usize,
        relu: bool,
        col: usize,
    ) {
        let (k, n, n_pad) = (layer.k, layer.n, layer.n_pad);
        // SAFETY: the caller passes `R` rows of `x` (k floats each, `src_stride` apart) and of
        // `out` (n floats each); `wt` is [k, n_pad] and `b` [n_pad], and `col + V·16 ≤ n_pad`.
        unsafe {
            let wt = layer.wt.as_ptr().add(col);
            let bias = layer.b.as_ptr().add(col);
            let zero = _mm512_setzero_ps();
            let mut acc = [[zero; V]; R];
            for row in acc.iter_mut() {
                for (v, a) in row.iter_mut().enumerate() {
                    *a = _mm512_loadu_ps(bias.add(v * LANES));
                }
            }
            for i in 0..k {
                let mut w = [zero; V];
                for (v, wv) in w.iter_mut().enumerate() {
                    *wv = _mm512_loadu_ps(wt.add(i * n_pad + v * LANES));
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let xi = _mm512_set1_ps(*x.add(r * src_stride + i));
                    for (a, wv) in row.iter_mut().zip(&w) {
                        *a = _mm512_fmadd_ps(xi, *wv, *a);
                    }
                }
            }
            for (r, row) in acc.iter().enumerate() {
                let o = out.add(r * dst_stride);
                for (v, a) in row.iter().enumerate() {
                    let c = col + v * LANES;
                    let y = if relu { _mm512_max_ps(*a, zero) } else { *a };
                    if c + LANES <= n {
                        _mm512_storeu_ps(o.add(c), y);
                    } else if c < n {
                        // n − c < 16 here: the low n − c lanes.
                        let mask: __mmask16 = ((1u32 << (n - c)) - 1) as u16;
                        _mm512_mask_storeu_ps(o.add(c), mask, y);
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{Dense, LANES};

    /// Outputs per AVX2 register.
    const HALF: usize = LANES / 2;
    // Blocks of 6 rows (`row_blocks!`): 6 rows × 2 registers of outputs = 12 accumulators, plus
    // 2 weight registers and a broadcast, of the 16 AVX2 has.

    /// Independent chains in [`fma_loop`]: as many as the layer kernel's accumulators, and
    /// with the two constants all that fits in 16 registers.
    pub(super) const PEAK_CHAINS: usize = 12;

    /// [`super::fma_peak`]'s loop.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fma_loop(iters: usize) -> f32 {
        let mut acc = [_mm256_setzero_ps(); PEAK_CHAINS];
        let (x, w) = (_mm256_set1_ps(1e-3), _mm256_set1_ps(0.999));
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(x, w, *a);
            }
        }
        let sum = acc.iter().fold(_mm256_setzero_ps(), |s, a| _mm256_add_ps(s, *a));
        let mut lanes = [0.0f32; HALF];
        // SAFETY: `lanes` holds the register's 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
        lanes.iter().sum()
    }

    /// Columns 16 at a time (`n_pad` is a multiple of 16), each block over every row; a last
    /// block of at most 8 real outputs (a model's 6 or 1) takes one register, not two.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) {
        // Rows along the register only where the row layout leaves at least half of the 8
        // lanes idle: measured on a Skylake-SP (`paprl bench layers`, AVX2), 64 → 1 took half
        // the time, 64 → 6 no less than with the row layout (6 of 8 lanes busy there).
        if layer.n <= HALF / 2 {
            // SAFETY: as for this function.
            let done = unsafe { narrow(layer, src, src_stride, dst, dst_stride, rows, relu) };
            if done < rows {
                // `done ≤ rows − 1`, so both offsets are inside the rows `forward` checked.
                let (src, dst) = (&src[done * src_stride..], &mut dst[done * dst_stride..]);
                row_blocks!(micro::<1>(layer, src, src_stride, dst, dst_stride, rows - done, relu, 0));
            }
            return;
        }
        for col in (0..layer.n_pad).step_by(LANES) {
            if layer.n - col <= HALF {
                row_blocks!(micro::<1>(layer, src, src_stride, dst, dst_stride, rows, relu, col));
            } else {
                row_blocks!(micro::<2>(layer, src, src_stride, dst, dst_stride, rows, relu, col));
            }
        }
    }

    /// A layer of at most 4 outputs with 8 rows along the register, as the AVX-512 kernel's
    /// `narrow` does with 16: each 8 × 8 tile of 8 rows' inputs is transposed in registers and
    /// one accumulator holds one output of 8 rows; the same FMA chain as [`micro`], hence the
    /// same bits. Returns how many rows it did (whole blocks of 8).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn narrow(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) -> usize {
        macro_rules! by_outputs {
            ($($n:literal),*) => {
                match layer.n {
                    // SAFETY: as for this function.
                    $($n => unsafe { narrow_blocks::<$n>(layer, src, src_stride, dst, dst_stride, rows, relu) },)*
                    _ => 0,
                }
            };
        }
        by_outputs!(1, 2, 3, 4)
    }

    #[inline(always)]
    unsafe fn narrow_blocks<const N: usize>(
        layer: &Dense,
        src: &[f32],
        src_stride: usize,
        dst: &mut [f32],
        dst_stride: usize,
        rows: usize,
        relu: bool,
    ) -> usize {
        let k = layer.k;
        let (x, out) = (src.as_ptr(), dst.as_mut_ptr());
        let mut r0 = 0;
        // SAFETY: rows `r0 .. r0 + 8 ≤ rows` of `src` (k floats each) and `dst` (n floats each)
        // exist (`Dense::forward` asserted it); `wt` is `[k, n_pad]`, `b` `[n_pad]`.
        unsafe {
            let (wt, n_pad) = (layer.wt.as_ptr(), layer.n_pad);
            let mut bias = [_mm256_setzero_ps(); N];
            for (j, a) in bias.iter_mut().enumerate() {
                *a = _mm256_set1_ps(layer.b[j]);
            }
            let zero = _mm256_setzero_ps();
            while r0 + HALF <= rows {
                let mut acc = bias;
                let mut c = 0;
                while c < k {
                    let m = (k - c).min(HALF);
                    let cols = tile_transposed(x.add(r0 * src_stride + c), src_stride, m);
                    let w = wt.add(c * n_pad);
                    // Spelled out so that `cols` is indexed by constants and stays in registers.
                    macro_rules! input {
                        ($($j:literal)*) => {$(
                            if $j < m {
                                for (o, a) in acc.iter_mut().enumerate() {
                                    // x · w, as `micro` multiplies it.
                                    *a = _mm256_fmadd_ps(cols[$j], _mm256_set1_ps(*w.add($j * n_pad + o)), *a);
                                }
                            }
                        )*};
                    }
                    input!(0 1 2 3 4 5 6 7);
                    c += HALF;
                }
                let mut lanes = [[0.0f32; HALF]; N];
                for (a, l) in acc.iter().zip(lanes.iter_mut()) {
                    let y = if relu { _mm256_max_ps(*a, zero) } else { *a };
                    _mm256_storeu_ps(l.as_mut_ptr(), y);
                }
                let o = out.add(r0 * dst_stride);
                for r in 0..HALF {
                    for (j, l) in lanes.iter().enumerate() {
                        *o.add(r * dst_stride + j) = l[r];
                    }
                }
                r0 += HALF;
            }
        }
        r0
    }

    /// Columns `0..m` (m ≤ 8) of 8 rows `stride` apart, transposed: `out[j]` is column `j`.
    #[inline(always)]
    unsafe fn tile_transposed(x: *const f32, stride: usize, m: usize) -> [__m256; HALF] {
        // SAFETY: the caller passes 8 rows of at least m floats; masked lanes are not read.
        unsafe {
            let mut r = [_mm256_setzero_ps(); HALF];
            if m == HALF {
                for (i, v) in r.iter_mut().enumerate() {
                    *v = _mm256_loadu_ps(x.add(i * stride));
                }
            } else {
                let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(m as i32), lane);
                for (i, v) in r.iter_mut().enumerate() {
                    *v = _mm256_maskload_ps(x.add(i * stride), mask);
                }
            }
            // Rows 2p and 2p + 1 interleaved; then u[4g + c], half h: column 4h + c of rows
            // 4g .. 4g + 3; then the halves of columns c and 4 + c from both row groups.
            let mut t = [r[0]; HALF];
            for p in 0..4 {
                t[2 * p] = _mm256_unpacklo_ps(r[2 * p], r[2 * p + 1]);
                t[2 * p + 1] = _mm256_unpackhi_ps(r[2 * p], r[2 * p + 1]);
            }
            let mut u = t;
            for g in 0..2 {
                let b = 4 * g;
                u[b] = _mm256_shuffle_ps::<0x44>(t[b], t[b + 2]);
                u[b + 1] = _mm256_shuffle_ps::<0xEE>(t[b], t[b + 2]);
                u[b + 2] = _mm256_shuffle_ps::<0x44>(t[b + 1], t[b + 3]);
                u[b + 3] = _mm256_shuffle_ps::<0xEE>(t[b + 1], t[b + 3]);
            }
            let mut out = u;
            for c in 0..4 {
                out[c] = _mm256_permute2f128_ps::<0x20>(u[c], u[4 + c]);
                out[4 + c] = _mm256_permute2f128_ps::<0x31>(u[c], u[4 + c]);
            }
            out
        }
    }

    /// `R` rows × `V` registers of outputs from column `col`: per output the bias, then one
    /// FMA per input in input order — the AVX-512 kernel's operations lane for lane, hence its
    /// bits.
    #[inline(always)]
    unsafe fn micro<const V: usize, const R: usize>(
        layer: &Dense,
        x: *const f32,
        src_stride: usize,
        out: *mut f32,
        dst_stride: usize,
        relu: bool,
        col: usize,
    ) {
        let (k, n, n_pad) = (layer.k, layer.n, layer.n_pad);
        // SAFETY: the caller passes `R` rows of `x` (k floats each, `src_stride` apart) and of
        // `out` (n floats each); `wt` is [k, n_pad] and `b` [n_pad], and `col + V·8 ≤ n_pad`.
        unsafe {
            let wt = layer.wt.as_ptr().add(col);
            let bias = layer.b.as_ptr().add(col);
            let zero = _mm256_setzero_ps();
            let mut b = [zero; V];
            for (v, bv) in b.iter_mut().enumerate() {
                *bv = _mm256_loadu_ps(bias.add(v * HALF));
            }
            let mut acc = [b; R];
            for i in 0..k {
                let mut w = [zero; V];
                for (v, wv) in w.iter_mut().enumerate() {
                    *wv = _mm256_loadu_ps(wt.add(i * n_pad + v * HALF));
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let xi = _mm256_set1_ps(*x.add(r * src_stride + i));
                    for (a, wv) in row.iter_mut().zip(&w) {
                        *a = _mm256_fmadd_ps(xi, *wv, *a);
                    }
                }
            }
            let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            for (r, row) in acc.iter().enumerate() {
                let o = out.add(r * dst_stride);
                for (v, a) in row.iter().enumerate() {
                    let c = col + v * HALF;
                    let y = if relu { _mm256_max_ps(*a, zero) } else { *a };
                    if c + HALF <= n {
                        _mm256_storeu_ps(o.add(c), y);
                    } else if c < n {
                        // n − c < 8 here: the low n − c lanes.
                        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((n - c) as i32), lane);
                        _mm256_maskstore_ps(o.add(c), mask, y);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain definition, in f64.
    fn reference(w: &[f32], b: &[f32], x: &[f32], rows: usize, k: usize, n: usize, relu: bool) -> Vec<f64> {
        let mut out = Vec::with_capacity(rows * n);
        for r in 0..rows {
            for j in 0..n {
                let s: f64 =
                    (0..k).map(|i| f64::from(x[r * k + i]) * f64::from(w[j * k + i])).sum::<f64>() + f64::from(b[j]);
                out.push(if relu { s.max(0.0) } else { s });
            }
        }
        out
    }

    #[test]
    fn both_kernels_equal_the_definition_on_every_shape() {
        let mut state = 0x2545_f491_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state as f32 / u32::MAX as f32) * 2.0 - 1.0
        };
        let kernels: Vec<Kernel> = Kernel::ALL.into_iter().filter(|k| k.available()).collect();
        // Widths around the register (16) and block (64) edges, row counts around the 6-row
        // block; `relu` both ways.
        for &(k, n) in &[(3, 64), (9, 64), (64, 64), (64, 6), (64, 1), (5, 17), (20, 128), (7, 80), (64, 16), (70, 9)] {
            for &rows in &[1usize, 5, 6, 7, 13, 33, 100] {
                let w: Vec<f32> = (0..n * k).map(|_| next()).collect();
                let b: Vec<f32> = (0..n).map(|_| next()).collect();
                let x: Vec<f32> = (0..rows * k).map(|_| next()).collect();
                let layer = Dense::new(w.clone(), &b, k, n);
                for relu in [false, true] {
                    let want = reference(&w, &b, &x, rows, k, n, relu);
                    for &kernel in &kernels {
                        // A sentinel past n in every row proves the kernel writes only n columns.
                        let stride = n + 3;
                        let mut dst = vec![7.5f32; rows * stride];
                        layer.forward(kernel, &x, k, &mut dst, stride, rows, relu);
                        for r in 0..rows {
                            for j in 0..n {
                                let (g, e) = (f64::from(dst[r * stride + j]), want[r * n + j]);
                                assert!(
                                    (g - e).abs() < 1e-5,
                                    "{kernel:?} k={k} n={n} rows={rows} [{r},{j}]: {g} vs {e}"
                                );
                            }
                            assert!(
                                dst[r * stride + n..(r + 1) * stride].iter().all(|&s| s == 7.5),
                                "{kernel:?} wrote past n"
                            );
                        }
                    }
                }
            }
        }
        eprintln!("kernels checked on this CPU: {kernels:?}");
    }

    /// Both hand-written kernels compute every output as the bias followed by one fused
    /// multiply-add per input, in input order: bit for bit what scalar `mul_add` gives. That
    /// is what makes an AVX2 machine reproduce an AVX-512 machine's decisions, and it is checked
    /// here on whichever of the two this CPU runs.
    #[test]
    fn hand_written_kernels_are_the_same_fma_chain_bit_for_bit() {
        let mut state = 0x9e37_79b9_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state as f32 / u32::MAX as f32) * 4.0 - 2.0
        };
        let kernels: Vec<Kernel> = [Kernel::Avx2, Kernel::Avx512].into_iter().filter(|k| k.available()).collect();
        // Besides the hidden layers, the narrow ones (at most 16 outputs, which AVX-512 runs
        // with the rows along the register): inputs around the 16-column tile, row counts
        // around its 16- and 32-row blocks.
        let shapes =
            [(12, 32), (32, 32), (9, 64), (64, 64), (64, 6), (5, 17), (20, 128), (7, 80), (64, 1), (32, 6), (17, 16)];
        let narrow = [(70, 9), (5, 3), (16, 8), (33, 12)];
        for &(k, n) in shapes.iter().chain(&narrow) {
            let row_counts: &[usize] = if n <= 16 { &[1, 6, 15, 16, 17, 31, 32, 33, 100] } else { &[1, 6, 7, 100] };
            for &rows in row_counts {
                let w: Vec<f32> = (0..n * k).map(|_| next()).collect();
                let b: Vec<f32> = (0..n).map(|_| next()).collect();
                // Rows 3 floats apart beyond their k, the gap NaN: a kernel that read past a
                // row's k inputs would turn outputs into NaN.
                let stride = k + 3;
                let x: Vec<f32> = (0..rows * stride).map(|e| if e % stride < k { next() } else { f32::NAN }).collect();
                let layer = Dense::new(w.clone(), &b, k, n);
                for relu in [false, true] {
                    let want: Vec<u32> = (0..rows * n)
                        .map(|e| {
                            let (r, j) = (e / n, e % n);
                            let y = (0..k).fold(b[j], |acc, i| x[r * stride + i].mul_add(w[j * k + i], acc));
                            (if relu { y.max(0.0) } else { y }).to_bits()
                        })
                        .collect();
                    for &kernel in &kernels {
                        let mut dst = vec![0.0f32; rows * n];
                        layer.forward(kernel, &x, stride, &mut dst, n, rows, relu);
                        let got: Vec<u32> = dst.iter().map(|v| v.to_bits()).collect();
                        assert!(
                            got == want,
                            "{kernel:?} k={k} n={n} rows={rows} relu={relu}: not the FMA chain's bits"
                        );
                    }
                }
            }
        }
        if kernels.is_empty() {
            eprintln!("this CPU runs neither hand-written kernel: nothing to compare");
        }
    }

    #[test]
    fn a_row_gives_the_same_bits_in_any_block() {
        let (k, n) = (64, 64);
        let w: Vec<f32> = (0..n * k).map(|i| ((i * 37 % 101) as f32 - 50.0) / 53.0).collect();
        let b: Vec<f32> = (0..n).map(|i| (i as f32 - 30.0) / 17.0).collect();
        let x: Vec<f32> = (0..13 * k).map(|i| ((i * 53 % 97) as f32 - 48.0) / 31.0).collect();
        let layer = Dense::new(w, &b, k, n);
        let kernel = Kernel::detect();
        let mut all = vec![0.0; 13 * n];
        layer.forward(kernel, &x, k, &mut all, n, 13, true);
        // Row 8 alone, then as the first row of a short block.
        for start in [8usize, 7] {
            let rows = 13 - start;
            let mut part = vec![0.0; rows * n];
            layer.forward(kernel, &x[start * k..], k, &mut part, n, rows, true);
            let row8 = &part[(8 - start) * n..(9 - start) * n];
            assert_eq!(row8, &all[8 * n..9 * n], "start {start}");
        }
    }

    #[test]
    fn the_fma_peak_is_measured_for_the_hand_written_kernels_only() {
        assert_eq!(fma_peak(Kernel::Portable, 1000), None);
        for kernel in [Kernel::Avx2, Kernel::Avx512] {
            let peak = fma_peak(kernel, 1000);
            if kernel.available() {
                assert!(peak.is_some_and(|g| g.is_finite() && g > 0.0), "{kernel:?}: {peak:?}");
            } else {
                assert_eq!(peak, None, "{kernel:?} does not run here");
            }
        }
    }
}
