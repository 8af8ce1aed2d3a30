//! Coarse timing of filter + RTS smoother; run under `perf stat` for CPU time:
//! `cargo run --release -p slds-gauss --example kalman_timing -- 8 8 10000 20`.
use ndarray::{Array1, Array2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use slds_gauss::{Emission, Gaussian, Lgssm};

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> Array2<f64> {
    Array2::from_shape_fn((r, c), |_| rng.sample(StandardNormal))
}

fn spd(rng: &mut ChaCha8Rng, n: usize, eps: f64) -> Array2<f64> {
    let b = randn(rng, n, n);
    let mut a = b.dot(&b.t()) / n as f64;
    for i in 0..n {
        a[[i, i]] += eps;
    }
    0.5 * (&a + &a.t())
}

fn main() {
    if std::env::var("CALIB").is_ok() {
        calib();
    }
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("usize"))
        .collect();
    let (n, m, t, reps) = match args[..] {
        [n, m, t, r] => (n, m, t, r),
        _ => (8, 8, 10_000, 20),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = randn(&mut rng, n, n);
    let f = a.iter().map(|v| v * v).sum::<f64>().sqrt();
    let a = a * (0.95 / f);
    let init = Gaussian::new(Array1::zeros(n), spd(&mut rng, n, 0.5)).unwrap();
    let em = Emission::new(
        randn(&mut rng, m, n),
        Array1::zeros(m),
        spd(&mut rng, m, 0.2),
    )
    .unwrap();
    let model =
        Lgssm::time_invariant(init, a, Array1::zeros(n), spd(&mut rng, n, 0.1), em).unwrap();
    let (_, y) = model.sample(t, &mut rng).unwrap();
    let start = std::time::Instant::now();
    let mut ll = 0.0;
    for _ in 0..reps {
        let s0 = std::time::Instant::now();
        ll += model.smooth(y.view()).unwrap().log_likelihood;
        if std::env::var("EACH").is_ok() {
            eprintln!("{:.3}", s0.elapsed().as_secs_f64() / t as f64 * 1e6);
        }
    }
    let el = start.elapsed().as_secs_f64();
    println!(
        "N={n} M={m} T={t}: {:.3} us/step wall (ll {ll:.3})",
        el / (reps * t) as f64 * 1e6
    );
}

#[allow(dead_code)]
pub fn calib() {
    let n = 8;
    let a: Vec<f64> = (0..n * n).map(|i| (i as f64).sin()).collect();
    let mut b: Vec<f64> = (0..n * n).map(|i| (i as f64).cos()).collect();
    let mut c = vec![0.0; n * n];
    let reps = 1_000_000;
    let start = std::time::Instant::now();
    for _ in 0..reps {
        slds_gauss::dense::matmul_slice(&a, &b, &mut c, n, n, n);
        b[0] = c[1] * 1e-3;
    }
    println!(
        "matmul 8x8x8: {:.1} ns/call ({})",
        start.elapsed().as_secs_f64() / reps as f64 * 1e9,
        c[3]
    );
}
