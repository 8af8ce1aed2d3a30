//! Shared test helpers: random models and the dense joint-Gaussian oracle.
#![allow(dead_code, clippy::needless_range_loop)]

use ndarray::{s, Array1, Array2, Array3};
use ndarray_linalg::{Cholesky, Inverse, UPLO};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use slds_gauss::{Emission, Gaussian, Lgssm};

pub fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> Array2<f64> {
    Array2::from_shape_fn((r, c), |_| rng.sample(StandardNormal))
}

pub fn randv(rng: &mut ChaCha8Rng, n: usize) -> Array1<f64> {
    Array1::from_shape_fn(n, |_| rng.sample(StandardNormal))
}

/// Random SPD: B Bᵀ / n + eps I.
pub fn rand_spd(rng: &mut ChaCha8Rng, n: usize, eps: f64) -> Array2<f64> {
    let b = randn(rng, n, n);
    let mut a = b.dot(&b.t()) / n as f64;
    for i in 0..n {
        a[[i, i]] += eps;
    }
    0.5 * (&a + &a.t())
}

/// Random matrix with spectral norm ≤ rho (hence spectral radius ≤ rho).
pub fn rand_stable(rng: &mut ChaCha8Rng, n: usize, rho: f64) -> Array2<f64> {
    let a = randn(rng, n, n);
    // Frobenius norm bounds the spectral norm.
    let f = a.iter().map(|v| v * v).sum::<f64>().sqrt();
    a * (rho / f)
}

pub fn rand_model(rng: &mut ChaCha8Rng, n: usize, m: usize) -> Lgssm {
    let init = Gaussian::new(randv(rng, n), rand_spd(rng, n, 0.5)).unwrap();
    let a = rand_stable(rng, n, 0.95);
    let b = randv(rng, n) * 0.3;
    let q = rand_spd(rng, n, 0.1);
    let em = Emission::new(randn(rng, m, n), randv(rng, m), rand_spd(rng, m, 0.2)).unwrap();
    Lgssm::time_invariant(init, a, b, q, em).unwrap()
}

/// Dense joint Gaussian of (x_{0:T-1}, y_{0:T-1}) under the model.
pub struct Joint {
    pub t: usize,
    pub n: usize,
    pub m: usize,
    pub mean: Array1<f64>,
    pub cov: Array2<f64>,
}

pub fn joint(model: &Lgssm, t_len: usize) -> Joint {
    let n = model.state_dim();
    let m = model.obs_dim();
    let dx = t_len * n;
    let dim = dx + t_len * m;
    let mut mean = Array1::zeros(dim);
    let mut cov = Array2::zeros((dim, dim));
    // state means and covariances
    let mut mx = vec![model.init().mean().clone()];
    // cxx[t][s] = Cov(x_t, x_s)
    let mut cxx = vec![vec![Array2::<f64>::zeros((n, n)); t_len]; t_len];
    cxx[0][0] = model.init().cov().clone();
    for t in 1..t_len {
        let d = model.dynamics_at(t).unwrap();
        mx.push(d.a().dot(&mx[t - 1]) + d.b());
        for s in 0..t {
            cxx[t][s] = d.a().dot(&cxx[t - 1][s]);
            cxx[s][t] = cxx[t][s].t().to_owned();
        }
        cxx[t][t] = d.a().dot(&cxx[t - 1][t - 1]).dot(&d.a().t()) + d.q();
    }
    for t in 0..t_len {
        mean.slice_mut(s![t * n..(t + 1) * n]).assign(&mx[t]);
        let e = model.emission_at(t).unwrap();
        mean.slice_mut(s![dx + t * m..dx + (t + 1) * m])
            .assign(&(e.c().dot(&mx[t]) + e.d()));
    }
    for t in 0..t_len {
        for u in 0..t_len {
            cov.slice_mut(s![t * n..(t + 1) * n, u * n..(u + 1) * n])
                .assign(&cxx[t][u]);
            let et = model.emission_at(t).unwrap();
            let eu = model.emission_at(u).unwrap();
            // Cov(y_t, x_u) = C_t Cov(x_t, x_u)
            let yx = et.c().dot(&cxx[t][u]);
            cov.slice_mut(s![dx + t * m..dx + (t + 1) * m, u * n..(u + 1) * n])
                .assign(&yx);
            cov.slice_mut(s![u * n..(u + 1) * n, dx + t * m..dx + (t + 1) * m])
                .assign(&yx.t());
            let mut yy = et.c().dot(&cxx[t][u]).dot(&eu.c().t());
            if t == u {
                yy += et.r();
            }
            cov.slice_mut(s![
                dx + t * m..dx + (t + 1) * m,
                dx + u * m..dx + (u + 1) * m
            ])
            .assign(&yy);
        }
    }
    Joint {
        t: t_len,
        n,
        m,
        mean,
        cov,
    }
}

/// Posterior of x_{0:T-1} given the observed entries of y_{0:t_max} (NaN = missing).
pub struct Cond {
    pub mean: Array1<f64>,
    pub cov: Array2<f64>,
    pub log_lik: f64,
}

pub fn condition(j: &Joint, y: &Array2<f64>, t_max: usize) -> Cond {
    let dx = j.t * j.n;
    let mut obs = vec![];
    for t in 0..=t_max {
        for i in 0..j.m {
            if !y[[t, i]].is_nan() {
                obs.push((dx + t * j.m + i, y[[t, i]]));
            }
        }
    }
    let k = obs.len();
    if k == 0 {
        return Cond {
            mean: j.mean.slice(s![..dx]).to_owned(),
            cov: j.cov.slice(s![..dx, ..dx]).to_owned(),
            log_lik: 0.0,
        };
    }
    let mut syy = Array2::zeros((k, k));
    let mut sxy = Array2::zeros((dx, k));
    let mut e = Array1::zeros(k);
    for (a, &(ia, ya)) in obs.iter().enumerate() {
        e[a] = ya - j.mean[ia];
        for (b, &(ib, _)) in obs.iter().enumerate() {
            syy[[a, b]] = j.cov[[ia, ib]];
        }
        for r in 0..dx {
            sxy[[r, a]] = j.cov[[r, ia]];
        }
    }
    let syy_inv = syy.inv().unwrap();
    let gain = sxy.dot(&syy_inv);
    let mean = &j.mean.slice(s![..dx]) + &gain.dot(&e);
    let cov = &j.cov.slice(s![..dx, ..dx]) - &gain.dot(&sxy.t());
    let l = syy.cholesky(UPLO::Lower).unwrap();
    let logdet: f64 = (0..k).map(|i| l[[i, i]].ln()).sum::<f64>() * 2.0;
    let quad = e.dot(&syy_inv.dot(&e));
    let log_lik = -0.5 * (quad + logdet + k as f64 * (2.0 * std::f64::consts::PI).ln());
    Cond { mean, cov, log_lik }
}

pub fn assert_close_arr(name: &str, a: &[f64], b: &[f64], rtol: f64) {
    assert_eq!(a.len(), b.len(), "{name}: length");
    let scale = b.iter().fold(1.0_f64, |s, v| s.max(v.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0_f64, |s, (x, y)| s.max((x - y).abs()));
    assert!(
        err <= rtol * scale,
        "{name}: max abs error {err:e} > {rtol:e} * scale {scale:e}"
    );
}

pub fn assert_close(name: &str, a: f64, b: f64, rtol: f64) {
    assert!(
        (a - b).abs() <= rtol * b.abs().max(1.0),
        "{name}: {a} vs {b} (diff {:e})",
        (a - b).abs()
    );
}

/// Block (t, u) of an x-covariance matrix.
pub fn block(c: &Array2<f64>, n: usize, t: usize, u: usize) -> Array2<f64> {
    c.slice(s![t * n..(t + 1) * n, u * n..(u + 1) * n])
        .to_owned()
}

pub fn sl3(a: &Array3<f64>, t: usize) -> Array2<f64> {
    a.slice(s![t, .., ..]).to_owned()
}

/// Reproducible proptest runs (issue 18): `cases` cases from a fixed seed
/// (`PROPTEST_RNG_SEED` overrides it), the ChaCha generator, and failures
/// persisted to (and replayed from) the committed file `file` under the
/// crate's `proptest-regressions/`.
pub fn proptest_config(cases: u32, file: &'static str) -> proptest::test_runner::Config {
    use proptest::test_runner::{Config, FileFailurePersistence, RngAlgorithm, RngSeed};
    let base = Config::default();
    let rng_seed = match base.rng_seed {
        RngSeed::Random => RngSeed::Fixed(0x5eed_0018),
        fixed => fixed,
    };
    Config {
        cases,
        rng_seed,
        rng_algorithm: RngAlgorithm::ChaCha,
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(file))),
        ..base
    }
}
