//! Tall-skinny QR (TSQR): the upper-triangular factor `R` of a tall matrix `A = Q R` given as
//! row blocks, without `Q` and without ever holding `A`. `A^T A = R^T R`, so the columns of
//! `R` have the norms, dot products and projections of the columns of `A`, and appending the
//! residual vector as a last column gives `Q^T r` (and `|r - Q Q^T r|`) in the last column of
//! the factor of `[A | r]`: what a least-squares solve by QR needs.
//!
//! Each block's rows are absorbed into a [`Triangle`] by Householder reflections that touch
//! only the triangle's diagonal row and the block (a structured update nalgebra's dense QR
//! cannot do without stacking copies: `[R; B] = Q' R'`), in sub-blocks of [`SUB_ROWS`] rows
//! copied into a column-major scratch that stays in the L1 cache. Blocks are factored in
//! parallel (rayon) and their triangles combined by [`combine`] in a fixed pairwise tree
//! (`((0,1),(2,3)),...`, levels in order), so the bits of `R` depend on the block partition
//! alone, never on the number of threads. Householder QR is backward stable column by column:
//! a column of `R` carries the roundoff of its own column of `A` only (never the squared
//! condition number of the normal equations).

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

/// Rows of a block copied into the column-major scratch and reflected at once (`SUB_ROWS x n`
/// doubles: 17 KB for 34 columns).
pub const SUB_ROWS: usize = 64;

/// The upper-triangular factor of the rows absorbed so far: `R^T R = A^T A` for the rows `A`
/// seen (zero rows before any).
#[derive(Debug, Clone, PartialEq)]
pub struct Triangle {
    n: usize,
    /// Column-major `n x n`, zero below the diagonal.
    r: Vec<f64>,
}

impl Triangle {
    /// The factor of no rows (`n` columns).
    pub fn new(n: usize) -> Triangle {
        Triangle {
            n,
            r: vec![0.0; n * n],
        }
    }

    /// Number of columns.
    pub fn ncols(&self) -> usize {
        self.n
    }

    /// Absorb the rows of a row-major block (`rows.len() / n` rows of `n`).
    pub fn absorb_rows(&mut self, rows: &[f64]) {
        self.absorb_rows_with(rows, None);
    }

    /// Absorb the rows of a row-major block with `extra` (one value per row) as a last
    /// column: the rows are `n - 1` wide then (`[g | r]` of a Jacobian block and its
    /// residuals, without copying them together), else `n`.
    pub fn absorb_rows_with(&mut self, rows: &[f64], extra: Option<&[f64]>) {
        let n = self.n;
        let w = n - usize::from(extra.is_some());
        let m = match extra {
            Some(e) => e.len(),
            None if w > 0 => rows.len() / w,
            None => 0,
        };
        if n == 0 || m == 0 {
            return;
        }
        let mut b = vec![0.0; SUB_ROWS.min(m) * n];
        for s in (0..m).step_by(SUB_ROWS) {
            let len = SUB_ROWS.min(m - s);
            for i in 0..len {
                let row = &rows[(s + i) * w..(s + i + 1) * w];
                for (k, &v) in row.iter().enumerate() {
                    b[k * len + i] = v;
                }
                if let Some(e) = extra {
                    b[w * len + i] = e[s + i];
                }
            }
            reflect(&mut self.r, n, &mut b[..len * n], len, false);
        }
    }

    /// Absorb rows `start..start + len` of the columns `cols` of a column-major matrix, with
    /// `extra` (one value per row of the matrix, or none) as a last column: the factor of
    /// `[a[:, cols] | extra]` when `n = cols.len() + 1`.
    pub fn absorb_columns(
        &mut self,
        a: &DMatrix<f64>,
        cols: &[usize],
        extra: Option<&[f64]>,
        start: usize,
        len: usize,
    ) {
        let n = self.n;
        debug_assert_eq!(cols.len() + usize::from(extra.is_some()), n);
        let mut b = vec![0.0; SUB_ROWS.min(len) * n];
        for s in (start..start + len).step_by(SUB_ROWS) {
            let l = SUB_ROWS.min(start + len - s);
            for (k, &c) in cols.iter().enumerate() {
                b[k * l..(k + 1) * l].copy_from_slice(&a.column(c).as_slice()[s..s + l]);
            }
            if let Some(e) = extra {
                let k = cols.len();
                b[k * l..(k + 1) * l].copy_from_slice(&e[s..s + l]);
            }
            reflect(&mut self.r, n, &mut b[..l * n], l, false);
        }
    }

    /// Absorb another triangle (the rows of both: `[R_1; R_2] = Q' R`), exploiting that it is
    /// upper triangular.
    pub fn absorb_triangle(&mut self, other: &Triangle) {
        assert_eq!(
            self.n, other.n,
            "Triangle::absorb_triangle: column counts differ"
        );
        let mut b = other.r.clone();
        reflect(&mut self.r, self.n, &mut b, self.n, true);
    }

    /// `R` as a matrix (`n x n`, upper triangular).
    pub fn r(&self) -> DMatrix<f64> {
        DMatrix::from_column_slice(self.n, self.n, &self.r)
    }

    /// Column `k` of `R` (its first `k + 1` entries are the nonzero ones).
    pub fn column(&self, k: usize) -> &[f64] {
        &self.r[k * self.n..(k + 1) * self.n]
    }
}

/// Householder reflections that zero the column-major block `b` (`rows x n`) into the
/// triangle `r` (column-major `n x n`): column `k`'s reflector acts on row `k` of `r` and the
/// rows of `b`. With `tri`, `b` is upper triangular (only its rows `0..=k` are nonzero in
/// column `k`, and stay so). LAPACK's convention (`dlarfg`): `beta = -sign(alpha) |x|`. A
/// full block is reflected two columns at a time (both reflectors applied to each later
/// column in one pass over it: half the loads of one at a time).
fn reflect(r: &mut [f64], n: usize, b: &mut [f64], rows: usize, tri: bool) {
    if rows == 0 {
        return;
    }
    let mut k = 0;
    while k < n {
        if tri || k + 1 == n {
            reflect_one(r, n, b, rows, tri, k);
            k += 1;
        } else {
            reflect_two(r, n, b, rows, k);
            k += 2;
        }
    }
}

/// The reflector of column `k` (from `alpha = r[k, k]` and `x = b[..len, k]`): returns `tau`
/// (0: nothing to do) with `r[k, k] = beta` and `x` overwritten by the tail of `v = [1; x']`.
fn generate(r: &mut [f64], n: usize, k: usize, x: &mut [f64]) -> f64 {
    let sigma = dot(x, x);
    if sigma == 0.0 {
        return 0.0;
    }
    let alpha = r[k * n + k];
    let norm = alpha.hypot(sigma.sqrt());
    let beta = if alpha >= 0.0 { -norm } else { norm };
    let scal = 1.0 / (alpha - beta);
    x.iter_mut().for_each(|v| *v *= scal);
    r[k * n + k] = beta;
    (beta - alpha) / beta
}

/// Column `k`'s reflector, applied to the columns after it.
fn reflect_one(r: &mut [f64], n: usize, b: &mut [f64], rows: usize, tri: bool, k: usize) {
    let len = if tri { (k + 1).min(rows) } else { rows };
    let (head, tail) = b.split_at_mut((k + 1) * rows);
    let bk = &mut head[k * rows..k * rows + len];
    let tau = generate(r, n, k, bk);
    if tau == 0.0 {
        return;
    }
    for (j, bj) in tail.chunks_exact_mut(rows).enumerate() {
        let j = k + 1 + j;
        let bj = &mut bj[..len];
        let w = r[j * n + k] + dot(bk, bj);
        let tw = tau * w;
        r[j * n + k] -= tw;
        bj.iter_mut().zip(bk.iter()).for_each(|(y, v)| *y -= tw * v);
    }
}

/// The reflectors of columns `k` and `k + 1` of a full block (`k + 1 < n`): `H_1` is applied
/// to column `k + 1` before `H_2` is generated from it; every later column `j` then gets
/// `H_2 H_1` from the two dot products of one pass (`d_2` corrected by `tau_1 d_1 (v_2 . v_1)`,
/// `v_1` having no entry in row `k + 1` of `r` and `v_2` none in row `k`) and one fused update.
fn reflect_two(r: &mut [f64], n: usize, b: &mut [f64], rows: usize, k: usize) {
    let (head, tail) = b.split_at_mut((k + 2) * rows);
    let (h1, h2) = head[k * rows..].split_at_mut(rows);
    let tau1 = generate(r, n, k, h1);
    if tau1 != 0.0 {
        let w = r[(k + 1) * n + k] + dot(h1, h2);
        let tw = tau1 * w;
        r[(k + 1) * n + k] -= tw;
        h2.iter_mut().zip(h1.iter()).for_each(|(y, v)| *y -= tw * v);
    }
    let tau2 = generate(r, n, k + 1, h2);
    let (v1, v2) = (&*h1, &*h2);
    let c = if tau1 != 0.0 && tau2 != 0.0 {
        dot(v2, v1)
    } else {
        0.0
    };
    for (j, bj) in tail.chunks_exact_mut(rows).enumerate() {
        let j = k + 2 + j;
        let (e1, e2) = dot_pair(v1, v2, bj);
        let d1 = r[j * n + k] + e1;
        let t1 = tau1 * d1;
        let t2 = tau2 * (r[j * n + k + 1] + e2 - t1 * c);
        r[j * n + k] -= t1;
        r[j * n + k + 1] -= t2;
        for ((y, a), b2) in bj.iter_mut().zip(v1).zip(v2) {
            *y -= t1 * a + t2 * b2;
        }
    }
}

/// `(a . x, b . x)` in one pass, four partial sums each (fixed order).
fn dot_pair(a: &[f64], b: &[f64], x: &[f64]) -> (f64, f64) {
    let mut sa = [0.0f64; 4];
    let mut sb = [0.0f64; 4];
    let (ca, cb, cx) = (a.chunks_exact(4), b.chunks_exact(4), x.chunks_exact(4));
    let (ra, rb, rx) = (ca.remainder(), cb.remainder(), cx.remainder());
    for ((p, q), y) in ca.zip(cb).zip(cx) {
        for k in 0..4 {
            sa[k] += p[k] * y[k];
            sb[k] += q[k] * y[k];
        }
    }
    let ta: f64 = ra.iter().zip(rx).map(|(p, y)| p * y).sum();
    let tb: f64 = rb.iter().zip(rx).map(|(q, y)| q * y).sum();
    (
        (sa[0] + sa[1]) + (sa[2] + sa[3]) + ta,
        (sb[0] + sb[1]) + (sb[2] + sb[3]) + tb,
    )
}

/// Dot product with eight independent partial sums (fixed order: the same bits everywhere).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

/// The factor of all rows of the blocks whose triangles are `parts` (in row order): a fixed
/// pairwise tree, `(0,1), (2,3), ...` at each level (an odd last one carried up), the pairs of
/// a level combined in parallel. The same bits for any thread count.
pub fn combine(n: usize, parts: Vec<Triangle>) -> Triangle {
    let mut level = parts;
    while level.len() > 1 {
        let mut pairs: Vec<(Triangle, Option<Triangle>)> = Vec::with_capacity(level.len() / 2 + 1);
        let mut it = level.into_iter();
        while let Some(a) = it.next() {
            pairs.push((a, it.next()));
        }
        let merge = |(mut a, b): (Triangle, Option<Triangle>)| {
            if let Some(b) = b {
                a.absorb_triangle(&b);
            }
            a
        };
        level = if pairs.len() > 1 {
            pairs.into_par_iter().map(merge).collect()
        } else {
            pairs.into_iter().map(merge).collect()
        };
    }
    level.pop().unwrap_or_else(|| Triangle::new(n))
}

/// The factor of a tall matrix of `n` columns whose row blocks are `blocks` row-major slices
/// (any lengths, multiples of `n`): each block factored in parallel, then [`combine`]d.
pub fn r_of_blocks(n: usize, blocks: &[&[f64]]) -> Triangle {
    let parts = blocks
        .par_iter()
        .map(|b| {
            let mut t = Triangle::new(n);
            t.absorb_rows(b);
            t
        })
        .collect();
    combine(n, parts)
}

/// Rows per block of [`r_of_dense`] (fixed: the bits do not depend on the thread count).
pub const DENSE_BLOCK: usize = 2048;

/// The factor of `[j | r]` (`(n + 1) x (n + 1)`, `n` = columns of `j`): blocks of
/// [`DENSE_BLOCK`] rows in parallel, [`combine`]d. `R[..n, ..n]` is the R factor of `j`,
/// `R[..n, n]` is `Q^T r`, `|R[n, n]|` the norm of the part of `r` outside the range of `j`.
pub fn r_of_dense(j: &DMatrix<f64>, r: &[f64]) -> Triangle {
    let (m, n) = j.shape();
    let cols: Vec<usize> = (0..n).collect();
    let starts: Vec<usize> = (0..m).step_by(DENSE_BLOCK).collect();
    let parts = starts
        .par_iter()
        .map(|&s| {
            let mut t = Triangle::new(n + 1);
            t.absorb_columns(j, &cols, Some(r), s, DENSE_BLOCK.min(m - s));
            t
        })
        .collect();
    combine(n + 1, parts)
}

/// The damped least-squares step in scaled variables from the factor `t` of `[J | r]`
/// (`(n + 1) x (n + 1)`, see [`r_of_dense`]): `dx = D^-1 dz` with `dz` minimising
/// `|J D^-1 dz + r|^2 + mu |dz|^2`, i.e. `[R D^-1; sqrt(mu) I] dz = -[Q^T r; 0]` solved by
/// one QR of that `2n x (n + 1)` system (the seed's eq. 17 step, without forming `J^T J`).
/// None if the system is singular (`mu = 0` and `J` rank deficient) or not finite.
pub fn damped_step(t: &Triangle, scale: &[f64], mu: f64) -> Option<DVector<f64>> {
    let n = t.ncols().checked_sub(1)?;
    let mut s = Triangle::new(n + 1);
    // rows of [R D^-1 | Q^T r] (row i has nonzeros from column i on) ...
    let mut rows = vec![0.0; n * (n + 1)];
    for i in 0..n {
        for k in i..n {
            rows[i * (n + 1) + k] = t.r[k * (n + 1) + i] / scale[k];
        }
        rows[i * (n + 1) + n] = t.r[n * (n + 1) + i];
    }
    s.absorb_rows(&rows);
    // ... and of [sqrt(mu) I | 0]
    let sq = mu.sqrt();
    rows.iter_mut().for_each(|v| *v = 0.0);
    for i in 0..n {
        rows[i * (n + 1) + i] = sq;
    }
    s.absorb_rows(&rows);
    let r2 = s.r();
    let c = DVector::from_fn(n, |i, _| -r2[(i, n)]);
    let dz = r2.view((0, 0), (n, n)).solve_upper_triangular(&c)?;
    dz.iter()
        .all(|v| v.is_finite())
        .then(|| DVector::from_fn(n, |i, _| dz[i] / scale[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random(m: usize, n: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        DMatrix::from_fn(m, n, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
    }

    /// `R` with each row multiplied by the sign of its diagonal (R is unique up to row signs).
    fn signed(r: &DMatrix<f64>) -> DMatrix<f64> {
        let mut r = r.clone();
        for i in 0..r.nrows().min(r.ncols()) {
            if r[(i, i)] < 0.0 {
                r.row_mut(i).neg_mut();
            }
        }
        r
    }

    fn row_major(a: &DMatrix<f64>) -> Vec<f64> {
        a.transpose().as_slice().to_vec()
    }

    #[test]
    fn blocks_give_nalgebras_r_up_to_row_signs_for_any_thread_count() {
        let (m, n) = (10_007, 9);
        let a = random(m, n, 3);
        let dense = signed(&a.clone().qr().r());
        let data = row_major(&a);
        // uneven blocks, some shorter than SUB_ROWS and than n
        let cuts = [0, 5, 70, 1000, 1001, 4096, 9000, m];
        let blocks: Vec<&[f64]> = cuts.windows(2).map(|w| &data[w[0] * n..w[1] * n]).collect();
        let t = r_of_blocks(n, &blocks);
        let r = signed(&t.r());
        let tol = 1e-12 * dense.abs().max();
        assert!(
            (&r - &dense).abs().max() <= tol,
            "{}",
            (&r - &dense).abs().max()
        );
        for i in 0..n {
            for k in 0..i {
                assert_eq!(t.r()[(i, k)], 0.0);
            }
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let tt = pool.install(|| r_of_blocks(n, &blocks));
            assert_eq!(tt, t, "{threads} threads");
            let td = pool.install(|| r_of_dense(&a, &vec![1.0; m]));
            assert_eq!(td, r_of_dense(&a, &vec![1.0; m]), "{threads} threads");
        }
    }

    #[test]
    fn dense_factor_carries_q_transpose_r_and_the_residual_norm() {
        let (m, n) = (5000, 6);
        let a = random(m, n, 11);
        let r: Vec<f64> = random(m, 1, 12).as_slice().to_vec();
        let t = r_of_dense(&a, &r);
        // [A | r] by nalgebra
        let mut ar = DMatrix::zeros(m, n + 1);
        ar.columns_mut(0, n).copy_from(&a);
        ar.column_mut(n).copy_from_slice(&r);
        let dense = signed(&ar.qr().r());
        let got = signed(&t.r());
        assert!((&got - &dense).abs().max() <= 1e-12 * dense.abs().max());
        // least squares: R x = Q^T r gives the normal-equation solution of A x = r
        let rr = t.r();
        let x = rr
            .view((0, 0), (n, n))
            .solve_upper_triangular(&rr.view((0, n), (n, 1)).into_owned())
            .unwrap();
        let rv = DVector::from_column_slice(&r);
        let xn = (a.tr_mul(&a)).cholesky().unwrap().solve(&a.tr_mul(&rv));
        assert!((&x - &xn).abs().max() < 1e-12, "{}", (&x - &xn).abs().max());
        let res = (&a * &xn - &rv).norm();
        assert!((rr[(n, n)].abs() - res).abs() < 1e-10 * res);
    }

    #[test]
    fn damped_step_equals_the_damped_normal_equations_when_well_conditioned() {
        let (m, n) = (300, 5);
        let a = random(m, n, 5);
        let r: Vec<f64> = random(m, 1, 6).as_slice().to_vec();
        let scale = [2.0, 0.5, 1.0, 3.0, 1.5];
        let mu = 0.1;
        let t = r_of_dense(&a, &r);
        let dx = damped_step(&t, &scale, mu).unwrap();
        let (jtj, jtr) = crate::normal_equations(&a, &r);
        let dn = crate::lm::lm_step(&jtj, &jtr, &scale, mu).unwrap();
        assert!((&dx - &dn).abs().max() < 1e-12 * dn.abs().max());
    }
}
