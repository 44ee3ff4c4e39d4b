//! Helpers shared by the command line's integration tests.

#![allow(dead_code, clippy::unwrap_used)]

use std::ffi::OsStr;
use std::path::Path;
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
