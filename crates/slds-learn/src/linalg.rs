//! Small dense helpers on row-major slices: SPD solves by Cholesky, and a
//! symmetric eigenvalue floor (LAPACK's symmetric eigensolver through
//! ndarray-linalg). No explicit inverses.

use slds_gauss::dense::{cholesky_slice, solve_lower_slice, solve_lower_t_slice, symmetrise_slice};

/// `F = G H⁻¹` for `g: r × k`, SPD `h: k × k`, by a Cholesky solve of `H Fᵀ = Gᵀ`.
/// `Err(pivot)` if `h` is not positive definite.
pub(crate) fn solve_right_spd(g: &[f64], r: usize, h: &[f64], k: usize) -> Result<Vec<f64>, usize> {
    let mut l = vec![0.0; k * k];
    cholesky_slice(h, k, &mut l)?;
    // b = gᵀ (k × r)
    let mut b = vec![0.0; k * r];
    for i in 0..r {
        for j in 0..k {
            b[j * r + i] = g[i * k + j];
        }
    }
    solve_lower_slice(&l, k, &mut b, r);
    solve_lower_t_slice(&l, k, &mut b, r);
    let mut f = vec![0.0; r * k];
    for i in 0..r {
        for j in 0..k {
            f[i * k + j] = b[j * r + i];
        }
    }
    Ok(f)
}

/// Eigen-decomposition of a symmetric `n × n` matrix by LAPACK (`dsyevd` through
/// ndarray-linalg's `Eigh`, lower triangle): returns `(eigenvalues ascending,
/// eigenvectors as columns of a row-major n × n matrix)`, or `None` when LAPACK
/// fails (non-finite input).
pub(crate) fn sym_eig(a: &[f64], n: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    use ndarray_linalg::{Eigh, UPLO};
    let mut m = a[..n * n].to_vec();
    symmetrise_slice(&mut m, n);
    let m = ndarray::Array2::from_shape_vec((n, n), m).ok()?;
    let (vals, vecs) = m.eigh(UPLO::Lower).ok()?;
    if !vals.iter().chain(vecs.iter()).all(|v| v.is_finite()) {
        return None;
    }
    Some((vals.to_vec(), vecs.iter().copied().collect()))
}

/// Symmetrise `a` in place and raise its eigenvalues to at least `floor`.
/// The matrix is left untouched (bit for bit, after symmetrisation) when its
/// Cholesky factorisation succeeds and every eigenvalue is already `≥ floor`.
/// Returns the smallest eigenvalue after flooring (an estimate when untouched),
/// or NaN (leaving `a` symmetrised) when the eigen-decomposition fails on
/// non-finite input.
pub(crate) fn eig_floor(a: &mut [f64], n: usize, floor: f64) -> f64 {
    symmetrise_slice(a, n);
    let Some((vals, vecs)) = sym_eig(a, n) else {
        return f64::NAN;
    };
    let min = vals.iter().copied().fold(f64::INFINITY, f64::min);
    if min >= floor && floor >= 0.0 {
        let mut l = vec![0.0; n * n];
        if cholesky_slice(a, n, &mut l).is_ok() || floor == 0.0 {
            return min;
        }
    }
    let lam: Vec<f64> = vals
        .iter()
        .map(|&x| if x < floor { floor } else { x })
        .collect();
    for i in 0..n {
        for j in 0..n {
            let mut s = 0.0;
            for k in 0..n {
                s += vecs[i * n + k] * lam[k] * vecs[j * n + k];
            }
            a[i * n + j] = s;
        }
    }
    symmetrise_slice(a, n);
    lam.iter().copied().fold(f64::INFINITY, f64::min)
}

/// `true` if the symmetric `a` has a Cholesky factor.
pub(crate) fn is_pd(a: &[f64], n: usize) -> bool {
    let mut l = vec![0.0; n * n];
    cholesky_slice(a, n, &mut l).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sym_eig_reconstructs() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let (vals, v) = sym_eig(&a, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| v[i * 3 + k] * vals[k] * v[j * 3 + k]).sum();
                assert!((s - a[i * 3 + j]).abs() < 1e-12);
            }
        }
        let mut b = [1.0, 0.0, 0.0, -1.0];
        let m = eig_floor(&mut b, 2, 0.1);
        assert_eq!(m, 0.1);
        assert!((b[3] - 0.1).abs() < 1e-15 && b[1].abs() < 1e-15);
        // already above the floor: untouched bit for bit
        let mut c = a;
        let m = eig_floor(&mut c, 3, 1e-3);
        assert_eq!(c, a);
        assert!((m - vals[0]).abs() < 1e-14);
        // non-finite input: NaN, no panic
        let mut d = [f64::NAN, 0.0, 0.0, 1.0];
        assert!(eig_floor(&mut d, 2, 0.1).is_nan());
    }

    #[test]
    fn solve_right() {
        let h = [2.0, 0.5, 0.5, 1.0];
        let g = [1.0, 2.0];
        let f = solve_right_spd(&g, 1, &h, 2).unwrap();
        // f h = g
        assert!((f[0] * 2.0 + f[1] * 0.5 - 1.0).abs() < 1e-14);
        assert!((f[0] * 0.5 + f[1] * 1.0 - 2.0).abs() < 1e-14);
    }
}
