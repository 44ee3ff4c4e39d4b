//! End-to-end tests of the `lcbc` binary.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::process::{Command, Output};

mod common;
use common::fixture;

fn lcbc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args(args)
        .output()
        .unwrap()
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lcbc-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn simulate_json_is_one_object_and_deterministic() {
    let args = [
        "simulate",
        "--controller",
        "reference",
        "--env",
        "pendulum",
        "--episodes",
        "5",
        "--steps",
        "100",
        "--seed",
        "3",
        "--json",
    ];
    let a = json(&lcbc(&args));
    let b = json(&lcbc(&args));
    assert_eq!(a, b);
    assert_eq!(a["summary"]["episodes"], 5);
    assert_eq!(a["per_episode"].as_array().unwrap().len(), 5);
    assert_eq!(a["env"], "pendulum");
    assert_eq!(a["params"]["max_torque"], 6.0);
    let other = json(&lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "pendulum",
        "--episodes",
        "5",
        "--steps",
        "100",
        "--seed",
        "4",
        "--json",
    ]));
    assert_ne!(a["per_episode"], other["per_episode"]);
}

#[test]
fn pendulum_from_c_stays_safe_under_pd() {
    let r = json(&lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "pendulum",
        "--init",
        "C",
        "--episodes",
        "20",
        "--json",
    ]));
    assert_eq!(r["summary"]["entered_u"], 0);
    assert_eq!(r["summary"]["ends_in_c"], 20);
}

#[test]
fn dubins_counts_goal_and_unsafe_entries() {
    let r = json(&lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "dubins",
        "--init",
        "C",
        "--episodes",
        "30",
        "--json",
    ]));
    let s = &r["summary"];
    assert!(s["reached_goal"].as_u64().unwrap() > 0);
    for ep in r["per_episode"].as_array().unwrap() {
        if ep["reached_goal"] == true {
            // episodes stop at the goal
            assert_eq!(ep["goal_step"], ep["steps"]);
        }
    }
    // starting in U is counted as entering U
    let u = json(&lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "dubins",
        "--init",
        "U",
        "--episodes",
        "4",
        "--json",
    ]));
    assert_eq!(u["summary"]["entered_u"], 4);
}

#[test]
fn out_writes_csv_png_gif_and_summary() {
    let dir = tmpdir("out");
    let d = dir.to_str().unwrap();
    let r = json(&lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "dubins",
        "--episodes",
        "3",
        "--steps",
        "40",
        "--out",
        d,
        "--json",
        "--gif-size",
        "32",
    ]));
    let csv = std::fs::read_to_string(dir.join("trajectories.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "episode,step,x_m,y_m,theta_rad,action,in_c,in_u,b,overridden,reason"
    );
    let rows = lines.count();
    let expected: u64 = r["per_episode"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["steps"].as_u64().unwrap() + 1)
        .sum();
    assert_eq!(rows as u64, expected);
    let png = image::open(dir.join("trajectories.png")).unwrap();
    // a 592² plot area with its ticks and axis labels around it
    assert!(png.width() > 592 && png.height() > 592);
    let gif = std::fs::File::open(dir.join("episode0.gif")).unwrap();
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(gif)).unwrap();
    use image::AnimationDecoder;
    let frames = decoder.into_frames().collect_frames().unwrap();
    assert_eq!(
        frames.len() as u64,
        r["per_episode"][0]["steps"].as_u64().unwrap() + 1
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary, r);
    // no temporary files are left behind
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name();
        assert!(!name.to_string_lossy().contains(".tmp"), "{name:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn leaving_d_is_counted_from_the_trajectories() {
    // Dubins from C under the reference: some episodes leave the arena (D) on the way
    let dir = tmpdir("left_d");
    let mut args: Vec<&str> =
        "simulate --controller reference --env dubins --init C --episodes 20 --json --out"
            .split(' ')
            .collect();
    args.push(dir.to_str().unwrap());
    let r = json(&lcbc(&args));
    assert_eq!(
        r["files"]["summary_json"],
        dir.join("summary.json").to_str().unwrap()
    );
    let csv = std::fs::read_to_string(dir.join("trajectories.csv")).unwrap();
    let mut outside = vec![None::<u64>; 20];
    for line in csv.lines().skip(1) {
        let v: Vec<&str> = line.split(',').collect();
        let (e, step): (usize, u64) = (v[0].parse().unwrap(), v[1].parse().unwrap());
        let (x, y): (f64, f64) = (v[2].parse().unwrap(), v[3].parse().unwrap());
        if (x.abs() > 1.5 || y.abs() > 1.5) && outside[e].is_none() {
            outside[e] = Some(step);
        }
    }
    let eps = r["per_episode"].as_array().unwrap();
    for (e, ep) in eps.iter().enumerate() {
        assert_eq!(ep["left_d"], outside[e].is_some(), "episode {e}");
        assert_eq!(
            ep["first_left_d_step"],
            serde_json::json!(outside[e]),
            "episode {e}"
        );
    }
    let left = outside.iter().filter(|o| o.is_some()).count();
    assert!(
        left > 0,
        "the reference leaves the arena from some C starts"
    );
    assert_eq!(r["summary"]["left_d"], left);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_flags_exit_2_with_a_clear_message() {
    for args in [
        vec!["simulate", "--env", "cartpole"],
        vec!["simulate"],
        vec!["simulate", "--env", "pendulum", "--init", "Q"],
        vec!["simulate", "--env", "pendulum", "--episodes", "0"],
        vec!["simulate", "--env", "pendulum", "--steps", "-3"],
        vec!["simulate", "--env", "pendulum", "--gif-size", "8"],
        vec![
            "simulate",
            "--env",
            "pendulum",
            "--controller",
            "learned",
            "--bundle",
            "/nonexistent",
        ],
        vec!["simulate", "--env", "pendulum", "--bundle", "/nonexistent"],
        vec!["frobnicate"],
    ] {
        let out = lcbc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("error"), "{args:?}: {err}");
        assert!(
            !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
            "{args:?}: {err}"
        );
        assert!(out.stdout.is_empty(), "{args:?}");
    }
}

#[test]
fn unwritable_out_is_an_error_not_a_panic() {
    let file = tmpdir("file");
    std::fs::write(&file, b"not a directory").unwrap();
    let out = lcbc(&[
        "simulate",
        "--controller",
        "reference",
        "--env",
        "pendulum",
        "--episodes",
        "1",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("error: cannot create output directory") && err.contains("is a file"),
        "{err}"
    );
    let _ = std::fs::remove_file(&file);
}

#[test]
fn help_and_version_exit_0() {
    assert_eq!(lcbc(&["--help"]).status.code(), Some(0));
    assert_eq!(lcbc(&["--version"]).status.code(), Some(0));
    assert!(
        String::from_utf8_lossy(&lcbc(&["simulate", "--help"]).stdout).contains("--controller")
    );
}

#[test]
fn bundles_lists_the_shipped_bundles_by_name() {
    // the binary in target/<profile>/ finds the checkout's models/ (the
    // executable's ancestors), unless LCBC_MODELS says otherwise
    let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args(["bundles", "--json"])
        .env_remove("LCBC_MODELS")
        .output()
        .unwrap();
    let listed = json(&out);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models");
    for name in ["pendulum", "dubins"] {
        if !root.join(name).join("manifest.json").is_file() {
            continue; // a shipped bundle being rebuilt
        }
        let path = PathBuf::from(listed[name].as_str().unwrap());
        assert!(path.join("manifest.json").is_file(), "{listed}");
    }
    let text = lcbc(&["bundles"]);
    assert!(text.status.success());
    let text = String::from_utf8_lossy(&text.stdout);
    for name in listed.as_object().unwrap().keys() {
        assert!(text.lines().any(|l| l.starts_with(name.as_str())), "{text}");
    }
    // LCBC_MODELS replaces every other place
    let dir = tmpdir("models-root");
    std::fs::create_dir_all(dir.join("mine")).unwrap();
    std::fs::copy(
        root.join("../crates/lcbc-core/tests/fixtures/tiny/manifest.json"),
        dir.join("mine/manifest.json"),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
        .args(["bundles", "--json"])
        .env("LCBC_MODELS", &dir)
        .output()
        .unwrap();
    let only = json(&out);
    assert_eq!(only.as_object().unwrap().len(), 1, "{only}");
    assert!(only["mine"].as_str().unwrap().ends_with("mine"), "{only}");
    // set to something that is not a folder, it would list nothing: an error
    for not_a_folder in [dir.join("absent"), dir.join("mine/manifest.json")] {
        let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args(["bundles", "--json"])
            .env("LCBC_MODELS", &not_a_folder)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("not a folder") && out.stdout.is_empty(),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bundle_name_that_is_neither_a_folder_nor_shipped_lists_the_shipped_ones() {
    for cmd in ["simulate", "verify"] {
        let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args([cmd, "--env", "pendulum", "--bundle", "no-such-bundle"])
            .env_remove("LCBC_MODELS")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {err}");
        assert!(
            err.contains("no bundle `no-such-bundle`")
                && err.contains("neither a folder nor the name of a shipped bundle"),
            "{cmd}: {err}"
        );
        let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models");
        if models.join("pendulum/manifest.json").is_file() {
            assert!(err.contains("pendulum ("), "{cmd}: {err}");
        }
        assert!(out.stdout.is_empty());
    }
}

#[test]
fn simulate_takes_a_shipped_bundle_by_name() {
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models");
    if !models.join("pendulum/manifest.json").is_file() {
        return; // being rebuilt
    }
    let run = |bundle: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_lcbc"))
            .args([
                "simulate",
                "--env",
                "pendulum",
                "--episodes",
                "1",
                "--steps",
                "5",
                "--json",
                "--bundle",
                bundle,
            ])
            .env_remove("LCBC_MODELS")
            .output()
            .unwrap();
        json(&out)
    };
    let by_name = run("pendulum");
    let by_path = run(models.join("pendulum").to_str().unwrap());
    assert_eq!(by_name["summary"], by_path["summary"]);
    assert_eq!(by_name["bundle"]["name"], by_path["bundle"]["name"]);
}

/// `--provider cuda` on a CPU-only ONNX Runtime: exit 2 with one line saying
/// what to install, never a silent CPU run; the provider is in the report.
#[test]
fn provider_cuda_without_the_gpu_library_exits_2() {
    for cmd in [
        &["verify", "--env", "pendulum", "--grid", "5x5"][..],
        &[
            "simulate",
            "--env",
            "pendulum",
            "--episodes",
            "1",
            "--steps",
            "3",
        ][..],
    ] {
        let mut args = cmd.to_vec();
        args.extend(["--bundle", "", "--provider", "cuda"]);
        let tiny = fixture("tiny");
        let at = args.iter().position(|a| a.is_empty()).unwrap();
        args[at] = &tiny;
        let out = lcbc(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains("onnxruntime-gpu") && err.contains("--provider cpu"),
            "{err}"
        );
    }
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--grid",
        "5x5",
        "--provider",
        "tpu",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let out = lcbc(&[
        "verify",
        "--env",
        "pendulum",
        "--grid",
        "5x5",
        "--json",
        "--bundle",
        &fixture("tiny"),
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["provider"], "cpu");
}
