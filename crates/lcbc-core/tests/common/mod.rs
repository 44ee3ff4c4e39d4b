//! Shared helpers of the integration tests: fixture paths, scratch copies of
//! bundles and manifest edits that keep the hashes consistent.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use lcbc_core::bundle::sha256_hex;
use serde_json::Value;

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

pub fn variant(name: &str) -> PathBuf {
    fixture("variants").join(name)
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A fresh copy of fixture bundle `name` in a scratch folder.
pub fn scratch(name: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let dir =
        std::env::temp_dir().join(format!("lcbc-core-test-{}-{n}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for e in std::fs::read_dir(fixture(name)).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    dir
}

pub fn read_manifest(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

pub fn write_manifest(dir: &Path, v: &Value) {
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(v).unwrap(),
    )
    .unwrap();
}

/// Edit the manifest with `f`.
pub fn edit_manifest(dir: &Path, f: impl FnOnce(&mut Value)) {
    let mut v = read_manifest(dir);
    f(&mut v);
    write_manifest(dir, &v);
}

/// Recompute `files.*` hashes so that only the intended defect remains.
pub fn rehash(dir: &Path) {
    let mut v = read_manifest(dir);
    let names: Vec<String> = v["files"].as_object().unwrap().keys().cloned().collect();
    for n in names {
        let bytes = std::fs::read(dir.join(&n)).unwrap();
        v["files"][&n] = Value::String(sha256_hex(&bytes));
    }
    write_manifest(dir, &v);
}

pub fn runtime() -> lcbc_core::Runtime {
    lcbc_core::Runtime::get()
        .expect("ONNX Runtime: set ORT_DYLIB_PATH or create .venv with onnxruntime")
}

/// A deterministic pseudo-random frame of `s`x`s`x3.
pub fn frame(s: usize, seed: u64) -> Vec<u8> {
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..s * s * 3)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 56) as u8
        })
        .collect()
}

/// A monitor of the bundle in `dir` with `cfg`.
pub fn monitor_at(dir: &Path, cfg: lcbc_core::MonitorConfig) -> lcbc_core::Monitor {
    let b = lcbc_core::Bundle::open(dir).unwrap();
    lcbc_core::Monitor::from_bundle(&runtime(), &b, cfg).unwrap()
}

/// Three observations at proprio `p` (history full), the last one uncommitted.
pub fn at(m: &mut lcbc_core::Monitor, p: f32) {
    let f = frame(16, 1);
    for _ in 0..2 {
        m.observe(&f, &[p]).unwrap();
        m.commit(&[0.0]).unwrap();
    }
    m.observe(&f, &[p]).unwrap();
}
