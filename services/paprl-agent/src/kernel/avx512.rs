//! The AVX-512 kernel of [`super::Dense`]: 6 rows × 64 outputs in 24 registers for wide
//! layers, 16 rows along the register for layers of at most 16 outputs. Compiled on x86_64 and
//! run only where the CPU has `avx512f` (checked by `Kernel::detect`).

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
