//! Small dense Gaussian kernels for HMM emissions: a hand-written Cholesky for
//! `D × D` covariances and blocked, allocation-free log-density evaluation of many
//! frames at once. (Kept local so this crate does not depend on `slds-gauss`.)

use std::f64::consts::PI;

/// Frames processed together by the blocked log-density kernel.
pub(crate) const BLOCK: usize = 64;

/// Lower Cholesky factor `L` (row-major, `d × d`) of a symmetric matrix given by
/// its lower triangle. Returns `Err((pivot, value))` if not positive definite.
pub(crate) fn cholesky_into(a: &[f64], l: &mut [f64], d: usize) -> Result<(), (usize, f64)> {
    l.fill(0.0);
    for i in 0..d {
        for j in 0..=i {
            let mut acc = a[i * d + j];
            for k in 0..j {
                acc -= l[i * d + k] * l[j * d + k];
            }
            if i == j {
                if !(acc > 0.0 && acc.is_finite()) {
                    return Err((i, acc));
                }
                l[i * d + i] = acc.sqrt();
            } else {
                l[i * d + j] = acc / l[j * d + j];
            }
        }
    }
    Ok(())
}

/// A factored Gaussian emission density.
#[derive(Clone, Debug)]
pub(crate) struct Factor {
    /// Mean, length `d`.
    pub mean: Vec<f64>,
    /// Full: lower Cholesky factor, row-major `d × d`; diagonal: standard deviations.
    pub chol: Vec<f64>,
    /// `1 / L_ii` (full) or `1 / σ_i` (diagonal).
    pub inv_diag: Vec<f64>,
    /// `−½ (d ln 2π + ln |Σ|)`.
    pub log_norm: f64,
    /// Full or diagonal.
    pub full: bool,
}

impl Factor {
    /// Factor a full covariance (lower triangle of `cov` is read).
    pub fn full(mean: &[f64], cov: &[f64]) -> Result<Self, (usize, f64)> {
        let d = mean.len();
        let mut chol = vec![0.0; d * d];
        cholesky_into(cov, &mut chol, d)?;
        let inv_diag: Vec<f64> = (0..d).map(|i| 1.0 / chol[i * d + i]).collect();
        let log_det: f64 = (0..d).map(|i| 2.0 * chol[i * d + i].ln()).sum();
        Ok(Factor {
            mean: mean.to_vec(),
            chol,
            inv_diag,
            log_norm: -0.5 * (d as f64 * (2.0 * PI).ln() + log_det),
            full: true,
        })
    }

    /// Factor a diagonal covariance given by its variances.
    pub fn diagonal(mean: &[f64], var: &[f64]) -> Result<Self, (usize, f64)> {
        let d = mean.len();
        for (i, &v) in var.iter().enumerate() {
            if !(v > 0.0 && v.is_finite()) {
                return Err((i, v));
            }
        }
        let chol: Vec<f64> = var.iter().map(|v| v.sqrt()).collect();
        let inv_diag = chol.iter().map(|s| 1.0 / s).collect();
        let log_det: f64 = var.iter().map(|v| v.ln()).sum();
        Ok(Factor {
            mean: mean.to_vec(),
            chol,
            inv_diag,
            log_norm: -0.5 * (d as f64 * (2.0 * PI).ln() + log_det),
            full: false,
        })
    }

    /// `tr(Σ⁻¹) = ‖L⁻¹‖_F²` (for the covariance penalty of the EM objective).
    pub fn trace_inverse(&self) -> f64 {
        let d = self.mean.len();
        if !self.full {
            return self.inv_diag.iter().map(|v| v * v).sum();
        }
        // Column c of L⁻¹ by forward substitution of e_c.
        let mut w = vec![0.0; d];
        let mut total = 0.0;
        for c in 0..d {
            w.fill(0.0);
            for i in c..d {
                let mut acc = if i == c { 1.0 } else { 0.0 };
                for (k, wk) in w.iter().enumerate().take(i).skip(c) {
                    acc -= self.chol[i * d + k] * wk;
                }
                w[i] = acc * self.inv_diag[i];
                total += w[i] * w[i];
            }
        }
        total
    }

    /// Log-densities of a block of `n ≤ BLOCK` frames given *transposed*:
    /// `yt[i * BLOCK + t] = y_t[i]`; written to `out[t * stride]`. `scratch` must
    /// hold `d * BLOCK + BLOCK` values.
    ///
    /// The triangular solve `L w = y − μ` runs column by column over all frames
    /// of the block at once, so the inner loops are contiguous and vectorise.
    /// On x86-64 with AVX2 a copy compiled for AVX2 is used (same operations in
    /// the same order, no FMA contraction, so the results are bit-identical).
    pub fn log_density_block(
        &self,
        yt: &[f64],
        n: usize,
        out: &mut [f64],
        stride: usize,
        scratch: &mut [f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the required CPU feature was detected at run time.
                unsafe { self.block_avx2(yt, n, out, stride, scratch) };
                return;
            }
        }
        self.block_impl(yt, n, out, stride, scratch);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn block_avx2(
        &self,
        yt: &[f64],
        n: usize,
        out: &mut [f64],
        stride: usize,
        scratch: &mut [f64],
    ) {
        self.block_impl(yt, n, out, stride, scratch);
    }

    #[inline(always)]
    fn block_impl(
        &self,
        yt: &[f64],
        n: usize,
        out: &mut [f64],
        stride: usize,
        scratch: &mut [f64],
    ) {
        let d = self.mean.len();
        let (w, quad) = scratch.split_at_mut(d * BLOCK);
        let quad = &mut quad[..n];
        quad.fill(0.0);
        for i in 0..d {
            let (done, rest) = w.split_at_mut(i * BLOCK);
            let wi = &mut rest[..n];
            let mu = self.mean[i];
            for (v, &y) in wi.iter_mut().zip(&yt[i * BLOCK..i * BLOCK + n]) {
                *v = y - mu;
            }
            if self.full {
                for j in 0..i {
                    let lij = self.chol[i * d + j];
                    if lij != 0.0 {
                        let wj = &done[j * BLOCK..j * BLOCK + n];
                        for (a, &b) in wi.iter_mut().zip(wj) {
                            *a -= lij * b;
                        }
                    }
                }
            }
            let s = self.inv_diag[i];
            for (q, a) in quad.iter_mut().zip(wi.iter_mut()) {
                *a *= s;
                *q += *a * *a;
            }
        }
        for (t, &q) in quad.iter().enumerate() {
            out[t * stride] = self.log_norm - 0.5 * q;
        }
    }

    /// Log-density of a single frame (reference path; allocation-free).
    #[cfg(test)]
    pub fn log_density(&self, y: &[f64], scratch: &mut [f64]) -> f64 {
        let d = y.len();
        let mut yt = vec![0.0; d * BLOCK];
        for (i, &v) in y.iter().enumerate() {
            yt[i * BLOCK] = v;
        }
        let mut out = [0.0];
        self.log_density_block(&yt, 1, &mut out, 1, scratch);
        out[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_and_density_against_hand_values() {
        // Σ = [[4, 2], [2, 3]] → L = [[2, 0], [1, √2]], |Σ| = 8.
        let cov = [4.0, 2.0, 2.0, 3.0];
        let f = Factor::full(&[1.0, -1.0], &cov).unwrap();
        assert!((f.chol[0] - 2.0).abs() < 1e-15);
        assert!((f.chol[2] - 1.0).abs() < 1e-15);
        assert!((f.chol[3] - 2f64.sqrt()).abs() < 1e-15);
        // Σ⁻¹ = (1/8) [[3, −2], [−2, 4]]; e = (1, 2): eᵀ Σ⁻¹ e = (3 − 8 + 16)/8.
        let mut scratch = vec![0.0; 2 * BLOCK + BLOCK];
        let ld = f.log_density(&[2.0, 1.0], &mut scratch);
        let expect = -0.5 * (11.0 / 8.0 + 8f64.ln() + 2.0 * (2.0 * PI).ln());
        assert!((ld - expect).abs() < 1e-14, "{ld} vs {expect}");
        assert!((f.trace_inverse() - 7.0 / 8.0).abs() < 1e-14);
        assert_eq!(
            Factor::full(&[0.0, 0.0], &[1.0, 2.0, 2.0, 1.0])
                .unwrap_err()
                .0,
            1
        );
    }
}
