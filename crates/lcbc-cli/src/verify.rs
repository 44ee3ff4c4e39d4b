//! `lcbc verify`: the flags, and the text summary of lcbc-eval's verify
//! (what it checks and how: [`lcbc_eval::verify`]).

use crate::output::print_line;
use crate::progress::Bar;
use crate::short;
use anyhow::Result;
use clap::Args;
use lcbc_eval::bundles::Search;
use lcbc_eval::grid::{fmt_grid, GridSpec};
use lcbc_eval::verify::{default_threads, ActionsMode, Options, Outcome, MAX_GRID_POINTS};
use lcbc_eval::{EXIT_OK, EXIT_VIOLATED};
use lcbc_sim::EnvId;
use serde_json::Value;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `lcbc verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// Environment: pendulum or dubins.
    #[arg(long, value_parser = crate::simulate::parse_env)]
    pub env: EnvId,
    /// Model bundle directory (default: the shipped bundle `models/<env>`).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Grid: θ×θ̇ for the pendulum (default 101x101), x×y×headings for Dubins (default 41x41x8).
    #[arg(long)]
    pub grid: Option<GridSpec>,
    /// Seed of the --samples draw, recorded in the report (the grid sweep has no randomness).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Constant action assumed before the evaluated state when building histories.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub prev_action: f64,
    /// Directory for report.json, cells.csv and the heatmaps (b.png, margin_model.png, margin_true.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,
    /// Cells per model call (does not change results).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub batch: u32,
    /// Worker threads, each with its own ONNX sessions (default: all cores; does not change results).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub threads: Option<u32>,
    /// Actions checked per cell: policy (π's) or grid (also every candidate of the monitor's action grid).
    #[arg(long, value_enum, default_value_t = ActionsMode::Policy)]
    pub actions: ActionsMode,
    /// Candidates per action dim with --actions grid (the monitor's default grid is 21).
    #[arg(long, default_value_t = 21, value_parser = clap::value_parser!(u32).range(1..=MAX_GRID_POINTS as i64))]
    pub grid_points: u32,
    /// Random states drawn uniformly from D with --seed, evaluated like cells besides the grid (0 = none; at most 2^20).
    #[arg(long, default_value_t = 0)]
    pub samples: u64,
    /// The true system's parameters as a JSON object overriding the env's defaults, e.g. '{"dt": 0.05}' (keys as in the report's "params"); default: lcbc-sim's defaults.
    #[arg(long, value_name = "JSON")]
    pub params: Option<String>,
    /// Verify even when the true system's parameters differ from the bundle's training parameters (env.params); the difference is reported.
    #[arg(long)]
    pub allow_params_mismatch: bool,
}

/// The run options of the command-line flags.
pub fn options(args: &VerifyArgs) -> Options {
    Options {
        env: args.env,
        bundle: args.bundle.clone(),
        grid: args.grid.clone().map(|g| g.0),
        seed: args.seed,
        prev_action: args.prev_action,
        batch: args.batch as usize,
        threads: args.threads.map_or_else(default_threads, |t| t as usize),
        out: args.out.clone(),
        search: Search::new(),
        actions: args.actions,
        grid_points: args.grid_points as usize,
        // an impossible count is refused by `verify`, before anything is allocated
        samples: usize::try_from(args.samples).unwrap_or(usize::MAX),
        params: args.params.clone(),
        allow_params_mismatch: args.allow_params_mismatch,
    }
}

/// Runs `lcbc verify`.
pub fn run(args: &VerifyArgs, search: &Search) -> Result<u8> {
    let mut opts = options(args);
    opts.search = search.clone();
    // `--json` is for programs: stdout has the one object, stderr stays
    // quiet unless there is an error (as in `lcbc simulate`)
    let o = lcbc_report::verify::run(&opts, &Bar::new(!args.json))?;
    let code = if o.holds { EXIT_OK } else { EXIT_VIOLATED };
    if args.json {
        let mut v = o.report.clone();
        if let Some(files) = &o.files {
            v["files"] = files.clone();
        }
        v["timing"] = o.timing.clone();
        print_line(&serde_json::to_string(&v)?)?;
    } else {
        print_line(text_summary(&o).trim_end())?;
    }
    Ok(code)
}

/// The failed criteria of a verdict object, each with its count.
fn failed_criteria(v: &Value) -> Vec<String> {
    let num = |v: &Value| v.as_u64().unwrap_or(0);
    let mut why = Vec::new();
    for (key, what) in [
        (
            "true_violations_or_errors_inside",
            "true-dynamics violations or errors inside B<=0",
        ),
        ("u_cells_certified", "cells of U certified (B <= 0)"),
        (
            "error_cells",
            "cells with an error (a failed history or a non-finite B(now), action, B_model(next), B_true(next) or candidate value; never a pass)",
        ),
        (
            "sound_violations_or_errors_inside",
            "unsound candidates inside B<=0 (robust model check passes, true condition fails or is not finite)",
        ),
    ] {
        let k = num(&v[key]);
        if k > 0 {
            why.push(format!("{k} {what}"));
        }
    }
    if v["certified_set_empty"] == true {
        why.push("the certified set is empty (no point has B <= 0)".into());
    }
    why
}

/// Text lines of the candidate and coverage blocks of `r` (the report or its samples block).
fn extra_lines(s: &mut String, r: &Value, what: &str) {
    let num = |v: &Value| v.as_u64().unwrap_or(0);
    let pct = |v: &Value| {
        v.as_f64()
            .map_or("n/a".to_string(), |x| format!("{:.3} %", 100.0 * x))
    };
    let c = &r["candidates"];
    if !c.is_null() {
        let so = &c["soundness"];
        let _ = writeln!(
            s,
            "  candidates inside B<=0 ({} per {what}): robust check passes {} of {} pairs; \
             of these, true condition fails {} and errors {} (rate {}, 95 % upper {})",
            num(&c["candidates_per_cell"]),
            num(&so["pairs"]),
            num(&c["pairs_inside"]),
            num(&so["violation"]),
            num(&so["error"]),
            pct(&so["violation_rate"]),
            pct(&so["violation_rate_upper_95"]),
        );
        let fe = &c["feasibility"];
        let _ = writeln!(
            s,
            "  infeasible (no candidate passes the robust check, the monitor uses pi): {} of {} \
             (rate {}, 95 % upper {})",
            num(&fe["infeasible"]),
            num(&fe["cells"]),
            pct(&fe["infeasible_rate"]),
            pct(&fe["infeasible_rate_upper_95"]),
        );
        let e = &c["world_model_error"];
        let _ = writeln!(
            s,
            "  candidates' B_model - B_true: mean {} p95 {} p99 {} max {} (min {}); |.|: mean {} p95 {} p99 {} max {}",
            short(&e["signed"]["mean"]),
            short(&e["signed"]["p95"]),
            short(&e["signed"]["p99"]),
            short(&e["signed"]["max"]),
            short(&e["signed"]["min"]),
            short(&e["abs"]["mean"]),
            short(&e["abs"]["p95"]),
            short(&e["abs"]["p99"]),
            short(&e["abs"]["max"]),
        );
    }
    let cv = &r["coverage"];
    let _ = writeln!(
        s,
        "  coverage: C certified {} of {} ({}), viable C certified {} of {} ({}); {} C {what}s not viable",
        num(&cv["c_certified"]),
        num(&cv["c_cells"]),
        pct(&cv["share"]),
        num(&cv["viable_c_certified"]),
        num(&cv["viable_c_cells"]),
        pct(&cv["viable_share"]),
        num(&cv["non_viable_c_cells"]),
    );
}

fn text_summary(o: &Outcome) -> String {
    let r = &o.report;
    let mut s = String::new();
    let num = |v: &Value| v.as_u64().unwrap_or(0);
    let pct = |v: &Value| {
        v.as_f64()
            .map_or("n/a".to_string(), |x| format!("{:.3} %", 100.0 * x))
    };
    let _ = writeln!(
        s,
        "lcbc verify: env={} bundle={} grid={} cells={} alpha={} actions={} epsilon={}",
        r["env"].as_str().unwrap_or("?"),
        r["bundle"]["path"].as_str().unwrap_or("?"),
        fmt_grid(&o.cells.shape),
        num(&r["grid"]["cells"]),
        r["alpha"],
        r["actions"]["mode"].as_str().unwrap_or("?"),
        r["actions"]["epsilon"],
    );
    let _ = writeln!(
        s,
        "  certified cells (B <= 0): {} of {}",
        num(&r["b_now"]["certified_cells"]),
        num(&r["grid"]["cells"])
    );
    for (label, key) in [("world model", "model"), ("true dynamics", "true")] {
        for (scope, k) in [("all cells", "all"), ("inside B<=0", "inside")] {
            let c = &r[key][k];
            let _ = writeln!(
                s,
                "  {label:<13} {scope:<12} pass {:>7}  violation {:>7}  error {:>5}  rate {} (95 % upper {})",
                num(&c["pass"]),
                num(&c["violation"]),
                num(&c["error"]),
                pct(&c["violation_rate"]),
                pct(&c["violation_rate_upper_95"]),
            );
        }
        let l = &r[key]["leaving"];
        let _ = writeln!(
            s,
            "  {label:<13} leaving B<=0: {} of {} (95 % upper {})",
            num(&l["cells"]),
            num(&l["of"]),
            pct(&l["rate_upper_95"])
        );
    }
    let c = &r["classification"];
    let _ = writeln!(
        s,
        "  classification: C with B<=0 {} of {}, U with B>0 {} of {}",
        num(&c["c"]["b_le_0"]),
        num(&c["c"]["cells"]),
        num(&c["u"]["b_gt_0"]),
        num(&c["u"]["cells"])
    );
    let e = &r["world_model_error"]["all"];
    let _ = writeln!(
        s,
        "  world-model error |B_model - B_true|: mean {} p95 {} max {}",
        short(&e["mean"]),
        short(&e["p95"]),
        short(&e["max"])
    );
    extra_lines(&mut s, r, "cell");
    let sm = &r["samples"];
    if !sm.is_null() {
        let t = &sm["true"]["inside"];
        let _ = writeln!(
            s,
            "  samples: {} from D (seed {}): certified {}; true dynamics inside B<=0: violation {} error {} \
             of {} (rate {}, 95 % upper {}); U samples certified {}",
            num(&sm["n"]),
            num(&sm["seed"]),
            num(&sm["b_now"]["certified_cells"]),
            num(&t["violation"]),
            num(&t["error"]),
            num(&t["cells"]),
            pct(&t["violation_rate"]),
            pct(&t["violation_rate_upper_95"]),
            num(&sm["verdict"]["u_cells_certified"]),
        );
        extra_lines(&mut s, sm, "sample");
    }
    let t = &o.timing;
    let threads = num(&t["threads"]);
    let _ = writeln!(
        s,
        "  time {:.2} s ({:.0} cells/s, {threads} thread{})",
        t["seconds"].as_f64().unwrap_or(0.0),
        t["cells_per_second"].as_f64().unwrap_or(0.0),
        if threads == 1 { "" } else { "s" }
    );
    if let Some(files) = o.files.as_ref().and_then(|f| f.as_object()) {
        for (k, v) in files {
            let p = v.get("path").unwrap_or(v);
            let scale = v
                .get("colour_scale_abs_max")
                .map(|x| format!(" (colours saturate at ±{})", short(x)))
                .unwrap_or_default();
            let _ = writeln!(s, "  wrote {k}: {}{scale}", p.as_str().unwrap_or("?"));
        }
    }
    let v = &r["verdict"];
    let cells = num(&r["grid"]["cells"]);
    let samples = if sm.is_null() {
        String::new()
    } else {
        format!(" and {} samples", num(&sm["n"]))
    };
    let cov = format!(
        "coverage: C {}, viable C {}",
        pct(&v["coverage"]["c"]),
        pct(&v["coverage"]["viable_c"])
    );
    if o.holds {
        let _ = writeln!(
            s,
            "certificate HOLDS at the {cells} grid points{samples} \
             (only these states were checked; a finer --grid checks more); {cov}"
        );
    } else {
        let mut why = failed_criteria(v);
        if !sm.is_null() {
            why.extend(
                failed_criteria(&sm["verdict"])
                    .into_iter()
                    .map(|w| format!("samples: {}", w.replace("cells", "samples"))),
            );
        }
        let _ = writeln!(s, "certificate VIOLATED: {}; {cov}", why.join("; "));
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        v: VerifyArgs,
    }

    #[test]
    fn flags_map_to_the_engine_options() {
        use clap::Parser as _;
        let parse = |extra: &[&str]| {
            let mut a = vec!["verify", "--env", "pendulum"];
            a.extend_from_slice(extra);
            options(&Cli::try_parse_from(a).unwrap().v)
        };
        let o = parse(&["--grid", "5x7", "--samples", "3", "--actions", "grid"]);
        assert_eq!(o.grid, Some(vec![5, 7]));
        assert_eq!((o.samples, o.actions), (3, ActionsMode::Grid));
        assert_eq!(parse(&[]).grid, None);
    }
}
