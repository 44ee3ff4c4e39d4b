//! # lcbc-cli
//!
//! The `lcbc` command line. [`run`] parses arguments with clap, runs one
//! command and returns the process exit code; the `lcbc` binary and the
//! Python wheel's `lcbc` console script both call it, so they behave the same.
//!
//! This crate is the thin layer: the flags (clap), the progress bar
//! (indicatif) and the text summaries. The work is lcbc-eval's (the engine:
//! closed loops, the certificate check, bundle resolution) and the files are
//! lcbc-report's. Modules: [`simulate`], [`verify`] and [`bundles`] (`lcbc
//! bundles` lists the shipped bundles).
//!
//! Exit codes: 0 success, 1 a safety property failed (used by `verify`),
//! 2 usage error or failure. Errors are printed as one `error: …` line on
//! stderr, never as a panic; `--json` prints exactly one JSON object on stdout.

pub mod bundles;
mod output;
mod progress;
pub mod simulate;
pub mod verify;

use clap::{Parser, Subcommand};

pub use lcbc_eval::bundles::Search;
pub use lcbc_eval::{EXIT_ERROR, EXIT_OK, EXIT_VIOLATED};
use std::ffi::OsString;
use std::io::Write as _;

/// lcbc: learned control barrier certificates in the latent space of a world
/// model — simulate, verify and enforce them.
#[derive(Debug, Parser)]
#[command(name = "lcbc", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run closed-loop episodes of an environment under a controller and
    /// summarise safety (entering U) and liveness (reaching C or the goal).
    Simulate(simulate::SimulateArgs),
    /// Check the barrier certificate over a grid of states: B, the policy's
    /// action, and the ΔB condition under the world model and the true
    /// dynamics; exit 0 when it holds, 1 when violated, 2 on error. With
    /// `--shard K/N` one slice of it; `lcbc verify merge DIR...` merges the
    /// shards into the single run's report.
    Verify(verify::VerifyArgs),
    /// List the shipped bundles (name and folder): each name can be passed
    /// as `--bundle NAME`, `bundle="NAME"` or `lcbc.Monitor("NAME")`.
    Bundles(bundles::BundlesArgs),
}

/// `lcbc verify merge DIR...`: parsed apart from `verify`'s own flags.
#[derive(Debug, Parser)]
#[command(
    name = "lcbc verify merge",
    version,
    about = "Merge the partial reports of every shard of one verify run (`lcbc verify --shard K/N --out DIR`) into the report a single run gives; exit 0 when the certificate holds, 1 when violated, 2 on error (a missing, repeated or foreign shard)"
)]
struct MergeCli {
    #[command(flatten)]
    args: verify::MergeArgs,
}

/// Parses `args` (the first is the program name), runs the command and
/// returns its exit code. Never panics on user input.
pub fn run<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    run_with(args, &Search::new())
}

/// [`run`], looking up shipped bundles by name with `search` (the Python
/// wheel's console script adds the wheel's `lcbc/models`).
pub fn run_with<I, T>(args: I, search: &Search) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    // a closed stdout or stderr: nothing can be reported there, and a file
    // this run opens could take its descriptor and receive the output
    if let Some(which) = closed_std_stream() {
        let _ = writeln!(std::io::stderr(), "error: {which} is closed");
        return EXIT_ERROR;
    }
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    if args.get(1).is_some_and(|a| a == "verify") && args.get(2).is_some_and(|a| a == "merge") {
        let rest =
            std::iter::once(OsString::from("lcbc verify merge")).chain(args[3..].iter().cloned());
        let result = match MergeCli::try_parse_from(rest) {
            Ok(m) => verify::run_merge(&m.args, search),
            Err(e) => {
                let code = if e.use_stderr() { EXIT_ERROR } else { EXIT_OK };
                let _ = e.print();
                return code;
            }
        };
        return finish(result);
    }
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_ERROR } else { EXIT_OK };
            // clap formats help, version and usage errors itself.
            let _ = e.print();
            return code;
        }
    };
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(&args, search),
        Command::Verify(args) => verify::run(&args, search),
        Command::Bundles(args) => bundles::run(&args, search),
    };
    finish(result)
}

/// The exit code of a command's result (its error printed on stderr).
fn finish(result: anyhow::Result<u8>) -> u8 {
    // The wheel calls this from Python, where Rust's exit-time flush never runs.
    let _ = std::io::Write::flush(&mut std::io::stdout());
    match result {
        Ok(code) => code,
        Err(e) => {
            // not eprintln!, which panics when stderr is a broken pipe
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            EXIT_ERROR
        }
    }
}

/// `Some("stdout")` / `Some("stderr")` when that descriptor is not open.
fn closed_std_stream() -> Option<&'static str> {
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        if std::io::stdout().as_fd().try_clone_to_owned().is_err() {
            return Some("stdout");
        }
        if std::io::stderr().as_fd().try_clone_to_owned().is_err() {
            return Some("stderr");
        }
    }
    None
}

/// A JSON number for a text summary, to 6 significant digits (the JSON
/// reports keep full precision); anything else as JSON.
pub(crate) fn short(v: &serde_json::Value) -> String {
    match v.as_f64() {
        Some(x) if v.is_f64() => {
            let t = format!("{x:.5e}");
            // back to plain notation where that is short
            let y: f64 = t.parse().unwrap_or(x);
            if y == 0.0 || (1e-4..1e6).contains(&y.abs()) {
                format!("{y}")
            } else {
                t
            }
        }
        _ => v.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::short;
    use serde_json::json;

    #[test]
    fn short_numbers_keep_six_significant_digits() {
        assert_eq!(short(&json!(-0.17490975558757782)), "-0.17491");
        assert_eq!(short(&json!(0.32315438985824585)), "0.323154");
        assert_eq!(short(&json!(1.5e-7)), "1.50000e-7");
        assert_eq!(short(&json!(0.0)), "0");
        assert_eq!(short(&json!(12)), "12");
        assert_eq!(short(&json!(null)), "null");
    }
}
