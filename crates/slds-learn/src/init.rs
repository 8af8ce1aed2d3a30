//! Initialisation as in the paper (§5; slds-math §7) and seeded restarts.
//!
//! [`init_from_hmm`]:
//! 1. fit a Gaussian-output HMM with full covariances on all sequences
//!    (`slds_markov::HmmFitConfig`, seeded k-means++ start, `hmm_max_iter` EM steps);
//! 2. its Viterbi path of every sequence gives hard regime labels;
//! 3. the state is the observation (`N = M`, `C = I`, `d = 0`); within each
//!    regime's frames `t ≥ p`, least squares of `y_t` on
//!    `x̄_t = [y_{t-1}; …; y_{t-p}; 1]` (the `1` only with `learn_bias`, the
//!    ridge `λ` added to the diagonal except the bias entry) gives `[A_i b_i]`,
//!    and the residual covariance (eigenvalue floor `cov_floor`) gives `Q_i`.
//!    A regime with no more frames than regressors uses the regression pooled
//!    over all frames (recorded in [`InitReport::pooled`]);
//! 4. `Z` from the label transition counts plus `transition_prior` per entry,
//!    `pi0` from the first labels plus the same pseudo-count;
//! 5. `R = r_scale · diag(var(y))` (per-component variance over all frames,
//!    each entry at least `cov_floor`);
//! 6. initial state of regime `i` from the first `p` frames of the sequences
//!    that start in `i` (all sequences if none does): `z_0 = [y_0; x_{-1}; …]`
//!    with the backward linear extrapolation `x_{-k} = y_0 − k (y_1 − y_0)`;
//!    mean = average, covariance = their empirical covariance plus
//!    `r_scale · diag(var(y))` on every lag block.
//!
//! The initialisation needs complete data (no NaN).

use ndarray::{Array1, Array2, ArrayView2};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use slds_infer::{Dynamics, Emission, EmissionSpec, InitialState, SldsModel};
use slds_markov::{HmmFitConfig, MarkovChain};

use crate::em::{fit, EmConfigChecked, Progress};
use crate::linalg::{eig_floor, is_pd, solve_right_spd};
use crate::persist::save_model;
use crate::{FitResult, LearnError};

/// Options of [`init_from_hmm`] (validated on use).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitConfig {
    /// Number of regimes `S ≥ 1`.
    pub regimes: usize,
    /// Autoregressive order `p ≥ 1`.
    pub order: usize,
    /// Baum–Welch iterations of the HMM (`≥ 1`, default 50).
    pub hmm_max_iter: usize,
    /// Seed of the HMM's k-means++ start (default 0).
    pub seed: u64,
    /// `R = r_scale · diag(var(y))` (default 0.01, `> 0`).
    pub r_scale: f64,
    /// Estimate a bias `b_i` (default true); otherwise `b_i = 0`.
    pub learn_bias: bool,
    /// Ridge on the least-squares normal equations, except the bias entry (default 0).
    pub ridge: f64,
    /// Eigenvalue floor on `Q_i`, floor on the diagonal of `R` (default `1e-6`).
    pub cov_floor: f64,
    /// Pseudo-count added to every label transition count and first-label count (default 1).
    pub transition_prior: f64,
}

impl InitConfig {
    /// Defaults for `regimes` regimes of order `order`.
    pub fn new(regimes: usize, order: usize) -> Self {
        InitConfig {
            regimes,
            order,
            hmm_max_iter: 50,
            seed: 0,
            r_scale: 0.01,
            learn_bias: true,
            ridge: 0.0,
            cov_floor: 1e-6,
            transition_prior: 1.0,
        }
    }

    fn check(&self) -> Result<(), LearnError> {
        if self.regimes == 0 {
            return Err(LearnError::config("regimes", "must be at least 1"));
        }
        if self.order == 0 {
            return Err(LearnError::config("order", "must be at least 1"));
        }
        if self.hmm_max_iter == 0 {
            return Err(LearnError::config("hmm_max_iter", "must be at least 1"));
        }
        if !(self.r_scale.is_finite() && self.r_scale > 0.0) {
            return Err(LearnError::config(
                "r_scale",
                format!("must be finite and > 0, got {}", self.r_scale),
            ));
        }
        for (name, v) in [
            ("ridge", self.ridge),
            ("cov_floor", self.cov_floor),
            ("transition_prior", self.transition_prior),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(LearnError::config(
                    name,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// What [`init_from_hmm`] did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitReport {
    /// Final log-likelihood of the HMM.
    pub hmm_log_likelihood: f64,
    /// Whether the HMM's EM converged.
    pub hmm_converged: bool,
    /// Viterbi labels per sequence.
    pub labels: Vec<Vec<usize>>,
    /// Number of regression frames (`t ≥ p`) labelled with each regime.
    pub frames: Vec<usize>,
    /// Regimes that used the pooled regression (too few frames of their own).
    pub pooled: Vec<usize>,
}

fn check_data(sequences: &[ArrayView2<f64>]) -> Result<usize, LearnError> {
    let first = sequences
        .first()
        .ok_or_else(|| LearnError::data("no training sequences"))?;
    let m = first.ncols();
    if m == 0 {
        return Err(LearnError::data("sequences have no columns"));
    }
    for (k, y) in sequences.iter().enumerate() {
        if y.nrows() == 0 {
            return Err(LearnError::data(format!("sequence {k} is empty")));
        }
        if y.ncols() != m {
            return Err(LearnError::data(format!(
                "sequence {k} has {} columns, sequence 0 has {m}",
                y.ncols()
            )));
        }
        for ((t, c), v) in y.indexed_iter() {
            if !v.is_finite() {
                return Err(LearnError::data(format!(
                    "sequence {k}, time step {t}, component {c} is {v}; the initialisation needs complete finite data"
                )));
            }
        }
    }
    Ok(m)
}

/// Normal equations of one least-squares problem.
struct Ls {
    h: Vec<f64>,
    g: Vec<f64>,
    yy: Vec<f64>,
    count: usize,
}

impl Ls {
    fn new(m: usize, k: usize) -> Self {
        Ls {
            h: vec![0.0; k * k],
            g: vec![0.0; m * k],
            yy: vec![0.0; m * m],
            count: 0,
        }
    }
    fn add(&mut self, y: &[f64], xb: &[f64]) {
        let (m, k) = (y.len(), xb.len());
        for a in 0..k {
            for b in 0..k {
                self.h[a * k + b] += xb[a] * xb[b];
            }
        }
        for a in 0..m {
            for b in 0..k {
                self.g[a * k + b] += y[a] * xb[b];
            }
            for b in 0..m {
                self.yy[a * m + b] += y[a] * y[b];
            }
        }
        self.count += 1;
    }
    /// `(F, Q)` or `Err(pivot)`.
    fn solve(
        &self,
        m: usize,
        k: usize,
        bias: bool,
        ridge: f64,
        floor: f64,
    ) -> Result<(Vec<f64>, Vec<f64>), usize> {
        let mut hr = self.h.clone();
        let nb = if bias { k - 1 } else { k };
        for a in 0..nb {
            hr[a * k + a] += ridge;
        }
        let f = solve_right_spd(&self.g, m, &hr, k)?;
        let mut fh = vec![0.0; m * k];
        slds_gauss::dense::matmul_slice(&f, &self.h, &mut fh, m, k, k);
        let mut q = vec![0.0; m * m];
        for a in 0..m {
            for b in 0..m {
                let mut v = self.yy[a * m + b];
                for c in 0..k {
                    v += -f[a * k + c] * self.g[b * k + c] - self.g[a * k + c] * f[b * k + c]
                        + fh[a * k + c] * f[b * k + c];
                }
                q[a * m + b] = v / self.count as f64;
            }
        }
        eig_floor(&mut q, m, floor);
        if !is_pd(&q, m) {
            return Err(0);
        }
        Ok((f, q))
    }
}

fn normalise(counts: &[f64]) -> Array1<f64> {
    let s: f64 = counts.iter().sum();
    if s > 0.0 {
        counts.iter().map(|c| c / s).collect()
    } else {
        Array1::from_elem(counts.len(), 1.0 / counts.len() as f64)
    }
}

/// Fit the paper's initial model (see the module docs) to complete data.
pub fn init_from_hmm(
    sequences: &[ArrayView2<f64>],
    cfg: &InitConfig,
) -> Result<(SldsModel, InitReport), LearnError> {
    cfg.check()?;
    let m = check_data(sequences)?;
    let (s, p) = (cfg.regimes, cfg.order);
    let n = m;
    let np = n * p;
    let k = np + usize::from(cfg.learn_bias);

    // 1-2. HMM and its Viterbi labels.
    let hmm_cfg = HmmFitConfig::builder(s)
        .max_iter(cfg.hmm_max_iter)
        .seed(cfg.seed)
        .check()?;
    let hmm = hmm_cfg.fit(sequences)?;
    let labels: Vec<Vec<usize>> = sequences
        .par_iter()
        .map(|y| hmm.model.viterbi(*y).map(|(path, _)| path))
        .collect::<Result<_, _>>()?;

    // data variance
    let total: usize = sequences.iter().map(|y| y.nrows()).sum();
    let mut mean = vec![0.0; m];
    for y in sequences {
        for row in y.rows() {
            for (a, v) in row.iter().enumerate() {
                mean[a] += v;
            }
        }
    }
    mean.iter_mut().for_each(|v| *v /= total as f64);
    let mut var = vec![0.0; m];
    for y in sequences {
        for row in y.rows() {
            for (a, v) in row.iter().enumerate() {
                var[a] += (v - mean[a]) * (v - mean[a]);
            }
        }
    }
    var.iter_mut().for_each(|v| *v /= total as f64);
    let rdiag: Vec<f64> = var
        .iter()
        .map(|v| (cfg.r_scale * v).max(cfg.cov_floor))
        .collect();

    // 3. least squares per regime and pooled.
    let mut ls: Vec<Ls> = (0..s).map(|_| Ls::new(m, k)).collect();
    let mut pooled = Ls::new(m, k);
    let mut xb = vec![0.0; k];
    for (y, lab) in sequences.iter().zip(&labels) {
        for t in p..y.nrows() {
            for lag in 0..p {
                for a in 0..n {
                    xb[lag * n + a] = y[[t - 1 - lag, a]];
                }
            }
            if cfg.learn_bias {
                xb[np] = 1.0;
            }
            let yt: Vec<f64> = y.row(t).to_vec();
            ls[lab[t]].add(&yt, &xb);
            pooled.add(&yt, &xb);
        }
    }
    if pooled.count <= k {
        return Err(LearnError::data(format!(
            "{} regression frames (t >= order) in all sequences, need more than the {k} regressors",
            pooled.count
        )));
    }
    let pooled_fit = pooled
        .solve(m, k, cfg.learn_bias, cfg.ridge, cfg.cov_floor)
        .map_err(|pivot| LearnError::SolveFailed {
            regime: 0,
            param: "a (pooled initial regression)".into(),
            pivot,
        })?;
    let mut dynamics = Vec::with_capacity(s);
    let mut pooled_regimes = Vec::new();
    for (i, l) in ls.iter().enumerate() {
        let fit = if l.count > k {
            l.solve(m, k, cfg.learn_bias, cfg.ridge, cfg.cov_floor).ok()
        } else {
            None
        };
        let (f, q) = match fit {
            Some(x) => x,
            None => {
                pooled_regimes.push(i);
                pooled_fit.clone()
            }
        };
        let mut a = Array2::zeros((n, np));
        let mut b = Array1::zeros(n);
        for r in 0..n {
            for c in 0..np {
                a[[r, c]] = f[r * k + c];
            }
            if cfg.learn_bias {
                b[r] = f[r * k + np];
            }
        }
        dynamics.push(Dynamics {
            a,
            b,
            q: Array2::from_shape_vec((n, n), q).expect("shape"),
        });
    }

    // 4. chain from the labels.
    let mut trans = vec![cfg.transition_prior; s * s];
    let mut first = vec![cfg.transition_prior; s];
    for lab in &labels {
        first[lab[0]] += 1.0;
        for w in lab.windows(2) {
            trans[w[0] * s + w[1]] += 1.0;
        }
    }
    let pi0 = normalise(&first);
    let mut z = Array2::zeros((s, s));
    for j in 0..s {
        let row = normalise(&trans[j * s..(j + 1) * s]);
        z.row_mut(j).assign(&row);
    }
    let chain = crate::persist::canonical_chain(&MarkovChain::new(pi0, z)?)?;

    // 6. initial states.
    let starts: Vec<Vec<f64>> = sequences
        .iter()
        .map(|y| {
            let y0 = y.row(0);
            let d: Vec<f64> = if y.nrows() > 1 {
                (0..n).map(|a| y[[1, a]] - y0[a]).collect()
            } else {
                vec![0.0; n]
            };
            let mut z0 = vec![0.0; np];
            for lag in 0..p {
                for a in 0..n {
                    z0[lag * n + a] = y0[a] - lag as f64 * d[a];
                }
            }
            z0
        })
        .collect();
    let mut initial = Vec::with_capacity(s);
    for i in 0..s {
        let mut members: Vec<&Vec<f64>> = starts
            .iter()
            .zip(&labels)
            .filter(|(_, l)| l[0] == i)
            .map(|(z, _)| z)
            .collect();
        if members.is_empty() {
            members = starts.iter().collect();
        }
        let cnt = members.len() as f64;
        let mut mu = vec![0.0; np];
        for z0 in &members {
            for a in 0..np {
                mu[a] += z0[a] / cnt;
            }
        }
        let mut cov = vec![0.0; np * np];
        for z0 in &members {
            for a in 0..np {
                for b in 0..np {
                    cov[a * np + b] += (z0[a] - mu[a]) * (z0[b] - mu[b]) / cnt;
                }
            }
        }
        for a in 0..np {
            cov[a * np + a] += rdiag[a % n];
        }
        initial.push(InitialState {
            mean: Array1::from(mu),
            cov: Array2::from_shape_vec((np, np), cov).expect("shape"),
        });
    }

    // 5. emission.
    let emission = Emission {
        c: Array2::eye(m),
        d: Array1::zeros(m),
        r: Array2::from_diag(&Array1::from(rdiag)),
    };
    let model = SldsModel::new(chain, p, dynamics, initial, EmissionSpec::Shared(emission))?;
    let report = InitReport {
        hmm_log_likelihood: hmm.log_likelihood_trace.last().copied().unwrap_or(f64::NAN),
        hmm_converged: hmm.converged,
        frames: ls.iter().map(|l| l.count).collect(),
        labels,
        pooled: pooled_regimes,
    };
    Ok((model, report))
}

/// The outcome of [`fit_with_restarts`].
#[derive(Clone, Debug)]
pub struct RestartResult {
    /// The fit with the best final objective (ties: lowest restart index).
    pub best: FitResult,
    /// Its restart index.
    pub best_restart: usize,
    /// The HMM seed of every restart.
    pub seeds: Vec<u64>,
    /// Final objective of every restart (`Err` = the restart failed, with its message).
    pub objectives: Vec<Result<f64, String>>,
}

/// The HMM seed of restart `r` for base seed `seed` (SplitMix64 of `seed + r·φ`).
pub fn restart_seed(seed: u64, r: usize) -> u64 {
    let mut x = seed.wrapping_add((r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// `restarts` seeded runs of [`init_from_hmm`] + [`fit`] (HMM seed
/// [`restart_seed`]`(seed, r)`), in parallel over restarts; keeps the best final
/// objective. Deterministic for any thread count. Inner fits draw no progress bar
/// and write no checkpoints; with a checkpoint path, the best model is saved there
/// at the end. Fails only if every restart fails (with the first restart's error).
pub fn fit_with_restarts(
    sequences: &[ArrayView2<f64>],
    init_cfg: &InitConfig,
    em_cfg: &EmConfigChecked,
    restarts: usize,
    seed: u64,
) -> Result<RestartResult, LearnError> {
    if restarts == 0 {
        return Err(LearnError::config("restarts", "must be at least 1"));
    }
    let checkpoint = em_cfg.inner().checkpoint.clone();
    let mut inner = em_cfg.inner().clone();
    inner.checkpoint = None;
    inner.progress = Progress::Never;
    let inner = inner.check()?;
    let seeds: Vec<u64> = (0..restarts).map(|r| restart_seed(seed, r)).collect();
    let runs: Vec<Result<FitResult, LearnError>> = seeds
        .par_iter()
        .map(|&sd| {
            let mut ic = init_cfg.clone();
            ic.seed = sd;
            let (model, _) = init_from_hmm(sequences, &ic)?;
            fit(model, sequences, &inner)
        })
        .collect();
    let objectives: Vec<Result<f64, String>> = runs
        .iter()
        .map(|r| {
            r.as_ref()
                .map(|f| f.final_objective())
                .map_err(|e| e.to_string())
        })
        .collect();
    let mut best: Option<usize> = None;
    for (r, o) in objectives.iter().enumerate() {
        if let Ok(v) = o {
            if best.is_none_or(|b| *v > *objectives[b].as_ref().expect("ok")) {
                best = Some(r);
            }
        }
    }
    let Some(b) = best else {
        return Err(runs
            .into_iter()
            .next()
            .expect("restarts >= 1")
            .expect_err("all failed"));
    };
    let best_fit = runs.into_iter().nth(b).expect("index").expect("ok");
    if let Some(path) = checkpoint {
        save_model(path, &best_fit.model)?;
    }
    Ok(RestartResult {
        best: best_fit,
        best_restart: b,
        seeds,
        objectives,
    })
}
