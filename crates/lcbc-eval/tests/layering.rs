//! The layering rule of ARCHITECTURE.md, checked on the resolved dependency
//! graph (`cargo tree`, normal edges, default features unless said):
//! the engine has no command-line, progress-bar or image code, the file
//! writers no command-line code, and the Python binding (without its
//! `console` feature, the `lcbc` console script's entry) no command line.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

/// The names of every package `pkg` depends on (itself included).
fn tree(pkg: &str, extra: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new(cargo)
        .current_dir(&root)
        .args([
            "tree",
            "--offline",
            "-e",
            "normal",
            "--prefix",
            "none",
            "-p",
            pkg,
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cargo tree -p {pkg}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

fn assert_none(pkg: &str, deps: &BTreeSet<String>, banned: &[&str]) {
    for b in banned {
        assert!(!deps.contains(*b), "{pkg} depends on {b}: {deps:?}");
    }
}

#[test]
fn each_layer_depends_only_on_the_layers_below() {
    let sim = tree("lcbc-sim", &[]);
    assert_none(
        "lcbc-sim",
        &sim,
        &["lcbc-core", "lcbc-eval", "ort", "clap", "image"],
    );
    let core = tree("lcbc-core", &[]);
    assert_none(
        "lcbc-core",
        &core,
        &["lcbc-sim", "lcbc-eval", "clap", "indicatif", "image"],
    );
    let eval = tree("lcbc-eval", &[]);
    assert!(eval.contains("lcbc-core") && eval.contains("lcbc-sim"));
    assert_none(
        "lcbc-eval",
        &eval,
        &["lcbc-report", "lcbc-cli", "clap", "indicatif", "image"],
    );
    let report = tree("lcbc-report", &[]);
    assert_none("lcbc-report", &report, &["lcbc-cli", "clap", "indicatif"]);
}

#[test]
fn the_python_binding_holds_no_command_line_but_its_console_entry() {
    let py = tree("lcbc-py", &["--no-default-features"]);
    assert!(py.contains("lcbc-eval") && py.contains("lcbc-report"));
    assert_none(
        "lcbc-py (no console)",
        &py,
        &["lcbc-cli", "clap", "indicatif"],
    );
    // the console script is the only way in: with it, the CLI comes along
    assert!(tree("lcbc-py", &[]).contains("lcbc-cli"));
}
