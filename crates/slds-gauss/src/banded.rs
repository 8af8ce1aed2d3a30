//! Block-banded Gaussians in information form.
//!
//! A Gaussian over `x_{0:T-1}` (blocks of size `N`) with precision `J` whose
//! blocks vanish beyond bandwidth `p` (`J[t][s] = 0` for `|t − s| > p`) and
//! linear term `h`. [`BlockBanded::solve`] computes, in `O(T p² N³)`:
//! the mean `J⁻¹ h` (block-banded Cholesky `J = L Lᵀ` and two banded
//! triangular solves), `log det J`, and the band of `Σ = J⁻¹` — marginal
//! covariances and lag-`k` cross-covariances, `k = 1..p` — by the
//! Takahashi / selected-inversion recursion `Σ L = L⁻ᵀ`.

use ndarray::{s, Array2, Array3, Array4, ArrayViewMut1, ArrayViewMut2};
use serde::{Deserialize, Serialize};

use crate::dense;
use crate::error::GaussError;
use crate::gaussian::SYMMETRY_TOL;

/// Block-banded precision `J` and linear term `h` over `T` blocks of size `N`.
///
/// Only the lower band is stored: `diag[t] = J[t][t]` (symmetric) and
/// `lower[t][k-1] = J[t][t-k]` for `k = 1..p` and `t ≥ k` (entries with
/// `t < k` are ignored); the upper band is its transpose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlockBanded {
    t_len: usize,
    n: usize,
    p: usize,
    diag: Array3<f64>,
    lower: Array4<f64>,
    /// Linear term `h`, `T × N`.
    pub h: Array2<f64>,
}

/// Output of [`BlockBanded::solve`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BandedPosterior {
    /// `E[x_t] = (J⁻¹ h)_t`, `T × N`.
    pub mean: Array2<f64>,
    /// `Cov(x_t)`, `T × N × N`.
    pub covs: Array3<f64>,
    /// `cross[k-1][t] = Cov(x_t, x_{t-k})` for `k = 1..p`, `t ≥ k` (each `T × N × N`;
    /// the entries `t < k` are zero).
    pub cross: Vec<Array3<f64>>,
    /// `log det J`.
    pub log_det_precision: f64,
}

impl BlockBanded {
    /// All-zero precision and linear term with `t` blocks of size `n` and
    /// bandwidth `p`.
    pub fn new(t: usize, n: usize, p: usize) -> Self {
        BlockBanded {
            t_len: t,
            n,
            p,
            diag: Array3::zeros((t, n, n)),
            lower: Array4::zeros((t, p, n, n)),
            h: Array2::zeros((t, n)),
        }
    }
    /// Number of blocks `T`.
    pub fn len(&self) -> usize {
        self.t_len
    }
    /// `true` when `T = 0`.
    pub fn is_empty(&self) -> bool {
        self.t_len == 0
    }
    /// Block size `N`.
    pub fn block_dim(&self) -> usize {
        self.n
    }
    /// Bandwidth `p`.
    pub fn bandwidth(&self) -> usize {
        self.p
    }
    /// Diagonal blocks, `T × N × N`.
    pub fn diag(&self) -> &Array3<f64> {
        &self.diag
    }
    /// Sub-diagonal blocks, `T × p × N × N` (`[t, k-1] = J[t][t-k]`).
    pub fn lower(&self) -> &Array4<f64> {
        &self.lower
    }

    /// Mutable `J[t][t]` (keep it symmetric).
    pub fn diag_mut(&mut self, t: usize) -> Result<ArrayViewMut2<'_, f64>, GaussError> {
        if t >= self.t_len {
            return Err(GaussError::IndexOutOfRange {
                param: "diag_mut(t)".into(),
                index: t,
                valid: format!("0..{}", self.t_len),
            });
        }
        Ok(self.diag.slice_mut(s![t, .., ..]))
    }

    /// Mutable `J[t][t-k]`, `1 ≤ k ≤ p`, `k ≤ t < T`.
    pub fn lower_mut(&mut self, t: usize, k: usize) -> Result<ArrayViewMut2<'_, f64>, GaussError> {
        if k == 0 || k > self.p {
            return Err(GaussError::IndexOutOfRange {
                param: "lower_mut(t, k): k".into(),
                index: k,
                valid: format!("1..={}", self.p),
            });
        }
        if t < k || t >= self.t_len {
            return Err(GaussError::IndexOutOfRange {
                param: "lower_mut(t, k): t".into(),
                index: t,
                valid: format!("{k}..{}", self.t_len),
            });
        }
        Ok(self.lower.slice_mut(s![t, k - 1, .., ..]))
    }

    /// Mutable `h_t`.
    pub fn h_mut(&mut self, t: usize) -> Result<ArrayViewMut1<'_, f64>, GaussError> {
        if t >= self.t_len {
            return Err(GaussError::IndexOutOfRange {
                param: "h_mut(t)".into(),
                index: t,
                valid: format!("0..{}", self.t_len),
            });
        }
        Ok(self.h.row_mut(t))
    }

    /// The full `TN × TN` precision (for tests and small problems).
    pub fn to_dense(&self) -> Array2<f64> {
        let (t_len, n) = (self.t_len, self.n);
        let mut j = Array2::zeros((t_len * n, t_len * n));
        for t in 0..t_len {
            j.slice_mut(s![t * n..(t + 1) * n, t * n..(t + 1) * n])
                .assign(&self.diag.slice(s![t, .., ..]));
            for k in 1..=self.p.min(t) {
                let blk = self.lower.slice(s![t, k - 1, .., ..]);
                let u = t - k;
                j.slice_mut(s![t * n..(t + 1) * n, u * n..(u + 1) * n])
                    .assign(&blk);
                j.slice_mut(s![u * n..(u + 1) * n, t * n..(t + 1) * n])
                    .assign(&blk.t());
            }
        }
        j
    }

    fn validate(&self) -> Result<(), GaussError> {
        let n = self.n;
        for ((t, i, j), v) in self.diag.indexed_iter() {
            if !v.is_finite() {
                return Err(GaussError::NonFinite {
                    param: format!("diag[{t}]"),
                    index: vec![i, j],
                });
            }
        }
        for ((t, k, i, j), v) in self.lower.indexed_iter() {
            if t > k && !v.is_finite() {
                return Err(GaussError::NonFinite {
                    param: format!("lower[{t}][{k}]"),
                    index: vec![i, j],
                });
            }
        }
        for ((t, i), v) in self.h.indexed_iter() {
            if !v.is_finite() {
                return Err(GaussError::NonFinite {
                    param: "h".into(),
                    index: vec![t, i],
                });
            }
        }
        for t in 0..self.t_len {
            let d = self.diag.slice(s![t, .., ..]);
            let dmax = (0..n).map(|k| d[[k, k]].abs()).fold(0.0_f64, f64::max);
            for i in 0..n {
                for j in 0..i {
                    let (x, y) = (d[[i, j]], d[[j, i]]);
                    if (x - y).abs() > SYMMETRY_TOL * x.abs().max(y.abs()).max(dmax) {
                        return Err(GaussError::NotSymmetric {
                            param: format!("diag[{t}]"),
                            row: i,
                            col: j,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Mean, banded covariances and `log det J`. Errors: `InvalidLength`
    /// (`T = 0`), `NonFinite`, `NotSymmetric` (diagonal blocks),
    /// `PrecisionNotPositiveDefinite { block, pivot }`.
    pub fn solve(&self) -> Result<BandedPosterior, GaussError> {
        if self.t_len == 0 {
            return Err(GaussError::InvalidLength {
                param: "BlockBanded".into(),
                found: 0,
                reason: "need at least one block".into(),
            });
        }
        self.validate()?;
        let (t_len, n, p) = (self.t_len, self.n, self.p);
        let nn = n * n;
        let bw = p + 1;
        let diag = self.diag.as_slice().expect("owned");
        let lower = self.lower.as_slice().expect("owned");
        // L[t][t-k] at lb[(t * bw + k) * nn ..]
        let mut lb = vec![0.0; t_len * bw * nn];
        let idx = |t: usize, k: usize| (t * bw + k) * nn;
        let mut tmp = vec![0.0; nn];
        let mut tmp2 = vec![0.0; nn];
        let mut bt = vec![0.0; nn];
        let mut prod = vec![0.0; nn];
        // tmp -= A Bᵀ
        let sub_abt = |tmp: &mut [f64], a: &[f64], b: &[f64], bt: &mut [f64], prod: &mut [f64]| {
            dense::transpose_slice(b, n, n, bt);
            dense::matmul_slice(a, bt, prod, n, n, n);
            for i in 0..nn {
                tmp[i] -= prod[i];
            }
        };
        let mut log_det = 0.0;
        for t in 0..t_len {
            let i0 = t.saturating_sub(p);
            for j in i0..t {
                let k = t - j;
                tmp.copy_from_slice(&lower[(t * p + k - 1) * nn..(t * p + k) * nn]);
                for i in i0..j {
                    let (a0, b0) = (idx(t, t - i), idx(j, j - i));
                    let a = lb[a0..a0 + nn].to_vec();
                    sub_abt(&mut tmp, &a, &lb[b0..b0 + nn], &mut bt, &mut prod);
                }
                // L[t][j] = tmp L_jj⁻ᵀ  <=>  L[t][j]ᵀ = L_jj⁻¹ tmpᵀ
                dense::transpose_slice(&tmp, n, n, &mut tmp2);
                let jj = idx(j, 0);
                dense::solve_lower_slice(&lb[jj..jj + nn], n, &mut tmp2, n);
                let o = idx(t, k);
                dense::transpose_slice(&tmp2, n, n, &mut lb[o..o + nn]);
            }
            tmp.copy_from_slice(&diag[t * nn..(t + 1) * nn]);
            for i in i0..t {
                let a0 = idx(t, t - i);
                let a = lb[a0..a0 + nn].to_vec();
                sub_abt(&mut tmp, &a, &a, &mut bt, &mut prod);
            }
            let o = idx(t, 0);
            dense::cholesky_slice(&tmp, n, &mut lb[o..o + nn])
                .map_err(|pivot| GaussError::PrecisionNotPositiveDefinite { block: t, pivot })?;
            for i in 0..n {
                log_det += 2.0 * lb[o + i * n + i].ln();
            }
        }
        // mean: L z = h, Lᵀ μ = z
        let mut mean = self.h.as_standard_layout().into_owned();
        {
            let z = mean.as_slice_mut().expect("owned");
            let mut v = vec![0.0; n];
            for t in 0..t_len {
                for k in 1..=p.min(t) {
                    let o = idx(t, k);
                    dense::matvec_slice(
                        &lb[o..o + nn],
                        &z[(t - k) * n..(t - k + 1) * n],
                        &mut v,
                        n,
                        n,
                    );
                    for i in 0..n {
                        z[t * n + i] -= v[i];
                    }
                }
                let o = idx(t, 0);
                dense::solve_lower_slice(&lb[o..o + nn], n, &mut z[t * n..(t + 1) * n], 1);
            }
            for t in (0..t_len).rev() {
                for k in 1..=p.min(t_len - 1 - t) {
                    let o = idx(t + k, k);
                    // v = L[t+k][t]ᵀ μ_{t+k}
                    for i in 0..n {
                        v[i] = 0.0;
                    }
                    for r in 0..n {
                        let mr = z[(t + k) * n + r];
                        for c in 0..n {
                            v[c] += lb[o + r * n + c] * mr;
                        }
                    }
                    for i in 0..n {
                        z[t * n + i] -= v[i];
                    }
                }
                let o = idx(t, 0);
                dense::solve_lower_t_slice(&lb[o..o + nn], n, &mut z[t * n..(t + 1) * n], 1);
            }
        }
        // selected inversion: sb[(t*bw + k)] = Σ[t][t-k]
        let mut sb = vec![0.0; t_len * bw * nn];
        let mut acc = vec![0.0; nn];
        let mut sik = vec![0.0; nn];
        // Σ[i][k] for |i − k| ≤ p, both already computed
        let get = |sb: &[f64], i: usize, k: usize, out: &mut [f64]| {
            if i >= k {
                let o = idx(i, i - k);
                out.copy_from_slice(&sb[o..o + nn]);
            } else {
                let o = idx(k, k - i);
                dense::transpose_slice(&sb[o..o + nn], n, n, out);
            }
        };
        for j in (0..t_len).rev() {
            let kmax = (j + p).min(t_len - 1);
            let ljj = idx(j, 0);
            for i in (j + 1..=kmax).rev() {
                for v in acc.iter_mut() {
                    *v = 0.0;
                }
                for k in j + 1..=kmax {
                    get(&sb, i, k, &mut sik);
                    let o = idx(k, k - j);
                    dense::matmul_slice(&sik, &lb[o..o + nn], &mut prod, n, n, n);
                    for q in 0..nn {
                        acc[q] -= prod[q];
                    }
                }
                // Σ[i][j] = acc L_jj⁻¹  <=>  Σ[i][j]ᵀ = L_jj⁻ᵀ accᵀ
                dense::transpose_slice(&acc, n, n, &mut tmp2);
                dense::solve_lower_t_slice(&lb[ljj..ljj + nn], n, &mut tmp2, n);
                let o = idx(i, i - j);
                dense::transpose_slice(&tmp2, n, n, &mut sb[o..o + nn]);
            }
            // Σ[j][j] = (L_jj⁻ᵀ − Σ_k Σ[j][k] L[k][j]) L_jj⁻¹
            // L_jj⁻ᵀ: invert L_jj, transpose
            for v in tmp.iter_mut() {
                *v = 0.0;
            }
            for i in 0..n {
                tmp[i * n + i] = 1.0;
            }
            dense::solve_lower_slice(&lb[ljj..ljj + nn], n, &mut tmp, n);
            dense::transpose_slice(&tmp, n, n, &mut acc);
            for k in j + 1..=kmax {
                get(&sb, j, k, &mut sik);
                let o = idx(k, k - j);
                dense::matmul_slice(&sik, &lb[o..o + nn], &mut prod, n, n, n);
                for q in 0..nn {
                    acc[q] -= prod[q];
                }
            }
            dense::transpose_slice(&acc, n, n, &mut tmp2);
            dense::solve_lower_t_slice(&lb[ljj..ljj + nn], n, &mut tmp2, n);
            let o = idx(j, 0);
            dense::transpose_slice(&tmp2, n, n, &mut sb[o..o + nn]);
            dense::symmetrise_slice(&mut sb[o..o + nn], n);
        }
        let mut covs = Array3::zeros((t_len, n, n));
        let mut cross: Vec<Array3<f64>> = (0..p).map(|_| Array3::zeros((t_len, n, n))).collect();
        {
            let cs = covs.as_slice_mut().expect("owned");
            for t in 0..t_len {
                let o = idx(t, 0);
                cs[t * nn..(t + 1) * nn].copy_from_slice(&sb[o..o + nn]);
            }
        }
        for (km1, c) in cross.iter_mut().enumerate() {
            let k = km1 + 1;
            let cs = c.as_slice_mut().expect("owned");
            for t in k..t_len {
                let o = idx(t, k);
                cs[t * nn..(t + 1) * nn].copy_from_slice(&sb[o..o + nn]);
            }
        }
        Ok(BandedPosterior {
            mean,
            covs,
            cross,
            log_det_precision: log_det,
        })
    }
}
