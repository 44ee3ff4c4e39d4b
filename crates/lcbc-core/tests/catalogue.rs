//! The bad-input catalogue: every entry gives its typed error (naming file and
//! field) or a fallback decision with the right reason; never a panic.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use lcbc_core::{Bundle, BundleError, Error, Monitor, MonitorConfig, Reason};
use serde_json::{json, Value};

fn open_err(dir: &Path) -> BundleError {
    match Bundle::open(dir) {
        Ok(_) => panic!("bundle {} opened", dir.display()),
        Err(e) => e,
    }
}

/// Open and load the sessions (signature checks need ONNX Runtime).
fn load_err(dir: &Path) -> Error {
    match Monitor::from_bundle(
        &common::runtime(),
        &Bundle::open(dir).map_err(Error::from).unwrap(),
        MonitorConfig::default(),
    ) {
        Ok(_) => panic!("bundle {} loaded", dir.display()),
        Err(e) => e,
    }
}

fn field_of(e: &BundleError) -> String {
    match e {
        BundleError::MissingField { field, .. }
        | BundleError::InvalidField { field, .. }
        | BundleError::Signature { field, .. } => field.clone(),
        _ => String::new(),
    }
}

fn replace_model(name: &str, file: &str, variant: &str) -> std::path::PathBuf {
    let dir = common::scratch(name);
    std::fs::copy(common::variant(variant), dir.join(file)).unwrap();
    common::rehash(&dir);
    dir
}

// ---- bundle files ----

#[test]
fn c01_not_a_folder() {
    let e = open_err(Path::new("/nonexistent/bundle"));
    assert!(matches!(e, BundleError::NotAFolder { .. }));
    // a Rust user who passes a shipped bundle's name learns where names are resolved
    let msg = e.to_string();
    assert!(msg.contains("bundles::Search::locate"), "{msg}");
}

#[test]
fn c02_missing_manifest() {
    let d = common::scratch("tiny");
    std::fs::remove_file(d.join("manifest.json")).unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::MissingFile { file, .. } if file.ends_with("manifest.json")),
        "{e}"
    );
}

#[test]
fn c03_empty_manifest() {
    let d = common::scratch("tiny");
    std::fs::write(d.join("manifest.json"), "").unwrap();
    assert!(matches!(open_err(&d), BundleError::EmptyFile { .. }));
}

#[test]
fn c04_manifest_not_json() {
    let d = common::scratch("tiny");
    std::fs::write(d.join("manifest.json"), "{\"format_version\": 1,").unwrap();
    assert!(matches!(open_err(&d), BundleError::Json { .. }));
}

#[test]
fn c05_missing_model_file() {
    let d = common::scratch("tiny");
    std::fs::remove_file(d.join("barrier.onnx")).unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::MissingFile { file, .. } if file.ends_with("barrier.onnx")),
        "{e}"
    );
}

#[test]
fn c06_empty_model_file() {
    let d = common::scratch("tiny");
    std::fs::write(d.join("dynamics.onnx"), b"").unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::EmptyFile { file } if file.ends_with("dynamics.onnx")),
        "{e}"
    );
}

#[test]
fn c07_truncated_model_file_hash() {
    let d = common::scratch("tiny");
    let b = std::fs::read(d.join("encoder.onnx")).unwrap();
    std::fs::write(d.join("encoder.onnx"), &b[..b.len() / 2]).unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::HashMismatch { name, .. } if name == "encoder.onnx"),
        "{e}"
    );
}

#[test]
fn c08_truncated_model_file_rehashed_is_bad_model() {
    let d = common::scratch("tiny");
    let b = std::fs::read(d.join("encoder.onnx")).unwrap();
    std::fs::write(d.join("encoder.onnx"), &b[..b.len() / 2]).unwrap();
    common::rehash(&d);
    let e = load_err(&d);
    assert!(
        matches!(&e, Error::Bundle(BundleError::BadModel { file, .. }) if file.ends_with("encoder.onnx")),
        "{e}"
    );
}

#[test]
fn c09_bit_flipped_model_file() {
    let d = common::scratch("tiny");
    let mut b = std::fs::read(d.join("policy.onnx")).unwrap();
    let i = b.len() - 40;
    b[i] ^= 0x10;
    std::fs::write(d.join("policy.onnx"), &b).unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::HashMismatch { name, .. } if name == "policy.onnx"),
        "{e}"
    );
}

#[test]
fn c10_hash_mismatch_in_manifest() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| v["files"]["parity.json"] = json!("0".repeat(64)));
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::HashMismatch { name, .. } if name == "parity.json"),
        "{e}"
    );
}

#[test]
fn c11_malformed_hash() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| v["files"]["encoder.onnx"] = json!("abc"));
    assert_eq!(field_of(&open_err(&d)), "files.encoder.onnx");
}

#[test]
fn c12_file_not_listed_in_files() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| {
        v["files"].as_object_mut().unwrap().remove("policy.onnx");
    });
    let e = open_err(&d);
    assert!(matches!(&e, BundleError::MissingField { .. }));
    assert_eq!(field_of(&e), "files.policy.onnx");
}

// ---- manifest fields ----

#[test]
fn c13_missing_manifest_fields() {
    for (path, field) in [
        (vec!["alpha"], "alpha"),
        (vec!["history"], "history"),
        (vec!["format_version"], "format_version"),
        (vec!["tokens", "dim"], "tokens.dim"),
        (vec!["env", "id"], "env.id"),
        (vec!["action_box", "high"], "action_box.high"),
        (vec!["training"], "training"),
        (vec!["models", "barrier"], "models.barrier"),
        (
            vec!["models", "dynamics", "outputs"],
            "models.dynamics.outputs",
        ),
    ] {
        let d = common::scratch("tiny");
        common::edit_manifest(&d, |v| {
            let mut o = &mut *v;
            for k in &path[..path.len() - 1] {
                o = &mut o[*k];
            }
            o.as_object_mut().unwrap().remove(*path.last().unwrap());
        });
        let e = open_err(&d);
        assert!(
            matches!(e, BundleError::MissingField { .. }),
            "{field}: {e}"
        );
        assert_eq!(field_of(&e), field);
        assert!(e.to_string().contains("manifest.json"), "{e}");
    }
}

#[test]
fn c14_unsupported_version() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| v["format_version"] = json!(4));
    assert!(matches!(
        open_err(&d),
        BundleError::UnsupportedVersion { found: 4, .. }
    ));
    common::edit_manifest(&d, |v| v["format_version"] = json!(0));
    assert!(matches!(
        open_err(&d),
        BundleError::UnsupportedVersion { found: 0, .. }
    ));
}

/// Format version 2 and the split dynamics come together: each without the
/// other, half a split, and a cache that the two models declare differently
/// are refused, naming the field.
#[test]
fn c14b_split_dynamics_and_version_agree() {
    type Edit = fn(&mut Value);
    let cases: [(&str, Edit, &str); 5] = [
        (
            "tiny",
            |v| v["format_version"] = json!(2),
            "models.dynamics_context",
        ),
        (
            "split",
            |v| v["format_version"] = json!(1),
            "models.dynamics_context",
        ),
        (
            "split",
            |v| {
                v["models"].as_object_mut().unwrap().remove("dynamics_step");
            },
            "models.dynamics_step",
        ),
        (
            "split",
            |v| v["models"]["dynamics_step"]["inputs"][0]["shape"] = json!(["N", 7]),
            "models.dynamics_step.inputs[0].shape",
        ),
        (
            "split",
            |v| v["models"]["dynamics_context"]["outputs"][0]["shape"] = json!(["N", "C"]),
            "models.dynamics_context.outputs",
        ),
    ];
    for (fixture, edit, field) in cases {
        let d = common::scratch(fixture);
        common::edit_manifest(&d, edit);
        let e = open_err(&d);
        assert_eq!(field_of(&e), field, "{e}");
    }
}

#[test]
fn c15_unknown_env() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| v["env"]["id"] = json!("cartpole"));
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::UnknownEnv { found, .. } if found == "cartpole"),
        "{e}"
    );
}

#[test]
fn c16_invalid_values() {
    for (key, val, field) in [
        ("alpha", json!(1.5), "alpha"),
        ("alpha", json!("x"), "alpha"),
        ("history", json!(0), "history"),
        ("frame_size", json!(8), "frame_size"),
        (
            "action_box",
            json!({"low": [6.0], "high": [-6.0]}),
            "action_box",
        ),
        (
            "action_box",
            json!({"low": [-6.0, 0.0], "high": [6.0]}),
            "action_box.low",
        ),
    ] {
        let d = common::scratch("tiny");
        common::edit_manifest(&d, |v| v[key] = val.clone());
        let e = open_err(&d);
        assert!(
            matches!(e, BundleError::InvalidField { .. }),
            "{key}={val}: {e}"
        );
        assert_eq!(field_of(&e), field, "{e}");
    }
}

#[test]
fn c17_manifest_declares_wrong_dtype_or_shape() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| {
        v["models"]["encoder"]["inputs"][0]["dtype"] = json!("float32")
    });
    assert_eq!(field_of(&open_err(&d)), "models.encoder.inputs[0].dtype");
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| {
        v["models"]["barrier"]["inputs"][0]["shape"] = json!([1, 16, 8])
    });
    assert_eq!(field_of(&open_err(&d)), "models.barrier.inputs[0].shape");
}

// ---- models vs manifest (needs ONNX Runtime) ----

#[test]
fn c18_model_wrong_output_shape() {
    let d = replace_model("tiny", "barrier.onnx", "barrier_wrong_shape.onnx");
    let e = load_err(&d);
    match &e {
        Error::Bundle(b @ BundleError::Signature { file, .. }) => {
            assert!(file.ends_with("barrier.onnx"));
            assert_eq!(field_of(b), "models.barrier.outputs[0].shape");
        }
        _ => panic!("{e}"),
    }
}

#[test]
fn c19_model_wrong_dtype() {
    let d = replace_model("tiny", "encoder.onnx", "encoder_float_input.onnx");
    match &load_err(&d) {
        Error::Bundle(b) => assert_eq!(field_of(b), "models.encoder.inputs[0].dtype"),
        e => panic!("{e}"),
    }
}

#[test]
fn c20_model_wrong_output_name() {
    let d = replace_model("tiny", "policy.onnx", "policy_wrong_name.onnx");
    match &load_err(&d) {
        Error::Bundle(b) => assert_eq!(field_of(b), "models.policy.outputs[0].name"),
        e => panic!("{e}"),
    }
}

#[test]
fn c21_model_for_another_frame_size() {
    let d = replace_model("tiny", "encoder.onnx", "encoder_wrong_size.onnx");
    match &load_err(&d) {
        Error::Bundle(b) => assert_eq!(field_of(b), "models.encoder.inputs[0].shape"),
        e => panic!("{e}"),
    }
}

#[test]
fn c22_garbage_model_rehashed() {
    let d = common::scratch("tiny");
    std::fs::write(d.join("dynamics.onnx"), b"this is not onnx").unwrap();
    common::rehash(&d);
    assert!(matches!(
        load_err(&d),
        Error::Bundle(BundleError::BadModel { .. })
    ));
}

#[test]
fn c23_malformed_parity_set() {
    let d = common::scratch("tiny");
    std::fs::write(d.join("parity.json"), b"{\"atol\": 1e-5}").unwrap();
    common::rehash(&d);
    let b = Bundle::open(&d).unwrap();
    assert!(matches!(b.parity(), Err(BundleError::Parity { .. })));
}

// ---- run-time inputs: typed error from observe/check, fallback from filter ----

fn monitor() -> Monitor {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let cfg = MonitorConfig {
        fallback_action: Some(vec![0.5]),
        ..Default::default()
    };
    Monitor::from_bundle(&common::runtime(), &b, cfg).unwrap()
}

fn assert_fallback(m: &mut Monitor, nominal: &[f32], reason: Reason) {
    let d = m.filter(nominal);
    assert_eq!(d.reason, reason, "{}", d.detail);
    assert_eq!(d.action, vec![0.5]);
    assert!(d.reason.is_fallback());
    assert!(!d.detail.is_empty());
}

#[test]
fn c24_frame_wrong_size_and_channels() {
    let mut m = monitor();
    for bad in [
        vec![0u8; 10],
        vec![0u8; 16 * 16 * 4],
        vec![0u8; 15 * 15 * 3],
        vec![],
    ] {
        let e = m.observe(&bad, &[0.0]).unwrap_err();
        assert!(
            matches!(&e, Error::InvalidInput { what, .. } if what == "frame"),
            "{e}"
        );
        assert_fallback(&mut m, &[1.0], Reason::InvalidInput);
    }
}

#[test]
fn c25_nan_inf_in_frames() {
    let mut m = monitor();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut f = vec![12.0f32; 16 * 16 * 3];
        f[100] = bad;
        assert!(m.observe_f32(&f, &[0.0]).is_err());
        assert_fallback(&mut m, &[1.0], Reason::NonFiniteInput);
    }
    let mut f = vec![12.0f32; 16 * 16 * 3];
    f[3] = 300.0;
    assert!(m.observe_f32(&f, &[0.0]).is_err());
    // a fractional value (a frame scaled to [0, 1]) is refused, not rounded to black
    f[3] = 0.5;
    let e = m.observe_f32(&f, &[0.0]).unwrap_err();
    assert!(
        matches!(&e, Error::InvalidInput { what, .. } if what == "frame"),
        "{e}"
    );
    assert!(e.to_string().contains("whole numbers"), "{e}");
    assert_fallback(&mut m, &[1.0], Reason::InvalidInput);
    // a good float frame works
    f[3] = 3.0;
    m.observe_f32(&f, &[0.0]).unwrap();
}

#[test]
fn c26_nan_inf_or_wrong_proprio() {
    let mut m = monitor();
    let f = common::frame(16, 1);
    for p in [vec![f32::NAN], vec![f32::INFINITY]] {
        assert!(m.observe(&f, &p).is_err());
        assert_fallback(&mut m, &[1.0], Reason::NonFiniteInput);
    }
    assert!(m.observe(&f, &[0.0, 1.0]).is_err());
    assert_fallback(&mut m, &[1.0], Reason::InvalidInput);
    let d = m.step(&f, &[f32::NAN], Some(&[1.0]));
    assert_eq!(d.reason, Reason::NonFiniteInput);
}

#[test]
fn c27_nan_inf_or_wrong_nominal() {
    let mut m = monitor();
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert_fallback(&mut m, &[f32::NAN], Reason::NonFiniteInput);
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert_fallback(&mut m, &[f32::NEG_INFINITY], Reason::NonFiniteInput);
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert_fallback(&mut m, &[1.0, 2.0], Reason::InvalidInput);
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert_fallback(&mut m, &[], Reason::InvalidInput);
}

#[test]
fn c28_nan_actions_in_check_and_predict() {
    let mut m = monitor();
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert!(matches!(
        m.check(&[f32::NAN]),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        m.predict(&[f32::INFINITY]),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        m.check_many(&[0.0, f32::NAN], 2),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        m.commit(&[f32::NAN]),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        m.check(&[1.0, 2.0]),
        Err(Error::InvalidInput { .. })
    ));
}

#[test]
fn c29_out_of_box_nominal_is_clipped() {
    let mut m = monitor();
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    let d = m.filter(&[1e9]);
    assert!(d.nominal_clipped);
    assert!(d.action[0] <= 6.0 && d.action[0] >= -6.0);
    assert!(!d.reason.is_fallback());
}

#[test]
fn c30_model_returns_nan() {
    let d = replace_model("tiny", "barrier.onnx", "barrier_nan.onnx");
    let b = Bundle::open(&d).unwrap();
    let cfg = MonitorConfig {
        fallback_action: Some(vec![0.5]),
        ..Default::default()
    };
    let mut m = Monitor::from_bundle(&common::runtime(), &b, cfg).unwrap();
    m.observe(&common::frame(16, 1), &[0.0]).unwrap();
    assert!(m.barrier().unwrap().is_nan());
    assert!(!m.check(&[0.0]).unwrap().ok, "NaN is not ok");
    assert_fallback(&mut m, &[1.0], Reason::NonFiniteOutput);
}

#[test]
fn c31_filter_before_observe() {
    let mut m = monitor();
    assert_fallback(&mut m, &[1.0], Reason::NotObserved);
    assert!(m.barrier().is_err());
    assert!(m.check(&[0.0]).is_err());
    assert!(m.policy_action().is_err());
}

#[test]
fn c32_bad_config() {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    for cfg in [
        MonitorConfig {
            fallback_action: Some(vec![7.0]),
            ..Default::default()
        },
        MonitorConfig {
            fallback_action: Some(vec![f32::NAN]),
            ..Default::default()
        },
        MonitorConfig {
            fallback_action: Some(vec![0.0, 0.0]),
            ..Default::default()
        },
        MonitorConfig {
            grid_points: 0,
            ..Default::default()
        },
    ] {
        assert!(matches!(
            Monitor::from_bundle(&common::runtime(), &b, cfg),
            Err(Error::Config { .. })
        ));
    }
}

#[test]
fn c33_every_step_yields_one_action() {
    // a mixed stream of good and bad inputs: steps count up by one, actions always finite and in the box
    let mut m = monitor();
    let good = common::frame(16, 1);
    let bad = vec![0u8; 7];
    for i in 0..40u64 {
        let frame = if i % 5 == 3 { &bad } else { &good };
        let nominal = match i % 7 {
            2 => vec![f32::NAN],
            4 => vec![50.0],
            _ => vec![(i as f32 * 0.9).sin() * 6.0],
        };
        let proprio = if i % 11 == 6 { f32::INFINITY } else { 0.1 };
        let d = m.step(frame, &[proprio], Some(&nominal));
        assert_eq!(d.step, i);
        assert_eq!(d.action.len(), 1);
        assert!(d.action[0].is_finite() && d.action[0].abs() <= 6.0);
    }
}
