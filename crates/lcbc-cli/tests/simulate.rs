//! `lcbc simulate --nominal …` on the shipped pendulum bundle (the decision
//! counts add up, the nominal is what the filter is fed) and `--init
//! crossing` for the Dubins car (the starts really cross the obstacle).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Output;

use lcbc_sim::dynamics::{dubins::DubinsParams, wrap_angle};
use lcbc_sim::sets::dubins::crosses_obstacle;
use lcbc_sim::{Env, EnvId, SetKind};
use serde_json::Value;

mod common;
use common::lcbc;

fn json(out: &Output) -> Value {
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn shipped(env: &str) -> String {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(env);
    assert!(d.join("manifest.json").is_file(), "shipped bundle {d:?}");
    d.to_string_lossy().into_owned()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lcbc-sim-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const NOMINALS: [&str; 5] = ["zero", "random", "adversarial", "reference", "policy"];
const DECISIONS: [&str; 4] = ["kept", "overridden", "backup", "fallbacks"];

/// `simulate` with the shipped pendulum bundle, 2 episodes × 20 steps, seed 5.
fn pendulum(extra: &[&str]) -> Output {
    pendulum_on(&shipped("pendulum"), ["2", "20", "5"], extra)
}

/// `simulate --env pendulum` with `bundle`, `[episodes, steps, seed]`, then `extra`.
fn pendulum_on(bundle: &str, [episodes, steps, seed]: [&str; 3], extra: &[&str]) -> Output {
    let mut args = vec![
        "simulate",
        "--env",
        "pendulum",
        "--bundle",
        bundle,
        "--episodes",
        episodes,
        "--steps",
        steps,
        "--seed",
        seed,
    ];
    args.extend_from_slice(extra);
    lcbc(&args)
}

fn count(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("{k}: {v}"))
}

#[test]
fn every_nominal_counts_add_up_to_the_steps() {
    let mut starts = Vec::new();
    for n in NOMINALS {
        let r = json(&pendulum(&["--nominal", n, "--json"]));
        assert_eq!(r["controller"], "filtered");
        assert_eq!(r["nominal"], n);
        assert!(r["epsilon"].as_f64().unwrap() >= 0.0);
        let s = &r["summary"];
        assert_eq!(count(s, "decisions"), 40, "{n}");
        let total: u64 = DECISIONS.iter().map(|k| count(s, k)).sum();
        assert_eq!(total, 40, "{n}: {s}");
        assert!(count(s, "residual_alarms") <= 40);
        assert!(count(s, "entered_u") <= 2);
        let eps = r["per_episode"].as_array().unwrap();
        for k in DECISIONS.iter().chain(&["residual_alarms", "overrides"]) {
            let per: u64 = eps.iter().map(|e| count(e, k)).sum();
            assert_eq!(per, count(s, k), "{n}: {k}");
        }
        for e in eps {
            let per: u64 = DECISIONS.iter().map(|k| count(e, k)).sum();
            assert_eq!(per, count(e, "steps"));
        }
        // the starts do not depend on the nominal (random draws from its own stream)
        let st: Vec<Value> = eps.iter().map(|e| e["initial_state"].clone()).collect();
        starts.push(st);
    }
    assert!(starts.windows(2).all(|w| w[0] == w[1]), "{starts:?}");
    // π is the default nominal
    let default = json(&pendulum(&["--json"]));
    let policy = json(&pendulum(&["--nominal", "policy", "--json"]));
    assert_eq!(default, policy);
    // random is seeded: the same run twice
    let a = json(&pendulum(&["--nominal", "random", "--json"]));
    assert_eq!(a, json(&pendulum(&["--nominal", "random", "--json"])));
}

/// The applied actions of the steps whose nominal was kept (`nominal_ok`):
/// `(state, action)` from trajectories.csv.
fn kept_rows(nominal: &str) -> Vec<([f64; 2], f64)> {
    let dir = tmpdir(&format!("kept-{nominal}"));
    let out = pendulum(&["--nominal", nominal, "--out", dir.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(text.contains(&format!("nominal={nominal}")), "{text}");
    assert!(
        text.contains("  backup  ") && text.contains("of which a candidate"),
        "{text}"
    );
    let csv = std::fs::read_to_string(dir.join("trajectories.csv")).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    // episode,step,theta_rad,theta_dot_rad_s,action,in_c,in_u,b,overridden,reason
    csv.lines()
        .skip(1)
        .filter(|l| l.ends_with(",nominal_ok"))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let x = |i: usize| f[i].parse::<f64>().unwrap();
            ([x(2), x(3)], x(4))
        })
        .collect()
}

#[test]
fn the_filter_is_fed_the_chosen_nominal() {
    let zero = kept_rows("zero");
    assert!(!zero.is_empty());
    assert!(zero.iter().all(|(_, a)| *a == 0.0), "{zero:?}");
    // adversarial: full torque away from upright
    let adv = kept_rows("adversarial");
    for (s, a) in &adv {
        let sign = if s[0] != 0.0 { s[0] } else { s[1] };
        assert_eq!(*a, if sign < 0.0 { -6.0 } else { 6.0 }, "{s:?}");
    }
    let env = Env::new(EnvId::Pendulum);
    let reference = kept_rows("reference");
    assert!(!reference.is_empty());
    for (s, a) in &reference {
        let want = (env.reference_one(s) as f32).clamp(-6.0, 6.0);
        assert!((a - f64::from(want)).abs() < 1e-6, "{s:?}: {a} vs {want}");
    }
    let random = kept_rows("random");
    assert!(random.iter().all(|(_, a)| (-6.0..=6.0).contains(a)));
    let mut distinct: Vec<u64> = random.iter().map(|(_, a)| a.to_bits()).collect();
    distinct.sort_unstable();
    distinct.dedup();
    assert!(distinct.len() > 1, "{random:?}");
}

#[test]
fn nominal_needs_the_filtered_controller() {
    for c in ["learned", "reference"] {
        let out = pendulum(&["--controller", c, "--nominal", "zero"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.starts_with("error: "), "{err}");
        assert!(
            err.contains("--controller filtered") && err.contains(c),
            "{err}"
        );
        assert!(out.stdout.is_empty());
    }
    let out = pendulum(&["--nominal", "sideways"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn the_backup_is_chosen_recorded_and_checked() {
    // the analytic bundle (B = p^2 - 1 on theta-dot, the model ignores gravity) with
    // epsilon 0.9, from D: steps with no passing candidate occur inside {B <= 0} too;
    // the least-violating backup takes a candidate in some of them, `--backup policy`
    // never does, the default (lookahead) applies a manoeuvre of the grid in some
    // (inside the set; outside it pi, unless it finishes a manoeuvre)
    let dir = common::with_epsilon("analytic", 0.9, &tmpdir("analytic-eps9"));
    let bundle = dir.to_string_lossy().into_owned();
    let run = |extra: &[&str]| {
        let args: Vec<&str> = extra.iter().copied().chain(["--json"]).collect();
        json(&pendulum_on(&bundle, ["4", "30", "2"], &args))
    };
    let (ahead, least, policy) = (
        run(&[]),
        run(&["--backup", "least-violating"]),
        run(&["--backup", "policy"]),
    );
    assert_eq!(ahead, run(&["--backup", "lookahead"]));
    assert_eq!(
        (&ahead["backup"], &least["backup"], &policy["backup"]),
        (
            &Value::from("lookahead"),
            &Value::from("least_violating"),
            &Value::from("policy")
        )
    );
    let (a, l, p) = (&ahead["summary"], &least["summary"], &policy["summary"]);
    assert!(
        count(a, "backup_candidate") > 0 && count(a, "backup_candidate") <= count(a, "backup"),
        "{a}"
    );
    assert!(
        count(l, "backup_candidate") > 0 && count(l, "backup_candidate") < count(l, "backup"),
        "{l}"
    );
    assert!(
        count(p, "backup") > 0 && count(p, "backup_candidate") == 0,
        "{p}"
    );
    for s in [a, l, p] {
        let total: u64 = DECISIONS.iter().map(|k| count(s, k)).sum();
        assert_eq!(total, count(s, "decisions"));
    }
    // the filter's option only
    let out = pendulum(&["--controller", "learned", "--backup", "policy"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--controller filtered"), "{err}");
    assert_eq!(pendulum(&["--backup", "pi"]).status.code(), Some(2));
    assert!(json(&pendulum(&["--controller", "learned", "--json"]))["backup"].is_null());
    // the lookahead's settings reach the monitor and the report
    assert_eq!(
        ahead["lookahead"],
        serde_json::json!({"horizon": 6, "hysteresis": 0.05, "points": 5})
    );
    assert_eq!(
        ahead,
        run(&["--lookahead-horizon", "6", "--lookahead-hysteresis", "0.05"])
    );
    let short = run(&["--lookahead-horizon", "1"]);
    assert_eq!(
        short["lookahead"],
        serde_json::json!({"horizon": 1, "hysteresis": 0.05, "points": 5})
    );
    assert_ne!(
        short["summary"],
        a.clone(),
        "horizon 1 decides as horizon 6"
    );
    assert!(least.get("lookahead").is_none() && policy.get("lookahead").is_none());
    assert_eq!(run(&["--lookahead-points", "3"])["lookahead"]["points"], 3);
    // the text summary's first line names the backup and its settings
    let text = |extra: &[&str]| {
        let out = pendulum_on(&bundle, ["1", "3", "2"], extra);
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .next()
            .unwrap_or("")
            .to_string()
    };
    let head = text(&["--lookahead-points", "3"]);
    assert!(
        head.contains("backup=lookahead (horizon 6, hysteresis 0.05, 3 manoeuvres per action dim)"),
        "{head}"
    );
    let head = text(&["--backup", "policy"]);
    assert!(
        head.contains("backup=policy ") && !head.contains("horizon"),
        "{head}"
    );
    for (args, needle) in [
        (
            &["--backup", "policy", "--lookahead-horizon", "3"][..],
            "--backup lookahead",
        ),
        (&["--lookahead-hysteresis=-1"][..], "finite and >= 0"),
        (&["--lookahead-hysteresis", "inf"][..], "finite and >= 0"),
        (&["--lookahead-horizon", "0"][..], "lookahead-horizon"),
        (&["--lookahead-points", "0"][..], "lookahead-points"),
        (
            &["--controller", "learned", "--lookahead-horizon", "3"][..],
            "--controller filtered",
        ),
    ] {
        let out = pendulum(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

fn dubins_reference(extra: &[&str]) -> Output {
    dubins_reference_runs("40", "3", extra)
}

/// `lcbc simulate --env dubins --controller reference --steps 1 --json` with
/// `episodes` episodes from `seed`, then `extra`.
fn dubins_reference_runs(episodes: &str, seed: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "simulate",
        "--env",
        "dubins",
        "--controller",
        "reference",
        "--episodes",
        episodes,
        "--steps",
        "1",
        "--seed",
        seed,
        "--json",
    ];
    args.extend_from_slice(extra);
    lcbc(&args)
}

#[test]
fn crossing_starts_cross_the_obstacle() {
    let p = DubinsParams::default();
    let starts = |r: &Value| -> Vec<[f64; 3]> {
        r["per_episode"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                let s = e["initial_state"].as_array().unwrap();
                [0, 1, 2].map(|i| s[i].as_f64().unwrap())
            })
            .collect()
    };
    let r = json(&dubins_reference(&["--init", "crossing"]));
    assert_eq!(r["init"], "crossing");
    let uniform = starts(&r);
    assert_eq!(uniform.len(), 40);
    for s in &uniform {
        assert!(lcbc_sim::sets::dubins::contains(&p, SetKind::C, s), "{s:?}");
        assert!(crosses_obstacle(&p, s), "{s:?}");
    }
    // uniform headings: some point far from the goal
    let off = |s: &[f64; 3]| {
        let to_goal = libm::atan2(p.goal[1] - s[1], p.goal[0] - s[0]);
        wrap_angle(s[2] - to_goal).abs()
    };
    assert!(uniform.iter().any(|s| off(s) > 1.0));
    let r = json(&dubins_reference(&[
        "--init",
        "crossing",
        "--heading-to-goal",
        "0.25",
    ]));
    assert_eq!(r["heading_to_goal"], 0.25);
    for s in &starts(&r) {
        assert!(crosses_obstacle(&p, s) && off(s) <= 0.25 + 1e-9, "{s:?}");
    }
    // generic starts in C mostly do not cross
    let c = starts(&json(&dubins_reference(&["--init", "C"])));
    assert!(c.iter().any(|s| !crosses_obstacle(&p, s)));
    // --viable: every start viable, and some of the plain draws were not (headings at
    // the obstacle from next to U); without it the report does not name the field
    let env = Env::Dubins(p);
    let many = |extra: &[&str]| {
        json(&dubins_reference_runs(
            "400",
            "5",
            &[&["--init", "crossing"], extra].concat(),
        ))
    };
    let plain = many(&[]);
    assert!(plain.get("viable_starts").is_none());
    assert!(starts(&plain)
        .iter()
        .any(|s| !lcbc_sim::sets::viability::viable(&env, s)));
    let r = many(&["--viable"]);
    assert_eq!(r["viable_starts"], true);
    for s in &starts(&r) {
        assert!(
            crosses_obstacle(&p, s) && lcbc_sim::sets::viability::viable(&env, s),
            "{s:?}"
        );
    }
}

#[test]
fn crossing_flags_are_checked() {
    for extra in [
        vec!["--init", "crossing", "--heading-to-goal", "-0.1"],
        vec!["--init", "crossing", "--heading-to-goal", "4"],
        vec!["--init", "C", "--heading-to-goal", "0.2"],
        vec!["--init", "C", "--viable"],
        vec!["--init", "sideways"],
    ] {
        let out = dubins_reference(&extra);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains("error"), "{err}");
        assert!(out.stdout.is_empty());
    }
    let out = lcbc(&[
        "simulate",
        "--env",
        "pendulum",
        "--controller",
        "reference",
        "--init",
        "crossing",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("Dubins"), "{err}");
}

#[test]
fn the_true_system_is_not_the_bundles_env_params() {
    // a copy of the shipped bundle whose manifest records another dt (no hash
    // covers env.params): simulate steps lcbc-sim's system and refuses the
    // mismatch unless told otherwise, as verify does
    let dir = tmpdir("params");
    std::fs::create_dir_all(&dir).unwrap();
    let src = PathBuf::from(shipped("pendulum"));
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
    }
    let man = dir.join("manifest.json");
    let mut m: Value = serde_json::from_str(&std::fs::read_to_string(&man).unwrap()).unwrap();
    m["env"]["params"]["dt"] = serde_json::json!(0.02);
    std::fs::write(&man, serde_json::to_string(&m).unwrap()).unwrap();
    let d = dir.to_string_lossy().into_owned();
    let base = [
        "simulate",
        "--env",
        "pendulum",
        "--bundle",
        &d,
        "--episodes",
        "1",
        "--steps",
        "5",
        "--json",
    ];
    let out = lcbc(&base);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("dt") && err.contains("--allow-params-mismatch"),
        "{err}"
    );
    let mut args = base.to_vec();
    args.push("--allow-params-mismatch");
    let r = json(&lcbc(&args));
    assert_eq!(
        r["params"]["dt"], 0.05,
        "the true system: lcbc-sim's defaults"
    );
    assert_eq!(r["params_check"]["matches"], false);
    assert_eq!(r["params_check"]["mismatches"][0]["key"], "dt");
    // stating the true system as the bundle's makes them match
    let mut args = base.to_vec();
    args.extend(["--params", r#"{"dt": 0.02}"#]);
    let r = json(&lcbc(&args));
    assert_eq!(r["params"]["dt"], 0.02);
    assert_eq!(r["params_check"]["matches"], true);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_diverging_true_system_names_the_episode_the_step_and_the_parameters() {
    let out = lcbc(&[
        "simulate",
        "--env",
        "pendulum",
        "--controller",
        "reference",
        "--params",
        r#"{"dt": 1e308}"#,
        "--episodes",
        "2",
        "--steps",
        "5",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("episode ")
            && err.contains(", step 0:")
            && err.contains("diverged")
            && err.contains("--params"),
        "{err}"
    );
}
