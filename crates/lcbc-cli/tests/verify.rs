//! End-to-end tests of `lcbc verify` and of `lcbc simulate` with a bundle in
//! the loop, on the small fixture bundles of lcbc-core.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{fixture, lcbc, with_epsilon};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lcbc-verify-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn stdout_json(out: &Output) -> Value {
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert_eq!(text.matches('\n').count(), 1, "one JSON line: {text}");
    serde_json::from_str(&text).unwrap()
}

fn accounted(r: &Value) {
    let n = r["grid"]["cells"].as_u64().unwrap();
    for dynamics in ["model", "true"] {
        let all = &r[dynamics]["all"];
        let sum = |c: &Value| {
            c["pass"].as_u64().unwrap()
                + c["violation"].as_u64().unwrap()
                + c["error"].as_u64().unwrap()
        };
        assert_eq!(sum(all), n, "{dynamics}: pass + violation + error = total");
        assert_eq!(all["cells"].as_u64().unwrap(), n);
        let inside = &r[dynamics]["inside"];
        assert_eq!(sum(inside), r["b_now"]["certified_cells"].as_u64().unwrap());
    }
}

#[test]
fn same_inputs_give_a_bit_identical_report_whatever_threads_and_batch() {
    let (a, b) = (tmpdir("det-a"), tmpdir("det-b"));
    let bundle = fixture("tiny");
    let run = |dir: &Path, threads: &str, batch: &str| {
        lcbc(&[
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &bundle,
            "--grid",
            "17x13",
            "--seed",
            "5",
            "--threads",
            threads,
            "--batch",
            batch,
            "--out",
            dir.to_str().unwrap(),
            "--json",
        ])
    };
    let oa = run(&a, "1", "7");
    let ob = run(&b, "2", "64");
    assert_eq!(
        oa.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&oa.stderr)
    );
    assert_eq!(ob.status.code(), Some(1));
    // --json: the one object on stdout, nothing on stderr (no progress bar)
    for o in [&oa, &ob] {
        assert!(
            o.stderr.is_empty(),
            "stderr: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    for f in [
        "report.json",
        "cells.csv",
        "b.png",
        "margin_model.png",
        "margin_true.png",
    ] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between runs");
    }
    let (mut ja, mut jb) = (stdout_json(&oa), stdout_json(&ob));
    for j in [&mut ja, &mut jb] {
        let o = j.as_object_mut().unwrap();
        assert!(o.remove("timing").is_some());
        assert!(o.remove("files").is_some());
    }
    assert_eq!(ja, jb);
    // report.json is stdout's JSON without timing and files
    let file: Value =
        serde_json::from_slice(&std::fs::read(a.join("report.json")).unwrap()).unwrap();
    assert_eq!(file, ja);
    accounted(&ja);
    assert_eq!(ja["seed"], 5);
    assert_eq!(ja["grid"]["shape"], serde_json::json!([17, 13]));
    assert_eq!(ja["bundle"]["files"].as_object().unwrap().len(), 5);
    assert_eq!(ja["bundle"]["manifest_sha256"].as_str().unwrap().len(), 64);
    let csv = std::fs::read_to_string(a.join("cells.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 17 * 13);
    assert!(csv.starts_with("cell,i0,i1,theta_rad,theta_dot_rad_s,in_c,in_u,history_ok,b_now,"));
    for dir in [&a, &b] {
        for e in std::fs::read_dir(dir).unwrap() {
            let name = e.unwrap().file_name();
            assert!(!name.to_string_lossy().contains(".tmp"), "{name:?}");
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn analytic_counts_match_hand_rules() {
    // B = θ̇² − 1 and a = 12σ(−θ̇) − 6: check the report against the per-cell CSV
    let dir = tmpdir("analytic");
    let bundle = fixture("analytic");
    let base = [
        "verify", "--env", "pendulum", "--bundle", &bundle, "--grid", "21x15",
    ];
    let out = lcbc(&[&base[..], &["--out", dir.to_str().unwrap(), "--json"]].concat());
    let r = stdout_json(&out);
    accounted(&r);
    let csv = std::fs::read_to_string(dir.join("cells.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (thd, b, st, cert) = (
        col("theta_dot_rad_s"),
        col("b_now"),
        col("status_true"),
        col("certified"),
    );
    let mut certified = 0;
    let mut true_viol = 0;
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        let w: f64 = v[thd].parse().unwrap();
        let bb: f32 = v[b].parse().unwrap();
        assert!((bb - ((w * w) as f32 - 1.0)).abs() < 1e-5, "B = θ̇² − 1");
        certified += usize::from(v[cert] == "1");
        true_viol += usize::from(v[cert] == "1" && v[st] == "violation");
    }
    assert_eq!(r["b_now"]["certified_cells"], certified);
    assert_eq!(r["true"]["inside"]["violation"], true_viol);
    // U states with |θ̇| < 1 are certified by this barrier: the verdict must say violated
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(r["verdict"]["criteria"]["no_u_cell_certified"], false);
    let _ = std::fs::remove_dir_all(&dir);
    // the text summary says which criterion failed, with its count
    let dir2 = tmpdir("analytic_text");
    let out = lcbc(&[&base[..], &["--out", dir2.to_str().unwrap()]].concat());
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    // each heatmap's path comes with its colour scale
    let b_line = text.lines().find(|l| l.contains("wrote b_png:")).unwrap();
    assert!(b_line.contains("(colours saturate at ±"), "{text}");
    let _ = std::fs::remove_dir_all(&dir2);
    let want = "cells of U certified (B <= 0)";
    let line = text.lines().last().unwrap();
    assert!(line.starts_with("certificate VIOLATED: "), "{text}");
    assert!(
        line.contains(&format!("{} {want}", r["verdict"]["u_cells_certified"])),
        "{text}"
    );
}

#[test]
fn a_positive_barrier_certifies_nothing_and_is_violated_not_vacuous() {
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        &fixture("positive"),
        "--grid",
        "9x9",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    let last = text.lines().last().unwrap();
    assert!(last.starts_with("certificate VIOLATED: "), "{text}");
    assert!(last.contains("the certified set is empty"), "{text}");
    assert!(last.contains("coverage: C 0.000 %"), "{text}");
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        &fixture("positive"),
        "--grid",
        "9x9",
        "--json",
    ]);
    let r = stdout_json(&out);
    assert_eq!(r["verdict"]["holds"], false);
    assert_eq!(r["verdict"]["certified_set_empty"], true);
    assert_eq!(r["verdict"]["criteria"]["certified_set_nonempty"], false);
    // the other criteria pass: only emptiness fails it
    for k in [
        "no_true_violation_inside",
        "no_u_cell_certified",
        "all_cells_evaluated",
    ] {
        assert_eq!(r["verdict"]["criteria"][k], true, "{k}");
    }
    assert_eq!(r["coverage"]["c_certified"], 0);
    assert_eq!(r["coverage"]["share"], 0.0);
}

/// The CSV as (header, rows).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (head, rows)
}

#[test]
fn analytic_candidates_match_a_hand_computation() {
    // analytic bundle: model p' = p + 0.1 a, B = p² − 1 (p = θ̇), α = 0.5; the
    // true step is θ̇' = θ̇ + (g sin θ + a) Δt. Everything is recomputed here in
    // the f32 arithmetic the graphs use, independently of lcbc_core::filter.
    let (k, alpha) = (21usize, 0.5f32);
    let cands: Vec<f32> = (0..k)
        .map(|i| (-6.0 + 12.0 * i as f64 / (k - 1) as f64) as f32)
        .collect();
    let p = lcbc_sim::dynamics::pendulum::PendulumParams::default();
    let mut soundness = Vec::new();
    for (eps, bundle) in [
        (0.0f32, PathBuf::from(fixture("analytic"))),
        (
            0.25f32,
            with_epsilon("analytic", 0.25, &tmpdir("analytic-eps")),
        ),
        (
            0.7f32,
            with_epsilon("analytic", 0.7, &tmpdir("analytic-eps7")),
        ),
    ] {
        let dir = tmpdir(&format!("analytic-cands-{eps}"));
        let args = [
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            bundle.to_str().unwrap(),
            "--grid",
            // at ε = 0.7 every certified cell is infeasible; 21 θ̇ points put cells at
            // θ̇ = ±0.8, where a candidate beats π, besides θ̇ = 0, where π ties
            if eps == 0.7 { "9x21" } else { "9x11" },
            "--actions",
            "grid",
        ];
        let out = lcbc(&[&args[..], &["--out", dir.to_str().unwrap(), "--json"]].concat());
        assert_eq!(
            out.status.code(),
            Some(1),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r = stdout_json(&out);
        accounted(&r);
        assert_eq!(r["actions"]["mode"], "grid");
        assert_eq!(r["actions"]["candidates"], k);
        // the manifest's value read into f32, rounded up (0.7 -> 0.70000005): the one in force
        let eps_used = r["actions"]["epsilon"].as_f64().unwrap() as f32;
        assert!(eps_used >= eps && eps_used - eps < 1e-6, "{eps_used} {eps}");
        let (head, rows) = read_csv(&dir.join("cells.csv"));
        let col = |name: &str| head.iter().position(|h| h == name).unwrap();
        let (c_th, c_w, c_rp, c_tp, c_sv, c_cert) = (
            col("theta_rad"),
            col("theta_dot_rad_s"),
            col("candidates_robust_pass"),
            col("candidates_true_pass"),
            col("sound_violations"),
            col("certified"),
        );
        let (mut pairs, mut robust, mut viol, mut infeasible, mut inside) = (0, 0, 0, 0, 0);
        let mut no_true_candidate = 0;
        // the backups where no candidate passes: pi (12 sigma(-p) - 6) and the
        // least-violating one (lowest B_model(next), a candidate only when strictly below pi's)
        let (mut pi_bad, mut least_bad, mut least_cand) = (0, 0, 0);
        for row in &rows {
            let (th, w): (f64, f64) = (row[c_th].parse().unwrap(), row[c_w].parse().unwrap());
            let pw = w as f32;
            let b_now = pw * pw - 1.0;
            let cert = b_now <= 0.0;
            assert_eq!(row[c_cert] == "1", cert);
            let (mut rp, mut tp, mut sv) = (0, 0, 0);
            let (mut low, mut low_true) = (f32::INFINITY, false);
            for &a in &cands {
                let pm = pw + a * 0.1f32;
                let b_model = pm * pm - 1.0;
                let nx = lcbc_sim::dynamics::pendulum::step(&p, &[th, w], f64::from(a));
                let pt = nx[1] as f32;
                let b_true = pt * pt - 1.0;
                let ro = b_model + eps_used <= alpha * b_now;
                let to = b_true <= alpha * b_now;
                rp += usize::from(ro);
                tp += usize::from(to);
                sv += usize::from(ro && !to);
                if b_model < low {
                    (low, low_true) = (b_model, to);
                }
            }
            let a_pi = 12.0 / (1.0 + pw.exp()) - 6.0;
            let pm = pw + a_pi * 0.1f32;
            let pt = lcbc_sim::dynamics::pendulum::step(&p, &[th, w], f64::from(a_pi))[1] as f32;
            let pi_true = pt * pt - 1.0 <= alpha * b_now;
            assert_eq!(row[c_rp].parse::<usize>().unwrap(), rp, "{th} {w}");
            assert_eq!(row[c_tp].parse::<usize>().unwrap(), tp, "{th} {w}");
            assert_eq!(row[c_sv].parse::<usize>().unwrap(), sv, "{th} {w}");
            if cert {
                inside += 1;
                pairs += k;
                robust += rp;
                viol += sv;
                infeasible += usize::from(rp == 0);
                no_true_candidate += usize::from(tp == 0);
                if rp == 0 {
                    pi_bad += usize::from(!pi_true);
                    let cand = low < pm * pm - 1.0;
                    least_cand += usize::from(cand);
                    least_bad += usize::from(!if cand { low_true } else { pi_true });
                }
            }
        }
        let c = &r["candidates"];
        assert_eq!(c["cells_inside"], inside);
        assert_eq!(c["pairs_inside"], pairs);
        assert_eq!(c["soundness"]["pairs"], robust);
        assert_eq!(c["soundness"]["violation"], viol);
        assert_eq!(c["soundness"]["error"], 0);
        assert_eq!(c["feasibility"]["infeasible"], infeasible);
        let fe = &c["feasibility"];
        assert_eq!(fe["backup_policy_true_violations"], pi_bad, "eps {eps}");
        assert_eq!(
            fe["backup_least_violating_true_violations"], least_bad,
            "eps {eps}"
        );
        assert_eq!(
            fe["backup_least_violating_takes_a_candidate"], least_cand,
            "eps {eps}"
        );
        assert_eq!(
            fe["cells_with_a_true_passing_candidate"],
            inside - no_true_candidate,
            "eps {eps}"
        );
        if eps == 0.0 {
            // the text summary prints the cells where no candidate meets the true condition
            let text = lcbc(&args);
            let text = String::from_utf8_lossy(&text.stdout);
            let want = format!(
                "the set, not the controller, is at fault): {no_true_candidate} of {inside}"
            );
            assert!(text.contains(&want), "{want}\n{text}");
        }
        if eps == 0.7 {
            // both backups' choices occur: the counts are not trivial
            assert!(
                infeasible > least_cand && least_cand > 0,
                "{infeasible} {least_cand}"
            );
            let _ = std::fs::remove_dir_all(&dir);
            continue;
        }
        assert_eq!(r["verdict"]["sound_violations_or_errors_inside"], viol);
        assert_eq!(r["verdict"]["criteria"]["sound_inside"], viol == 0);
        // by hand, at (θ, θ̇) = (0, 0) (cell 4·11 + 5): B = −1, the robust check is
        // (0.1 a)² <= 0.5 − ε (every candidate at ε = 0, |a| <= 5 at ε = 0.25: 17 of
        // 21) and the true one (0.05 a)² <= 0.5 (all); at (π/2, 0.7) (cell 6·11 + 6)
        // gravity adds 0.49 to θ̇' that the model ignores: a = −6 passes the robust
        // check (B_model = −0.99) and fails the true one (B_true = 0.89² − 1 = −0.21 > −0.255)
        let at = |cell: usize, c: usize| rows[cell][c].parse::<usize>().unwrap();
        let robust_at_rest = if eps == 0.0 { 21 } else { 17 };
        assert_eq!(
            (at(49, c_rp), at(49, c_tp), at(49, c_sv)),
            (robust_at_rest, 21, 0)
        );
        assert!(at(72, c_sv) >= 1);
        soundness.push((viol, infeasible));
        let _ = std::fs::remove_dir_all(&dir);
    }
    // the counts are not trivial, and ε trades soundness for feasibility
    let ((v0, f0), (v1, f1)) = (soundness[0], soundness[1]);
    assert!(v0 > 0 && v1 < v0 && f1 >= f0, "{soundness:?}");
    let _ = std::fs::remove_dir_all(tmpdir("analytic-eps"));
    let _ = std::fs::remove_dir_all(tmpdir("analytic-eps7"));
}

#[test]
fn candidates_and_samples_are_bit_identical_whatever_threads_and_batch() {
    let bundle = fixture("tiny");
    let run = |dir: &Path, threads: &str, batch: &str, seed: &str| {
        let out = lcbc(&[
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &bundle,
            "--grid",
            "7x5",
            "--actions",
            "grid",
            "--grid-points",
            "9",
            "--samples",
            "40",
            "--seed",
            seed,
            "--threads",
            threads,
            "--batch",
            batch,
            "--out",
            dir.to_str().unwrap(),
            "--json",
        ]);
        assert!(
            matches!(out.status.code(), Some(0 | 1)),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        stdout_json(&out)
    };
    let (a, b, c) = (tmpdir("cs-a"), tmpdir("cs-b"), tmpdir("cs-c"));
    let ra = run(&a, "1", "3", "11");
    let rb = run(&b, "2", "64", "11");
    for f in ["report.json", "cells.csv", "samples.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between runs");
    }
    let s = &ra["samples"];
    assert_eq!(s["n"], 40);
    assert_eq!(s["seed"], 11);
    assert_eq!(ra["grid"]["cells"], 35);
    assert_eq!(ra["candidates"]["candidates_per_cell"], 9);
    assert!(!s["candidates"].is_null() && !s["verdict"].is_null());
    let sum = |c: &Value| {
        c["pass"].as_u64().unwrap()
            + c["violation"].as_u64().unwrap()
            + c["error"].as_u64().unwrap()
    };
    assert_eq!(sum(&s["true"]["all"]), 40);
    assert_eq!(
        sum(&s["true"]["inside"]),
        s["b_now"]["certified_cells"].as_u64().unwrap()
    );
    assert_eq!(
        ra["verdict"]["criteria"]["samples_hold"],
        s["verdict"]["holds"]
    );
    // the samples are the seeded uniform draw from D, between the grid points
    let want = lcbc_sim::Env::new(lcbc_sim::EnvId::Pendulum)
        .sample(lcbc_sim::SetKind::D, 40, 11)
        .unwrap();
    let (head, rows) = read_csv(&a.join("samples.csv"));
    assert_eq!(&head[..3], &["sample", "theta_rad", "theta_dot_rad_s"]);
    let got: Vec<f64> = rows
        .iter()
        .flat_map(|r| [r[1].parse::<f64>().unwrap(), r[2].parse::<f64>().unwrap()])
        .collect();
    assert_eq!(got, want);
    // another seed, other states
    let rc = run(&c, "2", "5", "12");
    let (_, rows_c) = read_csv(&c.join("samples.csv"));
    assert_ne!(rows_c[0][1..3], rows[0][1..3]);
    assert_eq!(rc["grid"], ra["grid"]);
    assert_eq!(
        rc["candidates"], ra["candidates"],
        "the grid part does not depend on the seed"
    );
    assert_ne!(rc["samples"], ra["samples"]);
    let _ = rb;
    for d in [&a, &b, &c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn dubins_grid_has_headings_panels_and_all_cells() {
    let dir = tmpdir("dubins");
    let out = lcbc(&[
        "verify",
        "--env",
        "dubins",
        "--bundle",
        &fixture("dubins"),
        "--grid",
        "7x6x4",
        "--out",
        dir.to_str().unwrap(),
        "--json",
    ]);
    let r = stdout_json(&out);
    accounted(&r);
    assert_eq!(r["grid"]["cells"], 7 * 6 * 4);
    assert_eq!(r["params"]["max_turn_rate"], 2.0);
    let png = image::open(dir.join("b.png")).unwrap();
    // 2×2 panels of 296² plot areas with their ticks, and a colour bar on the right
    let (w, h) = (png.width(), png.height());
    assert!(w > 2 * 296 && h > 2 * 296 && w > h, "{w}×{h}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nan_barrier_cells_are_errors_not_passes() {
    let dir = tmpdir("nan-bundle");
    std::fs::create_dir_all(&dir).unwrap();
    let src = PathBuf::from(fixture("tiny"));
    for f in [
        "encoder.onnx",
        "dynamics.onnx",
        "policy.onnx",
        "parity.json",
    ] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    let nan = std::fs::read(PathBuf::from(fixture("variants")).join("barrier_nan.onnx")).unwrap();
    std::fs::write(dir.join("barrier.onnx"), &nan).unwrap();
    let mut m: Value =
        serde_json::from_slice(&std::fs::read(src.join("manifest.json")).unwrap()).unwrap();
    m["files"]["barrier.onnx"] = Value::from(lcbc_core::bundle::sha256_hex(&nan));
    std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        dir.to_str().unwrap(),
        "--grid",
        "5x4",
        "--json",
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = stdout_json(&out);
    accounted(&r);
    assert_eq!(r["true"]["all"]["error"], 20);
    assert_eq!(r["model"]["all"]["pass"], 0);
    assert_eq!(r["verdict"]["criteria"]["all_cells_evaluated"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_flags_and_bad_bundles_exit_2_with_one_error_line() {
    let damaged = tmpdir("damaged");
    std::fs::create_dir_all(&damaged).unwrap();
    let src = PathBuf::from(fixture("tiny"));
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), damaged.join(e.file_name())).unwrap();
    }
    let mut bytes = std::fs::read(damaged.join("barrier.onnx")).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0xff;
    std::fs::write(damaged.join("barrier.onnx"), bytes).unwrap();
    let tiny = fixture("tiny");
    let d = damaged.to_str().unwrap().to_string();
    let mut cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["verify"], "--env"),
        (vec!["verify", "--env", "cartpole"], "unknown environment"),
        (
            vec!["verify", "--env", "pendulum", "--bundle", "/nonexistent"],
            "/nonexistent",
        ),
        (
            vec!["verify", "--env", "pendulum", "--bundle", &d],
            "barrier.onnx",
        ),
        (
            vec!["verify", "--env", "dubins", "--bundle", &tiny],
            "is for the pendulum env",
        ),
        (
            vec![
                "verify", "--env", "pendulum", "--bundle", &tiny, "--grid", "5",
            ],
            "not a grid",
        ),
        (
            vec![
                "verify", "--env", "pendulum", "--bundle", &tiny, "--grid", "5x0",
            ],
            "not a grid",
        ),
        (
            vec![
                "verify", "--env", "pendulum", "--bundle", &tiny, "--grid", "5x5x5",
            ],
            "two counts",
        ),
        (
            vec![
                "verify", "--env", "pendulum", "--bundle", &tiny, "--batch", "0",
            ],
            "--batch",
        ),
        (
            vec![
                "verify",
                "--env",
                "pendulum",
                "--bundle",
                &tiny,
                "--threads",
                "0",
            ],
            "--threads",
        ),
        (
            vec![
                "verify",
                "--env",
                "pendulum",
                "--bundle",
                &tiny,
                "--grid",
                "5000x5000",
            ],
            "at most",
        ),
    ];
    for (extra, needle) in [
        (&["--samples", "2000000"][..], "at most 1048576 samples"),
        (&["--grid-points", "0"][..], "--grid-points"),
        (&["--actions", "all"][..], "--actions"),
        (
            &["--actions", "grid", "--grid", "4000x4000"][..],
            "(point, candidate) pairs",
        ),
    ] {
        let mut args = vec!["verify", "--env", "pendulum", "--bundle", &tiny];
        args.extend_from_slice(extra);
        cases.push((args, needle));
    }
    for (v, needle) in [("nan", "finite"), ("1000", "action box")] {
        let args = [
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &tiny,
            "--prev-action",
            v,
        ];
        cases.push((args.to_vec(), needle));
    }
    for (args, needle) in cases {
        let out = lcbc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.starts_with("error"), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(
            !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
            "{args:?}: {err}"
        );
        assert!(out.stdout.is_empty(), "{args:?}");
    }
    let _ = std::fs::remove_dir_all(&damaged);
}

#[test]
fn missing_shipped_bundle_is_a_clear_error() {
    // LCBC_MODELS, when set, is the only place looked in: an empty folder
    // stands for a machine without the shipped bundles.
    let empty = tmpdir("no-models");
    std::fs::create_dir_all(&empty).unwrap();
    for args in [
        vec!["verify", "--env", "pendulum"],
        vec!["simulate", "--env", "pendulum", "--controller", "filtered"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args(&args)
            .env("LCBC_MODELS", &empty)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("shipped bundle models/pendulum was not found"),
            "{err}"
        );
        assert!(err.contains("--bundle") && err.contains("bundle="), "{err}");
    }
    let _ = std::fs::remove_dir_all(&empty);
}

#[test]
fn a_killed_run_leaves_no_half_written_report() {
    let dir = tmpdir("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args([
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &fixture("default"),
            "--grid",
            "101x101",
            "--threads",
            "1",
            "--out",
            dir.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(700));
    let _ = child.kill();
    let _ = child.wait();
    if let Ok(bytes) = std::fs::read(dir.join("report.json")) {
        // finished before the kill: then it is complete
        let _: Value = serde_json::from_slice(&bytes).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn simulate_with_a_bundle_in_the_loop() {
    let bundle = fixture("analytic");
    let run = |controller: &str| {
        let out = lcbc(&[
            "simulate",
            "--env",
            "pendulum",
            "--bundle",
            &bundle,
            "--controller",
            controller,
            "--episodes",
            "3",
            "--steps",
            "40",
            "--seed",
            "2",
            "--json",
        ]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        stdout_json(&out)
    };
    let f = run("filtered");
    let s = &f["summary"];
    assert_eq!(f["controller"], "filtered");
    assert_eq!(s["decisions"], 120);
    for k in [
        "overrides",
        "backup",
        "fallbacks",
        "b_min",
        "b_max",
        "delta_b_violations_inside",
    ] {
        assert!(!s[k].is_null(), "{k}");
    }
    for ep in f["per_episode"].as_array().unwrap() {
        assert!(ep["b_min"].as_f64().unwrap() <= ep["b_max"].as_f64().unwrap());
        assert!(!ep["entered_u"].is_null() && !ep["overrides"].is_null());
    }
    assert_eq!(f, run("filtered"), "deterministic");
    let l = run("learned");
    assert_eq!(l["summary"]["overrides"], 0);
    let r = run("reference");
    assert_eq!(
        r["summary"]["decisions"], 120,
        "reference with a bundle monitors B"
    );
    // --out writes the trajectories, the plot with the zero level set and the GIF
    let dir = tmpdir("sim-out");
    let out = lcbc(&[
        "simulate",
        "--env",
        "dubins",
        "--bundle",
        &fixture("dubins"),
        "--episodes",
        "2",
        "--steps",
        "20",
        "--gif-size",
        "32",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "trajectories.csv",
        "trajectories.png",
        "episode0.gif",
        "summary.json",
    ] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 0, "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
