//! The trackers' EKF measurement update in Joseph form, built on the dense
//! row-major kernels of [`slds_gauss::dense`] with a caller-owned workspace.

use slds_gauss::dense::{
    add_outer_slice, cholesky_slice, matmul_slice, matmul_tn_slice, matvec_slice,
    solve_lower_slice, solve_lower_t_slice, symmetrise_slice, transpose_slice,
};

/// Solves `L Lᵀ x = b` in place for `b` of shape `n × ncols` given the lower
/// Cholesky factor `l` (`n × n`).
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &mut [f64], ncols: usize) {
    solve_lower_slice(l, n, b, ncols);
    solve_lower_t_slice(l, n, b, ncols);
}

/// Buffers of [`ekf_update`] for state dimension `p` and measurement dimension `m`.
#[derive(Clone, Debug)]
pub(crate) struct EkfWs {
    p: usize,
    m: usize,
    ht: Vec<f64>,
    pht: Vec<f64>,
    s: Vec<f64>,
    ls: Vec<f64>,
    kt: Vec<f64>,
    w: Vec<f64>,
    dx: Vec<f64>,
    a: Vec<f64>,
    at: Vec<f64>,
    ap: Vec<f64>,
}

impl EkfWs {
    pub(crate) fn new(p: usize, m: usize) -> Self {
        EkfWs {
            p,
            m,
            ht: vec![0.0; p * m],
            pht: vec![0.0; p * m],
            s: vec![0.0; m * m],
            ls: vec![0.0; m * m],
            kt: vec![0.0; m * p],
            w: vec![0.0; m],
            dx: vec![0.0; p],
            a: vec![0.0; p * p],
            at: vec![0.0; p * p],
            ap: vec![0.0; p * p],
        }
    }
}

/// EKF measurement update of `(mean, cov)` (`p`, `p × p`) with innovation
/// `nu = y − h(mean)` (`m`), Jacobian `h` (`m × p`, row-major) and diagonal
/// noise `rdiag`. Covariance in Joseph form, re-symmetrised. Returns the
/// innovation log-likelihood `log N(nu; 0, H P Hᵀ + R)`, or `Err(pivot)` when
/// the innovation covariance is not positive definite.
pub(crate) fn ekf_update(
    ws: &mut EkfWs,
    mean: &mut [f64],
    cov: &mut [f64],
    nu: &[f64],
    h: &[f64],
    rdiag: &[f64],
) -> Result<f64, usize> {
    let (p, m) = (ws.p, ws.m);
    // PHᵀ (p × m)
    transpose_slice(h, m, p, &mut ws.ht);
    matmul_slice(cov, &ws.ht, &mut ws.pht, p, p, m);
    // S = H P Hᵀ + R
    matmul_slice(h, &ws.pht, &mut ws.s, m, p, m);
    symmetrise_slice(&mut ws.s, m);
    for k in 0..m {
        ws.s[k * m + k] += rdiag[k];
    }
    cholesky_slice(&ws.s, m, &mut ws.ls)?;
    let logdet: f64 = (0..m).map(|k| 2.0 * ws.ls[k * m + k].ln()).sum();
    ws.w.copy_from_slice(nu);
    chol_solve(&ws.ls, m, &mut ws.w, 1);
    let mahal: f64 = nu.iter().zip(&ws.w).map(|(a, b)| a * b).sum();
    matvec_slice(&ws.pht, &ws.w, &mut ws.dx, p, m);
    for (x, d) in mean.iter_mut().zip(&ws.dx) {
        *x += d;
    }
    // Kᵀ = S⁻¹ (PHᵀ)ᵀ (m × p)
    transpose_slice(&ws.pht, p, m, &mut ws.kt);
    chol_solve(&ws.ls, m, &mut ws.kt, p);
    // A = I − K H, with K H = (Kᵀ)ᵀ H
    matmul_tn_slice(&ws.kt, h, &mut ws.a, m, p, p);
    for v in ws.a.iter_mut() {
        *v = -*v;
    }
    for a in 0..p {
        ws.a[a * p + a] += 1.0;
    }
    // P' = A P Aᵀ + K R Kᵀ
    matmul_slice(&ws.a, cov, &mut ws.ap, p, p, p);
    transpose_slice(&ws.a, p, p, &mut ws.at);
    matmul_slice(&ws.ap, &ws.at, cov, p, p, p);
    for k in 0..m {
        let kk = &ws.kt[k * p..(k + 1) * p];
        add_outer_slice(cov, rdiag[k], kk, kk);
    }
    symmetrise_slice(cov, p);
    Ok(-0.5 * (mahal + logdet + m as f64 * (2.0 * std::f64::consts::PI).ln()))
}
