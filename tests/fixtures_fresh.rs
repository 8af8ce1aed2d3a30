//! The committed fixtures under `fixtures/cli/` equal a fresh generation.

use std::path::Path;

#[test]
fn fixtures_are_fresh() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = slds::fixtures::generate();
    assert!(!files.is_empty());
    // `SLDS_UPDATE_FIXTURES=1 cargo test --test fixtures_fresh` rewrites them
    // (what `cargo xtask fixtures` does).
    let update = std::env::var_os("SLDS_UPDATE_FIXTURES").is_some();
    for (rel, want) in files {
        let path = root.join(&rel);
        if update {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &want).unwrap();
        }
        let have = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            have == want,
            "fixtures are stale: run `cargo xtask fixtures` ({} differs)",
            rel.display()
        );
    }
}

#[test]
fn schema_example_loads_with_the_library() {
    let f = slds::learn::persist::file_from_json_str(slds::fixtures::SCHEMA_EXAMPLE).unwrap();
    assert_eq!(f.model.num_regimes(), 2);
    assert_eq!(f.model.order(), 2);
    assert_eq!(f.model.stacked_dim(), 2);
    assert_eq!(f.blocks.unwrap().len(), 2);
}
