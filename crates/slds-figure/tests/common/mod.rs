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
