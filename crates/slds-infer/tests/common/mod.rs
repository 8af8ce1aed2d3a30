//! Independent oracles for the tests: dense joint Gaussian per switching path,
//! and brute-force enumeration of all paths on top of it.
#![allow(dead_code, clippy::needless_range_loop)]

use ndarray::{s, Array1, Array2, Array3, ArrayView2};
use slds_infer::SldsModel;

/// Dense Cholesky (lower), panics if not PD (test helper).
pub fn chol(a: &Array2<f64>) -> Array2<f64> {
    let n = a.nrows();
    let mut l = Array2::<f64>::zeros((n, n));
    for j in 0..n {
        let mut s = a[[j, j]];
        for k in 0..j {
            s -= l[[j, k]] * l[[j, k]];
        }
        assert!(s > 0.0, "not PD");
        l[[j, j]] = s.sqrt();
        for i in j + 1..n {
            let mut s = a[[i, j]];
            for k in 0..j {
                s -= l[[i, k]] * l[[j, k]];
            }
            l[[i, j]] = s / l[[j, j]];
        }
    }
    l
}

/// Solve `a x = b` with `a` SPD (dense Cholesky).
pub fn spd_solve(a: &Array2<f64>, b: &Array2<f64>) -> Array2<f64> {
    let l = chol(a);
    let n = a.nrows();
    let mut x = b.clone();
    for c in 0..b.ncols() {
        for i in 0..n {
            let mut s = x[[i, c]];
            for k in 0..i {
                s -= l[[i, k]] * x[[k, c]];
            }
            x[[i, c]] = s / l[[i, i]];
        }
        for i in (0..n).rev() {
            let mut s = x[[i, c]];
            for k in i + 1..n {
                s -= l[[k, i]] * x[[k, c]];
            }
            x[[i, c]] = s / l[[i, i]];
        }
    }
    x
}

pub fn log_det_spd(a: &Array2<f64>) -> f64 {
    let l = chol(a);
    2.0 * l.diag().iter().map(|v| v.ln()).sum::<f64>()
}

/// Posterior of the stacked states along one path, by conditioning the dense joint Gaussian.
pub struct PathPosterior {
    pub loglik: f64,
    /// T × P
    pub mean: Array2<f64>,
    /// T × P × P
    pub cov: Array3<f64>,
    /// (T-1) × P × P : Cov(z_{t+1}, z_t)
    pub cross: Array3<f64>,
}

pub fn dense_path(model: &SldsModel, path: &[usize], y: ArrayView2<f64>) -> PathPosterior {
    let t = path.len();
    let p = model.stacked_dim();
    let m = model.obs_dim();
    let d = t * p;
    // prior mean and covariance of all z
    let mut mu = Array1::<f64>::zeros(d);
    let mut sig = Array2::<f64>::zeros((d, d));
    let i0 = path[0];
    mu.slice_mut(s![..p]).assign(&model.initial[i0].mean);
    sig.slice_mut(s![..p, ..p]).assign(&model.initial[i0].cov);
    for tt in 1..t {
        if model.is_reset(path[tt - 1], path[tt]) {
            // switch reset: z_t ~ N(mu0_i, V0_i), independent of the past
            let init = &model.initial[path[tt]];
            mu.slice_mut(s![tt * p..(tt + 1) * p]).assign(&init.mean);
            sig.slice_mut(s![tt * p..(tt + 1) * p, tt * p..(tt + 1) * p])
                .assign(&init.cov);
            continue;
        }
        let (a, b, q) = model.stacked_dynamics(path[tt]);
        let prev = mu.slice(s![(tt - 1) * p..tt * p]).to_owned();
        mu.slice_mut(s![tt * p..(tt + 1) * p])
            .assign(&(a.dot(&prev) + &b));
        for u in 0..tt {
            let blk = sig
                .slice(s![(tt - 1) * p..tt * p, u * p..(u + 1) * p])
                .to_owned();
            let v = a.dot(&blk);
            sig.slice_mut(s![tt * p..(tt + 1) * p, u * p..(u + 1) * p])
                .assign(&v);
            sig.slice_mut(s![u * p..(u + 1) * p, tt * p..(tt + 1) * p])
                .assign(&v.t());
        }
        let pp = sig
            .slice(s![(tt - 1) * p..tt * p, (tt - 1) * p..tt * p])
            .to_owned();
        let v = a.dot(&pp).dot(&a.t()) + q;
        sig.slice_mut(s![tt * p..(tt + 1) * p, tt * p..(tt + 1) * p])
            .assign(&v);
    }
    // observed entries
    let mut obs = Vec::new();
    for tt in 0..t {
        for k in 0..m {
            if !y[[tt, k]].is_nan() {
                obs.push((tt, k));
            }
        }
    }
    let k = obs.len();
    let mut h = Array2::<f64>::zeros((k, d)); // y_obs = H z + dvec + noise
    let mut dvec = Array1::<f64>::zeros(k);
    let mut rr = Array2::<f64>::zeros((k, k));
    let mut yv = Array1::<f64>::zeros(k);
    for (a, &(tt, comp)) in obs.iter().enumerate() {
        let (c, dd, r) = model.stacked_emission(path[tt]);
        h.slice_mut(s![a, tt * p..(tt + 1) * p])
            .assign(&c.row(comp));
        dvec[a] = dd[comp];
        yv[a] = y[[tt, comp]];
        for (b, &(tu, comp2)) in obs.iter().enumerate() {
            if tu == tt {
                rr[[a, b]] = r[[comp, comp2]];
            }
        }
    }
    if k == 0 {
        return split(mu, sig, 0.0, t, p);
    }
    let syy = h.dot(&sig).dot(&h.t()) + &rr;
    let e = &yv - &h.dot(&mu) - &dvec;
    let se = spd_solve(&syy, &e.clone().insert_axis(ndarray::Axis(1)));
    let quad = e.dot(&se.column(0));
    let loglik = -0.5 * (quad + log_det_spd(&syy) + k as f64 * (2.0 * std::f64::consts::PI).ln());
    let sh = sig.dot(&h.t()); // d × k
    let post_mu = &mu + &sh.dot(&se.column(0));
    let x = spd_solve(&syy, &sh.t().to_owned()); // k × d
    let post_sig = &sig - &sh.dot(&x);
    split(post_mu, post_sig, loglik, t, p)
}

fn split(mu: Array1<f64>, sig: Array2<f64>, loglik: f64, t: usize, p: usize) -> PathPosterior {
    let mut mean = Array2::zeros((t, p));
    let mut cov = Array3::zeros((t, p, p));
    let mut cross = Array3::zeros((t.saturating_sub(1), p, p));
    for tt in 0..t {
        mean.row_mut(tt).assign(&mu.slice(s![tt * p..(tt + 1) * p]));
        cov.slice_mut(s![tt, .., ..])
            .assign(&sig.slice(s![tt * p..(tt + 1) * p, tt * p..(tt + 1) * p]));
        if tt + 1 < t {
            cross
                .slice_mut(s![tt, .., ..])
                .assign(&sig.slice(s![(tt + 1) * p..(tt + 2) * p, tt * p..(tt + 1) * p]));
        }
    }
    PathPosterior {
        loglik,
        mean,
        cov,
        cross,
    }
}

/// Brute-force oracle over all S^T paths using the dense per-path posterior.
pub struct Brute {
    pub log_py: f64,
    pub marginals: Array2<f64>,
    pub xi: Array2<f64>,
    pub mean: Array2<f64>,
    pub cov: Array3<f64>,
    pub map_path: Vec<usize>,
    /// Σ_{t≥1, not a reset step} Σ_paths w 1[s_t=i] E[x_t [z_{t-1};1]ᵀ]
    pub s_x_xbar: Array3<f64>,
    pub s_xbar_xbar: Array3<f64>,
    pub s_xx: Array3<f64>,
    pub w: Array1<f64>,
}

pub fn brute(model: &SldsModel, y: ArrayView2<f64>) -> Brute {
    let t = y.nrows();
    let s = model.num_regimes();
    let n = model.state_dim();
    let p = model.stacked_dim();
    let npaths = s.pow(t as u32);
    let mut paths = Vec::new();
    let mut lj = Vec::new();
    let mut posts = Vec::new();
    for code in 0..npaths {
        let mut c = code;
        let mut path = vec![0; t];
        for tt in (0..t).rev() {
            path[tt] = c % s;
            c /= s;
        }
        let mut lp = model.chain.pi0()[path[0]].ln();
        for w in path.windows(2) {
            lp += model.chain.transition()[[w[0], w[1]]].ln();
        }
        let post = dense_path(model, &path, y);
        lj.push(lp + post.loglik);
        paths.push(path);
        posts.push(post);
    }
    let mx = lj.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let log_py = mx + lj.iter().map(|v| (v - mx).exp()).sum::<f64>().ln();
    let best = (0..npaths)
        .max_by(|&a, &b| lj[a].partial_cmp(&lj[b]).unwrap())
        .unwrap();
    let mut out = Brute {
        log_py,
        marginals: Array2::zeros((t, s)),
        xi: Array2::zeros((s, s)),
        mean: Array2::zeros((t, n)),
        cov: Array3::zeros((t, n, n)),
        map_path: paths[best].clone(),
        s_x_xbar: Array3::zeros((s, n, p + 1)),
        s_xbar_xbar: Array3::zeros((s, p + 1, p + 1)),
        s_xx: Array3::zeros((s, n, n)),
        w: Array1::zeros(s),
    };
    let mut second = Array3::<f64>::zeros((t, n, n));
    for (k, path) in paths.iter().enumerate() {
        let w = (lj[k] - log_py).exp();
        let post = &posts[k];
        for tt in 0..t {
            out.marginals[[tt, path[tt]]] += w;
            if tt > 0 {
                out.xi[[path[tt - 1], path[tt]]] += w;
            }
            for a in 0..n {
                out.mean[[tt, a]] += w * post.mean[[tt, a]];
                for b in 0..n {
                    second[[tt, a, b]] +=
                        w * (post.cov[[tt, a, b]] + post.mean[[tt, a]] * post.mean[[tt, b]]);
                }
            }
            if tt > 0 && !model.is_reset(path[tt - 1], path[tt]) {
                let i = path[tt];
                out.w[i] += w;
                for a in 0..n {
                    for b in 0..p {
                        out.s_x_xbar[[i, a, b]] += w
                            * (post.cross[[tt - 1, a, b]]
                                + post.mean[[tt, a]] * post.mean[[tt - 1, b]]);
                    }
                    out.s_x_xbar[[i, a, p]] += w * post.mean[[tt, a]];
                    for b in 0..n {
                        out.s_xx[[i, a, b]] +=
                            w * (post.cov[[tt, a, b]] + post.mean[[tt, a]] * post.mean[[tt, b]]);
                    }
                }
                for a in 0..p {
                    for b in 0..p {
                        out.s_xbar_xbar[[i, a, b]] += w
                            * (post.cov[[tt - 1, a, b]]
                                + post.mean[[tt - 1, a]] * post.mean[[tt - 1, b]]);
                    }
                    out.s_xbar_xbar[[i, a, p]] += w * post.mean[[tt - 1, a]];
                    out.s_xbar_xbar[[i, p, a]] += w * post.mean[[tt - 1, a]];
                }
                out.s_xbar_xbar[[i, p, p]] += w;
            }
        }
    }
    for tt in 0..t {
        for a in 0..n {
            for b in 0..n {
                out.cov[[tt, a, b]] = second[[tt, a, b]] - out.mean[[tt, a]] * out.mean[[tt, b]];
            }
        }
    }
    out
}

/// Relative/absolute closeness: |a-b| ≤ tol·max(1, |a|, |b|), elementwise max.
pub fn rel_err<D: ndarray::Dimension>(
    a: &ndarray::Array<f64, D>,
    b: &ndarray::Array<f64, D>,
) -> f64 {
    assert_eq!(a.shape(), b.shape());
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs() / 1f64.max(x.abs()).max(y.abs()))
        .fold(0.0, f64::max)
}
