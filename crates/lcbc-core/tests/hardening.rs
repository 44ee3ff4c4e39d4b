//! The hardening catalogue of lcbc-core: one test per defect
//! class, each failing on the code before its fix. Classes: inputs and
//! outputs bound by name (h1), numbers checked in the precision they are
//! used in (h2), sizes bounded before allocation (h3), only regular files
//! read, with a size cap (h4), results independent of the batch (h5), the
//! monitor's own sizes (h6), the parity parser (h7) and a bounded property
//! test over manifest fields (h8).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use lcbc_core::{
    Bundle, BundleError, Error, Manifest, Models, Monitor, MonitorConfig, ParitySet, SessionOptions,
};
use serde_json::{json, Value};

fn open_err(dir: &Path) -> BundleError {
    match Bundle::open(dir) {
        Ok(_) => panic!("bundle {} opened", dir.display()),
        Err(e) => e,
    }
}

fn parse(v: &Value) -> Result<Manifest, BundleError> {
    Manifest::parse(&v.to_string(), Path::new("manifest.json"))
}

/// A manifest edit.
type Edit = Box<dyn Fn(&mut Value)>;

fn tiny_manifest() -> Value {
    common::read_manifest(&common::fixture("tiny"))
}

fn invalid_field(e: &BundleError) -> String {
    match e {
        BundleError::InvalidField { field, .. } | BundleError::MissingField { field, .. } => {
            field.clone()
        }
        other => panic!("not a field error: {other}"),
    }
}

/// A monitor on `dir` after a fixed observation sequence; its verdicts and
/// decisions for a fixed action list.
fn monitor_trace(dir: &Path) -> Vec<(u32, u32, String)> {
    let b = Bundle::open(dir).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    let mut out = Vec::new();
    for step in 0..6u64 {
        m.observe(&common::frame(16, step), &[0.3 * step as f32 - 0.7])
            .unwrap();
        for a in [-5.0f32, -1.0, 0.0, 2.5, 6.0] {
            let v = m.check(&[a]).unwrap();
            out.push((v.b_now.to_bits(), v.b_next.to_bits(), "check".into()));
        }
        let d = m.filter(&[1.5 - step as f32]);
        out.push((
            d.action[0].to_bits(),
            d.verdict.map_or(0, |v| v.b_next.to_bits()),
            d.reason.as_str().to_string(),
        ));
    }
    out
}

// ---- h1: every model input and output is bound by name ----

/// A manifest listing every model's tensors in another order than the
/// contract's (dynamics `[tokens, proprio, actions]` and `[next_proprio,
/// next_tokens]`, heads `[proprio, tokens]`) gives bit-identical results:
/// before, actions and proprio (both `[N,3,1]`) were swapped silently.
#[test]
fn h1_tensors_listed_out_of_order_are_bound_by_name() {
    let d = common::scratch("tiny");
    common::edit_manifest(&d, |v| {
        for role in ["dynamics", "barrier", "policy"] {
            for kind in ["inputs", "outputs"] {
                let a = v["models"][role][kind].as_array_mut().unwrap();
                a.reverse();
            }
        }
    });
    let m = common::read_manifest(&d);
    assert_eq!(m["models"]["dynamics"]["inputs"][1]["name"], "actions");
    assert_eq!(m["models"]["dynamics"]["inputs"][0]["name"], "proprio");
    assert_eq!(
        monitor_trace(&d),
        monitor_trace(&common::fixture("tiny")),
        "a reordered manifest changed the results"
    );
    // and the raw batched calls
    let rt = common::runtime();
    let mut a = Models::load(&rt, &Bundle::open(&d).unwrap(), &SessionOptions::default()).unwrap();
    let mut b = Models::load(
        &rt,
        &Bundle::open(common::fixture("tiny")).unwrap(),
        &SessionOptions::default(),
    )
    .unwrap();
    let n = 5;
    let z: Vec<f32> = (0..n * 3 * 16 * 8)
        .map(|i| (i as f32 * 0.37).sin())
        .collect();
    let acts: Vec<f32> = (0..n * 3).map(|i| i as f32 - 6.0).collect();
    let pro: Vec<f32> = (0..n * 3).map(|i| 0.1 * i as f32).collect();
    assert_eq!(
        a.dynamics(&z, &acts, &pro, n).unwrap(),
        b.dynamics(&z, &acts, &pro, n).unwrap()
    );
}

/// A manifest naming a tensor the contract does not have is refused (the
/// graph's names must be the contract's), for every role.
#[test]
fn h1_names_other_than_the_contracts_are_refused() {
    for (role, kind, i) in [
        ("encoder", "inputs", 0),
        ("dynamics", "inputs", 2),
        ("dynamics", "outputs", 1),
        ("barrier", "inputs", 0),
        ("policy", "outputs", 0),
    ] {
        let mut v = tiny_manifest();
        v["models"][role][kind][i]["name"] = json!("renamed");
        let e = parse(&v).unwrap_err();
        assert!(
            invalid_field(&e).starts_with(&format!("models.{role}.{kind}")),
            "{role}.{kind}: {e}"
        );
    }
}

// ---- h2: numbers are checked in the precision they are used in (f32) ----

#[test]
fn h2_numbers_finite_in_f64_but_not_in_f32_are_refused() {
    let cases: Vec<(&str, Edit)> = vec![
        (
            "action_box.low",
            Box::new(|v| v["action_box"]["low"] = json!([-1e39])),
        ),
        (
            "action_box.high",
            Box::new(|v| v["action_box"]["high"] = json!([1e39])),
        ),
        // finite ends whose width (the candidate grid) overflows f32
        (
            "action_box",
            Box::new(|v| {
                v["action_box"]["low"] = json!([-3e38]);
                v["action_box"]["high"] = json!([3e38]);
            }),
        ),
        // finite ends whose sum (the centre, the fallback) overflows f32
        (
            "action_box",
            Box::new(|v| {
                v["action_box"]["low"] = json!([3.0e38]);
                v["action_box"]["high"] = json!([3.4e38]);
            }),
        ),
        ("alpha", Box::new(|v| v["alpha"] = json!(1e39))),
        ("alpha", Box::new(|v| v["alpha"] = json!(1e-50))),
        (
            "robust.epsilon",
            Box::new(|v| v["robust"] = json!({"epsilon": 1e39, "delta": 0.1, "n": 10})),
        ),
    ];
    for (field, edit) in cases {
        let mut v = tiny_manifest();
        edit(&mut v);
        let e = parse(&v).unwrap_err();
        assert_eq!(invalid_field(&e), field, "{e}");
    }
    // what is accepted is finite where it is used
    let m = parse(&tiny_manifest()).unwrap();
    let c = lcbc_core::filter::grid(&m.action_low, &m.action_high, 21);
    assert!(c.iter().all(|x| x.is_finite()));
}

// ---- h3: every size a manifest controls is bounded before allocation ----

#[test]
fn h3_manifest_sizes_have_documented_limits() {
    use lcbc_core::bundle::{MAX_FILES, MAX_FRAME_SIZE, MAX_HISTORY, MAX_VECTOR_DIM};
    let cases: Vec<(&str, Edit)> = vec![
        ("history", Box::new(|v| v["history"] = json!(1 << 20))),
        (
            "history",
            Box::new(|v| v["history"] = json!(MAX_HISTORY + 1)),
        ),
        (
            "frame_size",
            Box::new(|v| v["frame_size"] = json!(MAX_FRAME_SIZE + 1)),
        ),
        (
            "tokens",
            Box::new(|v| v["tokens"] = json!({"count": 1 << 20, "dim": 1 << 20})),
        ),
        (
            "tokens",
            Box::new(|v| v["tokens"] = json!({"count": 2048, "dim": 1024})),
        ),
        // one dynamics row of 64 × 2^17 floats
        (
            "history",
            Box::new(|v| {
                v["history"] = json!(64);
                v["tokens"] = json!({"count": 1024, "dim": 128});
            }),
        ),
        (
            "action_dim",
            Box::new(|v| v["action_dim"] = json!(MAX_VECTOR_DIM + 1)),
        ),
        (
            "proprio_dim",
            Box::new(|v| v["proprio_dim"] = json!(MAX_VECTOR_DIM + 1)),
        ),
        (
            "files",
            Box::new(|v| {
                let f = v["files"].as_object_mut().unwrap();
                for i in 0..MAX_FILES {
                    f.insert(format!("extra{i}.bin"), json!("0".repeat(64)));
                }
            }),
        ),
    ];
    for (field, edit) in cases {
        let mut v = tiny_manifest();
        edit(&mut v);
        let e = parse(&v).unwrap_err();
        assert_eq!(invalid_field(&e), field, "{e}");
    }
}

// ---- h4: only regular files are read, each with a size cap ----

#[cfg(unix)]
#[test]
fn h4_a_symlink_to_dev_zero_is_refused_not_read() {
    let d = common::scratch("tiny");
    std::fs::remove_file(d.join("dynamics.onnx")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", d.join("dynamics.onnx")).unwrap();
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::NotARegularFile { file } if file.ends_with("dynamics.onnx")),
        "{e}"
    );
    // the manifest too
    let d = common::scratch("tiny");
    std::fs::remove_file(d.join("manifest.json")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", d.join("manifest.json")).unwrap();
    assert!(matches!(open_err(&d), BundleError::NotARegularFile { .. }));
}

#[cfg(unix)]
#[test]
fn h4_a_fifo_is_refused_without_waiting_for_a_writer() {
    for name in ["barrier.onnx", "parity.json", "manifest.json"] {
        let d = common::scratch("tiny");
        std::fs::remove_file(d.join(name)).unwrap();
        let ok = std::process::Command::new("mkfifo")
            .arg(d.join(name))
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if !ok {
            eprintln!("skipped: mkfifo not available");
            return;
        }
        let e = open_err(&d);
        assert!(
            matches!(&e, BundleError::NotARegularFile { file } if file.ends_with(name)),
            "{name}: {e}"
        );
    }
}

#[test]
fn h4_files_over_the_cap_are_refused_before_reading() {
    use lcbc_core::bundle::{read_regular, MAX_FILE_BYTES, MAX_MANIFEST_BYTES};
    let d = common::scratch("tiny");
    // sparse: the length is the cap plus one, nothing is written
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(d.join("policy.onnx"))
        .unwrap();
    f.set_len(MAX_FILE_BYTES + 1).unwrap();
    drop(f);
    let e = open_err(&d);
    assert!(
        matches!(&e, BundleError::TooLarge { file, limit, .. } if file.ends_with("policy.onnx") && *limit == MAX_FILE_BYTES),
        "{e}"
    );
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(d.join("manifest.json"))
        .unwrap();
    f.set_len(MAX_MANIFEST_BYTES + 1).unwrap();
    drop(f);
    assert!(matches!(open_err(&d), BundleError::TooLarge { .. }));
    // a small file reads whole; a folder is not a file
    assert_eq!(
        read_regular(&d.join("encoder.onnx"), 1 << 20)
            .unwrap()
            .len(),
        { std::fs::metadata(d.join("encoder.onnx")).unwrap().len() as usize }
    );
    assert!(matches!(
        read_regular(&d, 1 << 20),
        Err(BundleError::NotARegularFile { .. })
    ));
}

// ---- h5: results do not depend on the batch ----

/// The bundles the batch-invariance tests run: the fixtures, and the shipped
/// pendulum (whose models took ONNX Runtime's one-row path before the fix).
fn invariance_bundles() -> Vec<std::path::PathBuf> {
    let mut v = vec![common::fixture("tiny"), common::fixture("default")];
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/pendulum");
    if shipped.join("manifest.json").is_file() {
        v.push(shipped);
    } else {
        eprintln!("note: no shipped pendulum bundle; only the fixtures are checked");
    }
    v
}

fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Every model gives each row the same bits whatever the batch it is in:
/// 64 rows cut into consecutive batches of every size 1..=64 (so every row
/// sits at every position of a chunk and in every tail) against one call.
#[test]
fn h5_every_model_is_bit_identical_for_batch_sizes_1_to_64() {
    const R: usize = 64;
    for dir in invariance_bundles() {
        let b = Bundle::open(&dir).unwrap();
        let mf = b.manifest.clone();
        let mut m = Models::load(&common::runtime(), &b, &SessionOptions::default()).unwrap();
        let (s, h, ld, a, p) = (
            mf.frame_size,
            mf.history,
            mf.latent_len(),
            mf.action_dim,
            mf.proprio_dim,
        );
        let frames: Vec<u8> = (0..R as u64).flat_map(|i| common::frame(s, i)).collect();
        let z_now = m.encode(&frames, R).unwrap();
        let mut z_hist = Vec::with_capacity(R * h * ld);
        for i in 0..R {
            for k in 0..h {
                let j = (i + k) % R;
                z_hist.extend_from_slice(&z_now[j * ld..(j + 1) * ld]);
            }
        }
        let acts: Vec<f32> = (0..R * h * a)
            .map(|i| {
                mf.action_low[0]
                    + (mf.action_high[0] - mf.action_low[0]) * ((i * 7 % 13) as f32 / 12.0)
            })
            .collect();
        let pro: Vec<f32> = (0..R * h * p)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.4)
            .collect();
        let p_now: Vec<f32> = (0..R * p)
            .map(|i| ((i * 3 % 7) as f32 - 3.0) * 0.5)
            .collect();
        let ref_enc = bits(&z_now);
        let ref_bar = bits(&m.barrier(&z_now, &p_now, R).unwrap());
        let ref_pol = bits(&m.policy(&z_now, &p_now, R).unwrap());
        let (zn, pn) = m.dynamics(&z_hist, &acts, &pro, R).unwrap();
        let (ref_zn, ref_pn) = (bits(&zn), bits(&pn));
        let mut fused = Vec::new();
        m.dynamics_barrier_into(&z_hist, &acts, &pro, R, &mut fused)
            .unwrap();
        let ref_fused = bits(&fused);
        for size in 1..=R {
            let (mut enc, mut bar, mut pol, mut dz, mut dp, mut fu) =
                (vec![], vec![], vec![], vec![], vec![], vec![]);
            for c in (0..R).step_by(size) {
                let n = size.min(R - c);
                enc.extend(
                    m.encode(&frames[c * s * s * 3..(c + n) * s * s * 3], n)
                        .unwrap(),
                );
                let (zr, pr) = (&z_now[c * ld..(c + n) * ld], &p_now[c * p..(c + n) * p]);
                bar.extend(m.barrier(zr, pr, n).unwrap());
                pol.extend(m.policy(zr, pr, n).unwrap());
                let (zh, ah, ph) = (
                    &z_hist[c * h * ld..(c + n) * h * ld],
                    &acts[c * h * a..(c + n) * h * a],
                    &pro[c * h * p..(c + n) * h * p],
                );
                let (x, y) = m.dynamics(zh, ah, ph, n).unwrap();
                dz.extend(x);
                dp.extend(y);
                let mut f = Vec::new();
                m.dynamics_barrier_into(zh, ah, ph, n, &mut f).unwrap();
                fu.extend(f);
            }
            let name = dir.display();
            assert_eq!(bits(&enc), ref_enc, "{name}: encoder at batch {size}");
            assert_eq!(bits(&bar), ref_bar, "{name}: barrier at batch {size}");
            assert_eq!(bits(&pol), ref_pol, "{name}: policy at batch {size}");
            assert_eq!(bits(&dz), ref_zn, "{name}: next tokens at batch {size}");
            assert_eq!(bits(&dp), ref_pn, "{name}: next proprio at batch {size}");
            assert_eq!(bits(&fu), ref_fused, "{name}: B(next) at batch {size}");
        }
    }
}

/// `check(a)` equals `a`'s verdict in `check_many` calls of every size
/// 1..=64 at every position, and the verdict `filter` records equals
/// `check` of the applied action (before: 10 of 200 and 6 of 200 differed
/// on the shipped pendulum).
#[test]
fn h5_check_check_many_and_filter_agree_to_the_bit() {
    for dir in invariance_bundles() {
        let b = Bundle::open(&dir).unwrap();
        let (s, lo, hi) = (
            b.manifest.frame_size,
            b.manifest.action_low[0],
            b.manifest.action_high[0],
        );
        let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
        let acts: Vec<f32> = (0..64)
            .map(|i| lo + (hi - lo) * (i as f32 / 63.0))
            .collect();
        for step in 0..4u64 {
            m.observe(&common::frame(s, 100 + step), &[0.5 - 0.3 * step as f32])
                .unwrap();
            let single: Vec<u32> = acts
                .iter()
                .map(|&a| m.check(&[a]).unwrap().b_next.to_bits())
                .collect();
            for size in [1, 2, 3, 4, 5, 7, 8, 13, 21, 31, 32, 33, 63, 64] {
                for c in (0..acts.len()).step_by(size) {
                    let n = size.min(acts.len() - c);
                    let vs = m.check_many(&acts[c..c + n], n).unwrap();
                    for (j, v) in vs.iter().enumerate() {
                        assert_eq!(
                            v.b_next.to_bits(),
                            single[c + j],
                            "{}: action {} in a batch of {size}",
                            dir.display(),
                            c + j
                        );
                    }
                }
            }
            let d = m.filter(&[acts[(step as usize * 17) % 64]]);
            if let Some(v) = d.verdict {
                // the filter's verdict is the applied action's own check
                let c = m.check_many(&d.action, 1).unwrap()[0];
                assert_eq!(v.b_next.to_bits(), c.b_next.to_bits(), "{}", dir.display());
                let i = acts.iter().position(|&a| a == d.action[0]);
                if let Some(i) = i {
                    assert_eq!(v.b_next.to_bits(), single[i]);
                }
            }
        }
    }
}

// ---- h6: the monitor's own sizes ----

#[test]
fn h6_check_many_has_a_row_limit_and_accepts_zero_rows() {
    use lcbc_core::monitor::MAX_CHECK_ACTIONS;
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    m.observe(&common::frame(16, 1), &[0.1]).unwrap();
    let big = vec![0.0f32; MAX_CHECK_ACTIONS + 1];
    let e = m.check_many(&big, big.len()).unwrap_err();
    assert!(
        matches!(&e, Error::InvalidInput { what, .. } if what == "actions"),
        "{e}"
    );
    assert!(m.check_many(&[], 0).unwrap().is_empty());
    // k · A overflowing is an input error, not a panic
    assert!(m.check_many(&[0.0], usize::MAX).is_err());
    // a batch larger than one group of history copies (the default fixture:
    // 1364 actions of 3·64·64 floats per 64 MiB) gives the same bits as checks
    let b = Bundle::open(common::fixture("default")).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    m.observe(&common::frame(64, 1), &[0.1]).unwrap();
    let many: Vec<f32> = (0..3001).map(|i| (i % 13) as f32 - 6.0).collect();
    let vs = m.check_many(&many, many.len()).unwrap();
    for i in [0, 1, 1363, 1364, 1365, 2727, 2728, 3000] {
        assert_eq!(
            vs[i].b_next.to_bits(),
            m.check(&[many[i]]).unwrap().b_next.to_bits(),
            "action {i}"
        );
    }
}

// ---- h7: the parity parser ----

#[test]
fn h7_parity_shapes_that_overflow_are_an_error_not_a_panic() {
    let d = common::scratch("tiny");
    let p = std::fs::read(d.join("parity.json")).unwrap();
    let mut v: Value = serde_json::from_slice(&p).unwrap();
    v["barrier"]["inputs"]["tokens"]["shape"] = json!([4294967296u64, 4294967296u64, 2]);
    std::fs::write(d.join("parity.json"), serde_json::to_vec(&v).unwrap()).unwrap();
    common::rehash(&d);
    let e = Bundle::open(&d).unwrap().parity().unwrap_err();
    assert!(matches!(e, BundleError::Parity { .. }), "{e}");
}

// ---- h8: a bounded property test over manifest fields ----

mod props {
    use super::*;
    use proptest::prelude::*;

    /// JSON values of every type, small and extreme.
    fn any_json() -> impl Strategy<Value = Value> {
        prop_oneof![
            Just(Value::Null),
            any::<bool>().prop_map(Value::from),
            any::<i64>().prop_map(Value::from),
            any::<u64>().prop_map(Value::from),
            (-3i64..70).prop_map(Value::from),
            prop_oneof![
                Just(1e39),
                Just(-1e39),
                Just(3.4e38),
                Just(1e-45),
                Just(-0.0),
                Just(0.5),
                Just(f64::MAX),
                Just(f64::MIN_POSITIVE),
            ]
            .prop_map(Value::from),
            any::<f64>()
                .prop_filter("JSON numbers are finite", |x| x.is_finite())
                .prop_map(Value::from),
            "[a-z./]{0,12}".prop_map(Value::from),
            prop::collection::vec((-10i64..10).prop_map(Value::from), 0..4).prop_map(Value::from),
            prop::collection::vec(
                prop_oneof![
                    Just(1e39),
                    Just(-1e39),
                    Just(-3e38),
                    Just(3.3e38),
                    -10.0f64..10.0
                ],
                1..3
            )
            .prop_map(Value::from),
            Just(json!({})),
            Just(json!(["N", 1u64 << 40])),
        ]
    }

    const FIELDS: &[&[&str]] = &[
        &["format_version"],
        &["name"],
        &["env"],
        &["env", "id"],
        &["env", "params"],
        &["frame_size"],
        &["tokens", "count"],
        &["tokens", "dim"],
        &["proprio_dim"],
        &["action_dim"],
        &["action_box", "low"],
        &["action_box", "high"],
        &["history"],
        &["alpha"],
        &["parity"],
        &["files"],
        &["training"],
        &["robust"],
        &["robust", "epsilon"],
        &["models", "encoder", "file"],
        &["models", "dynamics", "inputs"],
        &["models", "barrier", "outputs"],
    ];

    fn set(v: &mut Value, path: &[&str], x: Value) {
        let mut cur = v;
        for k in &path[..path.len() - 1] {
            if !cur.get(*k).is_some_and(Value::is_object) {
                cur[*k] = json!({});
            }
            cur = &mut cur[*k];
        }
        cur[path[path.len() - 1]] = x;
    }

    fn check_invariants(m: &Manifest) {
        use lcbc_core::bundle::*;
        assert!((16..=MAX_FRAME_SIZE).contains(&m.frame_size));
        assert!((1..=MAX_HISTORY).contains(&m.history));
        assert!(m.latent_len() <= MAX_LATENT_LEN && m.latent_len() >= 1);
        assert!(m.history * m.latent_len() <= MAX_DYNAMICS_ROW);
        assert!((1..=MAX_VECTOR_DIM).contains(&m.action_dim));
        assert!((1..=MAX_VECTOR_DIM).contains(&m.proprio_dim));
        assert_eq!(m.action_low.len(), m.action_dim);
        for (l, h) in m.action_low.iter().zip(&m.action_high) {
            assert!(l.is_finite() && h.is_finite() && l < h);
            assert!((h - l).is_finite() && (l + h).is_finite());
        }
        assert!(m.alpha > 0.0 && m.alpha <= 1.0);
        assert!(m.epsilon().is_finite() && m.epsilon() >= 0.0);
        assert!(m.files.len() <= MAX_FILES);
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 300,
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        /// Any value of any type in any field (one or two at a time, or a
        /// field removed): parsing never panics, and what it accepts meets
        /// every documented limit.
        #[test]
        fn h8_manifest_fields_of_any_value_and_type(
            edits in prop::collection::vec((0..FIELDS.len(), any_json(), any::<bool>()), 1..3),
        ) {
            let mut v = tiny_manifest();
            for (i, x, remove) in edits {
                let path = FIELDS[i];
                if remove && path.len() == 1 {
                    v.as_object_mut().unwrap().remove(path[0]);
                } else {
                    set(&mut v, path, x);
                }
            }
            if let Ok(m) = parse(&v) {
                check_invariants(&m);
            }
        }

        /// The order of the tensors a model lists never matters to parsing.
        #[test]
        fn h8_tensor_orders(role in 0usize..4, kind in 0usize..2, rot in 0usize..3) {
            let mut v = tiny_manifest();
            let r = ["encoder", "dynamics", "barrier", "policy"][role];
            let k = ["inputs", "outputs"][kind];
            let a = v["models"][r][k].as_array_mut().unwrap();
            let n = a.len();
            a.rotate_left(rot % n.max(1));
            prop_assert!(parse(&v).is_ok());
        }

        /// Parity documents with any shapes and data lengths: an error or a
        /// consistent set, never a panic.
        #[test]
        fn h8_parity_shapes(shape in prop::collection::vec(any::<u32>().prop_map(u64::from), 0..5), len in 0usize..6) {
            let p = std::fs::read(common::fixture("tiny").join("parity.json")).unwrap();
            let mut v: Value = serde_json::from_slice(&p).unwrap();
            v["policy"]["outputs"]["action"] = json!({"dtype": "float32", "shape": shape, "data": vec![0.0; len]});
            let bytes = serde_json::to_vec(&v).unwrap();
            if let Ok(ps) = ParitySet::parse(&bytes, Path::new("parity.json")) {
                let t = &ps.policy.outputs["action"];
                prop_assert_eq!(t.shape.iter().product::<usize>(), t.data.len());
            }
        }
    }
}

// ---- h9: ONNX Runtime's own log is captured, not printed ----

/// A policy that fails inside an ONNX Runtime kernel: the failure comes back
/// as a typed inference error carrying ONNX Runtime's message, and ONNX
/// Runtime's own log line is kept in the process's log buffer (the CLI test
/// `v11_onnx_runtime_log_lines_stay_off_stderr` checks that none reaches stderr).
#[test]
fn h9_onnx_runtime_log_lines_are_captured() {
    let dir = common::scratch("tiny");
    std::fs::copy(
        common::variant("policy_kernel_error.onnx"),
        dir.join("policy.onnx"),
    )
    .unwrap();
    common::rehash(&dir);
    let b = Bundle::open(&dir).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    for step in 0..3u64 {
        m.observe(&common::frame(16, step), &[0.1]).unwrap();
    }
    let e = m.policy_action().unwrap_err();
    assert!(
        matches!(e, Error::Inference { .. }) && e.to_string().contains("out of data bounds"),
        "{e}"
    );
    let log = lcbc_core::onnx_runtime_log();
    assert!(
        log.iter()
            .any(|l| l.starts_with("error ") && l.contains("Gather")),
        "{log:?}"
    );
    assert!(log.len() <= lcbc_core::runtime::LOG_CAPACITY);
    let _ = std::fs::remove_dir_all(&dir);
}
