//! `lcbc simulate`: the flags, and the text summary of lcbc-eval's
//! closed-loop episodes (what they run and report: [`lcbc_eval::simulate`]).

use crate::output::print_line;
use crate::progress::Bar;
use crate::short;
use anyhow::Result;
use clap::Args;
use lcbc_eval::bundles::Search;
use lcbc_eval::report::{to_json, SimulateReport};
use lcbc_eval::simulate::{ControllerKind, Crossing, Nominal, Options, Scenario, Start};
use lcbc_eval::EXIT_OK;
use lcbc_sim::{EnvId, SetKind};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `lcbc simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Environment: pendulum or dubins.
    #[arg(long, value_parser = parse_env)]
    pub env: EnvId,
    /// Controller closing the loop.
    #[arg(long, value_enum, default_value_t = ControllerKind::Filtered)]
    pub controller: ControllerKind,
    /// Set the initial states are drawn from: C (safe), U (unsafe), D
    /// (domain) or, Dubins only, crossing (in C, the straight segment to the
    /// goal crossing the obstacle).
    #[arg(long, value_parser = parse_start, default_value = "D")]
    pub init: Start,
    /// With `--init crossing`: headings within ±TOL radians of the direction
    /// to the goal (default: uniform headings).
    #[arg(long, allow_negative_numbers = true, value_name = "TOL")]
    pub heading_to_goal: Option<f64>,
    /// With `--init crossing`: only viable starts (some control keeps the car
    /// out of U forever, by lcbc-sim's conservative test), the paper's safe
    /// starts.
    #[arg(long)]
    pub viable: bool,
    /// The nominal controller fed to the filter (only with `--controller
    /// filtered`; default: policy, the bundle's π).
    #[arg(long, value_enum)]
    pub nominal: Option<Nominal>,
    /// What the filter applies when no candidate passes (only with
    /// `--controller filtered`): lookahead (the default: of a grid of
    /// manoeuvres over the action box, 5 per action dim, the one whose rollout
    /// under the world model, held constant for 6 steps, has the lowest
    /// highest B (`--lookahead-*` set these), inside the certified set and to
    /// finish a manoeuvre begun
    /// there; elsewhere π's action; a bundle with maneuver values ranks its
    /// maneuvers by value instead, see --no-maneuver-values), least-violating (inside the certified set the lowest
    /// predicted B(next) among π's action and the candidates, outside it π's)
    /// or policy (π's action).
    #[arg(long, value_parser = parse_backup)]
    pub backup: Option<lcbc_eval::Backup>,
    /// World-model steps of each lookahead rollout (with the lookahead
    /// backup; default 6, at most 1000).
    #[arg(long, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=lcbc_eval::MAX_LOOKAHEAD_HORIZON as i64))]
    pub lookahead_horizon: Option<u32>,
    /// How much lower (in B) another manoeuvre's score must be to replace the
    /// lookahead's current one (with the lookahead backup; default 0.05).
    #[arg(long, allow_negative_numbers = true)]
    pub lookahead_hysteresis: Option<f32>,
    /// Grid points per action dim of the manoeuvres the lookahead rolls out
    /// (with the lookahead backup; default 5; at most 1024 manoeuvres in all:
    /// each one's rollout is a row of every world-model batch of a lookahead
    /// step).
    #[arg(long, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=lcbc_eval::MAX_LOOKAHEAD_MANEUVERS as i64))]
    pub lookahead_points: Option<u32>,
    /// Leave the bundle's maneuver values unused (only with `--controller
    /// filtered`): the lookahead rolls out its grid through the world model
    /// and an action needs only the robust check. By default a bundle with
    /// maneuver values has the lookahead rank its maneuvers by value, and
    /// accepts an action only where the best value at its prediction is at
    /// least the bundle's margin κ.
    #[arg(long)]
    pub no_maneuver_values: bool,
    /// Number of episodes.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Steps per episode.
    #[arg(long, allow_negative_numbers = true, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub steps: u32,
    /// Seed of the initial states.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub seed: u64,
    /// Directory for trajectories.csv, trajectories.png, episode0.gif and summary.json.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,
    /// Model bundle: a folder, or the name of a shipped bundle (`lcbc
    /// bundles`; a path that exists wins). Default: the shipped bundle
    /// `models/<env>` for learned and filtered; with reference, no bundle unless one is given, and then only its B is recorded along the episodes (it does not act).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Side of the GIF's frames, pixels (16..=1024).
    #[arg(long, allow_negative_numbers = true, default_value_t = 128, value_parser = clap::value_parser!(u32).range(16..=1024))]
    pub gif_size: u32,
    /// The true system's parameters, a JSON object such as '{"dt": 0.05}'
    /// (default: lcbc-sim's); a bundle trained with others is refused.
    #[arg(long, value_name = "JSON")]
    pub params: Option<String>,
    /// Simulate even when the bundle's training parameters differ from the true ones.
    #[arg(long)]
    pub allow_params_mismatch: bool,
    /// Where the models run: cpu (the default) or cuda (needs onnxruntime-gpu and a GPU; an error otherwise). Recorded in the summary.
    #[arg(long, default_value = "cpu", value_parser = crate::verify::parse_provider)]
    pub provider: lcbc_eval::Provider,
}

/// Parses `--backup` for clap.
fn parse_backup(s: &str) -> Result<lcbc_eval::Backup, String> {
    s.parse()
}

/// Parses an env name for clap.
pub fn parse_env(s: &str) -> Result<EnvId, String> {
    s.parse().map_err(|e: lcbc_sim::SimError| e.to_string())
}

fn parse_start(s: &str) -> Result<Start, String> {
    if s.eq_ignore_ascii_case("crossing") {
        return Ok(Start::Crossing);
    }
    s.parse()
        .map(Start::Set)
        .map_err(|e: lcbc_sim::SimError| format!("{e}, or \"crossing\" (Dubins)"))
}

/// Runs `lcbc simulate`.
pub fn run(args: &SimulateArgs, search: &Search) -> Result<u8> {
    let (init, crossing) = match args.init {
        Start::Set(kind) => (kind, None),
        Start::Crossing => (
            SetKind::C,
            Some(Crossing {
                heading_to_goal: args.heading_to_goal,
                viable: args.viable,
            }),
        ),
    };
    if args.heading_to_goal.is_some() && crossing.is_none() {
        anyhow::bail!("--heading-to-goal needs --init crossing");
    }
    if args.viable && crossing.is_none() {
        anyhow::bail!("--viable needs --init crossing");
    }
    let sc = Scenario {
        nominal: args.nominal,
        backup: args.backup,
        lookahead: lcbc_eval::simulate::lookahead_settings(
            args.lookahead_horizon.map(|h| h as usize),
            args.lookahead_hysteresis,
            args.lookahead_points.map(|k| k as usize),
        ),
        crossing,
        params: args.params.clone(),
        allow_params_mismatch: args.allow_params_mismatch,
        no_maneuver_values: args.no_maneuver_values,
    };
    let opts = Options {
        env: args.env,
        controller: args.controller,
        init,
        episodes: args.episodes as usize,
        steps: args.steps as usize,
        seed: args.seed,
        bundle: args.bundle.clone(),
        out: args.out.clone(),
        gif_size: args.gif_size as usize,
        search: search.clone(),
        provider: args.provider,
    };
    let o = lcbc_report::simulate::run(&opts, &sc, &Bar::new(!args.json))?;
    if args.json {
        print_line(&serde_json::to_string(&to_json(&o.report)?)?)?;
    } else {
        print_line(text_summary(&o.report).trim_end())?;
    }
    Ok(EXIT_OK)
}

fn text_summary(r: &SimulateReport) -> String {
    let s = &r.summary;
    let n = s.episodes;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "lcbc simulate: env={} controller={}{}{}{} init={}{} episodes={n} steps={} seed={}",
        r.env,
        r.controller,
        r.nominal
            .as_ref()
            .map_or(String::new(), |s| format!(" nominal={s}")),
        r.backup
            .as_ref()
            .map_or(String::new(), |s| format!(" backup={s}")),
        match (&r.lookahead, &r.maneuver_values) {
            (Some(_), Some(v)) => format!(
                " ({} manoeuvres ranked by the bundle's maneuver values, hysteresis {}; margin κ {})",
                v.maneuvers, v.hysteresis, v.margin
            ),
            (None, Some(v)) => format!(" (maneuver values: margin κ {})", v.margin),
            (Some(l), None) => format!(
                " (horizon {}, hysteresis {}, {} manoeuvres per action dim)",
                l.horizon, l.hysteresis, l.points
            ),
            (None, None) => String::new(),
        },
        r.init,
        if r.viable_starts { " (viable)" } else { "" },
        r.steps,
        r.seed,
    );
    let line = |label: &str, v: usize| format!("  {label:<22} {v:>6} / {n}\n");
    out.push_str(&line("entered U", s.entered_u));
    out.push_str(&line("reached C", s.reached_c));
    out.push_str(&line("ended in C", s.ends_in_c));
    out.push_str(&line("left D", s.left_d));
    if let Some(g) = s.reached_goal {
        out.push_str(&line("reached the goal", g));
    }
    if let Some(m) = &s.monitor {
        let d = m.decisions;
        let dl = |label: &str, v: usize| format!("  {label:<22} {v:>6} / {d} steps\n");
        let filtered = r.controller == "filtered";
        if filtered {
            out.push_str(&dl("nominal kept", m.counts.kept));
            out.push_str(&dl("overridden (nearest)", m.counts.overridden));
            out.push_str(&dl("backup", m.counts.backup));
            out.push_str(&dl("  of which a candidate", m.counts.backup_candidate));
        } else {
            // the monitor only watches: nothing to override
            let _ = writeln!(
                out,
                "  filter                 off (the monitor only evaluates B)"
            );
        }
        out.push_str(&dl("fallbacks", m.counts.fallbacks));
        if filtered {
            out.push_str(&dl("residual alarms", m.counts.residual_alarms));
        }
        out.push_str(&dl("ΔB violations in B<=0", m.delta_b_violations_inside));
        let _ = writeln!(
            out,
            "  B range                {} .. {}",
            short(&m.b_min.into()),
            short(&m.b_max.into())
        );
    }
    if let Some(f) = &r.files {
        for (k, p) in [
            ("episode0_gif", &f.episode0_gif),
            ("summary_json", &f.summary_json),
            ("trajectories_csv", &f.trajectories_csv),
            ("trajectories_png", &f.trajectories_png),
        ] {
            let _ = writeln!(out, "  wrote {k}: {}", p.display());
        }
    }
    out
}
