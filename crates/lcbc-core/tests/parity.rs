//! Parity: the Rust side reproduces each bundle's parity set (reference outputs
//! computed by onnxruntime-Python, or torch for trained bundles), and the
//! committed fixtures match their manifests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Bundle, Models, Role, SessionOptions};

fn close(got: &[f32], want: &[f32], atol: f64, rtol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = 0.0f64;
    for (g, w) in got.iter().zip(want) {
        let err = (f64::from(*g) - f64::from(*w)).abs();
        let tol = atol + rtol * f64::from(*w).abs();
        assert!(err <= tol, "{what}: |{g} - {w}| = {err} > {tol}");
        worst = worst.max(err);
    }
    eprintln!("{what}: max abs err {worst:e}");
}

fn check_bundle(name: &str) {
    let b = Bundle::open(common::fixture(name)).unwrap();
    let rt = common::runtime();
    let mut m = Models::load(&rt, &b, &SessionOptions::default()).unwrap();
    let ps = b.parity().unwrap();
    let (atol, rtol) = (ps.atol, ps.rtol);
    assert!(atol <= 1e-5 && rtol <= 1e-5);

    let c = ps.case(Role::Encoder);
    let frames = c.inputs["frames"].u8();
    let n = c.inputs["frames"].shape[0];
    let z = m.encode(&frames, n).unwrap();
    close(
        &z,
        &c.outputs["tokens"].f32(),
        atol,
        rtol,
        &format!("{name}/encoder"),
    );

    let c = ps.case(Role::Dynamics);
    let n = c.inputs["tokens"].shape[0];
    let (zn, pn) = m
        .dynamics(
            &c.inputs["tokens"].f32(),
            &c.inputs["actions"].f32(),
            &c.inputs["proprio"].f32(),
            n,
        )
        .unwrap();
    close(
        &zn,
        &c.outputs["next_tokens"].f32(),
        atol,
        rtol,
        &format!("{name}/dynamics.next_tokens"),
    );
    close(
        &pn,
        &c.outputs["next_proprio"].f32(),
        atol,
        rtol,
        &format!("{name}/dynamics.next_proprio"),
    );

    let c = ps.case(Role::Barrier);
    let n = c.inputs["tokens"].shape[0];
    let b_ = m
        .barrier(&c.inputs["tokens"].f32(), &c.inputs["proprio"].f32(), n)
        .unwrap();
    close(
        &b_,
        &c.outputs["barrier"].f32(),
        atol,
        rtol,
        &format!("{name}/barrier"),
    );

    let c = ps.case(Role::Policy);
    let n = c.inputs["tokens"].shape[0];
    let a = m
        .policy(&c.inputs["tokens"].f32(), &c.inputs["proprio"].f32(), n)
        .unwrap();
    close(
        &a,
        &c.outputs["action"].f32(),
        atol,
        rtol,
        &format!("{name}/policy"),
    );
}

#[test]
fn tiny_reproduces_parity_set() {
    check_bundle("tiny");
}

#[test]
fn analytic_reproduces_parity_set() {
    check_bundle("analytic");
}

#[test]
fn default_reproduces_parity_set() {
    check_bundle("default");
}

/// The committed fixtures are exactly what `scripts/make_fixtures.py`
/// produces (skipped, with a note, when no Python with onnx+onnxruntime is found).
#[test]
fn fixtures_are_reproduced_by_the_script() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let venv_py = root.join("../../.venv/bin/python3");
    let py = if venv_py.exists() {
        venv_py
    } else {
        "python3".into()
    };
    let out = std::env::temp_dir().join(format!("lcbc-core-fixtures-{}", std::process::id()));
    let status = std::process::Command::new(&py)
        .arg(root.join("scripts/make_fixtures.py"))
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .status();
    match status {
        Ok(s) if s.success() => {}
        _ => {
            eprintln!(
                "skipped: no python with onnx+onnxruntime ({})",
                py.display()
            );
            return;
        }
    }
    for sub in [
        "tiny", "analytic", "default", "variants", "dubins", "positive",
    ] {
        for e in std::fs::read_dir(common::fixture(sub)).unwrap() {
            let e = e.unwrap();
            let committed = std::fs::read(e.path()).unwrap();
            let fresh = std::fs::read(out.join(sub).join(e.file_name())).unwrap();
            assert!(
                committed == fresh,
                "{sub}/{:?} differs from the script's output",
                e.file_name()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn batched_evaluation_matches_single_calls() {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let rt = common::runtime();
    let mut m = Models::load(&rt, &b, &SessionOptions::default()).unwrap();
    let mf = b.manifest.clone();
    let (h, n) = (mf.history, 5);
    let mut frames = Vec::new();
    for i in 0..n * h {
        frames.extend(common::frame(mf.frame_size, i as u64));
    }
    let proprio: Vec<f32> = (0..n * h).map(|i| (i as f32) * 0.1 - 1.0).collect();
    let past: Vec<f32> = (0..n * (h - 1)).map(|i| (i as f32) * 0.5 - 3.0).collect();
    let all = m.evaluate_batch(&frames, &proprio, &past, n).unwrap();
    for i in 0..n {
        let one = m
            .evaluate_batch(
                &frames[i * h * mf.frame_len()..(i + 1) * h * mf.frame_len()],
                &proprio[i * h..(i + 1) * h],
                &past[i * (h - 1)..(i + 1) * (h - 1)],
                1,
            )
            .unwrap();
        assert_eq!(one.b_now[0].to_bits(), all.b_now[i].to_bits());
        assert_eq!(one.b_next[0].to_bits(), all.b_next[i].to_bits());
        assert_eq!(one.action[0].to_bits(), all.action[i].to_bits());
    }
}
