//! Shared helpers: random chains and the brute-force oracle over all `S^T` paths.
#![allow(dead_code)]

use ndarray::{Array1, Array2, Array3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use slds_markov::MarkovChain;

/// A random chain; with `zeros`, each off-diagonal entry is zeroed with
/// probability 0.3 (the diagonal is kept, so every row stays non-empty).
pub fn random_chain(s: usize, zeros: bool, rng: &mut impl Rng) -> MarkovChain {
    let mut pi0 = Array1::from_shape_fn(s, |_| rng.random::<f64>() + 0.05);
    if zeros && s > 1 {
        pi0[s - 1] = 0.0;
    }
    let total = pi0.sum();
    pi0 /= total;
    let mut z = Array2::from_shape_fn((s, s), |_| rng.random::<f64>() + 0.01);
    if zeros {
        for j in 0..s {
            for i in 0..s {
                if i != j && rng.random::<f64>() < 0.3 {
                    z[[j, i]] = 0.0;
                }
            }
        }
    }
    for mut row in z.rows_mut() {
        let t = row.sum();
        row /= t;
    }
    MarkovChain::new(pi0, z).expect("valid random chain")
}

pub fn random_log_lik(t: usize, s: usize, scale: f64, rng: &mut impl Rng) -> Array2<f64> {
    Array2::from_shape_fn((t, s), |_| -scale * rng.random::<f64>())
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Exact quantities by enumerating every path.
pub struct Brute {
    pub log_z: f64,
    pub marginals: Array2<f64>,
    pub pairwise: Array3<f64>,
    pub expected: Array2<f64>,
    pub map_path: Vec<usize>,
    pub map_score: f64,
}

pub fn log_joint(chain: &MarkovChain, ll: &Array2<f64>, path: &[usize]) -> f64 {
    let mut v = chain.log_pi0()[path[0]] + ll[[0, path[0]]];
    for t in 1..path.len() {
        v += chain.log_transition()[[path[t - 1], path[t]]] + ll[[t, path[t]]];
    }
    v
}

pub fn brute(chain: &MarkovChain, ll: &Array2<f64>) -> Brute {
    let (t, s) = ll.dim();
    let n = s.pow(t as u32);
    let mut paths = Vec::with_capacity(n);
    let mut scores = Vec::with_capacity(n);
    for code in 0..n {
        let mut c = code;
        let path: Vec<usize> = (0..t)
            .map(|_| {
                let v = c % s;
                c /= s;
                v
            })
            .collect();
        scores.push(log_joint(chain, ll, &path));
        paths.push(path);
    }
    let m = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let total: f64 = scores.iter().map(|v| (v - m).exp()).sum();
    let log_z = m + total.ln();
    let mut marginals = Array2::zeros((t, s));
    let mut pairwise = Array3::zeros((t.saturating_sub(1), s, s));
    let mut best = 0;
    for (k, (p, &sc)) in paths.iter().zip(&scores).enumerate() {
        let w = (sc - log_z).exp();
        for tt in 0..t {
            marginals[[tt, p[tt]]] += w;
            if tt + 1 < t {
                pairwise[[tt, p[tt], p[tt + 1]]] += w;
            }
        }
        if sc > scores[best] {
            best = k;
        }
    }
    let expected = pairwise.sum_axis(ndarray::Axis(0));
    Brute {
        log_z,
        marginals,
        pairwise,
        expected,
        map_path: paths[best].clone(),
        map_score: scores[best],
    }
}

pub fn max_abs_diff<D: ndarray::Dimension>(
    a: &ndarray::Array<f64, D>,
    b: &ndarray::Array<f64, D>,
) -> f64 {
    assert_eq!(a.shape(), b.shape());
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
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
