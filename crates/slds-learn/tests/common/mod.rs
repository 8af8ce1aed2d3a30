//! Shared test helpers.
#![allow(dead_code)]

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
