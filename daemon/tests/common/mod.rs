//! Helpers shared by the daemon's integration tests (each test file includes this module; not
//! every file uses every helper).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The workspace root (config/, docs/, tests/corpus/ live there).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_owned()
}

/// A fresh, empty temporary directory `clampd-<prefix>-<tag>-<pid>`.
pub fn temp_dir(prefix: &str, tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("clampd-{prefix}-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}
