//! Reusable pieces for cross-engine checks (slds-math §9): random small stable
//! models, comparison helpers, and [`check_engines`] for `cargo xtask check-engines`.

use ndarray::{Array1, Array2, ArrayView2};
use rand::Rng;
use rand_distr::StandardNormal;
use slds_markov::MarkovChain;

use crate::{Dynamics, Emission, EmissionSpec, InitialState, SldsModel};

fn randn(rng: &mut impl Rng) -> f64 {
    rng.sample(StandardNormal)
}

fn random_spd(rng: &mut impl Rng, n: usize, scale: f64) -> Array2<f64> {
    let g = Array2::from_shape_fn((n, n), |_| randn(rng));
    let mut a = g.dot(&g.t()) / n as f64 * 0.5;
    for i in 0..n {
        a[[i, i]] += 0.5;
    }
    a * scale
}

/// A random chain with sticky diagonal (`≈ 0.6–0.9`).
pub fn random_chain(rng: &mut impl Rng, s: usize) -> MarkovChain {
    let mut pi0 = Array1::from_shape_fn(s, |_| 0.2 + rng.random::<f64>());
    pi0 /= pi0.sum();
    let mut z = Array2::from_shape_fn((s, s), |_| 0.05 + rng.random::<f64>());
    for j in 0..s {
        let off: f64 = z.row(j).sum() - z[[j, j]];
        let stay = 0.6 + 0.3 * rng.random::<f64>();
        for i in 0..s {
            z[[j, i]] = if i == j {
                stay
            } else {
                (1.0 - stay) * z[[j, i]] / off.max(1e-300)
            };
        }
        if s == 1 {
            z[[j, j]] = 1.0;
        }
    }
    MarkovChain::new(pi0, z).expect("valid random chain")
}

/// A random stable SLDS with `s` regimes, state dim `n`, obs dim `m`, order `order`.
///
/// Each regime's `[A1 … Ap]` is scaled so that `Σ_k ‖A_k‖_F ≤ 0.95` (hence stable);
/// the regimes' biases are `separation × N(0, I)` and their `A` differ randomly,
/// so a larger `separation` makes the regimes easier to tell apart.
/// `Q_i` has scale 0.1, `R` 0.2 (shared emission, random `C`, `d`).
pub fn random_model(
    rng: &mut impl Rng,
    s: usize,
    n: usize,
    m: usize,
    order: usize,
    separation: f64,
) -> SldsModel {
    let chain = random_chain(rng, s);
    let mut dynamics = Vec::with_capacity(s);
    let mut initial = Vec::with_capacity(s);
    for _ in 0..s {
        let mut a = Array2::from_shape_fn((n, n * order), |_| randn(rng));
        let norms: f64 = (0..order)
            .map(|k| {
                let blk = a.slice(ndarray::s![.., k * n..(k + 1) * n]);
                blk.iter().map(|v| v * v).sum::<f64>().sqrt()
            })
            .sum();
        let target = 0.5 + 0.45 * rng.random::<f64>();
        a *= target / norms.max(1e-12);
        let b = Array1::from_shape_fn(n, |_| separation * randn(rng));
        let q = random_spd(rng, n, 0.1);
        dynamics.push(Dynamics { a, b, q });
        let mean = Array1::from_shape_fn(n * order, |_| randn(rng));
        let cov = random_spd(rng, n * order, 1.0);
        initial.push(InitialState { mean, cov });
    }
    let c = Array2::from_shape_fn((m, n), |_| randn(rng));
    let d = Array1::from_shape_fn(m, |_| 0.3 * randn(rng));
    let r = random_spd(rng, m, 0.2);
    SldsModel::new(
        chain,
        order,
        dynamics,
        initial,
        EmissionSpec::Shared(Emission { c, d, r }),
    )
    .expect("valid random model")
}

/// Mean over `t` of the total variation `½ Σ_i |a[t,i] − b[t,i]|` between two `T × S` marginal matrices.
pub fn mean_tv(a: ArrayView2<f64>, b: ArrayView2<f64>) -> f64 {
    let t = a.nrows().max(1);
    (&a - &b).mapv(f64::abs).sum() * 0.5 / t as f64
}

/// Max over `t` of the total variation between two `T × S` marginal matrices.
pub fn max_tv(a: ArrayView2<f64>, b: ArrayView2<f64>) -> f64 {
    a.rows()
        .into_iter()
        .zip(b.rows())
        .map(|(x, y)| {
            0.5 * x
                .iter()
                .zip(y.iter())
                .map(|(u, v)| (u - v).abs())
                .sum::<f64>()
        })
        .fold(0.0, f64::max)
}

/// RMS difference of two `T × N` mean trajectories.
pub fn rms(a: ArrayView2<f64>, b: ArrayView2<f64>) -> f64 {
    let k = a.len().max(1);
    ((&a - &b).mapv(|v| v * v).sum() / k as f64).sqrt()
}

/// Largest absolute difference of two arrays of the same shape.
pub fn max_abs_diff<D: ndarray::Dimension>(
    a: &ndarray::Array<f64, D>,
    b: &ndarray::Array<f64, D>,
) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
