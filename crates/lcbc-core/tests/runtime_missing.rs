//! A missing or wrong ONNX Runtime library is a typed error with a fix, never
//! a panic. Its own test binary: it runs before any library is loaded in the
//! process and changes `ORT_DYLIB_PATH`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Error, Monitor, Runtime, RuntimeError};

#[test]
fn missing_or_bad_library_is_a_typed_error() {
    // 1. ORT_DYLIB_PATH pointing nowhere
    std::env::set_var("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so");
    let e = Monitor::load(common::fixture("tiny")).unwrap_err();
    assert!(
        matches!(&e, Error::Runtime(RuntimeError::EnvPathMissing { .. })),
        "{e}"
    );
    assert!(e.to_string().contains("ORT_DYLIB_PATH"));
    // a bad config is reported as such before the runtime is looked for
    let cfg = lcbc_core::MonitorConfig {
        grid_points: 0,
        ..Default::default()
    };
    let e = Monitor::load_with(common::fixture("tiny"), cfg).unwrap_err();
    assert!(
        matches!(
            &e,
            Error::Config {
                field: "grid_points",
                ..
            }
        ),
        "{e}"
    );
    // 2. an explicit path that does not exist
    let e = Runtime::from_path(std::path::Path::new("/nonexistent/lib.so")).unwrap_err();
    assert!(matches!(e, RuntimeError::PathMissing { .. }), "{e}");
    // 3. a file that is not a library
    let junk = std::env::temp_dir().join(format!("lcbc-junk-{}.so", std::process::id()));
    std::fs::write(&junk, b"not a shared library").unwrap();
    std::env::set_var("ORT_DYLIB_PATH", &junk);
    let e = Monitor::load(common::fixture("tiny")).unwrap_err();
    assert!(
        matches!(&e, Error::Runtime(RuntimeError::Load { .. })),
        "{e}"
    );
    assert!(e.to_string().contains("onnxruntime==1.31.1"), "{e}");
    // 4. a folder without the library: "holds no", not "does not exist"
    let empty = std::env::temp_dir().join(format!("lcbc-empty-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    std::env::set_var("ORT_DYLIB_PATH", &empty);
    let e = Monitor::load(common::fixture("tiny")).unwrap_err();
    assert!(
        matches!(&e, Error::Runtime(RuntimeError::NoLibraryInDir { .. })),
        "{e}"
    );
    assert!(!e.to_string().contains("does not exist"), "{e}");
    let _ = std::fs::remove_dir(&empty);
    // 5. unset: discovery finds the installed package; then ORT_DYLIB_PATH set
    // to the folder holding that library (the README's one line) loads it
    std::env::remove_var("ORT_DYLIB_PATH");
    let lib = lcbc_core::runtime::find_library().unwrap();
    std::env::set_var("ORT_DYLIB_PATH", lib.parent().unwrap());
    let mut m = Monitor::load(common::fixture("tiny")).unwrap();
    std::env::remove_var("ORT_DYLIB_PATH");
    m.observe(&common::frame(16, 0), &[0.0]).unwrap();
    assert!(m.barrier().unwrap().is_finite());
    let _ = std::fs::remove_file(junk);
}
