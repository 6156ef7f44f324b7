//! The AVX2 + FMA kernel of [`super::Dense`]: 6 rows × 16 outputs in 12 registers for wide
//! layers, 8 rows along the register for layers of at most 4 outputs. Compiled on x86_64 and
//! run only where the CPU has `avx2` and `fma` (checked by `Kernel::detect`).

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
    // lanes idle: there it pays (`paprl bench layers`); at 6 outputs the row layout already
    // keeps 6 of 8 lanes busy, and the narrow path was measured no faster.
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
