//! Hidden Markov model with Gaussian outputs (the paper's HMM baseline, §5).

use ndarray::{Array1, Array2, Array3, ArrayView2, Axis};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::gauss::{Factor, BLOCK};
use crate::{
    compose_blocks, forward_backward, forward_filter, viterbi, BlockChain, FbOptions, MarkovChain,
    MarkovError, Posterior,
};

/// Full or diagonal output covariances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CovarianceKind {
    /// One full `D × D` covariance per state.
    Full,
    /// One diagonal covariance (a variance vector) per state.
    Diagonal,
}

/// Per-state output covariances.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Covariances {
    /// `K × D × D` symmetric positive definite matrices.
    Full(Array3<f64>),
    /// `K × D` positive variances.
    Diagonal(Array2<f64>),
}

impl Covariances {
    /// Which kind this is.
    pub fn kind(&self) -> CovarianceKind {
        match self {
            Covariances::Full(_) => CovarianceKind::Full,
            Covariances::Diagonal(_) => CovarianceKind::Diagonal,
        }
    }

    /// The full `D × D` covariance of state `k` (a diagonal one expanded).
    pub fn full_matrix(&self, k: usize) -> Array2<f64> {
        match self {
            Covariances::Full(c) => c.index_axis(Axis(0), k).to_owned(),
            Covariances::Diagonal(v) => Array2::from_diag(&v.row(k)),
        }
    }
}

/// A hidden Markov model with Gaussian outputs:
/// `s ~ MarkovChain`, `y_t | s_t = k ~ N(means[k], cov_k)`.
///
/// Serialises as chain + means + covariances; deserialisation re-validates.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "RawHmm", into = "RawHmm")]
pub struct GaussianHmm {
    chain: MarkovChain,
    means: Array2<f64>,
    covariances: Covariances,
    factors: Vec<Factor>,
}

#[derive(Serialize, Deserialize)]
struct RawHmm {
    chain: MarkovChain,
    means: Array2<f64>,
    covariances: Covariances,
}

impl TryFrom<RawHmm> for GaussianHmm {
    type Error = MarkovError;
    fn try_from(r: RawHmm) -> Result<Self, MarkovError> {
        GaussianHmm::new(r.chain, r.means, r.covariances)
    }
}

impl From<GaussianHmm> for RawHmm {
    fn from(h: GaussianHmm) -> Self {
        RawHmm {
            chain: h.chain,
            means: h.means,
            covariances: h.covariances,
        }
    }
}

/// One-step-ahead predictions of [`GaussianHmm::predictive`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Predictive {
    /// Length `T − 1`: entry `t − 1` is `log p(y_t | y_{0:t-1})` for `t = 1..T`.
    pub log_density: Array1<f64>,
    /// `(T − 1) × D`: entry `t − 1` is `E[y_t | y_{0:t-1}] = Σ_i P(s_t = i | y_{0:t-1}) μ_i`.
    pub mean: Array2<f64>,
    /// `(T − 1) × K`: predicted state probabilities `P(s_t = i | y_{0:t-1})`.
    pub state_probs: Array2<f64>,
}

/// Relative tolerance for the symmetry check of full covariances.
const SYM_TOL: f64 = 1e-9;

fn check_finite(a: ArrayView2<f64>, param: &'static str) -> Result<(), MarkovError> {
    for ((r, c), &v) in a.indexed_iter() {
        if !v.is_finite() {
            return Err(MarkovError::NonFinite {
                param,
                row: Some(r),
                col: c,
                value: v,
            });
        }
    }
    Ok(())
}

impl GaussianHmm {
    /// Validate and build an HMM.
    ///
    /// `means` is `K × D` with `K = chain.num_states()`, `D ≥ 1`, finite.
    /// Full covariances are `K × D × D`, finite, symmetric to a relative `1e-9`
    /// (then exactly symmetrised) and positive definite; diagonal ones `K × D`,
    /// finite and positive. Errors name the state.
    pub fn new(
        chain: MarkovChain,
        means: Array2<f64>,
        covariances: Covariances,
    ) -> Result<Self, MarkovError> {
        let k = chain.num_states();
        let d = means.ncols();
        if means.nrows() != k || d == 0 {
            return Err(MarkovError::ShapeMismatch {
                param: "means",
                expected: vec![k, d.max(1)],
                found: means.shape().to_vec(),
            });
        }
        check_finite(means.view(), "means")?;
        let means = means.as_standard_layout().into_owned();
        let mut covariances = covariances;
        let mut factors = Vec::with_capacity(k);
        match &mut covariances {
            Covariances::Full(c) => {
                if c.dim() != (k, d, d) {
                    return Err(MarkovError::ShapeMismatch {
                        param: "covariances",
                        expected: vec![k, d, d],
                        found: c.shape().to_vec(),
                    });
                }
                for (s, mut m) in c.axis_iter_mut(Axis(0)).enumerate() {
                    check_finite(m.view(), "covariances")?;
                    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                    for i in 0..d {
                        for j in 0..i {
                            let (a, b) = (m[[i, j]], m[[j, i]]);
                            if (a - b).abs() > SYM_TOL * scale {
                                return Err(MarkovError::InvalidConfig {
                                    param: "covariances",
                                    reason: format!(
                                        "covariance of state {s} is not symmetric at [{i}, {j}]: {a} vs {b}"
                                    ),
                                });
                            }
                            let avg = 0.5 * (a + b);
                            m[[i, j]] = avg;
                            m[[j, i]] = avg;
                        }
                    }
                    let flat: Vec<f64> = m.iter().copied().collect();
                    let f = Factor::full(means.row(s).as_slice().expect("standard"), &flat)
                        .map_err(|(pivot, value)| MarkovError::NotPositiveDefinite {
                            state: s,
                            pivot,
                            value,
                        })?;
                    factors.push(f);
                }
            }
            Covariances::Diagonal(v) => {
                if v.dim() != (k, d) {
                    return Err(MarkovError::ShapeMismatch {
                        param: "covariances",
                        expected: vec![k, d],
                        found: v.shape().to_vec(),
                    });
                }
                check_finite(v.view(), "covariances")?;
                for s in 0..k {
                    let var: Vec<f64> = v.row(s).to_vec();
                    let f = Factor::diagonal(means.row(s).as_slice().expect("standard"), &var)
                        .map_err(|(pivot, value)| MarkovError::NotPositiveDefinite {
                            state: s,
                            pivot,
                            value,
                        })?;
                    factors.push(f);
                }
            }
        }
        Ok(GaussianHmm {
            chain,
            means,
            covariances,
            factors,
        })
    }

    /// Number of states `K`.
    pub fn num_states(&self) -> usize {
        self.chain.num_states()
    }

    /// Observation dimension `D`.
    pub fn dim(&self) -> usize {
        self.means.ncols()
    }

    /// The state chain.
    pub fn chain(&self) -> &MarkovChain {
        &self.chain
    }

    /// `K × D` state means.
    pub fn means(&self) -> &Array2<f64> {
        &self.means
    }

    /// Per-state covariances.
    pub fn covariances(&self) -> &Covariances {
        &self.covariances
    }

    /// Full or diagonal.
    pub fn covariance_kind(&self) -> CovarianceKind {
        self.covariances.kind()
    }

    /// `Σ_k tr(Σ_k⁻¹)`, the quantity penalised by the EM covariance regulariser.
    pub fn trace_inverse_covariances(&self) -> f64 {
        self.factors.iter().map(Factor::trace_inverse).sum()
    }

    /// Check a `T × D` observation sequence (`sequence` is its index, for errors).
    pub(crate) fn check_obs(&self, y: ArrayView2<f64>, sequence: usize) -> Result<(), MarkovError> {
        if y.nrows() == 0 {
            return Err(MarkovError::EmptySequence { sequence });
        }
        if y.ncols() != self.dim() {
            return Err(MarkovError::DimensionMismatch {
                sequence,
                expected: self.dim(),
                found: y.ncols(),
            });
        }
        check_finite(y, "y")
    }

    /// `T × K` matrix `log N(y_t; μ_k, Σ_k)`.
    ///
    /// Errors: empty `y`, wrong column count, non-finite entries.
    pub fn log_likelihoods(&self, y: ArrayView2<f64>) -> Result<Array2<f64>, MarkovError> {
        let mut out = Array2::zeros((y.nrows(), self.num_states()));
        self.log_likelihoods_into(y, &mut out)?;
        Ok(out)
    }

    /// As [`log_likelihoods`](Self::log_likelihoods), into a caller-provided
    /// buffer (resized if its shape is not `T × K`). Blocked over 64 frames; the
    /// only allocations are two `(D + 1) · 64` scratch buffers per call.
    pub fn log_likelihoods_into(
        &self,
        y: ArrayView2<f64>,
        out: &mut Array2<f64>,
    ) -> Result<(), MarkovError> {
        self.check_obs(y, 0)?;
        let (t_len, d) = y.dim();
        let k = self.num_states();
        if out.dim() != (t_len, k) || !out.is_standard_layout() {
            *out = Array2::zeros((t_len, k));
        }
        let y = y.as_standard_layout();
        let ys = y.as_slice().expect("standard layout");
        let os = out.as_slice_mut().expect("standard layout");
        let mut scratch = vec![0.0; d * BLOCK + BLOCK];
        let mut yt = vec![0.0; d * BLOCK];
        let mut start = 0;
        while start < t_len {
            let n = BLOCK.min(t_len - start);
            // Transpose the block once; every state then reads it contiguously.
            for t in 0..n {
                let row = &ys[(start + t) * d..(start + t + 1) * d];
                for (i, &v) in row.iter().enumerate() {
                    yt[i * BLOCK + t] = v;
                }
            }
            for (s, f) in self.factors.iter().enumerate() {
                f.log_density_block(&yt, n, &mut os[start * k + s..], k, &mut scratch);
            }
            start += n;
        }
        Ok(())
    }

    /// `log p(Y)`.
    pub fn score(&self, y: ArrayView2<f64>) -> Result<f64, MarkovError> {
        let ll = self.log_likelihoods(y)?;
        Ok(forward_filter(&self.chain, ll.view())?.log_likelihood)
    }

    /// Posterior over states (forward–backward).
    pub fn posterior(
        &self,
        y: ArrayView2<f64>,
        opts: &FbOptions,
    ) -> Result<Posterior, MarkovError> {
        let ll = self.log_likelihoods(y)?;
        forward_backward(&self.chain, ll.view(), opts)
    }

    /// Viterbi segmentation: the most probable state path and `log p(s*, Y)`.
    pub fn viterbi(&self, y: ArrayView2<f64>) -> Result<(Vec<usize>, f64), MarkovError> {
        let ll = self.log_likelihoods(y)?;
        viterbi(&self.chain, ll.view())
    }

    /// Sample `t` steps: the state path and the `t × D` observations.
    pub fn sample(&self, t: usize, rng: &mut impl Rng) -> (Vec<usize>, Array2<f64>) {
        let states = self.chain.sample(t, rng);
        let d = self.dim();
        let mut y = Array2::zeros((t, d));
        let mut eps = vec![0.0; d];
        for (tt, &s) in states.iter().enumerate() {
            for e in eps.iter_mut() {
                *e = rng.sample(StandardNormal);
            }
            let f = &self.factors[s];
            for i in 0..d {
                let noise = if f.full {
                    (0..=i).map(|j| f.chol[i * d + j] * eps[j]).sum::<f64>()
                } else {
                    f.chol[i] * eps[i]
                };
                y[[tt, i]] = f.mean[i] + noise;
            }
        }
        (states, y)
    }

    /// One-step-ahead prediction: for every `t ≥ 1`, `log p(y_t | y_{0:t-1})`
    /// (the mixture over the predicted state probabilities) and the predictive
    /// mean (for RMSE). Empty outputs when `T = 1`.
    pub fn predictive(&self, y: ArrayView2<f64>) -> Result<Predictive, MarkovError> {
        let ll = self.log_likelihoods(y)?;
        let f = forward_filter(&self.chain, ll.view())?;
        let t_len = ll.nrows();
        let n = t_len - 1;
        let state_probs = if n == 0 {
            Array2::zeros((0, self.num_states()))
        } else {
            f.filtered
                .slice(ndarray::s![..n, ..])
                .dot(self.chain.transition())
        };
        let mean = state_probs.dot(&self.means);
        Ok(Predictive {
            log_density: f.log_norms.slice(ndarray::s![1..]).to_owned(),
            mean,
            state_probs,
        })
    }

    /// Compose HMMs into one block HMM (docs/math.md §8): the chains through
    /// [`compose_blocks`], each state keeping its mean and covariance.
    /// All models must have the same `D` and covariance kind. The returned
    /// [`BlockChain`] gives the block offsets and the labelling helpers.
    pub fn compose(
        models: &[&GaussianHmm],
        eps: f64,
    ) -> Result<(GaussianHmm, BlockChain), MarkovError> {
        let first = models.first().ok_or(MarkovError::NoBlocks)?;
        let d = first.dim();
        let kind = first.covariance_kind();
        for (i, m) in models.iter().enumerate() {
            if m.dim() != d {
                return Err(MarkovError::IncompatibleModels {
                    index: i,
                    reason: format!("observation dimension {} differs from {d}", m.dim()),
                });
            }
            if m.covariance_kind() != kind {
                return Err(MarkovError::IncompatibleModels {
                    index: i,
                    reason: format!(
                        "covariance kind {:?} differs from {kind:?}",
                        m.covariance_kind()
                    ),
                });
            }
        }
        let chains: Vec<&MarkovChain> = models.iter().map(|m| &m.chain).collect();
        let bc = compose_blocks(&chains, eps)?;
        let means = ndarray::concatenate(
            Axis(0),
            &models.iter().map(|m| m.means.view()).collect::<Vec<_>>(),
        )
        .expect("same D checked");
        let covariances = match kind {
            CovarianceKind::Full => Covariances::Full(
                ndarray::concatenate(
                    Axis(0),
                    &models
                        .iter()
                        .map(|m| match &m.covariances {
                            Covariances::Full(c) => c.view(),
                            Covariances::Diagonal(_) => unreachable!("kind checked"),
                        })
                        .collect::<Vec<_>>(),
                )
                .expect("same D checked"),
            ),
            CovarianceKind::Diagonal => Covariances::Diagonal(
                ndarray::concatenate(
                    Axis(0),
                    &models
                        .iter()
                        .map(|m| match &m.covariances {
                            Covariances::Diagonal(v) => v.view(),
                            Covariances::Full(_) => unreachable!("kind checked"),
                        })
                        .collect::<Vec<_>>(),
                )
                .expect("same D checked"),
            ),
        };
        let hmm = GaussianHmm::new(bc.chain.clone(), means, covariances)?;
        Ok((hmm, bc))
    }
}
