//! LU factorisation with partial pivoting of a *banded matrix with a dense last row
//! and column* (the pattern of a multiple-shooting Jacobian: each segment's continuity
//! rows touch its own node and the next, the free terminal time is a dense column),
//! in `O(n·kl·(kl + ku))` instead of the dense `O(n³)`; with the solves of `A x = b`
//! and `Aᵀ x = b` and singular-value estimates (power and inverse iteration).
//!
//! Storage is the dense matrix (column-major [`nalgebra::DMatrix`]); only the band,
//! widened by the pivoting to `kl + ku` above the diagonal, and the border are touched.
//! Pivots are searched within the band (LAPACK `gbtrf`'s rule); the border row is
//! eliminated but never a pivot row before the last column.

use nalgebra::DMatrix;

/// An in-place banded LU factorisation `P A = L U` (row swaps applied step by step).
#[derive(Debug, Clone)]
pub struct BandLu {
    a: DMatrix<f64>,
    piv: Vec<usize>,
    kl: usize,
    ku: usize,
}

/// Lower and upper bandwidths of `a` outside its last row and column (tests: the
/// solver reads them from the shooting pattern).
#[cfg(test)]
pub fn bandwidths(a: &DMatrix<f64>) -> (usize, usize) {
    let n = a.nrows();
    let (mut kl, mut ku) = (0, 0);
    for c in 0..n.saturating_sub(1) {
        for r in 0..n - 1 {
            if a[(r, c)] != 0.0 {
                if r > c {
                    kl = kl.max(r - c);
                } else {
                    ku = ku.max(c - r);
                }
            }
        }
    }
    (kl, ku)
}

impl BandLu {
    /// Factorises the square matrix `a` with lower/upper bandwidths `kl`, `ku` outside
    /// its last row and column (entries beyond them must be zero). `None` when a pivot
    /// is zero or not finite (singular to working precision).
    pub fn new(mut a: DMatrix<f64>, kl: usize, ku: usize) -> Option<Self> {
        let n = a.nrows();
        if n == 0 || a.ncols() != n {
            return None;
        }
        let last = n - 1;
        let mut piv = vec![0; n];
        for k in 0..n {
            let top = if k < last {
                (k + kl).min(last - 1)
            } else {
                last
            };
            let mut p = k;
            for r in k + 1..=top {
                if a[(r, k)].abs() > a[(p, k)].abs() {
                    p = r;
                }
            }
            piv[k] = p;
            if p != k {
                for c in k..n {
                    a.swap((p, c), (k, c));
                }
            }
            let pivot = a[(k, k)];
            if pivot == 0.0 || !pivot.is_finite() {
                return None;
            }
            if k == last {
                break;
            }
            let right = (k + kl + ku).min(last - 1);
            let rows = (k + 1..=top).chain((top < last).then_some(last));
            for r in rows {
                let l = a[(r, k)] / pivot;
                a[(r, k)] = l;
                if l == 0.0 {
                    continue;
                }
                for c in k + 1..=right {
                    let u = a[(k, c)];
                    a[(r, c)] -= l * u;
                }
                let u = a[(k, last)];
                a[(r, last)] -= l * u;
            }
        }
        Some(Self { a, piv, kl, ku })
    }

    fn n(&self) -> usize {
        self.a.nrows()
    }

    /// Rows below the diagonal that column `k`'s multipliers touch.
    fn lower_rows(&self, k: usize) -> impl Iterator<Item = usize> {
        let last = self.n() - 1;
        let top = (k + self.kl).min(last - 1);
        (k + 1..=top).chain((top < last).then_some(last))
    }

    /// Columns right of the diagonal of row `k` of `U`.
    fn upper_cols(&self, k: usize) -> impl Iterator<Item = usize> {
        let last = self.n() - 1;
        let right = (k + self.kl + self.ku).min(last.saturating_sub(1));
        (k + 1..=right).chain((k < last).then_some(last))
    }

    /// Solves `A x = b` in place.
    pub fn solve_mut(&self, b: &mut [f64]) {
        let n = self.n();
        let last = n - 1;
        for k in 0..last {
            b.swap(k, self.piv[k]);
            let bk = b[k];
            for r in self.lower_rows(k) {
                b[r] -= self.a[(r, k)] * bk;
            }
        }
        for k in (0..n).rev() {
            let mut s = b[k];
            for c in self.upper_cols(k) {
                s -= self.a[(k, c)] * b[c];
            }
            b[k] = s / self.a[(k, k)];
        }
    }

    /// Solves `Aᵀ x = b` in place.
    pub fn solve_transpose_mut(&self, b: &mut [f64]) {
        let n = self.n();
        let last = n - 1;
        for k in 0..n {
            b[k] /= self.a[(k, k)];
            let yk = b[k];
            for c in self.upper_cols(k) {
                b[c] -= self.a[(k, c)] * yk;
            }
        }
        for k in (0..last).rev() {
            let mut s = b[k];
            for r in self.lower_rows(k) {
                s -= self.a[(r, k)] * b[r];
            }
            b[k] = s;
            b.swap(k, self.piv[k]);
        }
    }

    /// Estimates of the smallest singular value of `A` by inverse iteration on
    /// `(AᵀA)⁻¹` (`iterations` steps from a fixed start vector).
    pub fn min_singular_value(&self, iterations: usize) -> f64 {
        let n = self.n();
        let mut x: Vec<f64> = (0..n).map(|i| 1.0 + 0.1 * (i % 7) as f64).collect();
        let mut growth = 0.0;
        for _ in 0..iterations.max(1) {
            let nx = norm(&x);
            if !(nx > 0.0 && nx.is_finite()) {
                return 0.0;
            }
            x.iter_mut().for_each(|v| *v /= nx);
            self.solve_transpose_mut(&mut x);
            self.solve_mut(&mut x);
            growth = norm(&x);
        }
        if growth > 0.0 && growth.is_finite() {
            1.0 / growth.sqrt()
        } else {
            0.0
        }
    }
}

/// Largest singular value of `a` by power iteration on `AᵀA`.
pub fn max_singular_value(a: &DMatrix<f64>, iterations: usize) -> f64 {
    let n = a.ncols();
    let mut x = nalgebra::DVector::from_fn(n, |i, _| 1.0 + 0.1 * (i % 5) as f64);
    let mut s = 0.0;
    for _ in 0..iterations.max(1) {
        let nx = x.norm();
        if !(nx > 0.0 && nx.is_finite()) {
            return 0.0;
        }
        x /= nx;
        let y = a * &x;
        x = a.tr_mul(&y);
        s = x.norm().sqrt();
    }
    s
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random block-bidiagonal matrix with a dense last column.
    fn shooting_like(n: usize, seed: u64) -> DMatrix<f64> {
        let mut u = crate::plan::intercept::cases::uniform_sequence(seed);
        let mut rnd = || u() - 0.5;
        let mut a = DMatrix::zeros(n, n);
        for r in 0..n {
            for c in r.saturating_sub(5)..(r + 4).min(n) {
                a[(r, c)] = rnd();
            }
            a[(r, n - 1)] = rnd();
        }
        a
    }

    #[test]
    fn banded_solves_match_dense_ones() {
        for (n, seed) in [(7, 1), (30, 2), (61, 3)] {
            let a = shooting_like(n, seed);
            let (kl, ku) = bandwidths(&a);
            assert!(kl <= 5 && ku <= 3);
            let lu = BandLu::new(a.clone(), kl, ku).unwrap();
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let mut x = b.clone();
            lu.solve_mut(&mut x);
            let r = &a * nalgebra::DVector::from_column_slice(&x);
            for (ri, bi) in r.iter().zip(&b) {
                assert!((ri - bi).abs() < 1e-9, "A x = b: {ri} vs {bi}");
            }
            let mut y = b.clone();
            lu.solve_transpose_mut(&mut y);
            let r = a.tr_mul(&nalgebra::DVector::from_column_slice(&y));
            for (ri, bi) in r.iter().zip(&b) {
                assert!((ri - bi).abs() < 1e-9, "Aᵀ y = b: {ri} vs {bi}");
            }
            let sv = a.clone().singular_values();
            let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
            let smax = sv.iter().cloned().fold(0.0_f64, f64::max);
            let est_min = lu.min_singular_value(200);
            let est_max = max_singular_value(&a, 200);
            assert!((est_min - smin).abs() < 1e-3 * smin, "{est_min} vs {smin}");
            assert!((est_max - smax).abs() < 1e-3 * smax, "{est_max} vs {smax}");
        }
    }

    #[test]
    fn singular_matrices_are_refused() {
        let a = DMatrix::<f64>::zeros(4, 4);
        assert!(BandLu::new(a, 1, 1).is_none());
    }
}
