//! Chain inference given a `T × S` matrix of per-state log-likelihoods:
//! forward filtering, forward–backward smoothing, Viterbi, and forward-filtering
//! backward-sampling (FFBS).
//!
//! # Numerics
//!
//! **Fast path: scaled recursion.** At each step the predicted state
//! distribution `p_t = α_{t-1} Z` (with `p_0 = pi0`) is multiplied by
//! `exp(ℓ_t[i] − m_t)` with the shift `m_t = max_{i: p_t[i] > 0} ℓ_t[i]`, and the
//! result is normalised; `log p(y_t | y_{0:t-1}) = m_t + ln c_t`. The backward
//! pass uses the filtered probabilities only (the "α–γ" form, the discrete
//! analogue of the RTS smoother):
//! `ξ_t[j, i] = α_t[j] Z[j, i] γ_{t+1}[i] / p_{t+1}[i]`, `γ_t[j] = Σ_i ξ_t[j, i]`;
//! it never touches the emissions again, and `Σ_i γ_t[i] = 1` at every `t` up to
//! round-off. This is `O(T S²)` multiply–adds and `T S` exponentials.
//!
//! **Exact fallback: log space.** Linear scaling can only represent ratios of
//! filtered probabilities down to ~1e-308. That is harmless when every entry of
//! `Z` is at least `1e-20` (a flushed state changes the next prediction by a
//! relative `S·1e-280/1e-20` at most), but with zeros in `Z` a flushed state can
//! be the only way to reach the states that later explain the data. So when `Z`
//! has zeros and some non-zero filtered or predicted probability falls below
//! `1e-280`, or when `Z` has positive entries below `1e-20`, the whole sequence is
//! redone in log space with max-shifted log-sum-exp (forward and backward),
//! which is exact at any range, at `O(T S²)` exponentials.

use ndarray::{Array1, Array2, Array3, ArrayView2, CowArray, Ix2};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::chain::sample_categorical;
use crate::{MarkovChain, MarkovError};

/// Options for [`forward_backward`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FbOptions {
    /// Also return the per-step pairwise marginals `(T-1) × S × S`.
    /// `expected_transitions` is always computed.
    pub pairwise: bool,
}

/// The posterior over the state path, as returned by [`forward_backward`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Posterior {
    /// `T × S`: `marginals[[t, i]] = P(s_t = i | Y)`.
    pub marginals: Array2<f64>,
    /// `S × S`: `Σ_{t=0}^{T-2} P(s_t = j, s_{t+1} = i | Y)` at `[[j, i]]`.
    pub expected_transitions: Array2<f64>,
    /// `(T-1) × S × S`: `[[t, j, i]] = P(s_t = j, s_{t+1} = i | Y)`, only when
    /// [`FbOptions::pairwise`] was set.
    pub pairwise: Option<Array3<f64>>,
    /// `log p(Y)` (natural log).
    pub log_likelihood: f64,
}

impl Default for Posterior {
    fn default() -> Self {
        Posterior {
            marginals: Array2::zeros((0, 0)),
            expected_transitions: Array2::zeros((0, 0)),
            pairwise: None,
            log_likelihood: f64::NEG_INFINITY,
        }
    }
}

/// The output of [`forward_filter`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Filtered {
    /// `T × S`: `filtered[[t, i]] = P(s_t = i | y_{0:t})`.
    pub filtered: Array2<f64>,
    /// `T`: `log p(y_t | y_{0:t-1})` (for `t = 0`, `log p(y_0)`).
    pub log_norms: Array1<f64>,
    /// `log p(Y) = Σ_t log_norms[t]`.
    pub log_likelihood: f64,
}

/// Validate `log_lik` against the chain and return it in standard layout
/// (borrowed when it already is).
fn check_log_lik<'a>(
    chain: &MarkovChain,
    log_lik: ArrayView2<'a, f64>,
) -> Result<CowArray<'a, f64, Ix2>, MarkovError> {
    let s = chain.num_states();
    let (t, cols) = log_lik.dim();
    if t == 0 {
        return Err(MarkovError::EmptySequence { sequence: 0 });
    }
    if cols != s {
        return Err(MarkovError::ShapeMismatch {
            param: "log_lik",
            expected: vec![t, s],
            found: vec![t, cols],
        });
    }
    let bad = |v: f64| v.is_nan() || v == f64::INFINITY;
    if log_lik.iter().any(|&v| bad(v)) {
        for ((r, c), &v) in log_lik.indexed_iter() {
            if bad(v) {
                return Err(MarkovError::NonFinite {
                    param: "log_lik",
                    row: Some(r),
                    col: c,
                    value: v,
                });
            }
        }
    }
    if log_lik.is_standard_layout() {
        Ok(CowArray::from(log_lik))
    } else {
        Ok(CowArray::from(log_lik.as_standard_layout().into_owned()))
    }
}

/// Smallest value a non-zero scaled probability may take on the fast path; below
/// it the forward pass is redone in log space (see the module docs).
const TINY: f64 = 1e-280;
/// Chains with a positive transition probability below this always use the
/// log-space path (products with [`TINY`] would leave the normal range).
const TINY_Z: f64 = 1e-20;

/// `pred = alpha · Z` (row vector times row-stochastic matrix).
#[inline(always)]
fn predict(alpha: &[f64], z: &[f64], pred: &mut [f64]) {
    let s = alpha.len();
    pred.fill(0.0);
    for (j, &a) in alpha.iter().enumerate() {
        if a != 0.0 {
            let row = &z[j * s..(j + 1) * s];
            for (p, &zji) in pred.iter_mut().zip(row) {
                *p += a * zji;
            }
        }
    }
}

/// Outcome of one scaled forward step.
enum Step {
    /// `ln Σ_i pred[i] exp(ll[i])`.
    Ok(f64),
    /// `p(y_t | y_{0:t-1}) = 0`.
    Impossible,
    /// A non-zero probability left the safe range: use the log-space path.
    Underflow,
}

/// One scaled forward step: `out ∝ pred ⊙ exp(ll)`, normalised.
#[inline(always)]
fn update(pred: &[f64], ll: &[f64], out: &mut [f64], check_loss: bool) -> Step {
    let mut m = f64::NEG_INFINITY;
    for (&p, &l) in pred.iter().zip(ll) {
        if p > 0.0 {
            if p < TINY {
                return Step::Underflow;
            }
            if l > m {
                m = l;
            }
        }
    }
    if m == f64::NEG_INFINITY {
        return Step::Impossible;
    }
    let mut c = 0.0;
    for ((o, &p), &l) in out.iter_mut().zip(pred).zip(ll) {
        let v = p * (l - m).exp();
        *o = v;
        c += v;
    }
    // c ≥ (the pred of the arg-max state) ≥ TINY.
    let inv = 1.0 / c;
    let mut lost = false;
    if check_loss {
        for ((o, &p), &l) in out.iter_mut().zip(pred).zip(ll) {
            *o *= inv;
            lost |= *o < TINY && p > 0.0 && l > f64::NEG_INFINITY;
        }
    } else {
        out.iter_mut().for_each(|o| *o *= inv);
    }
    if lost {
        Step::Underflow
    } else {
        Step::Ok(m + c.ln())
    }
}

/// `ln Σ exp(v)` with max-shift (`-inf` for an empty or all `-inf` input).
#[inline]
fn log_sum_exp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = v.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Scratch buffers of the forward pass.
#[derive(Clone, Debug, Default)]
struct Scratch {
    /// `T × S` predicted distributions `p_t` (fast path).
    preds: Vec<f64>,
    pred: Vec<f64>,
    ratio: Vec<f64>,
    /// `Zᵀ` (fast path) or `ln Zᵀ` (log path), row-major.
    zt: Vec<f64>,
    /// `Σ_t α_t ⊗ r_{t+1}` (fast path).
    outer: Vec<f64>,
}

impl Scratch {
    fn prepare(&mut self, s: usize, t_len: usize) {
        self.preds.resize(s * t_len, 0.0);
        self.pred.resize(s, 0.0);
        self.ratio.resize(s, 0.0);
        self.zt.resize(s * s, 0.0);
        self.outer.resize(s * s, 0.0);
    }
}

/// Forward pass into `alpha` (`T × S`, row-major) and `log_norms` (`T`).
/// Returns `(log p(Y), is_log)`: when `is_log`, `alpha` holds `ln α`.
fn forward_pass(
    chain: &MarkovChain,
    ll: &[f64],
    alpha: &mut [f64],
    log_norms: &mut [f64],
    scratch: &mut Scratch,
) -> Result<(f64, bool), MarkovError> {
    let s = chain.num_states();
    let t_len = ll.len() / s;
    let z = chain.transition().as_slice().expect("standard layout");
    let pi0 = chain.pi0().as_slice().expect("contiguous");
    let preds = &mut scratch.preds;
    let tiny_z = z.iter().any(|&v| v > 0.0 && v < TINY_Z);
    // With every Z entry ≥ TINY_Z, a filtered probability flushed below TINY
    // changes the next prediction by a relative S·TINY/TINY_Z at most, so losses
    // only need checking when Z has zeros.
    let check_loss = z.contains(&0.0);
    if !tiny_z {
        let mut total = 0.0;
        let mut underflow = false;
        for t in 0..t_len {
            let pred = &mut preds[t * s..(t + 1) * s];
            if t == 0 {
                pred.copy_from_slice(pi0);
            } else {
                predict(&alpha[(t - 1) * s..t * s], z, pred);
            }
            let out = &mut alpha[t * s..(t + 1) * s];
            match update(pred, &ll[t * s..(t + 1) * s], out, check_loss) {
                Step::Ok(lc) => {
                    log_norms[t] = lc;
                    total += lc;
                }
                Step::Impossible => {
                    return Err(MarkovError::ImpossibleObservations { sequence: 0, t })
                }
                Step::Underflow => {
                    underflow = true;
                    break;
                }
            }
        }
        if !underflow {
            return Ok((total, false));
        }
    }
    // Log-space path.
    let lzt = &mut scratch.zt;
    let log_z = chain.log_transition();
    for j in 0..s {
        for i in 0..s {
            lzt[i * s + j] = log_z[[j, i]];
        }
    }
    let mut total = 0.0;
    for t in 0..t_len {
        let (prev, rest) = alpha.split_at_mut(t * s);
        let out = &mut rest[..s];
        let llt = &ll[t * s..(t + 1) * s];
        if t == 0 {
            for ((o, &lp), &l) in out.iter_mut().zip(chain.log_pi0()).zip(llt) {
                *o = lp + l;
            }
        } else {
            let la = &prev[(t - 1) * s..];
            for (i, (o, &l)) in out.iter_mut().zip(llt).enumerate() {
                let col = &lzt[i * s..(i + 1) * s];
                *o = log_sum_exp(la.iter().zip(col).map(|(a, b)| a + b)) + l;
            }
        }
        let lc = log_sum_exp(out.iter().copied());
        if lc == f64::NEG_INFINITY {
            return Err(MarkovError::ImpossibleObservations { sequence: 0, t });
        }
        out.iter_mut().for_each(|o| *o -= lc);
        log_norms[t] = lc;
        total += lc;
    }
    Ok((total, true))
}

/// Forward filtering only: filtered marginals and per-step predictive log
/// normalisers. `log_lik` is `T × S` with `log_lik[[t, i]] = log p(y_t | s_t = i)`;
/// `-inf` entries are allowed, `NaN`/`+inf` are errors.
pub fn forward_filter(
    chain: &MarkovChain,
    log_lik: ArrayView2<f64>,
) -> Result<Filtered, MarkovError> {
    let ll = check_log_lik(chain, log_lik)?;
    let (t, s) = ll.dim();
    let mut filtered = Array2::zeros((t, s));
    let mut log_norms = Array1::zeros(t);
    let mut scratch = Scratch::default();
    scratch.prepare(s, t);
    let (log_likelihood, is_log) = forward_pass(
        chain,
        ll.as_slice().expect("standard layout"),
        filtered.as_slice_mut().expect("owned"),
        log_norms.as_slice_mut().expect("owned"),
        &mut scratch,
    )?;
    if is_log {
        filtered.mapv_inplace(f64::exp);
    }
    Ok(Filtered {
        filtered,
        log_norms,
        log_likelihood,
    })
}

/// A reusable forward–backward workspace: after the first call with a given
/// `(T, S)`, [`ForwardBackward::run`] allocates nothing (unless `log_lik` is not in
/// standard layout, in which case it is copied once per call).
#[derive(Clone, Debug, Default)]
pub struct ForwardBackward {
    post: Posterior,
    log_norms: Vec<f64>,
    scratch: Scratch,
}

impl ForwardBackward {
    /// An empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// Run forward–backward; the result stays in the workspace and is returned
    /// by reference. Same contract as [`forward_backward`].
    pub fn run(
        &mut self,
        chain: &MarkovChain,
        log_lik: ArrayView2<f64>,
        opts: &FbOptions,
    ) -> Result<&Posterior, MarkovError> {
        let ll = check_log_lik(chain, log_lik)?;
        let (t_len, s) = ll.dim();
        let post = &mut self.post;
        if post.marginals.dim() != (t_len, s) {
            post.marginals = Array2::zeros((t_len, s));
        }
        if post.expected_transitions.dim() != (s, s) {
            post.expected_transitions = Array2::zeros((s, s));
        }
        if opts.pairwise {
            let shape = (t_len - 1, s, s);
            if post.pairwise.as_ref().map(|p| p.dim()) != Some(shape) {
                post.pairwise = Some(Array3::zeros(shape));
            }
        } else {
            post.pairwise = None;
        }
        self.log_norms.resize(t_len, 0.0);
        self.scratch.prepare(s, t_len);

        let marg = post.marginals.as_slice_mut().expect("owned");
        let (log_likelihood, is_log) = forward_pass(
            chain,
            ll.as_slice().expect("standard layout"),
            marg,
            &mut self.log_norms,
            &mut self.scratch,
        )?;
        post.log_likelihood = log_likelihood;
        let et = post
            .expected_transitions
            .as_slice_mut()
            .expect("owned standard layout");
        et.fill(0.0);
        let pw = post
            .pairwise
            .as_mut()
            .map(|p| p.as_slice_mut().expect("owned"));
        if is_log {
            backward_log(chain, marg, et, pw, &mut self.scratch);
        } else {
            backward_linear(chain, marg, et, pw, &mut self.scratch);
        }
        Ok(&self.post)
    }

    /// The posterior of the last successful [`run`](Self::run).
    pub fn posterior(&self) -> &Posterior {
        &self.post
    }

    /// Per-step `log p(y_t | y_{0:t-1})` of the last successful run.
    pub fn log_norms(&self) -> &[f64] {
        &self.log_norms
    }

    /// Take the posterior out of the workspace.
    pub fn into_posterior(self) -> Posterior {
        self.post
    }
}

/// Forward–backward smoothing of the chain given per-state log-likelihoods
/// (`T × S`, `log_lik[[t, i]] = log p(y_t | s_t = i)`; `-inf` allowed, `NaN` and
/// `+inf` rejected). Returns the marginals, the expected transition counts,
/// optionally the pairwise marginals, and `log p(Y)`.
///
/// Errors: [`MarkovError::EmptySequence`] for `T = 0`,
/// [`MarkovError::ShapeMismatch`] if the column count is not `S`,
/// [`MarkovError::NonFinite`], and [`MarkovError::ImpossibleObservations`] when
/// `p(Y) = 0`.
pub fn forward_backward(
    chain: &MarkovChain,
    log_lik: ArrayView2<f64>,
    opts: &FbOptions,
) -> Result<Posterior, MarkovError> {
    let mut ws = ForwardBackward::new();
    ws.run(chain, log_lik, opts)?;
    Ok(ws.into_posterior())
}

/// The most probable state path `argmax_s p(s, Y)` and its score `log p(s*, Y)`.
///
/// Max-product in log space; the running scores are shifted by their maximum at
/// every step (the shifts are accumulated into the score), so long sequences lose
/// no precision. Ties are broken towards the lower state index.
pub fn viterbi(
    chain: &MarkovChain,
    log_lik: ArrayView2<f64>,
) -> Result<(Vec<usize>, f64), MarkovError> {
    let ll = check_log_lik(chain, log_lik)?;
    let (t_len, s) = ll.dim();
    let ll = ll.as_slice().expect("standard layout");
    // Transposed log Z so that the inner loop over the previous state is contiguous.
    let log_zt = chain.log_transition().t().as_standard_layout().into_owned();
    let log_zt = log_zt.as_slice().expect("standard layout");
    let mut back = vec![0u32; t_len * s];
    let mut delta: Vec<f64> = chain
        .log_pi0()
        .iter()
        .zip(&ll[..s])
        .map(|(&p, &l)| p + l)
        .collect();
    let mut next = vec![0.0; s];
    let shift = |d: &mut [f64], t: usize| -> Result<f64, MarkovError> {
        let m = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if m == f64::NEG_INFINITY {
            return Err(MarkovError::ImpossibleObservations { sequence: 0, t });
        }
        d.iter_mut().for_each(|v| *v -= m);
        Ok(m)
    };
    let mut score = shift(&mut delta, 0)?;
    for t in 1..t_len {
        let bt = &mut back[t * s..(t + 1) * s];
        for i in 0..s {
            let col = &log_zt[i * s..(i + 1) * s];
            let mut best = f64::NEG_INFINITY;
            let mut arg = 0u32;
            for (j, (&d, &lz)) in delta.iter().zip(col).enumerate() {
                let v = d + lz;
                if v > best {
                    best = v;
                    arg = j as u32;
                }
            }
            next[i] = best + ll[t * s + i];
            bt[i] = arg;
        }
        std::mem::swap(&mut delta, &mut next);
        score += shift(&mut delta, t)?;
    }
    let mut cur = 0;
    for (i, &d) in delta.iter().enumerate() {
        if d > delta[cur] {
            cur = i;
        }
    }
    score += delta[cur];
    let mut path = vec![0usize; t_len];
    path[t_len - 1] = cur;
    for t in (1..t_len).rev() {
        cur = back[t * s + cur] as usize;
        path[t - 1] = cur;
    }
    Ok((path, score))
}

/// Forward-filtering backward-sampling: one exact draw from `p(s | Y)`.
pub fn ffbs(
    chain: &MarkovChain,
    log_lik: ArrayView2<f64>,
    rng: &mut impl Rng,
) -> Result<Vec<usize>, MarkovError> {
    let ll = check_log_lik(chain, log_lik)?;
    let (t_len, s) = ll.dim();
    let mut alpha = vec![0.0; t_len * s];
    let mut log_norms = vec![0.0; t_len];
    let mut scratch = Scratch::default();
    scratch.prepare(s, t_len);
    let (_, is_log) = forward_pass(
        chain,
        ll.as_slice().expect("standard layout"),
        &mut alpha,
        &mut log_norms,
        &mut scratch,
    )?;
    let z = chain.transition();
    let log_z = chain.log_transition();
    let mut w = vec![0.0; s];
    let mut path = vec![0usize; t_len];
    let last = &mut alpha[(t_len - 1) * s..];
    if is_log {
        last.iter_mut().for_each(|v| *v = v.exp());
    }
    let mut cur = sample_categorical(last, rng);
    path[t_len - 1] = cur;
    for t in (0..t_len - 1).rev() {
        let a = &alpha[t * s..(t + 1) * s];
        if is_log {
            for (j, wj) in w.iter_mut().enumerate() {
                *wj = a[j] + log_z[[j, cur]];
            }
            let m = w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            w.iter_mut().for_each(|v| *v = (*v - m).exp());
        } else {
            for (j, wj) in w.iter_mut().enumerate() {
                *wj = a[j] * z[[j, cur]];
            }
        }
        cur = sample_categorical(&w, rng);
        path[t] = cur;
    }
    Ok(path)
}

/// Linear-space α–γ backward pass, in place over `marg` (filtered → smoothed).
///
/// Per step: `r = γ_{t+1} / p_{t+1}`, `γ_t = α_t ⊙ (Z r)`, and
/// `Σ_t ξ_t = Z ⊙ Σ_t α_t ⊗ r_{t+1}`; every loop is reduction-free so it
/// vectorises.
#[inline(always)]
fn backward_linear_impl(
    chain: &MarkovChain,
    marg: &mut [f64],
    et: &mut [f64],
    mut pw: Option<&mut [f64]>,
    scratch: &mut Scratch,
) {
    let s = chain.num_states();
    let t_len = marg.len() / s;
    let z = chain.transition().as_slice().expect("standard layout");
    let Scratch {
        preds,
        pred: v,
        ratio,
        zt,
        outer,
    } = scratch;
    for j in 0..s {
        for i in 0..s {
            zt[i * s + j] = z[j * s + i];
        }
    }
    outer.fill(0.0);
    for t in (0..t_len.saturating_sub(1)).rev() {
        let (head, tail) = marg.split_at_mut((t + 1) * s);
        let alpha = &mut head[t * s..];
        let gamma_next = &tail[..s];
        let pred = &preds[(t + 1) * s..(t + 2) * s];
        // p_i ≥ TINY whenever p_i > 0 (checked in the forward pass, or implied
        // by Z ≥ TINY_Z), so the ratio is finite.
        for ((r, &g), &p) in ratio.iter_mut().zip(gamma_next).zip(pred) {
            *r = if p > 0.0 { g / p } else { 0.0 };
        }
        v.fill(0.0);
        for (i, &ri) in ratio.iter().enumerate() {
            if ri != 0.0 {
                for (vj, &zji) in v.iter_mut().zip(&zt[i * s..(i + 1) * s]) {
                    *vj += zji * ri;
                }
            }
        }
        for (j, &a) in alpha.iter().enumerate() {
            if a != 0.0 {
                for (o, &ri) in outer[j * s..(j + 1) * s].iter_mut().zip(ratio.iter()) {
                    *o += a * ri;
                }
            }
        }
        if let Some(p) = pw.as_deref_mut() {
            let pt = &mut p[t * s * s..(t + 1) * s * s];
            for j in 0..s {
                for i in 0..s {
                    pt[j * s + i] = alpha[j] * z[j * s + i] * ratio[i];
                }
            }
        }
        for (a, &vj) in alpha.iter_mut().zip(v.iter()) {
            *a *= vj;
        }
    }
    for ((e, &zz), &o) in et.iter_mut().zip(z).zip(outer.iter()) {
        *e = zz * o;
    }
}

/// Dispatch of [`backward_linear_impl`]: an AVX2 build on x86-64 CPUs that
/// have it (same operations in the same order, so bit-identical results).
fn backward_linear(
    chain: &MarkovChain,
    marg: &mut [f64],
    et: &mut [f64],
    pw: Option<&mut [f64]>,
    scratch: &mut Scratch,
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(
            chain: &MarkovChain,
            marg: &mut [f64],
            et: &mut [f64],
            pw: Option<&mut [f64]>,
            scratch: &mut Scratch,
        ) {
            backward_linear_impl(chain, marg, et, pw, scratch)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the required CPU feature was detected at run time.
            unsafe { avx2(chain, marg, et, pw, scratch) };
            return;
        }
    }
    backward_linear_impl(chain, marg, et, pw, scratch)
}

/// Log-space backward pass, in place over `marg` (`ln α` → smoothed marginals).
fn backward_log(
    chain: &MarkovChain,
    marg: &mut [f64],
    et: &mut [f64],
    mut pw: Option<&mut [f64]>,
    scratch: &mut Scratch,
) {
    let s = chain.num_states();
    let t_len = marg.len() / s;
    let log_z = chain
        .log_transition()
        .as_slice()
        .expect("standard layout (built by mapv on a standard array)");
    let lzt = &scratch.zt;
    let lr = &mut scratch.ratio;
    let lxi = &mut scratch.pred;
    for t in (0..t_len.saturating_sub(1)).rev() {
        let (head, tail) = marg.split_at_mut((t + 1) * s);
        let la = &mut head[t * s..];
        let lg_next = &tail[..s];
        for i in 0..s {
            let col = &lzt[i * s..(i + 1) * s];
            let lp = log_sum_exp(la.iter().zip(col).map(|(a, b)| a + b));
            lr[i] = if lp == f64::NEG_INFINITY || lg_next[i] == f64::NEG_INFINITY {
                f64::NEG_INFINITY
            } else {
                lg_next[i] - lp
            };
        }
        let mut pw_t = pw
            .as_deref_mut()
            .map(|p| &mut p[t * s * s..(t + 1) * s * s]);
        for j in 0..s {
            let a = la[j];
            if a == f64::NEG_INFINITY {
                if let Some(p) = pw_t.as_deref_mut() {
                    p[j * s..(j + 1) * s].fill(0.0);
                }
                continue;
            }
            for i in 0..s {
                lxi[i] = a + log_z[j * s + i] + lr[i];
            }
            la[j] = log_sum_exp(lxi.iter().copied());
            for i in 0..s {
                let x = lxi[i].exp();
                et[j * s + i] += x;
                if let Some(p) = pw_t.as_deref_mut() {
                    p[j * s + i] = x;
                }
            }
        }
    }
    marg.iter_mut().for_each(|v| *v = v.exp());
}
