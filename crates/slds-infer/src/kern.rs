//! Private small dense kernels on row-major slices (allocation-free).
//!
//! `slds-gauss` provides the public equivalents; the engines keep their own
//! copies here so that they work on the pre-stacked, row-major regime matrices
//! without per-call shape checks (written while `slds-gauss` was being
//! written; see the crate report).

pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5; // ln(2π)

/// Lower Cholesky factor of the `n × n` symmetric `a` (lower triangle read).
/// `Err(pivot)` at the first non-positive or non-finite pivot.
pub(crate) fn cholesky(a: &[f64], n: usize, l: &mut [f64]) -> Result<(), usize> {
    for j in 0..n {
        let mut s = a[j * n + j];
        for k in 0..j {
            s -= l[j * n + k] * l[j * n + k];
        }
        if !(s > 0.0 && s.is_finite()) {
            return Err(j);
        }
        let d = s.sqrt();
        l[j * n + j] = d;
        for k in j + 1..n {
            l[j * n + k] = 0.0;
        }
        let inv = 1.0 / d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            let (head, tail) = l.split_at_mut(i * n);
            let lj = &head[j * n..j * n + j];
            let li = &tail[..j];
            for k in 0..j {
                s -= li[k] * lj[k];
            }
            tail[j] = s * inv;
        }
    }
    Ok(())
}

/// Solve `l x = b` in place, `b: n × nc` row-major.
pub(crate) fn solve_lower(l: &[f64], n: usize, b: &mut [f64], nc: usize) {
    for i in 0..n {
        let (done, rest) = b.split_at_mut(i * nc);
        let bi = &mut rest[..nc];
        for k in 0..i {
            let lik = l[i * n + k];
            if lik != 0.0 {
                let bk = &done[k * nc..(k + 1) * nc];
                for c in 0..nc {
                    bi[c] -= lik * bk[c];
                }
            }
        }
        let inv = 1.0 / l[i * n + i];
        for v in bi.iter_mut() {
            *v *= inv;
        }
    }
}

/// Solve `lᵀ x = b` in place, `b: n × nc` row-major.
pub(crate) fn solve_lower_t(l: &[f64], n: usize, b: &mut [f64], nc: usize) {
    for i in (0..n).rev() {
        let (head, rest) = b.split_at_mut((i + 1) * nc);
        let bi = &mut head[i * nc..];
        for k in i + 1..n {
            let lki = l[k * n + i];
            if lki != 0.0 {
                let bk = &rest[(k - i - 1) * nc..(k - i) * nc];
                for c in 0..nc {
                    bi[c] -= lki * bk[c];
                }
            }
        }
        let inv = 1.0 / l[i * n + i];
        for v in bi.iter_mut() {
            *v *= inv;
        }
    }
}

/// `c = a b`, `a: r × k`, `b: k × cc`.
pub(crate) fn matmul(a: &[f64], b: &[f64], c: &mut [f64], r: usize, k: usize, cc: usize) {
    for i in 0..r {
        let ci = &mut c[i * cc..(i + 1) * cc];
        ci.fill(0.0);
        let ai = &a[i * k..(i + 1) * k];
        for (l, &ail) in ai.iter().enumerate() {
            if ail != 0.0 {
                let bl = &b[l * cc..(l + 1) * cc];
                for j in 0..cc {
                    ci[j] += ail * bl[j];
                }
            }
        }
    }
}

/// `c = a bᵀ`, `a: r × k`, `b: cc × k`.
#[allow(dead_code)]
pub(crate) fn matmul_nt(a: &[f64], b: &[f64], c: &mut [f64], r: usize, k: usize, cc: usize) {
    for i in 0..r {
        let ai = &a[i * k..(i + 1) * k];
        for j in 0..cc {
            let bj = &b[j * k..(j + 1) * k];
            let mut s = 0.0;
            for l in 0..k {
                s += ai[l] * bj[l];
            }
            c[i * cc + j] = s;
        }
    }
}

/// `c = aᵀ b`, `a: k × r`, `b: k × cc`.
pub(crate) fn matmul_tn(a: &[f64], b: &[f64], c: &mut [f64], k: usize, r: usize, cc: usize) {
    c[..r * cc].fill(0.0);
    for l in 0..k {
        let al = &a[l * r..(l + 1) * r];
        let bl = &b[l * cc..(l + 1) * cc];
        for i in 0..r {
            let ali = al[i];
            if ali != 0.0 {
                let ci = &mut c[i * cc..(i + 1) * cc];
                for j in 0..cc {
                    ci[j] += ali * bl[j];
                }
            }
        }
    }
}

/// `(a + aᵀ)/2` in place.
pub(crate) fn symmetrise(a: &mut [f64], n: usize) {
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (a[i * n + j] + a[j * n + i]);
            a[i * n + j] = v;
            a[j * n + i] = v;
        }
    }
}

/// `out += w (m mᵀ)`.
pub(crate) fn add_outer(out: &mut [f64], w: f64, a: &[f64], b: &[f64]) {
    let nb = b.len();
    for (i, &ai) in a.iter().enumerate() {
        let f = w * ai;
        let row = &mut out[i * nb..(i + 1) * nb];
        for j in 0..nb {
            row[j] += f * b[j];
        }
    }
}

/// Scratch for the Kalman kernels with state dimension `n` and observation dimension `m`.
#[derive(Clone, Debug)]
pub(crate) struct Ws {
    n: usize,
    obs: Vec<usize>,
    e: Vec<f64>,
    cp: Vec<f64>,
    s: Vec<f64>,
    l: Vec<f64>,
    ap: Vec<f64>,
    lp: Vec<f64>,
    gt: Vec<f64>,
    tmp: Vec<f64>,
    dm: Vec<f64>,
}

impl Ws {
    pub(crate) fn new(n: usize, m: usize) -> Self {
        Ws {
            n,
            obs: Vec::with_capacity(m),
            e: vec![0.0; m],
            cp: vec![0.0; m * n],
            s: vec![0.0; m * m],
            l: vec![0.0; m * m],
            ap: vec![0.0; n * n],
            lp: vec![0.0; n * n],
            gt: vec![0.0; n * n],
            tmp: vec![0.0; n * n],
            dm: vec![0.0; n],
        }
    }
}

/// `m_out = a m + b`, `p_out = a p aᵀ + q` (symmetrised).
#[allow(clippy::too_many_arguments)]
pub(crate) fn predict(
    ws: &mut Ws,
    m: &[f64],
    p: &[f64],
    a: &[f64],
    b: &[f64],
    q: &[f64],
    m_out: &mut [f64],
    p_out: &mut [f64],
) {
    let n = ws.n;
    for i in 0..n {
        let ai = &a[i * n..(i + 1) * n];
        let mut s = b[i];
        for k in 0..n {
            s += ai[k] * m[k];
        }
        m_out[i] = s;
    }
    matmul(a, p, &mut ws.ap, n, n, n);
    // p_out[i][j] = Σ_k ap[i][k] a[j][k] + q[i][j], lower triangle then mirror
    for i in 0..n {
        let api = &ws.ap[i * n..(i + 1) * n];
        for j in 0..=i {
            let aj = &a[j * n..(j + 1) * n];
            let mut s = 0.0;
            for k in 0..n {
                s += api[k] * aj[k];
            }
            let v = s + 0.5 * (q[i * n + j] + q[j * n + i]);
            p_out[i * n + j] = v;
            p_out[j * n + i] = v;
        }
    }
}

/// Measurement update; NaN entries of `y` are missing. Returns the log-likelihood
/// increment, or `Err(pivot)` if the innovation covariance is not PD.
#[allow(clippy::too_many_arguments)]
pub(crate) fn update(
    ws: &mut Ws,
    m_pred: &[f64],
    p_pred: &[f64],
    y: &[f64],
    c: &[f64],
    d: &[f64],
    r: &[f64],
    m_out: &mut [f64],
    p_out: &mut [f64],
) -> Result<f64, usize> {
    let n = ws.n;
    let mdim = y.len();
    ws.obs.clear();
    for (k, v) in y.iter().enumerate() {
        if !v.is_nan() {
            ws.obs.push(k);
        }
    }
    let k = ws.obs.len();
    if k == 0 {
        m_out[..n].copy_from_slice(&m_pred[..n]);
        p_out[..n * n].copy_from_slice(&p_pred[..n * n]);
        return Ok(0.0);
    }
    for a in 0..k {
        let row = ws.obs[a];
        let cr = &c[row * n..(row + 1) * n];
        let mut s = y[row] - d[row];
        for i in 0..n {
            s -= cr[i] * m_pred[i];
        }
        ws.e[a] = s;
        // cp[a] = c[row] p_pred
        let cpa = &mut ws.cp[a * n..(a + 1) * n];
        cpa.fill(0.0);
        for (i, &ci) in cr.iter().enumerate() {
            if ci != 0.0 {
                let pi = &p_pred[i * n..(i + 1) * n];
                for j in 0..n {
                    cpa[j] += ci * pi[j];
                }
            }
        }
    }
    for a in 0..k {
        let cpa = &ws.cp[a * n..(a + 1) * n];
        for b in 0..=a {
            let rb = ws.obs[b];
            let cb = &c[rb * n..(rb + 1) * n];
            let mut s = 0.0;
            for i in 0..n {
                s += cpa[i] * cb[i];
            }
            let v = s + r[ws.obs[a] * mdim + rb];
            ws.s[a * k + b] = v;
            ws.s[b * k + a] = v;
        }
    }
    cholesky(&ws.s[..k * k], k, &mut ws.l[..k * k])?;
    // X = L⁻¹ (C P), w = L⁻¹ e
    solve_lower(&ws.l[..k * k], k, &mut ws.cp[..k * n], n);
    solve_lower(&ws.l[..k * k], k, &mut ws.e[..k], 1);
    let mut quad = 0.0;
    let mut logdet = 0.0;
    for a in 0..k {
        quad += ws.e[a] * ws.e[a];
        logdet += ws.l[a * k + a].ln();
    }
    m_out[..n].copy_from_slice(&m_pred[..n]);
    p_out[..n * n].copy_from_slice(&p_pred[..n * n]);
    for a in 0..k {
        let xa = &ws.cp[a * n..(a + 1) * n];
        let wa = ws.e[a];
        for i in 0..n {
            m_out[i] += xa[i] * wa;
        }
        for i in 0..n {
            let f = xa[i];
            let row = &mut p_out[i * n..(i + 1) * n];
            for j in 0..n {
                row[j] -= f * xa[j];
            }
        }
    }
    symmetrise(p_out, n);
    Ok(-0.5 * (quad + 2.0 * logdet + k as f64 * LN_2PI))
}

/// One RTS step; `Err(pivot)` if `p_pred` is not PD.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rts(
    ws: &mut Ws,
    m_f: &[f64],
    p_f: &[f64],
    a: &[f64],
    m_pred: &[f64],
    p_pred: &[f64],
    ms_next: &[f64],
    ps_next: &[f64],
    ms_out: &mut [f64],
    ps_out: &mut [f64],
    cross: &mut [f64],
) -> Result<(), usize> {
    let n = ws.n;
    cholesky(p_pred, n, &mut ws.lp)?;
    // Gᵀ = P_pred⁻¹ A P_f
    matmul(a, p_f, &mut ws.gt, n, n, n);
    solve_lower(&ws.lp, n, &mut ws.gt, n);
    solve_lower_t(&ws.lp, n, &mut ws.gt, n);
    for i in 0..n {
        ws.dm[i] = ms_next[i] - m_pred[i];
    }
    ms_out[..n].copy_from_slice(&m_f[..n]);
    for k in 0..n {
        let gk = &ws.gt[k * n..(k + 1) * n];
        let dk = ws.dm[k];
        for i in 0..n {
            ms_out[i] += gk[i] * dk;
        }
    }
    // D = ps_next - p_pred ; tmp = D Gᵀ ; ps = p_f + G tmp = p_f + gtᵀ tmp
    for i in 0..n * n {
        ws.ap[i] = ps_next[i] - p_pred[i];
    }
    matmul(&ws.ap, &ws.gt, &mut ws.tmp, n, n, n);
    matmul_tn(&ws.gt, &ws.tmp, ps_out, n, n, n);
    for i in 0..n * n {
        ps_out[i] += p_f[i];
    }
    symmetrise(ps_out, n);
    matmul(ps_next, &ws.gt, cross, n, n, n);
    Ok(())
}

/// Moment matching: `weights` (sum 1, zeros skipped), `means: K × n`, `covs: K × n × n`.
pub(crate) fn collapse(
    weights: &[f64],
    means: &[f64],
    covs: &[f64],
    n: usize,
    m: &mut [f64],
    p: &mut [f64],
) {
    m[..n].fill(0.0);
    p[..n * n].fill(0.0);
    for (k, &w) in weights.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        let mk = &means[k * n..(k + 1) * n];
        for i in 0..n {
            m[i] += w * mk[i];
        }
    }
    for (k, &w) in weights.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        let mk = &means[k * n..(k + 1) * n];
        let pk = &covs[k * n * n..(k + 1) * n * n];
        for i in 0..n {
            let di = mk[i] - m[i];
            let row = &mut p[i * n..(i + 1) * n];
            let pr = &pk[i * n..(i + 1) * n];
            for j in 0..n {
                row[j] += w * (pr[j] + di * (mk[j] - m[j]));
            }
        }
    }
    symmetrise(p, n);
}

/// `log Σ exp(v)` with max-shift (`-inf` for an empty or all `-inf` input).
pub(crate) fn logsumexp(v: &[f64]) -> f64 {
    let mx = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if mx == f64::NEG_INFINITY {
        return mx;
    }
    mx + v.iter().map(|x| (x - mx).exp()).sum::<f64>().ln()
}

/// Softmax of `v` into `out` (uniform if all `-inf`).
pub(crate) fn softmax(v: &[f64], out: &mut [f64]) {
    let mx = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if mx == f64::NEG_INFINITY {
        let u = 1.0 / v.len() as f64;
        out[..v.len()].fill(u);
        return;
    }
    let mut s = 0.0;
    for (o, &x) in out.iter_mut().zip(v) {
        *o = (x - mx).exp();
        s += *o;
    }
    for o in out[..v.len()].iter_mut() {
        *o /= s;
    }
}
