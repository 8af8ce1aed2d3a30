//! Property tests over random stable models, streaming filter, long runs.
mod common;

use common::*;
use ndarray::{array, Array2, Array3};
use ndarray_linalg::{Cholesky, UPLO};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use slds_gauss::{Emission, Gaussian, Lgssm, StreamingFilter};

fn assert_spd_all(name: &str, covs: &Array3<f64>) {
    for (t, c) in covs.outer_iter().enumerate() {
        let c = c.to_owned();
        for i in 0..c.nrows() {
            for j in 0..c.ncols() {
                assert_eq!(c[[i, j]], c[[j, i]], "{name}[{t}] not exactly symmetric");
            }
        }
        assert!(
            c.cholesky(UPLO::Lower).is_ok(),
            "{name}[{t}] not positive definite"
        );
    }
}

proptest! {
    #![proptest_config(common::proptest_config(48, concat!(env!("CARGO_MANIFEST_DIR"), "/proptest-regressions/properties.txt")))]

    #[test]
    fn filter_smoother_well_posed(seed in 0u64..1_000_000, n in 1usize..5, m in 1usize..4, t in 1usize..30, miss in 0.0f64..0.5) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let model = rand_model(&mut rng, n, m);
        let (_, mut y) = model.sample(t, &mut rng).unwrap();
        for v in y.iter_mut() {
            if rng.random::<f64>() < miss {
                *v = f64::NAN;
            }
        }
        let f = model.filter(y.view()).unwrap();
        prop_assert!(f.log_likelihood.is_finite());
        assert_spd_all("filtered", &f.covs);
        assert_spd_all("predicted", &f.pred_covs);
        let s = model.smooth_filtered(&f).unwrap();
        prop_assert!(s.log_likelihood == f.log_likelihood);
        assert_spd_all("smoothed", &s.covs);
        // smoothing never increases the variance of any coordinate (PSD order)
        for tt in 0..t {
            for i in 0..n {
                prop_assert!(s.covs[[tt, i, i]] <= f.covs[[tt, i, i]] * (1.0 + 1e-9) + 1e-12);
            }
        }
        prop_assert!(s.means.iter().all(|v| v.is_finite()));
        // the streaming filter equals the batch filter exactly
        let mut sf = StreamingFilter::new(&model);
        for tt in 0..t {
            sf.push(y.row(tt)).unwrap();
            prop_assert_eq!(sf.mean().to_owned(), f.means.row(tt).to_owned());
            prop_assert_eq!(sf.cov().to_owned(), f.covs.index_axis(ndarray::Axis(0), tt).to_owned());
        }
        prop_assert_eq!(sf.log_likelihood(), f.log_likelihood);
        prop_assert_eq!(sf.steps(), t);
    }
}

/// T = 10^6 steps through the O(1)-memory streaming filter.
#[test]
fn streaming_one_million_steps() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let init = Gaussian::new(array![0.0, 0.0], array![[1.0, 0.0], [0.0, 1.0]]).unwrap();
    let a = array![[0.99, 0.05], [-0.05, 0.98]];
    let q = array![[0.01, 0.0], [0.0, 0.02]];
    let em = Emission::new(
        array![[1.0, 0.0], [0.3, 1.0]],
        array![0.1, -0.2],
        array![[0.1, 0.02], [0.02, 0.2]],
    )
    .unwrap();
    let model = Lgssm::time_invariant(init, a.clone(), array![0.0, 0.0], q, em).unwrap();
    let mut sf = StreamingFilter::new(&model);
    let mut x = array![0.0, 0.0];
    let mut y = array![0.0, 0.0];
    let t = 1_000_000;
    for k in 0..t {
        if k > 0 {
            x = a.dot(&x);
            x[0] += 0.1 * rng.sample::<f64, _>(rand_distr::StandardNormal);
            x[1] += 0.02f64.sqrt() * rng.sample::<f64, _>(rand_distr::StandardNormal);
        }
        y[0] = x[0] + 0.1 + 0.3 * rng.sample::<f64, _>(rand_distr::StandardNormal);
        y[1] = if k % 7 == 3 {
            f64::NAN
        } else {
            0.3 * x[0] + x[1] - 0.2 + 0.4 * rng.sample::<f64, _>(rand_distr::StandardNormal)
        };
        let inc = sf.push(y.view()).unwrap();
        assert!(inc.is_finite(), "step {k}");
    }
    assert_eq!(sf.steps(), t);
    assert!(sf.log_likelihood().is_finite());
    assert!(sf
        .mean()
        .iter()
        .chain(sf.cov().iter())
        .all(|v| v.is_finite()));
    // the per-step average log-likelihood is a sane negative number
    let avg = sf.log_likelihood() / t as f64;
    assert!(avg > -5.0 && avg < 5.0, "avg {avg}");
}

/// A long batch smoother run stays finite and symmetric.
#[test]
fn long_batch_smoother_finite() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let model = rand_model(&mut rng, 3, 2);
    let (_, y) = model.sample(20_000, &mut rng).unwrap();
    let s = model.smooth(y.view()).unwrap();
    assert!(s.log_likelihood.is_finite());
    assert!(s
        .means
        .iter()
        .chain(s.covs.iter())
        .chain(s.cross_covs.iter())
        .all(|v| v.is_finite()));
    let last: Array2<f64> = s.covs.index_axis(ndarray::Axis(0), 19_999).to_owned();
    assert!(last.cholesky(UPLO::Lower).is_ok());
}
