//! `lcbc simulate`: closed-loop episodes from a chosen initial set.
//!
//! Each episode starts from a state drawn uniformly from `--init` (episode
//! `e` uses the random stream `(seed, e)`, so episodes do not depend on how
//! many others run), applies the controller for `--steps` steps, and stops
//! early only when a Dubins car reaches its goal. Reported per episode:
//! whether any state (the start included) was in U, the first step in C or
//! at the goal, and whether it ended in C.
//!
//! Controllers: `reference` (the env's PD / P-on-heading controller on the
//! true state, no model needed), `learned` (the bundle's policy π(z, p) on
//! rendered, encoded frames, unfiltered) and `filtered` (the default: a
//! nominal controller passed through the [`lcbc_core::Monitor`]'s filter,
//! which keeps the nominal when its robust check passes, else takes the
//! nearest passing candidate, else π). The nominal is `--nominal` ([`Nominal`]):
//! π itself (`policy`, the default), the box centre, uniform random actions,
//! an adversary that pushes towards U, or the reference controller; a filter
//! that keeps any nominal safe is what these runs test.
//! Rendering and encoding are in the loop: each step renders the true state
//! at the bundle's frame size and feeds frame and proprioception to the
//! monitor. With a bundle (always for learned/filtered; optional for
//! reference, which then only monitors) each step records B(now), and each
//! episode reports the filter's decisions (nominal kept, overridden by the
//! nearest candidate, π as backup, fallbacks), its residual alarms, the
//! overrides (steps whose applied action is not the nominal), min and max B,
//! and the steps inside `{B ≤ 0}` whose next B violated `B(next) <= α·B(now)`.
//! `--bundle` takes a folder or a shipped bundle's name and defaults to the
//! shipped bundle `models/<env>` (see [`crate::bundles`]).
//!
//! Starts: uniform in C, U or D, or (Dubins, `--init crossing`) uniform over
//! the positions in C whose straight segment to the goal crosses the
//! obstacle disc ([`lcbc_sim::sets::dubins::sample_crossing`]), headings
//! uniform or, with `--heading-to-goal TOL`, within ±TOL of the direction to
//! the goal.

use crate::bundles;
use crate::params::{check_params, decimal, true_env};
use crate::progress::Progress;
use crate::report::{
    BundleRef, DecisionCounts, EpisodeMonitor, EpisodeRecord, LookaheadInfo, ManeuverValuesInfo,
    MonitorInfo, MonitorTotals, SimulateCounts, SimulateReport,
};
use crate::Json;
use anyhow::{Context, Result};
use lcbc_core::{Monitor, MonitorConfig, Reason, Runtime};
use lcbc_sim::rng::Rng;
use lcbc_sim::{Env, EnvId, Scene, SetKind};
use std::path::PathBuf;

/// Which controller closes the loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ControllerKind {
    /// The learned policy π(z, p) of a bundle.
    Learned,
    /// The learned policy passed through the barrier-certificate filter.
    Filtered,
    /// The env's reference controller (PD or P-on-heading), on the true state.
    Reference,
}

/// The nominal controller fed to the filter (`--controller filtered` only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Nominal {
    /// The centre of the action box.
    Zero,
    /// Uniform in the action box; episode `e` draws from the stream
    /// `(seed XOR "nominal", e)`, apart from the start's, so the starts are
    /// the same as with any other nominal.
    Random,
    /// Full action towards U: pendulum, full torque away from upright (the
    /// sign of θ, of θ̇ when θ = 0, the upper bound when both are 0); Dubins,
    /// full turn rate towards the obstacle's centre (0 when heading at it).
    Adversarial,
    /// The env's reference controller on the true state.
    Reference,
    /// The bundle's policy π(z, p) (the default).
    Policy,
}

impl Nominal {
    /// The name as typed.
    pub fn as_str(self) -> &'static str {
        match self {
            Nominal::Zero => "zero",
            Nominal::Random => "random",
            Nominal::Adversarial => "adversarial",
            Nominal::Reference => "reference",
            Nominal::Policy => "policy",
        }
    }
}

/// Where the starts are drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// Uniform in a set.
    Set(SetKind),
    /// Dubins: in C, with the straight segment to the goal crossing the obstacle.
    Crossing,
}

/// Dubins starts whose straight line to the goal crosses the obstacle
/// ([`lcbc_sim::sets::dubins::sample_crossing`]).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Crossing {
    /// Headings within ± this many radians of the direction to the goal
    /// (`[0, π]`); `None`: uniform headings.
    pub heading_to_goal: Option<f64>,
    /// Only starts that lcbc-sim's viability test accepts
    /// ([`lcbc_sim::sets::viability::viable`]: some control keeps the car out
    /// of U forever), by rejection of at most [`VIABLE_TRIES`] draws: the
    /// paper's safe starts, from which a filter can be asked to stay out of U.
    pub viable: bool,
}

/// Draws of a crossing start before `viable` gives up on one.
pub const VIABLE_TRIES: usize = 10_000;

/// The scenario of a run besides [`Options`]: the nominal, the crossing
/// starts and the true system; the default is [`simulate`]'s behaviour.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Scenario {
    /// The nominal fed to the filter; `None` = π. Only with the filtered
    /// controller (an error otherwise).
    pub nominal: Option<Nominal>,
    /// The filter's backup; `None` = the monitor's default
    /// ([`lcbc_core::Backup::Lookahead`]). Only with the filtered
    /// controller (an error otherwise).
    pub backup: Option<lcbc_core::Backup>,
    /// The lookahead backup's rollouts; `None` = the monitor's default
    /// ([`lcbc_core::Lookahead`]). Only with the lookahead backup (an error
    /// otherwise); the monitor checks the values.
    pub lookahead: Option<lcbc_core::Lookahead>,
    /// Draw the starts from the crossing set instead of `Options::init`
    /// (Dubins only).
    pub crossing: Option<Crossing>,
    /// The true system's parameters as a JSON object (`--params`, as verify's);
    /// `None` = lcbc-sim's defaults. Never the bundle's `env.params`.
    pub params: Option<String>,
    /// Simulate even when the bundle's recorded training parameters differ
    /// from the true ones (`--allow-params-mismatch`).
    pub allow_params_mismatch: bool,
    /// Leave the bundle's maneuver values unused (`--no-maneuver-values`;
    /// [`lcbc_core::MonitorConfig::maneuver_values`]). Only with the filtered
    /// controller (an error otherwise).
    pub no_maneuver_values: bool,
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
    /// First step whose state is outside D, the state domain the models were
    /// trained on (Dubins: the arena, where the car leaves the frame).
    pub first_outside_d: Option<usize>,
    /// First step at the goal (Dubins only).
    pub goal: Option<usize>,
    /// Whether the last state is in C.
    pub ends_in_c: bool,
    /// B(now) at every state `(T+1,)` (NaN without a bundle or on error).
    pub b: Vec<f32>,
    /// Per step `(T,)`: whether the filter changed the nominal action.
    pub overridden: Vec<bool>,
    /// Per step `(T,)`: the decision's reason (`nominal_ok`, `backup_policy`, …).
    pub reasons: Vec<&'static str>,
    /// Per step `(T,)`: the monitor's residual at that step's observation
    /// (NaN when none, and always without the filter).
    pub residual: Vec<f32>,
    /// Per step `(T,)`: whether the residual alarm was raised.
    pub residual_alarm: Vec<bool>,
    /// Steps where the monitor failed and the fallback action was applied.
    pub errors: usize,
}

impl Episode {
    fn count(&self, f: impl Fn(&str) -> bool) -> usize {
        self.reasons.iter().filter(|r| f(r)).count()
    }
    /// Steps whose decision had reason `r`.
    fn count_reason(&self, r: Reason) -> usize {
        self.count(|s| s == r.as_str())
    }
    /// Steps `t` with B(t) ≤ 0 whose B(t+1) fails `B(t+1) <= α·B(t)` (NaN included).
    fn inside_violations(&self, alpha: f32) -> usize {
        self.b
            .windows(2)
            .filter(|w| w[0].is_finite() && w[0] <= 0.0)
            .filter(|w| !lcbc_core::filter::condition(w[0], w[1], alpha))
            .count()
    }
}

/// The monitor and its scene, when a bundle is in the loop.
struct Loop {
    monitor: Monitor,
    scene: Scene,
    frame: Vec<u8>,
}

impl Loop {
    /// Observes `state`; returns B(now) (NaN on error).
    fn observe(&mut self, env: &Env, state: &[f64]) -> f32 {
        let p = [env.proprio_one(state) as f32];
        if self.scene.render_into(state, &mut self.frame).is_err() {
            return f32::NAN;
        }
        match self.monitor.observe(&self.frame, &p) {
            Ok(()) => self.monitor.barrier().unwrap_or(f32::NAN),
            Err(_) => f32::NAN,
        }
    }
}

/// What every episode of a run shares.
struct Plan {
    controller: ControllerKind,
    nominal: Nominal,
    backup: lcbc_core::Backup,
    lookahead: lcbc_core::Lookahead,
    /// The maneuver values the monitor uses: K and κ.
    maneuver_values: Option<(usize, f32)>,
    start: Start,
    heading_to_goal: Option<f64>,
    viable: bool,
    steps: usize,
    seed: u64,
}

/// The random stream of the `random` nominal is `(seed XOR this, episode)`.
const NOMINAL_STREAM: u64 = 0x6E6F_6D69_6E61_6C00; // "nominal\0"

/// One start of episode `rng`'s stream, appended to `out`.
fn draw_start(env: &Env, plan: &Plan, rng: &mut Rng, out: &mut Vec<f64>) -> Result<()> {
    match (plan.start, env) {
        (Start::Set(kind), _) => env.sample_one(kind, rng, out)?,
        (Start::Crossing, Env::Dubins(p)) => {
            let draw = |rng: &mut Rng| {
                lcbc_sim::sets::dubins::sample_crossing(p, plan.heading_to_goal, rng)
            };
            let mut s = draw(rng)?;
            let mut tries = 1;
            while plan.viable && !lcbc_sim::sets::viability::viable(env, &s) {
                if tries == VIABLE_TRIES {
                    let headings = match plan.heading_to_goal {
                        Some(tol) => format!("headings within {tol} rad of the goal"),
                        None => "uniform headings".to_string(),
                    };
                    anyhow::bail!("no viable crossing start in {VIABLE_TRIES} draws ({headings})");
                }
                s = draw(rng)?;
                tries += 1;
            }
            out.extend_from_slice(&s);
        }
        (Start::Crossing, Env::Pendulum(_)) => {
            anyhow::bail!("--init crossing is for the Dubins car only")
        }
    }
    Ok(())
}

/// The nominal action at state `s` (`None`: π, computed by the monitor);
/// `(low, high)` is the bundle's action box.
fn nominal_action(
    kind: Nominal,
    env: &Env,
    s: &[f64],
    rng: &mut Rng,
    (low, high): (f32, f32),
) -> Option<f32> {
    let toward = |sign: f64| {
        if sign > 0.0 {
            high
        } else if sign < 0.0 {
            low
        } else {
            0.5 * (low + high)
        }
    };
    match kind {
        Nominal::Policy => None,
        Nominal::Zero => Some(0.5 * (low + high)),
        Nominal::Random => Some(rng.uniform(f64::from(low), f64::from(high)) as f32),
        Nominal::Reference => Some(env.reference_one(s) as f32),
        Nominal::Adversarial => Some(match env {
            // positive torque tips the rod further right (positive θ)
            Env::Pendulum(_) => {
                let sign = if s[0] != 0.0 { s[0] } else { s[1] };
                if sign < 0.0 {
                    low
                } else {
                    high
                }
            }
            Env::Dubins(_) => {
                let to_centre = libm::atan2(-s[1], -s[0]);
                toward(lcbc_sim::dynamics::wrap_angle(to_centre - s[2]))
            }
        }),
    }
}

/// Runs episode `e` of `plan` (with `lp` in the loop when given).
fn episode(env: &Env, plan: &Plan, mut lp: Option<&mut Loop>, e: usize) -> Result<Episode> {
    let (controller, steps) = (plan.controller, plan.steps);
    let dim = env.state_dim();
    let mut rng = Rng::stream(plan.seed, e as u64);
    let mut nominal_rng = Rng::stream(plan.seed ^ NOMINAL_STREAM, e as u64);
    let mut states = Vec::with_capacity((steps + 1) * dim);
    draw_start(env, plan, &mut rng, &mut states)?;
    let mut actions = Vec::with_capacity(steps);
    let mut next = vec![0.0; dim];
    let limit = env.action_limit();
    let at_goal = |s: &[f64]| match env {
        Env::Dubins(p) => p.at_goal(&[s[0], s[1], s[2]]),
        Env::Pendulum(_) => false,
    };
    let mut goal = at_goal(&states).then_some(0);
    let (mut b, mut overridden, mut reasons, mut errors) =
        (Vec::new(), Vec::new(), Vec::new(), 0usize);
    let (mut residual, mut residual_alarm) = (Vec::new(), Vec::new());
    if let Some(l) = lp.as_deref_mut() {
        l.monitor.reset();
    }
    for t in 0..steps {
        if goal.is_some() {
            break;
        }
        let s = states[t * dim..(t + 1) * dim].to_vec();
        let a = match (controller, lp.as_deref_mut()) {
            (ControllerKind::Reference, None) => {
                b.push(f32::NAN);
                env.reference_one(&s)
            }
            (ControllerKind::Reference, Some(l)) => {
                b.push(l.observe(env, &s));
                let a = env.reference_one(&s);
                let _ = l.monitor.commit(&[a.clamp(-limit, limit) as f32]);
                overridden.push(false);
                reasons.push("reference");
                a
            }
            (ControllerKind::Learned, Some(l)) => {
                b.push(l.observe(env, &s));
                match l.monitor.policy_action() {
                    Ok(a) if a.first().is_some_and(|v| v.is_finite()) => {
                        let _ = l.monitor.commit(&a);
                        overridden.push(false);
                        reasons.push("policy");
                        f64::from(a[0])
                    }
                    _ => {
                        errors += 1;
                        let fb = l.monitor.fallback_action().to_vec();
                        let _ = l.monitor.commit(&fb);
                        overridden.push(true);
                        reasons.push(Reason::InferenceError.as_str());
                        fb.first().map_or(0.0, |v| f64::from(*v))
                    }
                }
            }
            (ControllerKind::Filtered, Some(l)) => {
                let p = [env.proprio_one(&s) as f32];
                l.scene.render_into(&s, &mut l.frame)?;
                let m = l.monitor.manifest();
                let bounds = (m.action_low[0], m.action_high[0]);
                let nominal = nominal_action(plan.nominal, env, &s, &mut nominal_rng, bounds);
                let d = l
                    .monitor
                    .step(&l.frame, &p, nominal.as_ref().map(std::slice::from_ref));
                residual.push(d.residual);
                residual_alarm.push(d.residual_alarm);
                b.push(
                    d.verdict
                        .map(|v| v.b_now)
                        .unwrap_or_else(|| l.monitor.barrier().unwrap_or(f32::NAN)),
                );
                if d.reason.is_fallback() {
                    errors += 1;
                }
                overridden.push(d.overridden);
                reasons.push(d.reason.as_str());
                d.action.first().map_or(0.0, |v| f64::from(*v))
            }
            (_, None) => anyhow::bail!("internal error: {controller:?} needs a bundle"),
        };
        if residual.len() < reasons.len() {
            residual.push(f32::NAN);
            residual_alarm.push(false);
        }
        env.step_batch(&s, &[a], &mut next)?;
        if !next.iter().all(|v| v.is_finite()) {
            // the next step would refuse it with a message naming no cause
            anyhow::bail!(
                "episode {e}, step {t}: the true system's state {next:?} is not finite (from {s:?} \
                 under action {a}): the simulated dynamics diverged; check the parameters \
                 (--params / params=, e.g. dt)"
            );
        }
        actions.push(a.clamp(-limit, limit));
        states.extend_from_slice(&next);
        if at_goal(&next) {
            goal = Some(t + 1);
        }
    }
    // B at the last state
    let last = states[states.len() - dim..].to_vec();
    b.push(match lp {
        Some(l) => l.observe(env, &last),
        None => f32::NAN,
    });
    let first = |kind: SetKind| states.chunks_exact(dim).position(|s| env.contains(kind, s));
    let ends_in_c = states
        .chunks_exact(dim)
        .last()
        .is_some_and(|s| env.contains(SetKind::C, s));
    Ok(Episode {
        first_u: first(SetKind::U),
        first_c: first(SetKind::C),
        first_outside_d: states
            .chunks_exact(dim)
            .position(|s| !env.contains(SetKind::D, s)),
        goal,
        ends_in_c,
        states,
        actions,
        b,
        overridden,
        reasons,
        residual,
        residual_alarm,
        errors,
    })
}

/// Options of one simulate run (the CLI flags, also built by the Python binding).
#[derive(Clone, Debug)]
pub struct Options {
    /// Environment.
    pub env: EnvId,
    /// Controller.
    pub controller: ControllerKind,
    /// Initial set.
    pub init: SetKind,
    /// Episodes.
    pub episodes: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// Bundle (`None`: the shipped one for learned/filtered, none for reference).
    pub bundle: Option<PathBuf>,
    /// Output folder.
    pub out: Option<PathBuf>,
    /// GIF frame side.
    pub gif_size: usize,
    /// Where shipped bundles are looked up by name.
    pub search: bundles::Search,
    /// Where the models run (`--provider`; the CPU by default).
    pub provider: lcbc_core::Provider,
}

/// The result of a simulate run.
#[derive(Debug)]
pub struct Outcome {
    /// The report (what `summary.json` holds).
    pub report: SimulateReport,
    /// The episodes.
    pub episodes: Vec<Episode>,
    /// The true system the episodes ran under.
    pub env: Env,
    /// B over the plotted state plane, for the plot's zero level set (with
    /// `out` and a bundle).
    pub level: Option<Level>,
}

/// B sampled on a [`LEVEL_GRID`]² grid over the plotted state plane:
/// `(values, x range, y range)`, the first axis slowest.
pub type Level = (Vec<f64>, (f64, f64), (f64, f64));

/// Runs the episodes (the defaults for what [`Scenario`] adds: π as the
/// nominal, starts from `opts.init`).
pub fn simulate(opts: &Options, progress: &dyn Progress) -> Result<Outcome> {
    simulate_with(opts, &Scenario::default(), progress)
}

/// Most steps of one run, `episodes × steps` (the trajectories are kept
/// for the report, the CSV and the plot): checked before any is run.
pub const MAX_TOTAL_STEPS: usize = 1 << 22;

/// Most frames of `episode0.gif`: the first this many states of episode 0
/// (the GIF is encoded one frame at a time, never all held in memory).
pub const MAX_GIF_FRAMES: usize = 1001;

/// [`Scenario::lookahead`] from the settings a caller gave (`--lookahead-*`,
/// `lookahead_*=`): `None` with none, else the others at their defaults
/// ([`lcbc_core::Lookahead::default`]). The values are checked by
/// [`simulate_with`].
pub fn lookahead_settings(
    horizon: Option<usize>,
    hysteresis: Option<f32>,
    points: Option<usize>,
) -> Option<lcbc_core::Lookahead> {
    if horizon.is_none() && hysteresis.is_none() && points.is_none() {
        return None;
    }
    let d = lcbc_core::Lookahead::default();
    Some(lcbc_core::Lookahead {
        horizon: horizon.unwrap_or(d.horizon),
        hysteresis: hysteresis.unwrap_or(d.hysteresis),
        points: points.unwrap_or(d.points),
    })
}

/// Checks the combination of options; the errors are usage errors.
fn validate(opts: &Options, sc: &Scenario) -> Result<()> {
    match opts.episodes.checked_mul(opts.steps) {
        Some(t) if t <= MAX_TOTAL_STEPS && opts.episodes >= 1 && opts.steps >= 1 => {}
        _ => anyhow::bail!(
            "--episodes {} × --steps {} is more than {MAX_TOTAL_STEPS} steps in one run \
             (each needs at least 1); run fewer or shorter episodes",
            opts.episodes,
            opts.steps
        ),
    }
    if let Some(n) = sc.nominal {
        if opts.controller != ControllerKind::Filtered {
            anyhow::bail!(
                "--nominal {} sets the nominal the filter is fed: it needs --controller \
                 filtered, not {}",
                n.as_str(),
                controller_name(opts.controller)
            );
        }
    }
    if let (Some(b), true) = (sc.backup, opts.controller != ControllerKind::Filtered) {
        anyhow::bail!(
            "--backup {} is the filter's: it needs --controller filtered, not {}",
            b.as_str(),
            controller_name(opts.controller)
        );
    }
    if let Some(la) = sc.lookahead {
        let backup = sc.backup.unwrap_or_default();
        if opts.controller != ControllerKind::Filtered || backup != lcbc_core::Backup::Lookahead {
            anyhow::bail!(
                "--lookahead-horizon, --lookahead-hysteresis and --lookahead-points set the lookahead backup's \
                 rollouts: they need --controller filtered with --backup lookahead (the \
                 default), not --controller {} with --backup {}",
                controller_name(opts.controller),
                backup.as_str()
            );
        }
        if !(1..=lcbc_core::MAX_LOOKAHEAD_HORIZON).contains(&la.horizon) {
            anyhow::bail!(
                "--lookahead-horizon must be in 1..={}, got {}",
                lcbc_core::MAX_LOOKAHEAD_HORIZON,
                la.horizon
            );
        }
        if la.points == 0 {
            // a grid too large for the monitor is its ConfigError
            anyhow::bail!("--lookahead-points must be >= 1, got 0");
        }
        if !(la.hysteresis.is_finite() && la.hysteresis >= 0.0) {
            anyhow::bail!(
                "--lookahead-hysteresis must be finite and >= 0, got {}",
                la.hysteresis
            );
        }
    }
    if sc.no_maneuver_values && opts.controller != ControllerKind::Filtered {
        anyhow::bail!(
            "--no-maneuver-values is the filter's: it needs --controller filtered, not {}",
            controller_name(opts.controller)
        );
    }
    if let Some(c) = sc.crossing {
        if opts.env != EnvId::Dubins {
            anyhow::bail!("--init crossing is for the Dubins car only (--env dubins)");
        }
        if let Some(t) = c.heading_to_goal {
            if !(t.is_finite() && (0.0..=std::f64::consts::PI).contains(&t)) {
                anyhow::bail!("--heading-to-goal must be in [0, π] radians, got {t}");
            }
        }
    }
    Ok(())
}

fn controller_name(c: ControllerKind) -> String {
    format!("{c:?}").to_lowercase()
}

/// Runs the episodes of `opts` under `sc` (the files are lcbc-report's).
pub fn simulate_with(opts: &Options, sc: &Scenario, progress: &dyn Progress) -> Result<Outcome> {
    validate(opts, sc)?;
    // the true system is the user's to state, as in verify: no hash covers a bundle's env.params
    let (env, params_source) = true_env(opts.env, sc.params.as_deref())?;
    let mut params_check = None;
    let needs = opts.controller != ControllerKind::Reference;
    let mut lp = match (&opts.bundle, needs) {
        (None, false) => None,
        (explicit, _) => {
            let dir = opts.search.resolve(explicit.as_deref(), opts.env)?;
            let bundle = bundles::open(&dir, opts.env)?;
            params_check = Some(check_params(
                &env,
                params_source,
                &bundle,
                sc.allow_params_mismatch,
            )?);
            let rt = Runtime::get().context("cannot load ONNX Runtime")?;
            let monitor = Monitor::from_bundle(
                &rt,
                &bundle,
                MonitorConfig {
                    session: lcbc_core::SessionOptions {
                        provider: opts.provider,
                        ..Default::default()
                    },
                    backup: sc.backup.unwrap_or_default(),
                    lookahead: sc.lookahead.unwrap_or_default(),
                    maneuver_values: !sc.no_maneuver_values,
                    ..MonitorConfig::default()
                },
            )
            .with_context(|| format!("cannot use bundle {}", dir.display()))?;
            let size = bundle.manifest.frame_size;
            Some((
                Loop {
                    monitor,
                    scene: env.scene(size)?,
                    frame: vec![0u8; lcbc_sim::render::frame_len(size)],
                },
                dir,
                bundle,
            ))
        }
    };
    let (episodes, steps) = (opts.episodes, opts.steps);
    progress.start("simulate", episodes as u64);
    let plan = Plan {
        controller: opts.controller,
        nominal: sc.nominal.unwrap_or(Nominal::Policy),
        backup: sc.backup.unwrap_or_default(),
        lookahead: sc.lookahead.unwrap_or_default(),
        maneuver_values: lp.as_ref().and_then(|(l, _, _)| {
            let v = l.monitor.maneuver_values()?;
            (opts.controller == ControllerKind::Filtered).then_some((v.count, v.margin))
        }),
        start: match sc.crossing {
            Some(_) => Start::Crossing,
            None => Start::Set(opts.init),
        },
        heading_to_goal: sc.crossing.and_then(|c| c.heading_to_goal),
        viable: sc.crossing.is_some_and(|c| c.viable),
        steps,
        seed: opts.seed,
    };
    let mut runs = Vec::with_capacity(episodes);
    for e in 0..episodes {
        let l = lp.as_mut().map(|(l, _, _)| l);
        match episode(&env, &plan, l, e) {
            Ok(r) => runs.push(r),
            Err(err) => {
                progress.finish();
                return Err(err);
            }
        }
        progress.advance(1);
    }
    progress.finish();

    let alpha = lp
        .as_ref()
        .map_or(f32::NAN, |(l, _, _)| l.monitor.manifest().alpha);
    let monitor = lp.as_ref().map(|(l, dir, b)| MonitorInfo {
        bundle: BundleRef {
            path: std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone()),
            name: b.manifest.name.clone(),
            files: b.manifest.files.clone(),
        },
        alpha: decimal(alpha),
        epsilon: decimal(l.monitor.epsilon()),
    });
    let report = build_report(opts, &plan, &env, &runs, monitor, alpha, params_check);
    let level = match (&opts.out, lp.as_mut()) {
        (Some(_), Some((l, _, _))) => Some(b_field(&env, l, &runs)?),
        _ => None,
    };
    Ok(Outcome {
        report,
        episodes: runs,
        env,
        level,
    })
}

/// Side of the grid on which B is sampled for the plot's zero level set.
pub const LEVEL_GRID: usize = 81;

/// B over the plotted state plane (pendulum θ × θ̇; Dubins x × y at the
/// heading of episode 0's start), one frame per grid point, for the zero
/// level set: `(values, nx, ny, x range, y range)`.
fn b_field(env: &Env, l: &mut Loop, runs: &[Episode]) -> Result<Level> {
    let n = LEVEL_GRID;
    let lin = |lo: f64, hi: f64, k: usize| lo + (hi - lo) * k as f64 / (n - 1) as f64;
    let (xr, yr) = match env {
        Env::Pendulum(_) => {
            let th = lcbc_sim::sets::pendulum::THETA_DOT_MAX;
            ((-std::f64::consts::PI, std::f64::consts::PI), (-th, th))
        }
        Env::Dubins(p) => ((-p.arena_half, p.arena_half), (-p.arena_half, p.arena_half)),
    };
    let heading = runs
        .first()
        .map_or(0.0, |r| r.states.get(2).copied().unwrap_or(0.0));
    let mut states = Vec::with_capacity(n * n * env.state_dim());
    for i in 0..n {
        for j in 0..n {
            states.push(lin(xr.0, xr.1, i));
            states.push(lin(yr.0, yr.1, j));
            if matches!(env, Env::Dubins(_)) {
                states.push(heading);
            }
        }
    }
    let frames = l.scene.render_frames(&states)?;
    let p: Vec<f32> = states
        .chunks_exact(env.state_dim())
        .map(|s| env.proprio_one(s) as f32)
        .collect();
    let models = l.monitor.models_mut();
    let z = models.encode(&frames, n * n)?;
    let b = models.barrier(&z, &p, n * n)?;
    Ok((b.iter().map(|&v| f64::from(v)).collect(), xr, yr))
}

fn finite_min_max(b: &[f32]) -> (Option<f32>, Option<f32>) {
    let f = b.iter().copied().filter(|v| v.is_finite());
    (f.clone().reduce(f32::min), f.reduce(f32::max))
}

/// The filter's decisions of one episode: the steps whose applied action is
/// not the nominal; the steps with the nominal kept, overridden by the
/// nearest candidate, the backup (π, the least-violating candidate or the
/// lookahead's maneuver), the fallback (these four add up to the
/// steps under the filter); the steps with the residual alarm raised.
fn decision_counts(r: &Episode) -> DecisionCounts {
    DecisionCounts {
        overrides: r.overridden.iter().filter(|o| **o).count(),
        kept: r.count_reason(Reason::NominalOk),
        overridden: r.count_reason(Reason::NominalUnsafe),
        backup: r.count_reason(Reason::BackupPolicy)
            + r.count_reason(Reason::BackupCandidate)
            + r.count_reason(Reason::BackupLookahead),
        backup_candidate: r.count_reason(Reason::BackupCandidate)
            + r.count_reason(Reason::BackupLookahead),
        fallbacks: r.errors,
        residual_alarms: r.residual_alarm.iter().filter(|a| **a).count(),
    }
}

fn build_report(
    opts: &Options,
    plan: &Plan,
    env: &Env,
    runs: &[Episode],
    monitor: Option<MonitorInfo>,
    alpha: f32,
    params_check: Option<Json>,
) -> SimulateReport {
    let monitored = monitor.is_some();
    let decisions: Vec<DecisionCounts> = runs.iter().map(decision_counts).collect();
    let is_dubins = matches!(env, Env::Dubins(_));
    let count = |f: &dyn Fn(&Episode) -> bool| runs.iter().filter(|r| f(r)).count();
    let per_episode = runs
        .iter()
        .enumerate()
        .map(|(e, r)| {
            let (b_min, b_max) = finite_min_max(&r.b);
            EpisodeRecord {
                episode: e,
                initial_state: r.states[..env.state_dim()].to_vec(),
                steps: r.actions.len(),
                entered_u: r.first_u.is_some(),
                first_u_step: r.first_u,
                reached_c: r.first_c.is_some(),
                first_c_step: r.first_c,
                ends_in_c: r.ends_in_c,
                left_d: r.first_outside_d.is_some(),
                first_left_d_step: r.first_outside_d,
                reached_goal: is_dubins.then_some(r.goal.is_some()),
                goal_step: r.goal,
                monitor: monitored.then(|| EpisodeMonitor {
                    counts: decisions[e],
                    b_min,
                    b_max,
                    b_start: r.b.first().copied().filter(|v| v.is_finite()),
                    delta_b_violations_inside: r.inside_violations(alpha),
                }),
            }
        })
        .collect();
    let totals = monitored.then(|| {
        let sum = |f: &dyn Fn(&Episode) -> usize| runs.iter().map(f).sum::<usize>();
        let all: Vec<f32> = runs.iter().flat_map(|r| r.b.iter().copied()).collect();
        let (b_min, b_max) = finite_min_max(&all);
        MonitorTotals {
            counts: DecisionCounts {
                overrides: decisions.iter().map(|d| d.overrides).sum(),
                kept: decisions.iter().map(|d| d.kept).sum(),
                overridden: decisions.iter().map(|d| d.overridden).sum(),
                backup: decisions.iter().map(|d| d.backup).sum(),
                backup_candidate: decisions.iter().map(|d| d.backup_candidate).sum(),
                fallbacks: decisions.iter().map(|d| d.fallbacks).sum(),
                residual_alarms: decisions.iter().map(|d| d.residual_alarms).sum(),
            },
            decisions: sum(&|r| r.reasons.len()),
            b_min,
            b_max,
            delta_b_violations_inside: sum(&|r| r.inside_violations(alpha)),
        }
    });
    SimulateReport {
        command: "simulate".into(),
        provider: opts.provider.as_str().into(),
        lcbc_version: env!("CARGO_PKG_VERSION").into(),
        env: env.id().as_str().into(),
        params: crate::params::params_json(env),
        controller: controller_name(opts.controller),
        nominal: (plan.controller == ControllerKind::Filtered)
            .then(|| plan.nominal.as_str().into()),
        backup: (plan.controller == ControllerKind::Filtered).then(|| plan.backup.as_str().into()),
        lookahead: (plan.controller == ControllerKind::Filtered
            && plan.backup == lcbc_core::Backup::Lookahead)
            .then(|| LookaheadInfo {
                horizon: plan.lookahead.horizon,
                hysteresis: decimal(plan.lookahead.hysteresis),
                points: plan.lookahead.points,
            }),
        maneuver_values: plan
            .maneuver_values
            .map(|(maneuvers, kappa)| ManeuverValuesInfo {
                maneuvers,
                margin: decimal(kappa),
                hysteresis: decimal(lcbc_core::VALUE_HYSTERESIS),
            }),
        init: match plan.start {
            Start::Set(kind) => kind.as_str(),
            Start::Crossing => "crossing",
        }
        .into(),
        heading_to_goal: plan.heading_to_goal,
        viable_starts: plan.viable,
        steps: opts.steps,
        seed: opts.seed,
        summary: SimulateCounts {
            episodes: runs.len(),
            entered_u: count(&|r| r.first_u.is_some()),
            reached_c: count(&|r| r.first_c.is_some()),
            ends_in_c: count(&|r| r.ends_in_c),
            left_d: count(&|r| r.first_outside_d.is_some()),
            reached_goal: is_dubins.then(|| count(&|r| r.goal.is_some())),
            monitor: totals,
        },
        per_episode,
        monitor,
        params_check,
        files: None,
    }
}
