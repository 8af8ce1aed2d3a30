//! Exact inference by enumerating all `S^T` switching paths (docs/math.md §3).
//!
//! With a switch-reset structure (docs/math.md §8) each path's Kalman filter
//! predicts `N(mu0_i, V0_i)` at the path's reset steps and its RTS smoother
//! stops there (gain 0, see `lds.rs`); this is exact, and the reference the
//! other engines are tested against. The regime dynamics statistics leave the
//! reset steps out.

use ndarray::{Array2, Array3, ArrayView2};

use crate::config::ExactConfig;
use crate::engine::{Engine, EngineKind, ObjectiveKind, SldsPosterior, SuffStats};
use crate::lds::PathLds;
use crate::model::Prepared;
use crate::{InferError, SldsModel};

fn next_path(path: &mut [usize], s: usize) -> bool {
    for v in path.iter_mut().rev() {
        *v += 1;
        if *v < s {
            return true;
        }
        *v = 0;
    }
    false
}

fn log_prior(prep: &Prepared, path: &[usize]) -> f64 {
    let s = prep.s;
    let mut lp = prep.log_pi0[path[0]];
    for w in path.windows(2) {
        lp += prep.log_z[w[0] * s + w[1]];
    }
    lp
}

impl Engine for ExactConfig {
    fn kind(&self) -> EngineKind {
        EngineKind::Exact
    }

    fn infer(&self, model: &SldsModel, y: ArrayView2<f64>) -> Result<SldsPosterior, InferError> {
        let prep = Prepared::new(model, y)?;
        let (s, n, p) = (prep.s, prep.n, prep.p);
        let t = y.nrows();
        let paths = (s as u128)
            .checked_pow(t as u32)
            .filter(|_| t <= u32::MAX as usize)
            .unwrap_or(u128::MAX);
        if paths > self.max_paths {
            return Err(InferError::TooLarge {
                s,
                t,
                paths,
                limit: self.max_paths,
            });
        }
        let mut lds = PathLds::new(&prep, t);
        let mut path = vec![0usize; t];
        // pass 1: log p(s, Y) for every path
        let mut logj = Vec::with_capacity(paths as usize);
        loop {
            let lp = log_prior(&prep, &path);
            let v = if lp == f64::NEG_INFINITY {
                f64::NEG_INFINITY
            } else {
                lp + lds.filter(&prep, &path, y)?
            };
            logj.push(v);
            if !next_path(&mut path, s) {
                break;
            }
        }
        let log_py = crate::kern::logsumexp(&logj);
        let (best, _) = logj
            .iter()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |acc, (k, &v)| if v > acc.1 { (k, v) } else { acc },
            );
        // pass 2: smoothed moments weighted by p(s | Y)
        let mut sw = Array2::<f64>::zeros((t, s));
        let mut xi = Array2::<f64>::zeros((s, s));
        let mut mean = Array2::<f64>::zeros((t, n));
        let mut sec = Array3::<f64>::zeros((t, n, n));
        let mut stats = SuffStats::zeros(s, n, p);
        let mut map_path = vec![0usize; t];
        path.fill(0);
        let mut k = 0usize;
        loop {
            if k == best {
                map_path.copy_from_slice(&path);
            }
            let w = (logj[k] - log_py).exp();
            if w > 0.0 {
                lds.filter(&prep, &path, y)?;
                lds.smooth(&prep, &path)?;
                for tt in 0..t {
                    sw[[tt, path[tt]]] += w;
                    if tt > 0 {
                        xi[[path[tt - 1], path[tt]]] += w;
                    }
                    let m = &lds.sm[tt * p..(tt + 1) * p];
                    let pc = &lds.sp[tt * p * p..(tt + 1) * p * p];
                    for a in 0..n {
                        mean[[tt, a]] += w * m[a];
                        for b in 0..n {
                            sec[[tt, a, b]] += w * (pc[a * p + b] + m[a] * m[b]);
                        }
                    }
                }
                lds.add_stats(&prep, &mut stats, n, &path, w);
            }
            k += 1;
            if !next_path(&mut path, s) {
                break;
            }
        }
        stats.finish_init(&prep.m0, &prep.v0);
        for tt in 0..t {
            for a in 0..n {
                for b in 0..n {
                    sec[[tt, a, b]] -= mean[[tt, a]] * mean[[tt, b]];
                }
            }
        }
        Ok(SldsPosterior {
            engine: EngineKind::Exact,
            objective: log_py,
            objective_kind: ObjectiveKind::LogLikelihood,
            switch_marginals: sw,
            expected_transitions: xi,
            state_mean: mean,
            state_cov: sec,
            map_path: Some(map_path),
            iterations: None,
            objective_trace: vec![log_py],
            stats: Some(stats),
            smoothed: true,
        })
    }
}
