//! `lcbc verify`: the flags, and the text summary of lcbc-eval's verify
//! (what it checks and how: [`lcbc_eval::verify`]).

use crate::output::print_line;
use crate::progress::Bar;
use crate::short;
use anyhow::Result;
use clap::Args;
use lcbc_eval::bundles::Search;
use lcbc_eval::grid::{fmt_grid, GridSpec};
use lcbc_eval::report::{to_json, Candidates, Coverage, Heatmap, PointVerdict};
use lcbc_eval::shard::Shard;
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
    /// Model bundle: a folder, or the name of a shipped bundle (`lcbc bundles`; a path that exists wins). Default: the shipped bundle `models/<env>`.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Grid: θ×θ̇ for the pendulum (default 101x101), x×y×headings for Dubins (default 41x41x8).
    #[arg(long)]
    pub grid: Option<GridSpec>,
    /// Seed of the --samples draw, recorded in the report (the grid sweep has no randomness).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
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
    #[arg(long, allow_negative_numbers = true, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub batch: u32,
    /// Worker threads, each with its own ONNX sessions (default: all cores; does not change results).
    #[arg(long, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub threads: Option<u32>,
    /// Actions checked per cell: policy (π's) or grid (also every candidate of the monitor's action grid).
    #[arg(long, value_enum, default_value_t = ActionsMode::Policy)]
    pub actions: ActionsMode,
    /// Candidates per action dim with --actions grid (default 21, the monitor's default grid; refused with --actions policy, which checks no candidate).
    #[arg(long, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=MAX_GRID_POINTS as i64))]
    pub grid_points: Option<u32>,
    /// Random states drawn uniformly from D with --seed, evaluated like cells besides the grid (0 = none; at most 2^20).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub samples: u64,
    /// The true system's parameters as a JSON object overriding the env's defaults, e.g. '{"dt": 0.05}' (keys as in the report's "params"); default: lcbc-sim's defaults.
    #[arg(long, value_name = "JSON")]
    pub params: Option<String>,
    /// Verify even when the true system's parameters differ from the bundle's training parameters (env.params); the difference is reported.
    #[arg(long)]
    pub allow_params_mismatch: bool,
    /// Where the models run: cpu (ONNX Runtime's CPU provider, the default) or cuda (needs the onnxruntime-gpu library and a GPU; an error otherwise, never a silent fallback). Recorded in the report.
    #[arg(long, default_value = "cpu", value_parser = parse_provider)]
    pub provider: lcbc_eval::Provider,
    /// Evaluate only shard K of N (0-based) of the points and write its partial.json into --out; merge every shard's folder with `lcbc verify merge DIR...` into the report a single run gives.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
}

/// Parses `--provider` for clap.
pub fn parse_provider(s: &str) -> Result<lcbc_eval::Provider, String> {
    s.parse()
}

/// Arguments of `lcbc verify merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The folders (or partial.json files) of every shard of one run.
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Directory for the merged run's report.json, cells.csv and heatmaps.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,
}

/// The run options of the command-line flags; a flag that would be ignored
/// (`--grid-points` without `--actions grid`) is a usage error.
pub fn options(args: &VerifyArgs) -> Result<Options> {
    if let (Some(g), ActionsMode::Policy) = (args.grid_points, args.actions) {
        anyhow::bail!(
            "--grid-points {g} sets the candidates of --actions grid; --actions policy checks none"
        );
    }
    Ok(Options {
        env: args.env,
        bundle: args.bundle.clone(),
        grid: args.grid.clone().map(|g| g.0),
        seed: args.seed,
        prev_action: args.prev_action,
        batch: args.batch as usize,
        threads: args.threads.map_or_else(default_threads, |t| t as usize),
        out: args.out.clone(),
        search: Search::new(),
        provider: args.provider,
        actions: args.actions,
        grid_points: args
            .grid_points
            .map_or(lcbc_eval::verify::DEFAULT_GRID_POINTS, |g| g as usize),
        // an impossible count is refused by `verify`, before anything is allocated
        samples: usize::try_from(args.samples).unwrap_or(usize::MAX),
        params: args.params.clone(),
        allow_params_mismatch: args.allow_params_mismatch,
    })
}

/// Runs `lcbc verify`.
pub fn run(args: &VerifyArgs, search: &Search) -> Result<u8> {
    let mut opts = options(args)?;
    opts.search = search.clone();
    // `--json` is for programs: stdout has the one object, stderr stays
    // quiet unless there is an error (as in `lcbc simulate`)
    let bar = Bar::new(!args.json);
    if let Some(shard) = args.shard {
        let p = lcbc_report::verify::run_shard(&opts, shard, &bar)?;
        let summary = serde_json::json!({
            "command": "verify",
            "shard": p.shard,
            "points": [p.start, p.end],
            "of_points": p.key.points,
            "partial_json": opts.out.as_ref().map(|d| d.join("partial.json")),
            "sweep_seconds": p.sweep_seconds,
        });
        if args.json {
            print_line(&summary.to_string())?;
        } else {
            print_line(&format!(
                "lcbc verify: shard {}/{}: points {}..{} of {} evaluated in {:.2} s; merge every shard's folder with `lcbc verify merge DIR...`",
                p.shard.k, p.shard.n, p.start, p.end, p.key.points, p.sweep_seconds
            ))?;
        }
        return Ok(EXIT_OK);
    }
    let o = lcbc_report::verify::run(&opts, &bar)?;
    report_outcome(&o, args.json)
}

/// Runs `lcbc verify merge`.
pub fn run_merge(args: &MergeArgs, search: &Search) -> Result<u8> {
    let o = lcbc_report::verify::merge(&args.dirs, args.out.as_deref(), search)?;
    report_outcome(&o, args.json)
}

/// Prints a verify outcome (text or `--json`) and returns its exit code.
fn report_outcome(o: &Outcome, json: bool) -> Result<u8> {
    let code = if o.holds { EXIT_OK } else { EXIT_VIOLATED };
    if json {
        // the report with `files` and `timing`, keys sorted as in report.json
        let mut v = to_json(&o.report)?;
        if let Some(files) = &o.files {
            v["files"] = to_json(files)?;
        }
        v["timing"] = to_json(&o.timing)?;
        print_line(&serde_json::to_string(&v)?)?;
    } else {
        print_line(text_summary(o).trim_end())?;
    }
    Ok(code)
}

/// The failed criteria of a verdict, each with its count.
fn failed_criteria<C>(v: &PointVerdict<C>) -> Vec<String> {
    let mut why = Vec::new();
    for (k, what) in [
        (
            v.true_violations_or_errors_inside,
            "true-dynamics violations or errors inside B<=0",
        ),
        (v.u_cells_certified, "cells of U certified (B <= 0)"),
        (
            v.error_cells,
            "cells with an error (a failed history or a non-finite B(now), action, B_model(next), B_true(next) or candidate value; never a pass)",
        ),
        (
            v.sound_violations_or_errors_inside.unwrap_or(0),
            "unsound candidates inside B<=0 (robust model check passes, true condition fails or is not finite)",
        ),
    ] {
        if k > 0 {
            why.push(format!("{k} {what}"));
        }
    }
    if v.certified_set_empty {
        why.push("the certified set is empty (no point has B <= 0)".into());
    }
    why
}

/// A rate as a percentage, `n/a` without one.
fn pct(x: Option<f64>) -> String {
    x.map_or("n/a".to_string(), |x| format!("{:.3} %", 100.0 * x))
}

/// A statistic as [`short`] writes it (`null` without one).
fn sh(x: Option<f64>) -> String {
    short(&x.into())
}

/// Text lines of the candidate and coverage blocks (of the grid or of the samples).
fn extra_lines(s: &mut String, c: Option<&Candidates>, cv: &Coverage, what: &str) {
    if let Some(c) = c {
        let so = &c.soundness;
        let _ = writeln!(
            s,
            "  candidates inside B<=0 ({} per {what}): robust check passes {} of {} pairs; \
             of these, true condition fails {} and errors {} (rate {}, 95 % upper {})",
            c.candidates_per_cell,
            so.pairs,
            c.pairs_inside,
            so.violation,
            so.error,
            pct(so.violation_rate),
            pct(Some(so.violation_rate_upper_95)),
        );
        let fe = &c.feasibility;
        let _ = writeln!(
            s,
            "  infeasible (no candidate passes the robust check, the monitor applies its backup): {} of {} \
             (rate {}, 95 % upper {})",
            fe.infeasible,
            fe.cells,
            pct(fe.infeasible_rate),
            pct(Some(fe.infeasible_rate_upper_95)),
        );
        let _ = writeln!(
            s,
            "  backup there, true condition fails: least-violating {} of {} (a candidate in {}), \
             policy {} of {}",
            fe.backup_least_violating_true_violations,
            fe.infeasible,
            fe.backup_least_violating_takes_a_candidate,
            fe.backup_policy_true_violations,
            fe.infeasible,
        );
        let _ = writeln!(
            s,
            "  no candidate meets the true condition (no choice from the grid can hold B there: the set, \
             not the controller, is at fault): {} of {}",
            fe.cells - fe.cells_with_a_true_passing_candidate,
            fe.cells,
        );
        let (sg, ab) = (&c.world_model_error.signed, &c.world_model_error.abs);
        let _ = writeln!(
            s,
            "  candidates' B_model - B_true: mean {} p95 {} p99 {} max {} (min {}); |.|: mean {} p95 {} p99 {} max {}",
            sh(sg.mean),
            sh(sg.p95),
            sh(sg.p99),
            sh(sg.max),
            sh(sg.min),
            sh(ab.mean),
            sh(ab.p95),
            sh(ab.p99),
            sh(ab.max),
        );
    }
    let _ = writeln!(
        s,
        "  coverage: C certified {} of {} ({}), viable C certified {} of {} ({}); {} C {what}s not viable",
        cv.c_certified,
        cv.c_cells,
        pct(cv.share),
        cv.viable_c_certified,
        cv.viable_c_cells,
        pct(cv.viable_share),
        cv.non_viable_c_cells,
    );
}

fn text_summary(o: &Outcome) -> String {
    let r = &o.report;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "lcbc verify: env={} bundle={} grid={} cells={} alpha={} actions={} epsilon={}",
        r.env,
        r.bundle.path.display(),
        fmt_grid(&o.cells.shape),
        r.grid.cells,
        Value::from(r.alpha),
        r.actions.mode,
        Value::from(r.actions.epsilon),
    );
    let _ = writeln!(
        s,
        "  certified cells (B <= 0): {} of {}",
        r.points.b_now.certified_cells, r.grid.cells
    );
    for (label, d) in [
        ("world model", &r.points.model),
        ("true dynamics", &r.points.truth),
    ] {
        for (scope, c) in [("all cells", &d.all), ("inside B<=0", &d.inside)] {
            let _ = writeln!(
                s,
                "  {label:<13} {scope:<12} pass {:>7}  violation {:>7}  error {:>5}  rate {} (95 % upper {})",
                c.pass,
                c.violation,
                c.error,
                pct(c.violation_rate),
                pct(Some(c.violation_rate_upper_95)),
            );
        }
        let l = &d.leaving;
        let _ = writeln!(
            s,
            "  {label:<13} leaving B<=0: {} of {} (95 % upper {})",
            l.cells,
            l.of,
            pct(Some(l.rate_upper_95))
        );
    }
    let c = &r.points.classification;
    let _ = writeln!(
        s,
        "  classification: C with B<=0 {} of {}, U with B>0 {} of {}",
        c.c.b_le_0, c.c.cells, c.u.b_gt_0, c.u.cells
    );
    let e = &r.points.world_model_error.all;
    let _ = writeln!(
        s,
        "  world-model error |B_model - B_true|: mean {} p95 {} max {}",
        sh(e.mean),
        sh(e.p95),
        sh(e.max)
    );
    extra_lines(&mut s, r.candidates.as_ref(), &r.coverage, "cell");
    if let Some(sm) = &r.samples {
        let t = &sm.points.truth.inside;
        let _ = writeln!(
            s,
            "  samples: {} from D (seed {}): certified {}; true dynamics inside B<=0: violation {} error {} \
             of {} (rate {}, 95 % upper {}); U samples certified {}",
            sm.n,
            sm.seed,
            sm.points.b_now.certified_cells,
            t.violation,
            t.error,
            t.cells,
            pct(t.violation_rate),
            pct(Some(t.violation_rate_upper_95)),
            sm.verdict.u_cells_certified,
        );
        extra_lines(&mut s, sm.candidates.as_ref(), &sm.coverage, "sample");
    }
    let t = &o.timing;
    let _ = writeln!(
        s,
        "  time {:.2} s ({:.0} cells/s, {} thread{})",
        t.seconds,
        t.cells_per_second,
        t.threads,
        if t.threads == 1 { "" } else { "s" }
    );
    if let Some(f) = &o.files {
        fn heat(h: &Heatmap) -> (&PathBuf, Option<f64>) {
            (&h.path, Some(h.colour_scale_abs_max))
        }
        let files = [
            ("b_png", heat(&f.b_png)),
            ("cells_csv", (&f.cells_csv, None)),
            ("margin_model_png", heat(&f.margin_model_png)),
            ("margin_true_png", heat(&f.margin_true_png)),
            ("report_json", (&f.report_json, None)),
        ];
        let samples = f.samples_csv.as_ref().map(|p| ("samples_csv", (p, None)));
        for (k, (p, scale)) in files.into_iter().chain(samples) {
            let scale = scale
                .map(|x| format!(" (colours saturate at ±{})", sh(Some(x))))
                .unwrap_or_default();
            let _ = writeln!(s, "  wrote {k}: {}{scale}", p.display());
        }
    }
    let v = &r.verdict.fields;
    let cells = r.grid.cells;
    let samples = r
        .samples
        .as_ref()
        .map_or(String::new(), |sm| format!(" and {} samples", sm.n));
    let cov = format!(
        "coverage: C {}, viable C {}",
        pct(v.coverage.c),
        pct(v.coverage.viable_c)
    );
    if o.holds {
        let _ = writeln!(
            s,
            "certificate HOLDS at the {cells} grid points{samples} \
             (only these states were checked; a finer --grid checks more); {cov}"
        );
    } else {
        let mut why = failed_criteria(v);
        if let Some(sm) = &r.samples {
            why.extend(
                failed_criteria(&sm.verdict)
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
        let o = parse(&["--grid", "5x7", "--samples", "3", "--actions", "grid"]).unwrap();
        assert_eq!(o.grid, Some(vec![5, 7]));
        assert_eq!(
            (o.samples, o.actions, o.grid_points),
            (3, ActionsMode::Grid, 21)
        );
        let o = parse(&[]).unwrap();
        assert_eq!((o.grid, o.grid_points), (None, 21));
        let o = parse(&["--actions", "grid", "--grid-points", "5"]).unwrap();
        assert_eq!(o.grid_points, 5);
        // ignored, it would be a silent no-op: refused
        let e = parse(&["--grid-points", "5"]).unwrap_err().to_string();
        assert!(e.contains("--actions grid"), "{e}");
    }
}
