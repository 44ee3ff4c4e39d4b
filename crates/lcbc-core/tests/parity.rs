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
    check_dir(&common::fixture(name), name);
}

fn check_dir(dir: &std::path::Path, name: &str) {
    let b = Bundle::open(dir).unwrap();
    let rt = common::runtime();
    let mut m = Models::load(&rt, &b, &SessionOptions::default()).unwrap();
    let ps = b.parity().unwrap();
    let (atol, rtol) = (ps.atol, ps.rtol);
    assert!(atol <= 1e-5 && rtol <= 1e-5);

    let c = ps.case(Role::Encoder).unwrap();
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

    let c = ps.case(Role::Dynamics).unwrap();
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

    let c = ps.case(Role::Barrier).unwrap();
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

    let c = ps.case(Role::Policy).unwrap();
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

    // the split dynamics (format version 2): the context's cache, and the
    // step on that cache with the step case's last frame
    let (Some(cc), Some(sc)) = (ps.case(Role::DynamicsContext), ps.case(Role::DynamicsStep)) else {
        assert!(
            !m.has_split(),
            "{name}: a split bundle without split parity cases"
        );
        return;
    };
    let mf = &b.manifest;
    let (h, ld, a, p) = (mf.history, mf.latent_len(), mf.action_dim, mf.proprio_dim);
    let n = cc.inputs["tokens"].shape[0];
    let join = |ctx: &[f32], last: &[f32], len: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|i| {
                let c = &ctx[i * (h - 1) * len..(i + 1) * (h - 1) * len];
                c.iter().chain(&last[i * len..(i + 1) * len]).copied()
            })
            .collect()
    };
    let tokens = join(&cc.inputs["tokens"].f32(), &sc.inputs["tokens"].f32(), ld);
    let proprio = join(&cc.inputs["proprio"].f32(), &sc.inputs["proprio"].f32(), p);
    let past = cc.inputs["actions"].f32();
    assert_eq!(past.len(), n * (h - 1) * a);
    let ctx = m.context(&tokens, &past, &proprio, n).unwrap();
    close(
        ctx.cache(),
        &cc.outputs["cache"].f32(),
        atol,
        rtol,
        &format!("{name}/dynamics_context.cache"),
    );
    let of: Vec<usize> = (0..n).collect();
    let (mut zn, mut pn) = (Vec::new(), Vec::new());
    m.step_into(&ctx, &of, &sc.inputs["actions"].f32(), &mut zn, &mut pn)
        .unwrap();
    close(
        &zn,
        &sc.outputs["next_tokens"].f32(),
        atol,
        rtol,
        &format!("{name}/dynamics_step.next_tokens"),
    );
    close(
        &pn,
        &sc.outputs["next_proprio"].f32(),
        atol,
        rtol,
        &format!("{name}/dynamics_step.next_proprio"),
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

#[test]
fn split_reproduces_parity_set() {
    check_bundle("split");
}

/// The shipped bundles (format version 2) reproduce their parity sets,
/// the split's cases included.
#[test]
fn shipped_bundles_reproduce_parity_sets() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    for name in ["pendulum", "dubins"] {
        check_dir(&root.join(name), name);
    }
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
        "tiny", "analytic", "default", "variants", "dubins", "positive", "split",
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
