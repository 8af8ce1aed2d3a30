//! Thin adapters from the engines' row-major buffers to the `slds-gauss`
//! slice kernels (size-specialised, AVX2-multiversioned, allocation-free),
//! plus the SLDS-specific log-space helpers.
//!
//! The engines size every buffer at construction, so the shape errors of the
//! slice kernels cannot occur here; numerical failures are reported as the
//! failing pivot (`Err(pivot)`) and given context (time step, regime) by the
//! callers.

use slds_gauss::{dense, GaussError, KalmanWorkspace};

pub(crate) use slds_gauss::LN_2PI;

pub(crate) use dense::{
    add_outer_slice as add_outer, cholesky_slice as cholesky, matmul_slice as matmul,
    matmul_tn_slice as matmul_tn, solve_lower_slice as solve_lower,
    solve_lower_t_slice as solve_lower_t, symmetrise_slice as symmetrise,
};

const SIZED: &str = "engine buffers are sized at construction";

/// Pivot of a numerical failure of a slice kernel.
fn pivot(e: GaussError) -> usize {
    match e {
        GaussError::InnovationNotPositiveDefinite { pivot, .. }
        | GaussError::PredictedNotPositiveDefinite { pivot, .. } => pivot,
        other => panic!("{SIZED}: {other}"),
    }
}

/// Scratch for the Kalman kernels with state dimension `n` and observation dimension `m`.
#[derive(Clone, Debug)]
pub(crate) struct Ws {
    n: usize,
    kw: KalmanWorkspace,
}

impl Ws {
    pub(crate) fn new(n: usize, m: usize) -> Self {
        Ws {
            n,
            kw: KalmanWorkspace::new(n, m),
        }
    }
}

/// `m_out = a m + b`, `p_out = a p aᵀ + q` (symmetrised), with the
/// precomputed transpose `at = aᵀ` (if given).
#[allow(clippy::too_many_arguments)]
pub(crate) fn predict_t(
    ws: &mut Ws,
    m: &[f64],
    p: &[f64],
    a: &[f64],
    at: Option<&[f64]>,
    b: &[f64],
    q: &[f64],
    m_out: &mut [f64],
    p_out: &mut [f64],
) {
    slds_gauss::predict_slice(m, p, a, at, b, q, ws.n, m_out, p_out, &mut ws.kw).expect(SIZED)
}

/// Companion-form predict for a stacked order-`order` state (base dimension
/// `n`): `a_top = [A_1 … A_order]` (`n × n·order`), its transpose, `b`, `q`
/// of the base state (see [`slds_gauss::predict_companion_slice`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn predict_companion(
    ws: &mut Ws,
    m: &[f64],
    p: &[f64],
    a_top: &[f64],
    at_top: &[f64],
    b: &[f64],
    q: &[f64],
    n: usize,
    order: usize,
    m_out: &mut [f64],
    p_out: &mut [f64],
) {
    slds_gauss::predict_companion_slice(
        m,
        p,
        a_top,
        Some(at_top),
        b,
        q,
        n,
        order,
        m_out,
        p_out,
        &mut ws.kw,
    )
    .expect(SIZED)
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
    update_t(ws, m_pred, p_pred, y, c, None, d, r, m_out, p_out)
}

/// [`update`] with the precomputed transpose `ct = cᵀ` (if given).
#[allow(clippy::too_many_arguments)]
pub(crate) fn update_t(
    ws: &mut Ws,
    m_pred: &[f64],
    p_pred: &[f64],
    y: &[f64],
    c: &[f64],
    ct: Option<&[f64]>,
    d: &[f64],
    r: &[f64],
    m_out: &mut [f64],
    p_out: &mut [f64],
) -> Result<f64, usize> {
    slds_gauss::update_slice(
        m_pred, p_pred, y, c, ct, d, r, ws.n, m_out, p_out, &mut ws.kw,
    )
    .map_err(pivot)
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
    slds_gauss::rts_slice(
        m_f, p_f, a, m_pred, p_pred, ms_next, ps_next, ws.n, ms_out, ps_out, cross, &mut ws.kw,
    )
    .map_err(pivot)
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
    slds_gauss::collapse_slice(weights, means, covs, n, m, p).expect(SIZED)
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
