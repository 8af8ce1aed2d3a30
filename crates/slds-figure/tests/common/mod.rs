#![allow(dead_code)]
//! Shared test helpers: locating the CMU files in place.

use std::path::PathBuf;

/// The CMU directory (`SLDS_MOCAP_DIR`, else `<workspace>/../shared/mocap/cmu`).
/// `None` (with a printed skip) when absent; a test failure when `CI=true`.
pub fn mocap_dir(test: &str) -> Option<PathBuf> {
    let dir = match std::env::var_os("SLDS_MOCAP_DIR") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/mocap/cmu"),
    };
    if dir.join("labels.tsv").is_file() {
        return Some(dir);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "{test}: CI=true but the mocap directory {} is absent",
            dir.display()
        );
    }
    eprintln!(
        "{test}: skipped, mocap directory {} not found",
        dir.display()
    );
    None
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
