//! `lcbc simulate`: closed-loop episodes from a chosen initial set.
//!
//! Each episode starts from a state drawn uniformly from `--init` (episode
//! `e` uses the random stream `(seed, e)`, so episodes do not depend on how
//! many others run), applies the controller for `--steps` steps, and stops
//! early only when a Dubins car reaches its goal. Reported per episode:
//! whether any state (the start included) was in U, the first step in C or
//! at the goal, and whether it ended in C.

use crate::output::{ensure_dir, gif_bytes, png_bytes, write_atomic};
use crate::{plot, EXIT_OK};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use lcbc_sim::rng::Rng;
use lcbc_sim::{Env, EnvId, SetKind};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Which controller closes the loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ControllerKind {
    /// The learned policy π(z, p) of a bundle.
    Learned,
    /// The learned policy passed through the barrier-certificate filter.
    Filtered,
    /// The env's reference controller (PD or P-on-heading), on the true state.
    Reference,
}

/// Arguments of `lcbc simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Environment: pendulum or dubins.
    #[arg(long, value_parser = parse_env)]
    pub env: EnvId,
    /// Controller closing the loop.
    #[arg(long, value_enum, default_value_t = ControllerKind::Reference)]
    pub controller: ControllerKind,
    /// Set the initial states are drawn from: C (safe), U (unsafe) or D (domain).
    #[arg(long, value_parser = parse_set, default_value = "D")]
    pub init: SetKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub episodes: u32,
    /// Steps per episode.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub steps: u32,
    /// Seed of the initial states.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Directory for trajectories.csv, trajectories.png, episode0.gif and summary.json.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,
    /// Model bundle directory (for the learned and filtered controllers).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Side of the GIF's frames, pixels (16..=1024).
    #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(16..=1024))]
    pub gif_size: u32,
}

fn parse_env(s: &str) -> Result<EnvId, String> {
    s.parse().map_err(|e: lcbc_sim::SimError| e.to_string())
}

fn parse_set(s: &str) -> Result<SetKind, String> {
    s.parse().map_err(|e: lcbc_sim::SimError| e.to_string())
}

/// One closed-loop episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// States, flat `(T+1, dim)`.
    pub states: Vec<f64>,
    /// Applied actions `(T,)`, clipped to the action box.
    pub actions: Vec<f64>,
    /// First step whose state is in U.
    pub first_u: Option<usize>,
    /// First step whose state is in C.
    pub first_c: Option<usize>,
    /// First step at the goal (Dubins only).
    pub goal: Option<usize>,
    /// Whether the last state is in C.
    pub ends_in_c: bool,
}

/// Runs one episode of the reference controller.
fn reference_episode(
    env: &Env,
    init: SetKind,
    steps: usize,
    seed: u64,
    e: usize,
) -> Result<Episode> {
    let dim = env.state_dim();
    let mut rng = Rng::stream(seed, e as u64);
    let mut states = Vec::with_capacity((steps + 1) * dim);
    env.sample_one(init, &mut rng, &mut states)?;
    let mut actions = Vec::with_capacity(steps);
    let mut next = vec![0.0; dim];
    let limit = env.action_limit();
    let at_goal = |s: &[f64]| match env {
        Env::Dubins(p) => p.at_goal(&[s[0], s[1], s[2]]),
        Env::Pendulum(_) => false,
    };
    let mut goal = at_goal(&states).then_some(0);
    for t in 0..steps {
        if goal.is_some() {
            break;
        }
        let s = &states[t * dim..(t + 1) * dim];
        let a = env.reference_one(s);
        env.step_batch(s, &[a], &mut next)?;
        actions.push(a.clamp(-limit, limit));
        states.extend_from_slice(&next);
        if at_goal(&next) {
            goal = Some(t + 1);
        }
    }
    let first = |kind: SetKind| states.chunks_exact(dim).position(|s| env.contains(kind, s));
    let ends_in_c = states
        .chunks_exact(dim)
        .last()
        .is_some_and(|s| env.contains(SetKind::C, s));
    Ok(Episode {
        first_u: first(SetKind::U),
        first_c: first(SetKind::C),
        goal,
        ends_in_c,
        states,
        actions,
    })
}

/// Runs `lcbc simulate`.
pub fn run(args: &SimulateArgs) -> Result<u8> {
    if args.controller != ControllerKind::Reference {
        bail!(
            "--controller {:?} needs a trained bundle and the run-time monitor, which this build \
             does not include yet; use --controller reference",
            args.controller
        );
    }
    if args.bundle.is_some() {
        bail!("--bundle is only used by the learned and filtered controllers");
    }
    let env = Env::new(args.env);
    let (episodes, steps) = (args.episodes as usize, args.steps as usize);
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(episodes as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("simulate");
    let mut runs = Vec::with_capacity(episodes);
    for e in 0..episodes {
        runs.push(reference_episode(&env, args.init, steps, args.seed, e)?);
        bar.inc(1);
    }
    bar.finish_and_clear();

    let mut report = report(args, &env, &runs);
    if let Some(dir) = &args.out {
        report["files"] = write_outputs(dir, args, &env, &runs)?;
        let pretty = serde_json::to_string_pretty(&report).context("JSON encoding failed")?;
        write_atomic(&dir.join("summary.json"), pretty.as_bytes())?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", text_summary(&report));
    }
    Ok(EXIT_OK)
}

fn report(args: &SimulateArgs, env: &Env, runs: &[Episode]) -> Value {
    let is_dubins = matches!(env, Env::Dubins(_));
    let count = |f: &dyn Fn(&Episode) -> bool| runs.iter().filter(|r| f(r)).count();
    let per_episode: Vec<Value> = runs
        .iter()
        .enumerate()
        .map(|(e, r)| {
            let dim = env.state_dim();
            json!({
                "episode": e,
                "initial_state": &r.states[..dim],
                "steps": r.actions.len(),
                "entered_u": r.first_u.is_some(),
                "first_u_step": r.first_u,
                "reached_c": r.first_c.is_some(),
                "first_c_step": r.first_c,
                "ends_in_c": r.ends_in_c,
                "reached_goal": is_dubins.then_some(r.goal.is_some()),
                "goal_step": r.goal,
            })
        })
        .collect();
    let mut summary = json!({
        "episodes": runs.len(),
        "entered_u": count(&|r| r.first_u.is_some()),
        "reached_c": count(&|r| r.first_c.is_some()),
        "ends_in_c": count(&|r| r.ends_in_c),
    });
    if is_dubins {
        summary["reached_goal"] = json!(count(&|r| r.goal.is_some()));
    }
    json!({
        "command": "simulate",
        "lcbc_version": env!("CARGO_PKG_VERSION"),
        "env": env.id().as_str(),
        "params": params_json(env),
        "controller": "reference",
        "init": args.init.as_str(),
        "steps": args.steps,
        "seed": args.seed,
        "summary": summary,
        "per_episode": per_episode,
    })
}

/// An env's parameters as JSON.
pub fn params_json(env: &Env) -> Value {
    match env {
        Env::Pendulum(p) => json!({
            "mass": p.mass, "length": p.length, "gravity": p.gravity,
            "dt": p.dt, "max_torque": p.max_torque,
        }),
        Env::Dubins(p) => json!({
            "speed": p.speed, "dt": p.dt, "max_turn_rate": p.max_turn_rate,
            "arena_half": p.arena_half, "obstacle_radius": p.obstacle_radius,
            "goal": p.goal, "goal_radius": p.goal_radius,
        }),
    }
}

fn text_summary(report: &Value) -> String {
    let s = &report["summary"];
    let n = s["episodes"].as_u64().unwrap_or(0);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "lcbc simulate: env={} controller={} init={} episodes={n} steps={} seed={}",
        report["env"].as_str().unwrap_or("?"),
        report["controller"].as_str().unwrap_or("?"),
        report["init"].as_str().unwrap_or("?"),
        report["steps"],
        report["seed"],
    );
    let line =
        |label: &str, v: &Value| format!("  {label:<22} {:>6} / {n}\n", v.as_u64().unwrap_or(0));
    out.push_str(&line("entered U", &s["entered_u"]));
    out.push_str(&line("reached C", &s["reached_c"]));
    out.push_str(&line("ended in C", &s["ends_in_c"]));
    if !s["reached_goal"].is_null() {
        out.push_str(&line("reached the goal", &s["reached_goal"]));
    }
    if let Some(files) = report.get("files").and_then(|f| f.as_object()) {
        for (k, v) in files {
            let _ = writeln!(out, "  wrote {k}: {}", v.as_str().unwrap_or("?"));
        }
    }
    out
}

/// Writes the CSV, the plot and the GIF; returns their paths as JSON.
fn write_outputs(
    dir: &std::path::Path,
    args: &SimulateArgs,
    env: &Env,
    runs: &[Episode],
) -> Result<Value> {
    ensure_dir(dir)?;
    let dim = env.state_dim();

    let mut csv = String::from("episode,step,");
    csv.push_str(&env.state_names().join(","));
    csv.push_str(",action,in_c,in_u\n");
    for (e, r) in runs.iter().enumerate() {
        for (t, s) in r.states.chunks_exact(dim).enumerate() {
            let _ = write!(csv, "{e},{t}");
            for v in s {
                let _ = write!(csv, ",{v:?}");
            }
            match r.actions.get(t) {
                Some(a) => {
                    let _ = write!(csv, ",{a:?}");
                }
                None => csv.push(','),
            }
            let _ = writeln!(
                csv,
                ",{},{}",
                u8::from(env.contains(SetKind::C, s)),
                u8::from(env.contains(SetKind::U, s))
            );
        }
    }
    write_atomic(&dir.join("trajectories.csv"), csv.as_bytes())?;

    let traces: Vec<&[f64]> = runs.iter().map(|r| r.states.as_slice()).collect();
    let plot = plot::state_plane(env, &traces)?;
    let side = plot::PLOT_SIZE as u32;
    write_atomic(&dir.join("trajectories.png"), &png_bytes(side, side, plot)?)?;

    if let Some(first) = runs.first() {
        let size = args.gif_size as usize;
        let scene = env.scene(size)?;
        let frames = first
            .states
            .chunks_exact(dim)
            .map(|s| {
                let mut f = vec![0u8; lcbc_sim::render::frame_len(size)];
                scene.render_into(s, &mut f).map(|()| f)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let dt = match env {
            Env::Pendulum(p) => p.dt,
            Env::Dubins(p) => p.dt,
        };
        let gif = gif_bytes(args.gif_size, &frames, (dt * 1000.0).round() as u32)?;
        write_atomic(&dir.join("episode0.gif"), &gif)?;
    }
    Ok(json!({
        "trajectories_csv": dir.join("trajectories.csv"),
        "trajectories_png": dir.join("trajectories.png"),
        "episode0_gif": dir.join("episode0.gif"),
    }))
}
