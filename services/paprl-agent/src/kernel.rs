//! The dense layer of the inference fast path, `dst = src · wᵀ + b` with ReLU, in three kernels:
//! an AVX-512 one (`kernel/avx512.rs`) and an AVX2 + FMA one (`kernel/avx2.rs`), written for
//! the shapes a decision has (thousands of rows, a layer of at most a few dozen outputs whose
//! transposed weights stay in L1), and matrixmultiply's sgemm everywhere else.
//!
//! Why kernels of our own: at these shapes (k ≤ 64) matrixmultiply's packing and separate bias
//! pass leave much of a core's arithmetic unused (figures in docs/benchmarks.md). The AVX-512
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
mod avx512;

#[cfg(target_arch = "x86_64")]
mod avx2;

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
