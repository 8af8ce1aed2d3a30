//! The blocked Gibbs sampler (docs/math.md §14) against exact enumeration.
use ndarray::Array2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use slds_infer::gibbs::{GibbsConfig, GibbsPosterior};
use slds_infer::testing::{random_model, random_per_regime_model, random_reset_composite};
use slds_infer::{AnyEngine, Engine, EngineKind, InferError, SldsModel};

fn cfg(seed: u64, samples: usize) -> GibbsConfig {
    GibbsConfig::builder()
        .chains(4)
        .burn_in(200)
        .samples(samples)
        .seed(seed)
        .check()
        .unwrap()
}

/// Every switch marginal and state mean within 4 Monte Carlo standard errors of
/// exact, with standard errors small enough (≤ 0.02 for the marginals) that
/// this says something, and split-R̂ below 1.05.
fn check_against_exact(
    model: &SldsModel,
    y: &Array2<f64>,
    seed: u64,
    samples: usize,
    what: &str,
) -> GibbsPosterior {
    let ex = AnyEngine::default_for(EngineKind::Exact)
        .infer(model, y.view())
        .unwrap();
    let g = cfg(seed, samples).run(model, y.view()).unwrap();
    let mut worst: f64 = 0.0;
    for ((&a, &b), &e) in g
        .switch_marginals
        .iter()
        .zip(ex.switch_marginals.iter())
        .zip(g.switch_mcse.iter())
    {
        assert!(e < 0.02, "{what}: mcse {e}");
        if e == 0.0 {
            // every draw agreed: the exact marginal must be all but certain
            assert!(
                (a - b).abs() < 1e-3,
                "{what}: {a} vs exact {b} with zero mcse"
            );
        } else {
            assert!(
                (a - b).abs() <= 4.0 * e,
                "{what}: {a} vs exact {b}, mcse {e}"
            );
            worst = worst.max((a - b).abs() / e);
        }
    }
    for ((&a, &b), &e) in g
        .state_mean
        .iter()
        .zip(ex.state_mean.iter())
        .zip(g.state_mean_mcse.iter())
    {
        assert!(
            e > 0.0 && (a - b).abs() <= 4.0 * e,
            "{what}: mean {a} vs exact {b}, mcse {e}"
        );
        worst = worst.max((a - b).abs() / e);
    }
    for &r in g.switch_rhat.iter().chain(g.state_mean_rhat.iter()) {
        assert!(r < 1.05, "{what}: rhat {r}");
    }
    println!(
        "{what}: largest |gibbs − exact| / mcse {worst:.2}; largest marginal mcse {:.4}",
        g.switch_mcse.iter().copied().fold(0.0, f64::max)
    );
    g
}

#[test]
fn gibbs_matches_exact_within_4_mcse() {
    let mut r = ChaCha8Rng::seed_from_u64(31);
    let model = random_model(&mut r, 2, 2, 2, 1, 1.0);
    let y = model.sample(8, &mut r).y;
    check_against_exact(&model, &y, 1, 2000, "plain S=2");
    let mut r = ChaCha8Rng::seed_from_u64(32);
    let model = random_model(&mut r, 3, 1, 2, 1, 1.0);
    let y = model.sample(6, &mut r).y;
    check_against_exact(&model, &y, 2, 2000, "plain S=3");
}

#[test]
fn gibbs_matches_exact_with_missing_entries() {
    let mut r = ChaCha8Rng::seed_from_u64(33);
    let model = random_model(&mut r, 2, 2, 2, 1, 1.0);
    let mut y = model.sample(8, &mut r).y;
    y[[2, 0]] = f64::NAN;
    y[[5, 1]] = f64::NAN;
    check_against_exact(&model, &y, 3, 4000, "missing entries");
}

/// Where the sampled states pin the regime, the chain hardly moves:
/// per-regime emissions (`y_t ≈ C_i z_t + d_i` for one `i` only; measured
/// here: single chains at 0.15–1.0 for a marginal whose exact value is 1.0),
/// and a fully missing frame, where `z_t` is drawn from the current regime's
/// own dynamics (measured: every chain at 1.000 for an exact 0.90). The
/// sampler is valid but has not converged, and split-R̂ says so.
#[test]
fn gibbs_rhat_flags_slow_mixing() {
    let mut r = ChaCha8Rng::seed_from_u64(33);
    let model = random_per_regime_model(&mut r, 2, 2, 2, 1, 1.0);
    let y = model.sample(8, &mut r).y;
    let g = cfg(5, 5000).run(&model, y.view()).unwrap();
    let worst = g.switch_rhat.iter().copied().fold(0.0, f64::max);
    assert!(worst > 1.2, "per-regime emission: split-R̂ {worst}");
    let mut r = ChaCha8Rng::seed_from_u64(33);
    let model = random_model(&mut r, 2, 2, 2, 1, 1.0);
    let mut y = model.sample(8, &mut r).y;
    y.row_mut(5).fill(f64::NAN);
    let ex = AnyEngine::default_for(EngineKind::Exact)
        .infer(&model, y.view())
        .unwrap();
    let g = cfg(1, 4000).run(&model, y.view()).unwrap();
    assert!((g.switch_marginals[[5, 0]] - ex.switch_marginals[[5, 0]]).abs() > 0.05);
    assert!(
        g.switch_rhat[[5, 0]] > 1.2,
        "missing frame: split-R̂ {}",
        g.switch_rhat[[5, 0]]
    );
}

#[test]
fn gibbs_is_reproducible_and_thread_count_free() {
    let mut r = ChaCha8Rng::seed_from_u64(35);
    let model = random_model(&mut r, 2, 2, 2, 1, 1.0);
    let y = model.sample(20, &mut r).y;
    let c = GibbsConfig::builder()
        .chains(3)
        .burn_in(10)
        .samples(50)
        .thin(2)
        .seed(9)
        .check()
        .unwrap();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| c.run(&model, y.view()).unwrap())
    };
    let (a, b, again) = (run(1), run(2), run(2));
    for (x, z) in [(&a, &b), (&b, &again)] {
        assert_eq!(x.switch_marginals, z.switch_marginals);
        assert_eq!(x.state_mean, z.state_mean);
        assert_eq!(x.switch_mcse, z.switch_mcse);
        assert_eq!(x.state_mean_rhat, z.state_mean_rhat);
    }
    // another seed gives other draws
    let other = GibbsConfig::builder()
        .chains(3)
        .burn_in(10)
        .samples(50)
        .thin(2)
        .seed(10)
        .check()
        .unwrap()
        .run(&model, y.view())
        .unwrap();
    assert_ne!(other.state_mean, a.state_mean);
}

#[test]
fn gibbs_refuses_order_2_and_bad_configs() {
    let mut r = ChaCha8Rng::seed_from_u64(36);
    let model = random_model(&mut r, 2, 2, 2, 2, 1.0);
    let y = model.sample(5, &mut r).y;
    let e = cfg(0, 100).run(&model, y.view()).unwrap_err();
    assert!(
        matches!(
            e,
            InferError::Unsupported {
                engine: "gibbs",
                ..
            }
        ),
        "{e}"
    );
    let model = random_reset_composite(&mut r, &[1, 2], 2, 2, 1, 1.0, 0.2).model;
    let y = model.sample(5, &mut r).y;
    let e = cfg(0, 100).run(&model, y.view()).unwrap_err();
    assert!(
        matches!(
            e,
            InferError::Unsupported {
                engine: "gibbs",
                ..
            }
        ),
        "{e}"
    );
    assert!(GibbsConfig::builder().samples(3).check().is_err());
    assert!(GibbsConfig::builder().thin(0).check().is_err());
    assert!(GibbsConfig::builder().chains(0).check().is_err());
    let model = random_model(&mut r, 2, 2, 2, 1, 1.0);
    let e = cfg(0, 100)
        .run(&model, Array2::zeros((4, 3)).view())
        .unwrap_err();
    assert!(matches!(e, InferError::ObservationDim { .. }), "{e}");
}
