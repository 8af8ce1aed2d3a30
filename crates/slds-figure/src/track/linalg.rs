//! Small dense kernels for the trackers: Cholesky, solves and an EKF update in
//! Joseph form, all on row-major slices with caller-owned workspaces.

/// In-place lower Cholesky factor of the `n × n` row-major SPD matrix `a`
/// (upper triangle zeroed). `Err(pivot)` when not positive definite.
pub(crate) fn cholesky(a: &mut [f64], n: usize) -> Result<(), usize> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
        for k in j + 1..n {
            a[j * n + k] = 0.0;
        }
    }
    Ok(())
}

/// Solves `L Lᵀ x = b` in place given the factor `l`.
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut v = b[i];
        for k in 0..i {
            v -= l[i * n + k] * b[k];
        }
        b[i] = v / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for k in i + 1..n {
            v -= l[k * n + i] * b[k];
        }
        b[i] = v / l[i * n + i];
    }
}

/// Buffers of [`ekf_update`] for state dimension `p` and measurement dimension `m`.
#[derive(Clone, Debug)]
pub(crate) struct EkfWs {
    p: usize,
    m: usize,
    pht: Vec<f64>,
    s: Vec<f64>,
    kt: Vec<f64>,
    col: Vec<f64>,
    w: Vec<f64>,
    a: Vec<f64>,
    ap: Vec<f64>,
}

impl EkfWs {
    pub(crate) fn new(p: usize, m: usize) -> Self {
        EkfWs {
            p,
            m,
            pht: vec![0.0; p * m],
            s: vec![0.0; m * m],
            kt: vec![0.0; m * p],
            col: vec![0.0; m],
            w: vec![0.0; m],
            a: vec![0.0; p * p],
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
    for a in 0..p {
        for k in 0..m {
            let mut v = 0.0;
            for b in 0..p {
                v += cov[a * p + b] * h[k * p + b];
            }
            ws.pht[a * m + k] = v;
        }
    }
    // S = H P Hᵀ + R
    for k in 0..m {
        for l in 0..=k {
            let mut v = 0.0;
            for a in 0..p {
                v += h[k * p + a] * ws.pht[a * m + l];
            }
            ws.s[k * m + l] = v;
            ws.s[l * m + k] = v;
        }
        ws.s[k * m + k] += rdiag[k];
    }
    cholesky(&mut ws.s, m)?;
    let logdet: f64 = (0..m).map(|k| 2.0 * ws.s[k * m + k].ln()).sum();
    ws.w.copy_from_slice(nu);
    chol_solve(&ws.s, m, &mut ws.w);
    let mahal: f64 = nu.iter().zip(&ws.w).map(|(a, b)| a * b).sum();
    for a in 0..p {
        let mut v = 0.0;
        for k in 0..m {
            v += ws.pht[a * m + k] * ws.w[k];
        }
        mean[a] += v;
    }
    // Kᵀ = S⁻¹ (PHᵀ)ᵀ, column by column of PHᵀᵀ (i.e. per state index a).
    for a in 0..p {
        for k in 0..m {
            ws.col[k] = ws.pht[a * m + k];
        }
        chol_solve(&ws.s, m, &mut ws.col);
        for k in 0..m {
            ws.kt[k * p + a] = ws.col[k];
        }
    }
    // A = I − K H
    for a in 0..p {
        for b in 0..p {
            let mut v = if a == b { 1.0 } else { 0.0 };
            for k in 0..m {
                v -= ws.kt[k * p + a] * h[k * p + b];
            }
            ws.a[a * p + b] = v;
        }
    }
    // AP = A·P, then P' = AP·Aᵀ + K R Kᵀ
    for a in 0..p {
        for b in 0..p {
            let mut v = 0.0;
            for c in 0..p {
                v += ws.a[a * p + c] * cov[c * p + b];
            }
            ws.ap[a * p + b] = v;
        }
    }
    for a in 0..p {
        for b in 0..=a {
            let mut v = 0.0;
            for c in 0..p {
                v += ws.ap[a * p + c] * ws.a[b * p + c];
            }
            for k in 0..m {
                v += ws.kt[k * p + a] * rdiag[k] * ws.kt[k * p + b];
            }
            cov[a * p + b] = v;
            cov[b * p + a] = v;
        }
    }
    Ok(-0.5 * (mahal + logdet + m as f64 * (2.0 * std::f64::consts::PI).ln()))
}
