//! The hardening catalogue of the command line: one test per
//! defect class, each failing on the code before its fix. An error cell is
//! never a pass (v1), results do not depend on `--batch` (v2), every size
//! is checked before allocating (v3), the true system is the user's to
//! state (v4), temporaries are exclusive and cleaned up (v5), a report
//! never describes other files than those beside it (v6, v7), a broken
//! stdout and odd arguments exit 2 (v8), simulate's sizes (v9, v10).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

mod common;
use common::{fixture, lcbc};

fn shipped(env: &str) -> Option<String> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(env);
    d.join("manifest.json")
        .is_file()
        .then(|| d.to_string_lossy().into_owned())
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lcbc-hardening-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A copy of fixture `name` with `files.<replace.0>` replaced by the bytes of
/// `replace.1` and the manifest edited by `edit`.
fn bundle_copy(
    name: &str,
    tag: &str,
    replace: Option<(&str, PathBuf)>,
    edit: impl FnOnce(&mut Value),
) -> PathBuf {
    let dir = tmpdir(&format!("bundle-{tag}"));
    std::fs::create_dir_all(&dir).unwrap();
    let src = PathBuf::from(fixture(name));
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let mut m: Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    if let Some((file, from)) = replace {
        let bytes = std::fs::read(from).unwrap();
        std::fs::write(dir.join(file), &bytes).unwrap();
        m["files"][file] = Value::from(lcbc_core::bundle::sha256_hex(&bytes));
    }
    edit(&mut m);
    std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    dir
}

fn stdout_json(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: stdout {:?} stderr {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn error_line(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.starts_with("error"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

// ---- v1: an error cell is never a pass ----

/// A world model that predicts NaN everywhere: every cell is an error under
/// the model, so "all cells evaluated" is false and the certificate does not
/// hold (before: `all_cells_evaluated` was true and such a bundle could
/// pass with exit 0).
#[test]
fn v1_a_nan_world_model_fails_all_cells_evaluated() {
    let nan = PathBuf::from(fixture("variants")).join("dynamics_nan.onnx");
    let dir = bundle_copy("analytic", "nan-dyn", Some(("dynamics.onnx", nan)), |_| {});
    for extra in [&[][..], &["--actions", "grid", "--grid-points", "3"][..]] {
        let mut args = vec![
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            dir.to_str().unwrap(),
            "--grid",
            "11x11",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = lcbc(&args);
        let r = stdout_json(&out);
        assert_eq!(out.status.code(), Some(1), "{r}");
        assert_eq!(r["model"]["all"]["error"], 121);
        let v = &r["verdict"];
        assert_eq!(v["criteria"]["all_cells_evaluated"], false, "{v}");
        assert_eq!(v["holds"], false);
        assert_eq!(v["error_cells"], 121);
        assert_eq!(v["error_cells_by_kind"]["model_next"], 121);
        assert_eq!(v["error_cells_by_kind"]["b_now"], 0);
    }
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        dir.to_str().unwrap(),
        "--grid",
        "11x11",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.lines()
            .last()
            .unwrap()
            .contains("121 cells with an error"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

// ---- v2: results do not depend on --batch ----

fn verify_files(bundle: &str, grid: &str, batch: &str, extra: &[&str], tag: &str) -> Vec<Vec<u8>> {
    let out_dir = tmpdir(&format!("batch-{tag}-{batch}"));
    let mut args = vec![
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        bundle,
        "--grid",
        grid,
        "--threads",
        "1",
        "--batch",
        batch,
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let out = lcbc(&args);
    assert!(
        matches!(out.status.code(), Some(0 | 1)),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut files = Vec::new();
    for f in ["report.json", "cells.csv", "samples.csv"] {
        files.push(std::fs::read(out_dir.join(f)).unwrap_or_default());
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    files
}

/// `--batch 1` against larger batches, on the shipped pendulum (before: 78
/// of 1681 `b_next_model` values differed at 41x41 between 1 and 8) and on a
/// fixture with candidates and samples.
#[test]
fn v2_verify_is_bit_identical_whatever_the_batch() {
    if let Some(b) = shipped("pendulum") {
        let base = verify_files(&b, "21x21", "8", &[], "shipped");
        for batch in ["1", "3"] {
            assert!(
                verify_files(&b, "21x21", batch, &[], "shipped") == base,
                "shipped pendulum: --batch {batch} differs from --batch 8"
            );
        }
    } else {
        eprintln!("note: no shipped pendulum bundle");
    }
    let tiny = fixture("tiny");
    let extra = ["--actions", "grid", "--grid-points", "5", "--samples", "13"];
    let base = verify_files(&tiny, "9x7", "64", &extra, "tiny");
    for batch in ["1", "2", "5"] {
        assert!(
            verify_files(&tiny, "9x7", batch, &extra, "tiny") == base,
            "tiny: --batch {batch} differs"
        );
    }
}

// ---- v3: every size is checked before anything is allocated ----

#[test]
fn v3_huge_grids_are_refused_before_allocating() {
    let tiny = fixture("tiny");
    for (env, grid) in [
        ("pendulum", "4294967297x4294967297"),
        ("pendulum", "1000000000x1"),
        ("pendulum", "18446744073709551615x2"),
        ("dubins", "1x1x100000000"),
        ("dubins", "100000x100000x8"),
    ] {
        let bundle = if env == "pendulum" {
            tiny.clone()
        } else {
            fixture("dubins")
        };
        let out = lcbc(&[
            "verify", "--env", env, "--bundle", &bundle, "--grid", grid, "--json",
        ]);
        let err = error_line(&out);
        assert!(err.contains("at most"), "{grid}: {err}");
    }
}

// ---- v4: the true system is the user's to state ----

#[test]
fn v4_a_params_mismatch_is_refused_unless_allowed() {
    let dir = bundle_copy("tiny", "dt", None, |m| {
        m["env"]["params"]["dt"] = Value::from(0.06);
    });
    let d = dir.to_str().unwrap();
    let base = [
        "verify", "--env", "pendulum", "--bundle", d, "--grid", "5x4", "--json",
    ];
    // refused, naming the parameter (before: the bundle's dt silently became the truth)
    let out = lcbc(&base);
    let err = error_line(&out);
    assert!(
        err.contains("dt") && err.contains("--allow-params-mismatch"),
        "{err}"
    );
    // allowed: verified against the true (default) system, the mismatch reported
    let out = lcbc(&[&base[..], &["--allow-params-mismatch"]].concat());
    let r = stdout_json(&out);
    assert_eq!(r["params"]["dt"], 0.05);
    let pc = &r["params_check"];
    assert_eq!(pc["matches"], false);
    assert_eq!(pc["mismatch_allowed"], true);
    assert_eq!(pc["source"], "lcbc-sim defaults");
    assert_eq!(pc["mismatches"][0]["key"], "dt");
    // stated: the true system is the one given
    let out = lcbc(&[&base[..], &["--params", r#"{"dt": 0.06}"#]].concat());
    let r = stdout_json(&out);
    assert_eq!(r["params"]["dt"], 0.06);
    assert_eq!(r["params_check"]["matches"], true);
    assert_eq!(r["params_check"]["source"], "--params");
    // the unedited bundle matches the defaults (short keys m/l/g included)
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        &fixture("tiny"),
        "--grid",
        "3x3",
        "--json",
    ]);
    assert_eq!(stdout_json(&out)["params_check"]["matches"], true);
    for bad in [
        r#"{"dt": -1}"#,
        r#"{"friction": 1}"#,
        "[1]",
        "{",
        r#"{"dt": "x"}"#,
    ] {
        let out = lcbc(&[&base[..], &["--params", bad]].concat());
        error_line(&out);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

// ---- v5: temporaries are exclusive, and none survives a clean run ----

#[test]
fn v5_stale_temporaries_are_removed_by_the_next_run() {
    let out_dir = tmpdir("stale");
    std::fs::create_dir_all(&out_dir).unwrap();
    // PIDs above Linux's largest (2^22) never run
    let dead = 4_194_305u32;
    let outside = out_dir.with_extension("outside");
    std::fs::write(&outside, b"keep").unwrap();
    let old_style = out_dir.join(format!("report.json.tmp{dead}"));
    let new_style = out_dir.join(format!(".cells.csv.lcbc-tmp.{dead}.3"));
    std::fs::write(&old_style, b"{").unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(&outside, &new_style).unwrap();
    #[cfg(not(unix))]
    std::fs::write(&new_style, b"x").unwrap();
    let unrelated = out_dir.join("notes.txt");
    std::fs::write(&unrelated, b"mine").unwrap();
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--bundle",
        &fixture("tiny"),
        "--grid",
        "5x4",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(matches!(out.status.code(), Some(0 | 1)));
    assert!(!old_style.exists(), "an old-style temporary survived");
    assert!(
        std::fs::symlink_metadata(&new_style).is_err(),
        "a temporary survived"
    );
    assert_eq!(
        std::fs::read(&outside).unwrap(),
        b"keep",
        "a link was followed"
    );
    assert_eq!(std::fs::read(&unrelated).unwrap(), b"mine");
    let left: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let _ = std::fs::remove_dir_all(&out_dir);
    let _ = std::fs::remove_file(&outside);
}

// ---- v6: a report never sits beside files it does not describe ----

#[test]
fn v6_a_failed_rerun_removes_the_old_report_first() {
    let out_dir = tmpdir("rerun");
    let tiny = fixture("tiny");
    let run = |grid: &str, extra: &[&str]| {
        let mut a = vec![
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &tiny,
            "--grid",
            grid,
            "--out",
            out_dir.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        lcbc(&a)
    };
    let first = run("5x4", &["--samples", "3"]);
    assert!(matches!(first.status.code(), Some(0 | 1)));
    assert!(out_dir.join("report.json").is_file() && out_dir.join("samples.csv").is_file());
    // a run without samples leaves no stale samples.csv beside its report
    let second = run("5x4", &[]);
    assert!(matches!(second.status.code(), Some(0 | 1)));
    assert!(
        !out_dir.join("samples.csv").exists(),
        "a stale samples.csv survived"
    );
    // a rerun that fails writing its files must not leave the old report behind
    std::fs::remove_file(out_dir.join("cells.csv")).unwrap();
    std::fs::create_dir_all(out_dir.join("cells.csv").join("blocker")).unwrap();
    let third = run("6x4", &[]);
    error_line(&third);
    assert!(
        !out_dir.join("report.json").exists(),
        "the old report survived a failed rerun"
    );
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// SIGKILL at many points of a rerun: whenever a report is present, it and
/// the cells beside it are from the same run.
#[test]
fn v7_a_killed_rerun_never_leaves_a_mismatched_report() {
    let out_dir = tmpdir("killed-rerun");
    let tiny = fixture("tiny");
    let args = |grid: &str| -> Vec<String> {
        [
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &tiny,
            "--grid",
            grid,
            "--threads",
            "1",
            "--out",
            out_dir.to_str().unwrap(),
            "--json",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let consistent = || {
        let Ok(bytes) = std::fs::read(out_dir.join("report.json")) else {
            return;
        };
        let r: Value = serde_json::from_slice(&bytes).unwrap();
        let cells = std::fs::read_to_string(out_dir.join("cells.csv")).unwrap();
        assert_eq!(
            cells.lines().count() as u64 - 1,
            r["grid"]["cells"].as_u64().unwrap(),
            "report.json does not describe cells.csv"
        );
    };
    for (k, delay_ms) in [0u64, 30, 80, 150, 250, 400, 600, 900, 1300]
        .iter()
        .enumerate()
    {
        // a complete run, then a rerun on another grid killed after delay_ms
        let first = lcbc(&args(if k % 2 == 0 { "13x11" } else { "17x13" }));
        assert!(matches!(first.status.code(), Some(0 | 1)));
        let mut child = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args(args(if k % 2 == 0 { "71x53" } else { "61x47" }))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(*delay_ms));
        let _ = child.kill();
        let _ = child.wait();
        consistent();
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// The same for `simulate --out`: a `summary.json` present describes the
/// `trajectories.csv` beside it.
#[test]
fn v7_a_killed_simulate_rerun_never_leaves_a_mismatched_summary() {
    let out_dir = tmpdir("killed-simulate");
    let args = |episodes: &str, steps: &str| -> Vec<String> {
        [
            "simulate",
            "--env",
            "pendulum",
            "--controller",
            "reference",
            "--episodes",
            episodes,
            "--steps",
            steps,
            "--gif-size",
            "16",
            "--out",
            out_dir.to_str().unwrap(),
            "--json",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let consistent = || {
        let Ok(bytes) = std::fs::read(out_dir.join("summary.json")) else {
            return;
        };
        let r: Value = serde_json::from_slice(&bytes).unwrap();
        let rows = std::fs::read_to_string(out_dir.join("trajectories.csv"))
            .unwrap()
            .lines()
            .count() as u64
            - 1;
        let (e, t) = (
            r["summary"]["episodes"].as_u64().unwrap(),
            r["steps"].as_u64().unwrap(),
        );
        assert_eq!(
            rows,
            e * (t + 1),
            "summary.json does not describe trajectories.csv"
        );
    };
    for delay_ms in [0u64, 40, 120, 300, 600, 1000, 1600, 2500] {
        let first = lcbc(&args("3", "40"));
        assert_eq!(first.status.code(), Some(0));
        consistent();
        let mut child = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args(args("100", "1000"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = child.kill();
        let _ = child.wait();
        consistent();
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}

// ---- v8: a broken stdout and odd arguments exit 2 ----

#[test]
fn v8_a_broken_stdout_exits_2() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args([
            "verify",
            "--env",
            "pendulum",
            "--bundle",
            &fixture("tiny"),
            "--grid",
            "9x9",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the reader goes away before anything is written
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot write to stdout"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[cfg(unix)]
#[test]
fn v8_non_utf8_arguments_exit_2() {
    use std::os::unix::ffi::OsStrExt;
    let bad = OsStr::from_bytes(b"pend\xffulum");
    for args in [
        vec![OsStr::new("verify"), OsStr::new("--env"), bad],
        vec![OsStr::new("simulate"), OsStr::new("--env"), bad],
        vec![
            OsStr::new("verify"),
            OsStr::new("--env"),
            OsStr::new("pendulum"),
            OsStr::new("--grid"),
            bad,
        ],
    ] {
        let out = lcbc(&args);
        error_line(&out);
    }
}

// ---- v9, v10: simulate's sizes ----

#[test]
fn v9_simulate_refuses_more_steps_than_its_limit() {
    for (e, s) in [("100000", "100000"), ("10000", "1000")] {
        let out = lcbc(&[
            "simulate",
            "--env",
            "pendulum",
            "--controller",
            "reference",
            "--episodes",
            e,
            "--steps",
            s,
            "--json",
        ]);
        let err = error_line(&out);
        assert!(err.contains("4194304"), "{err}");
    }
}

#[test]
fn v10_the_gif_holds_at_most_its_frame_limit() {
    use image::AnimationDecoder;
    let out_dir = tmpdir("gif");
    let out = lcbc(&[
        "simulate",
        "--env",
        "pendulum",
        "--controller",
        "reference",
        "--episodes",
        "1",
        "--steps",
        "1500",
        "--gif-size",
        "16",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let f = std::fs::File::open(out_dir.join("episode0.gif")).unwrap();
    let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(f)).unwrap();
    assert_eq!(dec.into_frames().count(), 1001);
    let _ = std::fs::remove_dir_all(&out_dir);
}

// ---- v11: ONNX Runtime's own log never reaches stderr ----

/// A policy that fails inside an ONNX Runtime kernel: ONNX Runtime's default
/// logger printed two coloured `[E:onnxruntime:…]` lines to stderr before
/// lcbc's own error line, also (and more of them) with `ORT_LOG=verbose`.
/// The only stderr line is lcbc's, and it carries ONNX Runtime's message.
#[test]
fn v11_onnx_runtime_log_lines_stay_off_stderr() {
    let bad = PathBuf::from(fixture("variants")).join("policy_kernel_error.onnx");
    let dir = bundle_copy("tiny", "kernel-error", Some(("policy.onnx", bad)), |_| {});
    for ort_log in [None, Some("verbose"), Some("warning")] {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_lcbc"));
        cmd.args(["verify", "--env", "pendulum", "--grid", "5x5", "--bundle"])
            .arg(&dir)
            .env_remove("LCBC_MODELS");
        match ort_log {
            Some(v) => cmd.env("ORT_LOG", v),
            None => cmd.env_remove("ORT_LOG"),
        };
        let out = cmd.output().unwrap();
        let err = error_line(&out);
        assert_eq!(err.lines().count(), 1, "ORT_LOG={ort_log:?}: {err}");
        assert!(!err.contains("onnxruntime:"), "{err}");
        assert!(err.contains("inference failed in `policy`"), "{err}");
        assert!(err.contains("indices element out of data bounds"), "{err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
