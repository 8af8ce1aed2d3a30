//! Small dense helpers on row-major slices: SPD solves by Cholesky, and a
//! symmetric eigenvalue floor (cyclic Jacobi). No explicit inverses.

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

/// Eigen-decomposition of a symmetric `n × n` matrix by cyclic Jacobi rotations:
/// returns `(eigenvalues, eigenvectors as columns of a row-major n × n matrix)`.
pub(crate) fn sym_eig(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut m = a[..n * n].to_vec();
    symmetrise_slice(&mut m, n);
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let scale: f64 = m.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i * n + j] * m[i * n + j])
            .sum::<f64>()
            .sqrt();
        if off <= 1e-15 * scale || off == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let app = m[p * n + p];
                let aqq = m[q * n + q];
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let mkp = m[k * n + p];
                    let mkq = m[k * n + q];
                    m[k * n + p] = c * mkp - s * mkq;
                    m[k * n + q] = s * mkp + c * mkq;
                }
                for k in 0..n {
                    let mpk = m[p * n + k];
                    let mqk = m[q * n + k];
                    m[p * n + k] = c * mpk - s * mqk;
                    m[q * n + k] = s * mpk + c * mqk;
                }
                for k in 0..n {
                    let vkp = v[k * n + p];
                    let vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| m[i * n + i]).collect(), v)
}

/// Symmetrise `a` in place and raise its eigenvalues to at least `floor`.
/// The matrix is left untouched (bit for bit, after symmetrisation) when its
/// Cholesky factorisation succeeds and every eigenvalue is already `≥ floor`.
/// Returns the smallest eigenvalue after flooring (an estimate when untouched).
pub(crate) fn eig_floor(a: &mut [f64], n: usize, floor: f64) -> f64 {
    symmetrise_slice(a, n);
    let (vals, vecs) = sym_eig(a, n);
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
    fn jacobi_reconstructs() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0];
        let (vals, v) = sym_eig(&a, 3);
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
