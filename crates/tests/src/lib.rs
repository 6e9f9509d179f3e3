//! Cross-crate tests live in `tests/main.rs`; this library holds their shared fixtures.

use std::path::PathBuf;

/// The shared reference scenarios' folder (`../shared/reference` beside the workspace).
pub fn reference_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/reference").join(name)
}

/// This crate's test data folder `name` (`crates/tests/data/`).
pub fn data_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data").join(name)
}
