//! The per-feature affine normaliser every model's inputs and outputs go through, fitted on
//! everything observed, and its row-wise application (the same bits as one row at a time).

/// Per-feature affine normaliser `(x − mean) / std`.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normalizer {
    pub fn identity(dim: usize) -> Self {
        Normalizer { mean: vec![0.0; dim], std: vec![1.0; dim] }
    }

    /// Statistics of `rows` (row-major, `dim` columns); a constant feature gets std 1.
    pub fn fit(rows: &[f32], dim: usize) -> Self {
        // The replay's column groups (and their joins) have these widths; with the width a
        // constant the row loop unrolls and keeps the sums in registers, each column's sum
        // still taken row by row in order, so the bits of `fit_any`.
        match dim {
            1 => Self::fit_fixed::<1>(rows),
            3 => Self::fit_fixed::<3>(rows),
            6 => Self::fit_fixed::<6>(rows),
            9 => Self::fit_fixed::<9>(rows),
            12 => Self::fit_fixed::<12>(rows),
            _ => Self::fit_any(rows, dim),
        }
    }

    /// [`fit`](Self::fit) for rows of `D` columns.
    fn fit_fixed<const D: usize>(rows: &[f32]) -> Self {
        let n = rows.len() / D;
        if n == 0 {
            return Self::identity(D);
        }
        let (rows, _) = rows.as_chunks::<D>();
        let mut mean = [0.0f64; D];
        for r in rows {
            for (m, &x) in mean.iter_mut().zip(r) {
                *m += f64::from(x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = [0.0f64; D];
        for r in rows {
            for ((v, &x), m) in var.iter_mut().zip(r).zip(&mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        Self::from_moments(&mean, &var, n)
    }

    /// [`fit`](Self::fit) for rows of any width: the loop every width had before the unrolled
    /// ones, kept for the other widths and as the definition a test holds those to.
    pub(crate) fn fit_any(rows: &[f32], dim: usize) -> Self {
        let n = rows.len() / dim.max(1);
        if n == 0 {
            return Self::identity(dim);
        }
        let mut mean = vec![0.0f64; dim];
        for r in rows.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(r) {
                *m += f64::from(x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0f64; dim];
        for r in rows.chunks_exact(dim) {
            for ((v, &x), m) in var.iter_mut().zip(r).zip(&mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        Self::from_moments(&mean, &var, n)
    }

    /// From per-column means and sums of squared deviations over `n` rows.
    fn from_moments(mean: &[f64], var: &[f64], n: usize) -> Self {
        let std = var.iter().map(|v| (v / n as f64).sqrt()).map(|s| if s > 1e-6 { s as f32 } else { 1.0 }).collect();
        Normalizer { mean: mean.iter().map(|&m| m as f32).collect(), std }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The normaliser of rows `[a ⊕ b]`, `self` fitted on the `a` columns and `other` on the
    /// `b` columns of the same rows: [`fit`](Self::fit) treats each column alone, so this is
    /// what fitting the joined rows gives, bit for bit.
    pub fn beside(&self, other: &Normalizer) -> Normalizer {
        let join = |a: &[f32], b: &[f32]| a.iter().chain(b).copied().collect();
        Normalizer { mean: join(&self.mean, &other.mean), std: join(&self.std, &other.std) }
    }

    /// One row normalised: the definition [`apply_rows`](Self::apply_rows) keeps, bit for bit.
    pub fn apply(&self, row: &mut [f32]) {
        for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *x = (*x - m) / s;
        }
    }

    /// One row back to raw units: the definition [`invert_rows`](Self::invert_rows) keeps.
    pub fn invert(&self, row: &mut [f32]) {
        for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *x = *x * s + m;
        }
    }

    /// [`apply`](Self::apply) on every whole row of `rows` (row-major, [`dim`](Self::dim)
    /// columns), with the same bits.
    pub fn apply_rows(&self, rows: &mut [f32]) {
        per_column(rows, &self.mean, &self.std, |x, m, s| (x - m) / s);
    }

    /// [`invert`](Self::invert) on every whole row of `rows`, with the same bits.
    pub fn invert_rows(&self, rows: &mut [f32]) {
        per_column(rows, &self.mean, &self.std, |x, m, s| x * s + m);
    }
}

/// Rows per block of [`per_column`]: the statistics repeated this many times form one flat
/// block, so the loop runs across row boundaries and the compiler vectorises it (row by row,
/// 3 or 9 columns stayed mostly scalar: about a third of a decision's time outside the kernel,
/// `perf record` on `paprl bench agent`).
const TILE_ROWS: usize = 16;

/// `x ← f(x, mean[c], std[c])` for column `c` of every whole row of `rows` (`mean.len()`
/// columns). Each element gets the same operations as a row-by-row loop, so the same bits.
#[inline]
pub(crate) fn per_column(rows: &mut [f32], mean: &[f32], std: &[f32], f: impl Fn(f32, f32, f32) -> f32) {
    let dim = mean.len();
    if dim == 0 {
        return;
    }
    let tile = |v: &[f32]| -> Vec<f32> { v.iter().copied().cycle().take(dim * TILE_ROWS).collect() };
    let (mean, std) = (tile(mean), tile(std));
    let whole = rows.len() / dim * dim;
    for block in rows[..whole].chunks_mut(mean.len()) {
        for ((x, &m), &s) in block.iter_mut().zip(&mean).zip(&std) {
            *x = f(*x, m, s);
        }
    }
}
