//! CPU-time (not wall-time) measurements of the bench workloads, for a loaded
//! machine: reads `/proc/thread-self/schedstat` (Linux only).
use ndarray::{Array2, Array3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use slds_markov::{viterbi, Covariances, FbOptions, ForwardBackward, GaussianHmm, MarkovChain};

fn cpu_ns() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(f64::NAN)
}

fn time<F: FnMut() -> f64>(name: &str, reps: usize, mut f: F) {
    let mut sink = 0.0;
    sink += f();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t0 = cpu_ns();
        sink += f();
        best = best.min(cpu_ns() - t0);
    }
    println!(
        "{name:32} best CPU time {:8.2} ms  (sink {sink:.3e})",
        best / 1e6
    );
}

fn main() {
    let (k, d, t) = (8, 8, 100_000);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pi0 = ndarray::Array1::from_elem(k, 1.0 / k as f64);
    let mut z = Array2::from_shape_fn(
        (k, k),
        |(j, i)| if i == j { 20.0 } else { rng.random::<f64>() },
    );
    for mut r in z.rows_mut() {
        let s = r.sum();
        r /= s;
    }
    let chain = MarkovChain::new(pi0, z).unwrap();
    let means = Array2::from_shape_fn((k, d), |_| 3.0 * (rng.random::<f64>() - 0.5));
    let mut covs = Array3::zeros((k, d, d));
    for s in 0..k {
        let a = Array2::from_shape_fn((d, d), |_| rng.random::<f64>() - 0.5);
        covs.index_axis_mut(ndarray::Axis(0), s)
            .assign(&(a.dot(&a.t()) + Array2::<f64>::eye(d) * 0.5));
    }
    let hmm = GaussianHmm::new(chain, means, Covariances::Full(covs)).unwrap();
    let (_, y) = hmm.sample(t, &mut rng);
    let mut ll = Array2::zeros((t, k));
    let mut ws = ForwardBackward::new();
    let opts = FbOptions::default();
    time("loglik", 10, || {
        hmm.log_likelihoods_into(y.view(), &mut ll).unwrap();
        ll[[0, 0]]
    });
    time("forward_backward", 10, || {
        ws.run(hmm.chain(), ll.view(), &opts)
            .unwrap()
            .log_likelihood
    });
    time("loglik + forward_backward", 10, || {
        hmm.log_likelihoods_into(y.view(), &mut ll).unwrap();
        ws.run(hmm.chain(), ll.view(), &opts)
            .unwrap()
            .log_likelihood
    });
    time("loglik + viterbi", 10, || {
        hmm.log_likelihoods_into(y.view(), &mut ll).unwrap();
        viterbi(hmm.chain(), ll.view()).unwrap().1
    });
}
