//! Helpers shared by the command line's integration tests.

#![allow(dead_code, clippy::unwrap_used)]

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `lcbc` binary with `args` (no `LCBC_MODELS` from the caller's environment).
pub fn lcbc<S: AsRef<OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args(args)
        .env_remove("LCBC_MODELS")
        .output()
        .unwrap()
}

/// The path of one of lcbc-core's fixture bundles.
pub fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../lcbc-core/tests/fixtures")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

/// A copy of fixture `name` in `dir` (created) with `robust.epsilon = eps` in its
/// manifest (the manifest itself is not among the hashed files).
pub fn with_epsilon(name: &str, eps: f64, dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let src = PathBuf::from(fixture(name));
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(src.join("manifest.json")).unwrap()).unwrap();
    m["robust"] = serde_json::json!({
        "epsilon": eps, "delta": 0.05, "n": 100, "calibration": {"by": "lcbc-cli's tests"}
    });
    std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    dir.to_path_buf()
}
