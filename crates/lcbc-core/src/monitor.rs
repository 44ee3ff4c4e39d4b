//! The run-time monitor: history, B, π, d, the robust ΔB check, the Simplex
//! switch and the fail-safe (ARCHITECTURE.md, "Data flow", "The certificate").
//!
//! [`Monitor::observe`] encodes a frame into the history; [`Monitor::check`]
//! and [`Monitor::check_many`] judge candidate actions with the robust
//! condition `B(next) + ε <= α·B(now)`; [`Monitor::filter`] never fails and
//! applies the nominal if it passes, else the nearest passing candidate, else
//! the backup ([`Backup`]: by default the manoeuvre of a small grid whose
//! rollout through the world model keeps B lowest, [`Backup::Lookahead`];
//! [`Reason`] says which);
//! every call yields one action and one
//! [`StepRecord`]. Warm-up, residuals, deadlines and the fallback are
//! specified in `docs/monitor.md`.

use std::time::{Duration, Instant};

use crate::bundle::{Bundle, Manifest};
use crate::error::{Error, Result};
use crate::filter::{self, Verdict};
use crate::models::{Context, Models, CHUNK_ROWS};
use crate::runtime::{Runtime, SessionOptions};

/// Most actions of one [`Monitor::check_many`] call (the most candidates
/// [`MonitorConfig::grid_points`] may give, too).
pub const MAX_CHECK_ACTIONS: usize = 100_000;

/// Floats of history copies one batched check of a padded history builds at
/// a time (64 MiB).
const GROUP_FLOATS: usize = 1 << 24;

/// What to do with fewer than H observations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WarmUp {
    /// Pad the history by repeating the oldest entry; flag `warming_up`.
    #[default]
    Pad,
    /// Return the fallback action with [`Reason::WarmingUp`].
    Fallback,
}

/// What to apply when neither the nominal nor any candidate passes the
/// robust check.
///
/// The design's backup is π, the controller `lcbc verify` checks under the
/// true dynamics. Where π itself fails that check (a few percent of the
/// shipped Dubins bundle's certified cells), the world model's own forecast
/// is the better bet. One step of it ([`Backup::LeastViolating`]) is greedy:
/// on the shipped Dubins bundle the filtered reference nominal from 100
/// viable crossing starts entered U in 3 episodes at seed 7 (8 of 400 over
/// seeds 7, 21, 33, 100), with [`Backup::Policy`] in 9 at seed 7. Six steps
/// of it ([`Backup::Lookahead`], the default) entered U in 2 of 400, and in
/// 2 of 400 with the random nominal (least-violating: 7); over ten seeds, 5
/// of 1000 with the reference nominal against the least-violating backup's 20.
/// On the pendulum it changes nothing that counts (ARCHITECTURE.md, "The
/// lookahead backup").
/// `lcbc verify --actions grid` counts the one-step backups' true violations
/// where no candidate passes; the lookahead's maneuvers are judged in closed
/// loop (`lcbc simulate`), not by verify.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backup {
    /// Inside the certified set (B(now) <= 0), among π's action and the
    /// candidates, the one with the lowest finite predicted B(next) (the least
    /// violation of the robust condition); π's on a tie, else the lowest
    /// index. Outside it, π's action. [`Reason::BackupPolicy`] when π's is chosen,
    /// [`Reason::BackupCandidate`] otherwise.
    LeastViolating,
    /// π's action, whatever its verdict ([`Reason::BackupPolicy`]).
    Policy,
    /// A maneuver chosen by looking ahead ([`Reason::BackupLookahead`]): each
    /// maneuver of a grid over the action box ([`Lookahead::points`] per
    /// dim, 5 by default) held constant for [`Lookahead::horizon`] steps
    /// through the world model, the one whose highest predicted B along the
    /// way is lowest applied (ties to the lowest index). The previous
    /// decision's maneuver is kept unless another is lower by more than
    /// [`Lookahead::hysteresis`], so the backup does not switch its turn
    /// halfway. Inside the certified set (B(now) <= 0, during warm-up too);
    /// outside it only to finish a manoeuvre begun inside, for at most
    /// `horizon` steps, else π (the world model's ranking there undoes π's
    /// recovery, as with [`Backup::LeastViolating`]); π also where no rollout
    /// is finite. One step's B(next) condition
    /// cannot see that a state is only recoverable by a hard turn now: on the
    /// shipped Dubins bundle the least-violating backup flips from a right
    /// turn to π's left turn as B crosses 0 and runs into the obstacle
    /// (ARCHITECTURE.md, "The lookahead backup"). The default.
    ///
    /// With the bundle's maneuver values in use
    /// ([`MonitorConfig::maneuver_values`]) it ranks the bundle's maneuvers by
    /// their values instead (no rollouts; hysteresis [`VALUE_HYSTERESIS`]),
    /// finishes a maneuver outside the set while it ranks best, and decides
    /// outside the set in π's place unless the best value now and π's
    /// recovery are both at least κ (ARCHITECTURE.md, "Maneuver values").
    #[default]
    Lookahead,
}

impl Backup {
    /// Its name in records and options: `least_violating`, `policy` or `lookahead`.
    pub fn as_str(self) -> &'static str {
        match self {
            Backup::LeastViolating => "least_violating",
            Backup::Policy => "policy",
            Backup::Lookahead => "lookahead",
        }
    }
}

impl std::str::FromStr for Backup {
    type Err = String;
    /// `least_violating` (or `least-violating`), `policy` or `lookahead`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "least_violating" | "least-violating" => Ok(Backup::LeastViolating),
            "policy" => Ok(Backup::Policy),
            "lookahead" => Ok(Backup::Lookahead),
            _ => Err(format!(
                "unknown backup {s:?}: expected least_violating, policy or lookahead"
            )),
        }
    }
}

/// The rollouts of [`Backup::Lookahead`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lookahead {
    /// World-model steps per maneuver (`>= 1`; default 6, 0.3 s of Dubins).
    pub horizon: usize,
    /// How much lower (in B) another maneuver's score must be to replace the
    /// previous decision's maneuver (finite, `>= 0`; default 0.05).
    pub hysteresis: f32,
    /// Grid points per action dim of the maneuvers rolled out (a grid over
    /// the action box as the candidates', [`filter::grid`]; `>= 1` with
    /// `points^action_dim` at most [`MAX_LOOKAHEAD_MANEUVERS`]; default 5). The
    /// rollouts cost in proportion: on the shipped Dubins bundle 97 % of the
    /// maneuvers 21 points chose were a bound of the box, a lookahead step took
    /// 13 ms with 5 points against 38 ms with 21, and 5 of 1000 filtered
    /// reference episodes entered U against 4 (ARCHITECTURE.md, "The lookahead
    /// backup").
    pub points: usize,
}

impl Default for Lookahead {
    fn default() -> Self {
        Lookahead {
            horizon: 6,
            hysteresis: 0.05,
            points: 5,
        }
    }
}

/// How much higher another maneuver's value must be to replace the previous
/// decision's maneuver when the lookahead ranks by maneuver values (in the
/// values' unit, Dubins: metres): a tenth of the 0.1 m band of starts whose
/// better turn clears U narrowly, against about 0.01 m of the value model's
/// error (ARCHITECTURE.md, "Maneuver values").
pub const VALUE_HYSTERESIS: f32 = 0.01;

/// Most steps of one [`Lookahead`] rollout.
pub const MAX_LOOKAHEAD_HORIZON: usize = 1000;
/// Most maneuvers of one [`Lookahead`] (`points^action_dim`): every one is a
/// row of each rollout batch, built at once.
pub const MAX_LOOKAHEAD_MANEUVERS: usize = 1024;

/// Longest [`MonitorConfig::deadline`]: one day (a zero deadline, which every
/// step would miss, is refused as well).
pub const MAX_DEADLINE: Duration = Duration::from_secs(86_400);

/// Monitor configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorConfig {
    /// ONNX Runtime session settings.
    pub session: SessionOptions,
    /// Candidate grid points per action dim (default 21).
    pub grid_points: usize,
    /// Action applied on any failure; `None` = the centre of the action box.
    pub fallback_action: Option<Vec<f32>>,
    /// Behaviour with fewer than H observations.
    pub warm_up: WarmUp,
    /// What to apply when no candidate passes (default
    /// [`Backup::Lookahead`]).
    pub backup: Backup,
    /// The rollouts of [`Backup::Lookahead`] (unused by the other backups).
    pub lookahead: Lookahead,
    /// Deadline for one step, measured from the start of `observe` (see the
    /// module docs for where it is checked); `None` = no deadline. Positive
    /// and at most [`MAX_DEADLINE`].
    pub deadline: Option<Duration>,
    /// The margin ε of the robust check `B(next) + ε <= α·B(now)`; `None` =
    /// the bundle's ([`Manifest::epsilon`]). Must be finite and `>= 0`.
    pub epsilon: Option<f32>,
    /// Consecutive observations whose residual exceeds ε that raise
    /// `residual_alarm` (default 3, `>= 1`).
    pub residual_alarm_steps: usize,
    /// Use the bundle's maneuver values where it has them (default true;
    /// ARCHITECTURE.md, "Maneuver values"): [`Backup::Lookahead`] ranks their
    /// maneuvers by value instead of by rollouts, and an action passes only
    /// where the recovery at its prediction is at least the bundle's κ
    /// ([`crate::filter::Verdict::gated`]). False, or a bundle without them:
    /// the rollouts over the [`Lookahead::points`] grid, and no gate.
    pub maneuver_values: bool,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            session: SessionOptions::default(),
            grid_points: 21,
            fallback_action: None,
            warm_up: WarmUp::Pad,
            backup: Backup::Lookahead,
            lookahead: Lookahead::default(),
            deadline: None,
            epsilon: None,
            residual_alarm_steps: 3,
            maneuver_values: true,
        }
    }
}

/// Why a decision is what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reason {
    /// The nominal action passes the robust check; kept.
    NominalOk,
    /// The nominal failed; replaced by the nearest candidate that passes.
    NominalUnsafe,
    /// Neither the nominal nor any candidate passes; the bundle's policy π
    /// is applied (whether or not its own check passes).
    BackupPolicy,
    /// Neither the nominal nor any candidate passes; the candidate with the
    /// lowest predicted B(next), below π's, is applied (with
    /// [`Backup::LeastViolating`], inside the certified set only).
    BackupCandidate,
    /// Neither the nominal nor any candidate passes (or the history is still
    /// padded); the maneuver [`Backup::Lookahead`] chose is applied.
    BackupLookahead,
    /// Fallback: fewer than H observations (with [`WarmUp::Fallback`]).
    WarmingUp,
    /// Fallback: no observation yet (or none since [`Monitor::reset`]).
    NotObserved,
    /// Fallback: an input had the wrong size.
    InvalidInput,
    /// Fallback: an input (frame, proprio, nominal) was NaN or infinite.
    NonFiniteInput,
    /// Fallback: a model returned a NaN or infinite value (B now, or π's action).
    NonFiniteOutput,
    /// Fallback: ONNX Runtime failed.
    InferenceError,
    /// Fallback: the step took longer than the deadline.
    DeadlineMissed,
}

impl Reason {
    /// The snake_case reason code used in records.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::NominalOk => "nominal_ok",
            Reason::NominalUnsafe => "nominal_unsafe",
            Reason::BackupPolicy => "backup_policy",
            Reason::BackupCandidate => "backup_candidate",
            Reason::BackupLookahead => "backup_lookahead",
            Reason::WarmingUp => "warming_up",
            Reason::NotObserved => "not_observed",
            Reason::InvalidInput => "invalid_input",
            Reason::NonFiniteInput => "non_finite_input",
            Reason::NonFiniteOutput => "non_finite_output",
            Reason::InferenceError => "inference_error",
            Reason::DeadlineMissed => "deadline_missed",
        }
    }

    /// The kind of decision this reason makes.
    pub fn kind(self) -> DecisionKind {
        match self {
            Reason::NominalOk => DecisionKind::Kept,
            Reason::NominalUnsafe => DecisionKind::Overridden,
            Reason::BackupPolicy | Reason::BackupCandidate | Reason::BackupLookahead => {
                DecisionKind::Backup
            }
            _ => DecisionKind::Fallback,
        }
    }

    /// Whether this reason means the fallback action was applied.
    pub fn is_fallback(self) -> bool {
        self.kind() == DecisionKind::Fallback
    }

    fn of_error(e: &Error) -> Reason {
        match e {
            Error::InvalidInput {
                non_finite: true, ..
            } => Reason::NonFiniteInput,
            Error::InvalidInput { .. } => Reason::InvalidInput,
            _ => Reason::InferenceError,
        }
    }
}

/// The kind of decision (follows from its [`Reason`], see [`Reason::kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecisionKind {
    /// The nominal action was kept.
    Kept,
    /// The nominal was replaced by the nearest candidate that passes.
    Overridden,
    /// No candidate passes; the backup was applied ([`Backup`]: the
    /// lookahead's manoeuvre, π's action or the least-violating candidate).
    Backup,
    /// The fallback action.
    Fallback,
}

impl DecisionKind {
    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            DecisionKind::Kept => "kept",
            DecisionKind::Overridden => "overridden",
            DecisionKind::Backup => "backup",
            DecisionKind::Fallback => "fallback",
        }
    }
}

/// One step's decision: the action to apply, the verdict behind it and why.
///
/// Its `PartialEq` is derived: a decision holding NaN (`residual`, or a
/// verdict's `b_next`) is not equal to itself; compare records bit-wise or
/// through `Debug` where that matters.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Step counter (0-based, one per decision).
    pub step: u64,
    /// The action to apply (always in the box, always finite).
    pub action: Vec<f32>,
    /// Whether `action` is not the (clipped) nominal: for a kept nominal false;
    /// for a candidate or π's action, whether it differs from the nominal; for
    /// a fallback always true (the fallback replaces whatever the nominal was).
    pub overridden: bool,
    /// The verdict of `action`, when one was computed (never for a fallback;
    /// always for the others, and for π's action `ok` may be false).
    pub verdict: Option<Verdict>,
    /// Why.
    pub reason: Reason,
    /// The kind of decision: always `reason.kind()`, set with it.
    pub kind: DecisionKind,
    /// The nominal was outside the box and was clipped.
    pub nominal_clipped: bool,
    /// Fewer than H observations; the history was padded.
    pub warming_up: bool,
    /// B at the latest observation minus the B(next) predicted for the action
    /// applied before it (see the module docs); NaN when there is none.
    pub residual: f32,
    /// The residual has exceeded ε on `residual_alarm_steps` consecutive
    /// observations, this one included.
    pub residual_alarm: bool,
    /// A human-readable detail for fallbacks (the error message), else empty.
    pub detail: String,
}

/// The per-step record (step, B now, B next, ΔB, decision, reason, residual); NaN where not computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    /// Step counter.
    pub step: u64,
    /// B now.
    pub b_now: f32,
    /// B next of the applied action (NaN for a fallback: not computed).
    pub b_next: f32,
    /// ΔB.
    pub delta: f32,
    /// Decision kind.
    pub decision: DecisionKind,
    /// Reason code.
    pub reason: Reason,
    /// Nominal clipped.
    pub nominal_clipped: bool,
    /// Warming up.
    pub warming_up: bool,
    /// The residual of this observation (NaN when none).
    pub residual: f32,
    /// The residual alarm.
    pub residual_alarm: bool,
}

impl Decision {
    /// The record of this decision.
    pub fn record(&self) -> StepRecord {
        let (b_now, b_next, delta) = self.verdict.map_or((f32::NAN, f32::NAN, f32::NAN), |v| {
            (v.b_now, v.b_next, v.delta)
        });
        StepRecord {
            step: self.step,
            b_now,
            b_next,
            delta,
            decision: self.reason.kind(),
            reason: self.reason,
            nominal_clipped: self.nominal_clipped,
            warming_up: self.warming_up,
            residual: self.residual,
            residual_alarm: self.residual_alarm,
        }
    }
}

/// A world-model prediction for one action.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Next tokens `[T,D]`.
    pub tokens: Vec<f32>,
    /// Next proprio `[P]`.
    pub proprio: Vec<f32>,
}

struct Entry {
    z: Vec<f32>,
    p: Vec<f32>,
    a: Option<Vec<f32>>,
}

/// The run-time safety monitor of one bundle.
pub struct Monitor {
    models: Models,
    cfg: MonitorConfig,
    fallback: Vec<f32>,
    candidates: Vec<f32>,
    /// The maneuvers of [`Backup::Lookahead`] (flat `[K, A]`).
    maneuvers: Vec<f32>,
    /// Oldest first; at most H entries.
    hist: std::collections::VecDeque<Entry>,
    b_now: f32,
    policy_cache: Option<Vec<f32>>,
    obs_error: Option<(Reason, String)>,
    t_start: Option<Instant>,
    step: u64,
    // scratch
    buf_z: Vec<f32>,
    buf_a: Vec<f32>,
    buf_p: Vec<f32>,
    out_b: Vec<f32>,
    /// The rows of the candidate batch (nominal, candidates, π).
    batch: Vec<f32>,
    spare: Vec<Entry>,
    /// The last single-action verdict for the current observation, keyed by
    /// the action's exact bits (`check(a)` then `filter(a)` evaluates once).
    memo: Option<(Vec<u32>, Verdict)>,
    /// The world model's context of the current (full) history, computed at
    /// the first check after an observation ([`Models::context`]).
    context: Option<Context>,
    /// Row map of the candidates onto the one history (all zeros).
    rows: Vec<usize>,
    /// The margin ε in force.
    epsilon: f32,
    /// B(next) predicted for the action the last decision applied, until the
    /// next observation consumes it.
    predicted: Option<f32>,
    /// The residual of the latest observation (NaN when none).
    residual: f32,
    /// Consecutive observations whose residual exceeded ε.
    residual_run: usize,
    /// The last decision applied an action other than the nominal (a
    /// candidate or π's), so the next filter checks the nominal inside the
    /// candidate batch ([`Monitor::choose`]).
    rejected_last: bool,
    /// The maneuver the last decision applied ([`Backup::Lookahead`]).
    maneuver: Option<usize>,
    /// Consecutive lookahead decisions made outside the certified set.
    outside_run: usize,
    /// The bundle's maneuver values are in use: their margin κ
    /// ([`MonitorConfig::maneuver_values`]).
    value_margin: Option<f32>,
    /// The maneuver values at the latest observation, once asked for.
    value_now: Option<Vec<f32>>,
    /// The recovery of each row of the last prediction batch (empty without
    /// maneuver values).
    out_r: Vec<f32>,
    /// Scratch of the maneuver values.
    buf_v: Vec<f32>,
}

/// A failed step: the fallback's reason and detail.
struct Fail {
    reason: Reason,
    detail: String,
}

impl Fail {
    fn new(reason: Reason, detail: impl Into<String>) -> Fail {
        Fail {
            reason,
            detail: detail.into(),
        }
    }

    fn inference(e: &Error) -> Fail {
        Fail::new(Reason::InferenceError, e.to_string())
    }
}

/// The action a decision applies, with its verdict and reason.
struct Chosen {
    action: Vec<f32>,
    verdict: Verdict,
    reason: Reason,
    /// The index of a [`Backup::Lookahead`] maneuver in its grid.
    maneuver: Option<usize>,
}

/// What one candidate batch gives [`Monitor::choose`].
struct Batch {
    /// The nominal's verdict, when its row rode in the batch.
    nominal: Option<Verdict>,
    /// The nearest passing candidate.
    nearest: Option<Chosen>,
    /// With none passing, the candidate with the lowest finite B(next).
    least: Option<Chosen>,
}

impl std::fmt::Debug for Monitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Monitor")
            .field("models", &self.models)
            .field("config", &self.cfg)
            .field("observations", &self.hist.len())
            .field("step", &self.step)
            .finish()
    }
}

/// Drop the first `new.len()` values of `row` and append `new` (one history
/// slot out, the next in).
fn shift(row: &mut [f32], new: &[f32]) {
    let n = new.len().min(row.len());
    row.rotate_left(n);
    let len = row.len();
    row[len - n..].copy_from_slice(&new[..n]);
}

fn check_finite(what: &str, x: &[f32]) -> Result<()> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::non_finite_input(
            what,
            "contains non-finite values (NaN or Inf)",
        ))
    }
}

/// What [`checked_config`] resolves.
struct Resolved {
    fallback: Vec<f32>,
    epsilon: f32,
}

/// Checks `cfg` against the bundle's manifest; returns the fallback action
/// and the margin ε in force.
fn checked_config(cfg: &MonitorConfig, m: &Manifest) -> Result<Resolved> {
    let fallback = match &cfg.fallback_action {
        None => m
            .action_low
            .iter()
            .zip(&m.action_high)
            .map(|(l, h)| 0.5 * (l + h))
            .collect(),
        Some(f) => {
            if f.len() != m.action_dim {
                return Err(Error::Config {
                    field: "fallback_action",
                    reason: format!(
                        "has {} values, the bundle's action_dim is {}",
                        f.len(),
                        m.action_dim
                    ),
                });
            }
            let inside = f
                .iter()
                .zip(m.action_low.iter().zip(&m.action_high))
                .all(|(x, (l, h))| x.is_finite() && x >= l && x <= h);
            if !inside {
                return Err(Error::Config {
                    field: "fallback_action",
                    reason: "must be finite and inside the action box".into(),
                });
            }
            f.clone()
        }
    };
    if cfg.grid_points == 0
        || cfg.grid_points.saturating_pow(m.action_dim as u32) > MAX_CHECK_ACTIONS
    {
        return Err(Error::Config {
            field: "grid_points",
            reason: format!("must be >= 1 with grid_points^action_dim <= {MAX_CHECK_ACTIONS}"),
        });
    }
    if cfg.session.intra_threads == 0 || cfg.session.intra_threads > 256 {
        return Err(Error::Config {
            field: "session.intra_threads",
            reason: "must be in 1..=256".into(),
        });
    }
    if cfg.session.inter_threads == 0 || cfg.session.inter_threads > 256 {
        return Err(Error::Config {
            field: "session.inter_threads",
            reason: "must be in 1..=256".into(),
        });
    }
    let la = cfg.lookahead;
    if la.horizon == 0 || la.horizon > MAX_LOOKAHEAD_HORIZON {
        return Err(Error::Config {
            field: "lookahead.horizon",
            reason: format!("must be in 1..={MAX_LOOKAHEAD_HORIZON}, got {}", la.horizon),
        });
    }
    if la.points == 0 || la.points.saturating_pow(m.action_dim as u32) > MAX_LOOKAHEAD_MANEUVERS {
        return Err(Error::Config {
            field: "lookahead.points",
            reason: format!(
                "must be >= 1 with points^action_dim <= {MAX_LOOKAHEAD_MANEUVERS}, got {}",
                la.points
            ),
        });
    }
    if !(la.hysteresis.is_finite() && la.hysteresis >= 0.0) {
        return Err(Error::Config {
            field: "lookahead.hysteresis",
            reason: format!("must be finite and >= 0, got {}", la.hysteresis),
        });
    }
    let epsilon = match cfg.epsilon {
        None => m.epsilon(),
        Some(e) if e.is_finite() && e >= 0.0 => e,
        Some(e) => {
            return Err(Error::Config {
                field: "epsilon",
                reason: format!("must be finite and >= 0, got {e}"),
            })
        }
    };
    if let Some(d) = cfg.deadline {
        if d.is_zero() || d > MAX_DEADLINE {
            return Err(Error::Config {
                field: "deadline",
                reason: format!(
                    "must be positive and at most {} s (one day), got {d:?}",
                    MAX_DEADLINE.as_secs()
                ),
            });
        }
    }
    if cfg.residual_alarm_steps == 0 {
        return Err(Error::Config {
            field: "residual_alarm_steps",
            reason: "must be >= 1".into(),
        });
    }
    Ok(Resolved { fallback, epsilon })
}

impl Monitor {
    /// Load a bundle with the process-wide runtime ([`Runtime::get`]) and the default config.
    pub fn load(bundle: impl AsRef<std::path::Path>) -> Result<Monitor> {
        Self::load_with(bundle, MonitorConfig::default())
    }

    /// Load a bundle with the process-wide runtime and `cfg`.
    pub fn load_with(bundle: impl AsRef<std::path::Path>, cfg: MonitorConfig) -> Result<Monitor> {
        let b = Bundle::open(bundle)?;
        // a bad config is reported as such, even where ONNX Runtime is missing
        checked_config(&cfg, &b.manifest)?;
        let rt = Runtime::get()?;
        Self::from_bundle(&rt, &b, cfg)
    }

    /// Build a monitor from an opened bundle and a runtime.
    pub fn from_bundle(runtime: &Runtime, bundle: &Bundle, cfg: MonitorConfig) -> Result<Monitor> {
        let m = &bundle.manifest;
        let Resolved { fallback, epsilon } = checked_config(&cfg, m)?;
        let candidates = filter::grid(&m.action_low, &m.action_high, cfg.grid_points);
        let values = m.maneuver_values.as_ref().filter(|_| cfg.maneuver_values);
        let maneuvers = match values {
            Some(v) => v.actions.clone(),
            None => filter::grid(&m.action_low, &m.action_high, cfg.lookahead.points),
        };
        let value_margin = values.map(|v| v.margin);
        let models = Models::load(runtime, bundle, &cfg.session)?;
        Ok(Monitor {
            models,
            fallback,
            candidates,
            maneuvers,
            hist: std::collections::VecDeque::with_capacity(m.history + 1),
            b_now: f32::NAN,
            policy_cache: None,
            obs_error: None,
            t_start: None,
            step: 0,
            buf_z: Vec::new(),
            buf_a: Vec::new(),
            buf_p: Vec::new(),
            out_b: Vec::new(),
            batch: Vec::new(),
            spare: Vec::new(),
            memo: None,
            context: None,
            rows: Vec::new(),
            epsilon,
            predicted: None,
            residual: f32::NAN,
            residual_run: 0,
            rejected_last: false,
            maneuver: None,
            outside_run: 0,
            value_margin,
            value_now: None,
            out_r: Vec::new(),
            buf_v: Vec::new(),
            cfg,
        })
    }

    /// The bundle's maneuver values when this monitor uses them
    /// ([`MonitorConfig::maneuver_values`] and a bundle that has them).
    pub fn maneuver_values(&self) -> Option<&crate::bundle::ManeuverValues> {
        self.value_margin
            .and(self.models.manifest().maneuver_values.as_ref())
    }

    /// The bundle's manifest.
    pub fn manifest(&self) -> &Manifest {
        self.models.manifest()
    }

    /// The configuration.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// The margin ε of the robust check in force (the configured one, else
    /// the bundle's).
    pub fn epsilon(&self) -> f32 {
        self.epsilon
    }

    /// The residual of the latest observation (see the module docs; NaN when none).
    pub fn residual(&self) -> f32 {
        self.residual
    }

    /// Whether the residual alarm is raised at the latest observation.
    pub fn residual_alarm(&self) -> bool {
        self.residual_run >= self.cfg.residual_alarm_steps
    }

    /// The fallback action.
    pub fn fallback_action(&self) -> &[f32] {
        &self.fallback
    }

    /// The candidate grid, flat `[K, A]`.
    pub fn candidates(&self) -> &[f32] {
        &self.candidates
    }

    /// Direct access to the models, for batched evaluation.
    pub fn models_mut(&mut self) -> &mut Models {
        &mut self.models
    }

    /// Number of observations held (at most H).
    pub fn observations(&self) -> usize {
        self.hist.len()
    }

    /// Forget the history and the residual state (e.g. at an episode
    /// boundary); the step counter continues.
    pub fn reset(&mut self) {
        while let Some(e) = self.hist.pop_front() {
            self.spare.push(e);
        }
        self.b_now = f32::NAN;
        self.policy_cache = None;
        self.memo = None;
        self.context = None;
        self.obs_error = None;
        self.t_start = None;
        self.predicted = None;
        self.residual = f32::NAN;
        self.residual_run = 0;
        self.rejected_last = false;
        self.maneuver = None;
        self.outside_run = 0;
        self.value_now = None;
    }

    /// Observe a frame (`uint8 [S,S,3]`, row-major RGB) and the proprioception (`[P]`).
    ///
    /// On error the history is unchanged and the next [`Monitor::filter`]
    /// returns the fallback action with the error's reason.
    pub fn observe(&mut self, frame: &[u8], proprio: &[f32]) -> Result<()> {
        self.t_start = Some(Instant::now());
        self.memo = None;
        self.context = None;
        let r = self.observe_inner(frame, proprio);
        self.obs_error = r
            .as_ref()
            .err()
            .map(|e| (Reason::of_error(e), e.to_string()));
        self.note_residual(r.is_ok());
        r
    }

    /// Updates the residual and its run for an observation that arrived
    /// (`observed`: it succeeded and `b_now` is its B).
    fn note_residual(&mut self, observed: bool) {
        let predicted = self.predicted.take();
        self.residual = match predicted {
            Some(p) if observed => self.b_now - p,
            _ => f32::NAN,
        };
        // NaN never exceeds: it breaks the run
        self.residual_run = if self.residual > self.epsilon {
            self.residual_run.saturating_add(1)
        } else {
            0
        };
    }

    /// Marks the observation of this step as failed with `e` (the next
    /// [`Monitor::filter`] falls back with its reason); returns `e`.
    fn refuse_observation(&mut self, e: Error) -> Error {
        self.t_start = Some(Instant::now());
        self.memo = None;
        self.obs_error = Some((Reason::of_error(&e), e.to_string()));
        self.note_residual(false);
        e
    }

    /// Record an observation that the caller refused before [`Monitor::observe`]
    /// could see it (a binding that checks an array's shape, say): as for a
    /// failed `observe`, the history is unchanged and the next
    /// [`Monitor::filter`] returns the fallback action, here with reason
    /// `invalid_input` and this error's text. Returns the error.
    pub fn reject_observation(&mut self, what: &str, reason: impl Into<String>) -> Error {
        self.refuse_observation(Error::input(what, reason))
    }

    /// Observe a frame given as floats that carry uint8 values: whole numbers
    /// in `[0, 255]`. NaN/Inf, out-of-range or fractional values are an error, so
    /// a frame scaled to `[0, 1]` is refused instead of being read as a
    /// nearly black image.
    pub fn observe_f32(&mut self, frame: &[f32], proprio: &[f32]) -> Result<()> {
        let check = (|| {
            check_finite("frame", frame)?;
            if let Some(&v) = frame
                .iter()
                .find(|&&v| !(0.0..=255.0).contains(&v) || v.fract() != 0.0)
            {
                return Err(Error::input(
                    "frame",
                    format!(
                        "values must be whole numbers in [0, 255] (uint8 RGB), got {v}; \
                         a frame scaled to [0, 1] must be multiplied by 255 and rounded first"
                    ),
                ));
            }
            Ok(frame.iter().map(|&v| v as u8).collect::<Vec<u8>>())
        })();
        match check {
            Ok(bytes) => self.observe(&bytes, proprio),
            Err(e) => Err(self.refuse_observation(e)),
        }
    }

    fn observe_inner(&mut self, frame: &[u8], proprio: &[f32]) -> Result<()> {
        let m = self.models.manifest();
        let (flen, p, h) = (m.frame_len(), m.proprio_dim, m.history);
        let s = m.frame_size;
        if frame.len() != flen {
            return Err(Error::input(
                "frame",
                format!(
                    "has {} bytes, expected {s}x{s}x3 = {flen} (uint8 RGB, row-major)",
                    frame.len()
                ),
            ));
        }
        if proprio.len() != p {
            return Err(Error::input(
                "proprio",
                format!("has {} values, expected {p}", proprio.len()),
            ));
        }
        check_finite("proprio", proprio)?;
        let mut e = self.spare.pop().unwrap_or(Entry {
            z: Vec::new(),
            p: Vec::new(),
            a: None,
        });
        if let Err(err) = self.models.encode_into(frame, 1, &mut e.z) {
            self.spare.push(e);
            return Err(err);
        }
        e.p.clear();
        e.p.extend_from_slice(proprio);
        e.a = None;
        if let Err(err) = self.models.barrier_into(&e.z, &e.p, 1, &mut self.out_b) {
            self.spare.push(e);
            return Err(err);
        }
        let b = self.out_b.first().copied().unwrap_or(f32::NAN);
        // the previous observation got no action: assume the fallback was applied
        if let Some(last) = self.hist.back_mut() {
            if last.a.is_none() {
                last.a = Some(self.fallback.clone());
            }
        }
        self.hist.push_back(e);
        while self.hist.len() > h {
            if let Some(old) = self.hist.pop_front() {
                self.spare.push(old);
            }
        }
        self.b_now = b;
        self.policy_cache = None;
        self.value_now = None;
        Ok(())
    }

    fn require_observation(&self) -> Result<()> {
        if let Some((reason, msg)) = &self.obs_error {
            let msg = format!("the last observe failed: {msg}");
            return Err(match reason {
                Reason::NonFiniteInput => Error::non_finite_input("observation", msg),
                _ => Error::input("observation", msg),
            });
        }
        if self.hist.is_empty() {
            return Err(Error::input(
                "observation",
                "no observation yet: call observe first",
            ));
        }
        Ok(())
    }

    /// B(z_t, p_t) of the latest observation.
    pub fn barrier(&self) -> Result<f32> {
        self.require_observation()?;
        Ok(self.b_now)
    }

    /// π(z_t, p_t) of the latest observation (`[A]`).
    pub fn policy_action(&mut self) -> Result<Vec<f32>> {
        self.require_observation()?;
        if let Some(a) = &self.policy_cache {
            return Ok(a.clone());
        }
        let Some(last) = self.hist.back() else {
            return Err(Error::input("observation", "no observation yet"));
        };
        let a = self.models.policy(&last.z, &last.p, 1)?;
        self.policy_cache = Some(a.clone());
        Ok(a)
    }

    /// Record the action applied after the latest observation (the filter does this itself).
    pub fn commit(&mut self, action: &[f32]) -> Result<()> {
        self.require_observation()?;
        self.check_action("action", action)?;
        if let Some(last) = self.hist.back_mut() {
            last.a = Some(action.to_vec());
        }
        self.memo = None;
        // the caller's action has no verdict of the monitor's: no residual next
        self.predicted = None;
        Ok(())
    }

    fn check_action(&self, what: &str, a: &[f32]) -> Result<()> {
        let ad = self.models.manifest().action_dim;
        if a.len() != ad {
            return Err(Error::input(
                what,
                format!("has {} values, expected {ad}", a.len()),
            ));
        }
        check_finite(what, a)
    }

    /// Fill the scratch buffers with `k` copies of the history, the last action
    /// slot of copy `i` being `actions[i]`.
    fn build_batch(&mut self, actions: &[f32], k: usize) {
        let m = self.models.manifest();
        let (h, a, p, ld) = (m.history, m.action_dim, m.proprio_dim, m.latent_len());
        let n = self.hist.len();
        self.buf_z.clear();
        self.buf_a.clear();
        self.buf_p.clear();
        for c in 0..k {
            let cand = &actions[c * a..(c + 1) * a];
            for slot in 0..h {
                // slots 0..h-n are padding (repeat the oldest entry)
                let idx = (slot + n).saturating_sub(h);
                let e = &self.hist[idx.min(n - 1)];
                if c == 0 {
                    // z and p do not depend on the candidate: build once, copy below
                    self.buf_z.extend_from_slice(&e.z[..ld]);
                    self.buf_p.extend_from_slice(&e.p[..p]);
                }
                let is_current = idx == n - 1;
                match (&e.a, is_current) {
                    (_, true) => self.buf_a.extend_from_slice(cand),
                    (Some(act), false) => self.buf_a.extend_from_slice(act),
                    (None, false) => self.buf_a.extend_from_slice(&self.fallback),
                }
            }
        }
        let (zl, pl) = (self.buf_z.len(), self.buf_p.len());
        for _ in 1..k {
            self.buf_z.extend_from_within(..zl);
            self.buf_p.extend_from_within(..pl);
        }
    }

    /// Verdicts of `k` actions (flat `[k, A]`), batched (see [`Monitor::check`]
    /// for why a verdict is the same bits whatever the batch). `k` is at most
    /// [`MAX_CHECK_ACTIONS`], checked before anything is allocated; `k = 0`
    /// gives no verdicts. The history is copied for at most a bounded group
    /// of actions at a time, so memory does not grow with `k` beyond the
    /// verdicts.
    pub fn check_many(&mut self, actions: &[f32], k: usize) -> Result<Vec<Verdict>> {
        self.require_observation()?;
        let ad = self.models.manifest().action_dim;
        if k > MAX_CHECK_ACTIONS {
            return Err(Error::input(
                "actions",
                format!("{k} actions in one call, at most {MAX_CHECK_ACTIONS}"),
            ));
        }
        if Some(actions.len()) != k.checked_mul(ad) {
            return Err(Error::input(
                "actions",
                format!("has {} values, expected k*{ad} with k = {k}", actions.len()),
            ));
        }
        check_finite("actions", actions)?;
        if k == 0 {
            return Ok(Vec::new());
        }
        self.eval(actions, k)
    }

    fn eval(&mut self, actions: &[f32], k: usize) -> Result<Vec<Verdict>> {
        if k == 1 {
            return self.eval_one(actions).map(|v| vec![v]);
        }
        self.predict_barrier(actions, k)?;
        Ok((0..self.out_b.len())
            .map(|i| self.verdict_of_row(i))
            .collect())
    }

    /// The verdict of row `i` of the last prediction batch (`out_b`, and
    /// `out_r` with maneuver values).
    fn verdict_of_row(&self, i: usize) -> Verdict {
        let (alpha, eps) = (self.models.manifest().alpha, self.epsilon);
        let b = self.out_b.get(i).copied().unwrap_or(f32::NAN);
        let v = Verdict::new(self.b_now, b, alpha, eps);
        match self.value_margin {
            Some(kappa) => v.gated(self.out_r.get(i).copied().unwrap_or(f32::NAN), kappa),
            None => v,
        }
    }

    /// B at the world model's prediction for each of `k` candidate actions,
    /// into `out_b`.
    ///
    /// A full history goes through [`Models::context`] once per observation
    /// and [`Models::step_barrier_into`] per batch: with the split dynamics
    /// (format version 2) only the last frame runs per candidate. A padded
    /// history (fewer than H observations) goes through the full graph,
    /// because its padded slots may repeat the current observation, whose
    /// action is the candidate (`docs/monitor.md`, "Warm-up").
    fn predict_barrier(&mut self, actions: &[f32], k: usize) -> Result<()> {
        if self.hist.len() < self.models.manifest().history {
            return self.predict_barrier_padded(actions, k);
        }
        self.ensure_context()?;
        self.rows.resize(k, 0);
        let Some(ctx) = &self.context else {
            return Err(Error::input("observation", "no observation yet"));
        };
        if self.value_margin.is_some() {
            let (rows, b, r) = (&self.rows[..k], &mut self.out_b, &mut self.out_r);
            return self
                .models
                .step_barrier_recovery_into(ctx, rows, actions, b, r);
        }
        self.models
            .step_barrier_into(ctx, &self.rows[..k], actions, &mut self.out_b)
    }

    /// The context of the current full history, computed once per observation.
    fn ensure_context(&mut self) -> Result<()> {
        if self.context.is_some() {
            return Ok(());
        }
        let m = self.models.manifest();
        let (a, p, ld) = (m.action_dim, m.proprio_dim, m.latent_len());
        self.buf_z.clear();
        self.buf_a.clear();
        self.buf_p.clear();
        let n = self.hist.len();
        for (i, e) in self.hist.iter().enumerate() {
            self.buf_z.extend_from_slice(&e.z[..ld]);
            self.buf_p.extend_from_slice(&e.p[..p]);
            if i + 1 < n {
                let act = e.a.as_deref().unwrap_or(&self.fallback);
                self.buf_a.extend_from_slice(&act[..a]);
            }
        }
        let ctx = self
            .models
            .context(&self.buf_z, &self.buf_a, &self.buf_p, 1)?;
        self.context = Some(ctx);
        Ok(())
    }

    /// [`Monitor::predict_barrier`] of a padded history: batched full-graph
    /// runs over groups of a multiple of [`CHUNK_ROWS`] actions whose copies
    /// of the history stay within a fixed budget.
    fn predict_barrier_padded(&mut self, actions: &[f32], k: usize) -> Result<()> {
        let m = self.models.manifest();
        let ad = m.action_dim;
        let row = (m.history * m.latent_len()).max(1);
        let group = ((GROUP_FLOATS / row) / CHUNK_ROWS).max(1) * CHUNK_ROWS;
        let mut all = Vec::with_capacity(k);
        let (mut b, mut rec, mut all_r) = (Vec::new(), Vec::new(), Vec::new());
        for g in (0..k).step_by(group) {
            let r = group.min(k - g);
            self.build_batch(&actions[g * ad..(g + r) * ad], r);
            let (mut zn, mut pn) = (Vec::new(), Vec::new());
            self.models.dynamics_full_into(
                &self.buf_z,
                &self.buf_a,
                &self.buf_p,
                r,
                &mut zn,
                &mut pn,
            )?;
            self.models.barrier_into(&zn, &pn, r, &mut b)?;
            all.extend_from_slice(&b);
            if self.value_margin.is_some() {
                let v = &mut self.buf_v;
                self.models.recovery_into(&zn, &pn, r, v, &mut rec)?;
                all_r.extend_from_slice(&rec);
            }
        }
        self.out_b = all;
        self.out_r = all_r;
        Ok(())
    }

    /// The verdict of one action, memoised for the current observation by
    /// the action's exact bits (every model run has the same shape, see
    /// [`crate::models`], so the value is the one a batch would give and
    /// reuse changes nothing).
    fn eval_one(&mut self, action: &[f32]) -> Result<Verdict> {
        if let Some(v) = self.memoised(action) {
            return Ok(v);
        }
        self.predict_barrier(action, 1)?;
        let v = self.verdict_of_row(0);
        let bits = match self.memo.take() {
            Some((mut bits, _)) => {
                bits.clear();
                bits.extend(action.iter().map(|a| a.to_bits()));
                bits
            }
            None => action.iter().map(|a| a.to_bits()).collect(),
        };
        self.memo = Some((bits, v));
        Ok(v)
    }

    /// The memoised verdict of `action` at the current observation, if any.
    fn memoised(&self, action: &[f32]) -> Option<Verdict> {
        let (bits, v) = self.memo.as_ref()?;
        let same =
            bits.len() == action.len() && bits.iter().zip(action).all(|(b, a)| *b == a.to_bits());
        same.then_some(*v)
    }

    /// The verdict of one action.
    ///
    /// Batch invariant: it is the same bits as the action's verdict in any
    /// [`Monitor::check_many`] call and as the verdict [`Monitor::filter`]
    /// records when it applies the action (every model run has
    /// [`CHUNK_ROWS`] rows, see [`crate::models`]).
    pub fn check(&mut self, action: &[f32]) -> Result<Verdict> {
        // the caller's own input first, then the monitor's state
        self.check_action("action", action)?;
        self.require_observation()?;
        self.eval_one(action)
    }

    /// The world model's prediction for one action.
    pub fn predict(&mut self, action: &[f32]) -> Result<Prediction> {
        // the caller's own input first, then the monitor's state
        self.check_action("action", action)?;
        self.require_observation()?;
        let (mut z, mut p) = (Vec::new(), Vec::new());
        if self.hist.len() < self.models.manifest().history {
            self.build_batch(action, 1);
            let (bz, ba, bp) = (&self.buf_z, &self.buf_a, &self.buf_p);
            self.models
                .dynamics_full_into(bz, ba, bp, 1, &mut z, &mut p)?;
        } else {
            self.ensure_context()?;
            if let Some(ctx) = &self.context {
                self.models.step_into(ctx, &[0], action, &mut z, &mut p)?;
            }
        }
        Ok(Prediction {
            tokens: z,
            proprio: p,
        })
    }

    /// A decision of `reason` applying `action`, with the step's flags.
    fn decision(
        &self,
        action: Vec<f32>,
        verdict: Option<Verdict>,
        reason: Reason,
        overridden: bool,
        clipped: bool,
        detail: String,
    ) -> Decision {
        Decision {
            step: self.step,
            action,
            overridden,
            verdict,
            reason,
            kind: reason.kind(),
            nominal_clipped: clipped,
            warming_up: self.hist.len() < self.models.manifest().history,
            residual: self.residual,
            residual_alarm: self.residual_alarm(),
            detail,
        }
    }

    /// Applies the fallback action (committed; no verdict, so no residual next).
    fn fallback_decision(&mut self, f: Fail, clipped: bool) -> Decision {
        let action = self.fallback.clone();
        if let Some(last) = self.hist.back_mut() {
            last.a = Some(action.clone());
        }
        self.predicted = None;
        self.maneuver = None;
        self.outside_run = 0;
        let d = self.decision(action, None, f.reason, true, clipped, f.detail);
        self.finish(d)
    }

    /// `Err` when the step started longer ago than the deadline.
    fn deadline(&self, at: &str) -> std::result::Result<(), Fail> {
        let (Some(dl), Some(t0)) = (self.cfg.deadline, self.t_start) else {
            return Ok(());
        };
        let el = t0.elapsed();
        if el > dl {
            let msg = format!("step took {el:?} > deadline {dl:?} ({at})");
            return Err(Fail::new(Reason::DeadlineMissed, msg));
        }
        Ok(())
    }

    fn finish(&mut self, d: Decision) -> Decision {
        self.rejected_last = !d.warming_up
            && matches!(
                d.reason,
                Reason::NominalUnsafe | Reason::BackupPolicy | Reason::BackupCandidate
            );
        self.step += 1;
        self.t_start = None;
        d
    }

    /// Filter a nominal action (see the module docs for the order). Never
    /// fails; the chosen action is committed as the action applied after the
    /// latest observation. Call it once per observation: a second call
    /// replaces the committed action and counts as another step.
    pub fn filter(&mut self, nominal: &[f32]) -> Decision {
        let mut nom = match self.admit(nominal) {
            Ok(n) => n,
            Err(f) => return self.fallback_decision(f, false),
        };
        let m = self.models.manifest();
        let clipped = filter::clip(&mut nom, &m.action_low, &m.action_high);
        match self.choose(&nom) {
            Ok(c) => self.apply(c, &nom, clipped),
            Err(f) => self.fallback_decision(f, clipped),
        }
    }

    /// The decision for a nominal the caller could not read at all (a
    /// binding's conversion failure, say): the fallback action with
    /// [`Reason::InvalidInput`] and `detail`, as [`Monitor::filter`] answers a
    /// nominal of the wrong size; a refused or missing observation is reported
    /// first, as there.
    pub fn refuse_nominal(&mut self, detail: impl Into<String>) -> Decision {
        let f = match self.admit_state() {
            Err(f) => f,
            Ok(()) => Fail::new(Reason::InvalidInput, detail),
        };
        self.fallback_decision(f, false)
    }

    /// The state checks before any choice: an observation exists and was not
    /// refused.
    fn admit_state(&self) -> std::result::Result<(), Fail> {
        if let Some((reason, msg)) = &self.obs_error {
            return Err(Fail::new(*reason, msg.clone()));
        }
        if self.hist.is_empty() {
            return Err(Fail::new(Reason::NotObserved, "no observation yet"));
        }
        Ok(())
    }

    /// The state and input checks before any choice: [`Monitor::admit_state`],
    /// and the nominal has the right size and is finite.
    fn admit(&self, nominal: &[f32]) -> std::result::Result<Vec<f32>, Fail> {
        self.admit_state()?;
        let ad = self.models.manifest().action_dim;
        if nominal.len() != ad {
            let msg = format!("nominal has {} values, expected {ad}", nominal.len());
            return Err(Fail::new(Reason::InvalidInput, msg));
        }
        if nominal.iter().any(|x| !x.is_finite()) {
            return Err(Fail::new(
                Reason::NonFiniteInput,
                "nominal contains NaN or Inf",
            ));
        }
        Ok(nominal.to_vec())
    }

    /// The choice order on the clipped nominal `nom`: the nominal, the
    /// nearest passing candidate, the backup ([`Backup`]).
    fn choose(&mut self, nom: &[f32]) -> std::result::Result<Chosen, Fail> {
        let h = self.models.manifest().history;
        if self.hist.len() < h && self.cfg.warm_up == WarmUp::Fallback {
            let msg = format!("{} of {h} observations", self.hist.len());
            return Err(Fail::new(Reason::WarmingUp, msg));
        }
        if !self.b_now.is_finite() {
            let msg = format!("B(now) = {}", self.b_now);
            return Err(Fail::new(Reason::NonFiniteOutput, msg));
        }
        if self.hist.len() < h {
            // a padded history is outside what epsilon was calibrated on and what
            // verify checks; pi's certificate reads only (z_t, p_t)
            self.deadline("before the backup policy")?;
            if self.looks_ahead() {
                return self.lookahead();
            }
            return self.policy_or_lookahead();
        }
        // after a refusal the nominal rides in the candidate batch, which it will
        // probably need (one run fewer when it fails again, the same verdicts
        // either way), unless it was already checked at this observation
        let in_batch = self.rejected_last && self.memoised(nom).is_none();
        if !in_batch {
            self.deadline("before the nominal's check")?;
            let v = self.eval_one(nom).map_err(|e| Fail::inference(&e))?;
            if v.ok {
                return Ok(Self::nominal(nom, v));
            }
        }
        self.deadline("before the candidate batch")?;
        let Batch {
            nominal,
            nearest,
            least,
        } = self.candidate_batch(nom, in_batch)?;
        if let Some(v) = nominal.filter(|v| v.ok) {
            return Ok(Self::nominal(nom, v));
        }
        if let Some(c) = nearest {
            return Ok(c);
        }
        self.deadline("before the backup policy")?;
        if self.looks_ahead() {
            return self.lookahead();
        }
        if self.cfg.backup == Backup::Lookahead {
            return self.policy_or_lookahead();
        }
        let pi = self.backup();
        match (self.cfg.backup, least, pi) {
            // the candidate only when it is predicted strictly lower than pi's
            // action (or pi's prediction is not finite); a failing pi stays a
            // failure (the fallback), not a reason to trust the rest of the bundle
            (Backup::LeastViolating, Some(c), Ok(p))
                if filter::backup_takes_candidate(
                    self.b_now,
                    c.verdict.b_next,
                    p.verdict.b_next,
                ) =>
            {
                Ok(c)
            }
            (_, _, pi) => pi,
        }
    }

    fn nominal(nom: &[f32], verdict: Verdict) -> Chosen {
        Chosen {
            action: nom.to_vec(),
            verdict,
            reason: Reason::NominalOk,
            maneuver: None,
        }
    }

    /// One batched call over the candidates: the nominal's verdict (with
    /// `with_nominal`, its row goes first), the nearest passing candidate,
    /// and the candidate with the lowest finite B(next) (the least-violating
    /// backup's, [`Reason::BackupCandidate`]).
    ///
    /// When the batch's last chunk has room, π's action rides along as one
    /// more row and its verdict is memoised, so a backup that follows costs
    /// no run of its own. Every verdict is the same bits as the action's
    /// verdict asked alone (batch invariance, [`crate::models`]).
    fn candidate_batch(
        &mut self,
        nom: &[f32],
        with_nominal: bool,
    ) -> std::result::Result<Batch, Fail> {
        let ad = self.models.manifest().action_dim.max(1);
        let k = self.candidates.len() / ad;
        let first = usize::from(with_nominal);
        let mut rows = std::mem::take(&mut self.batch);
        rows.clear();
        if with_nominal {
            rows.extend_from_slice(nom);
        }
        rows.extend_from_slice(&self.candidates);
        let pi = match (first + k) % CHUNK_ROWS {
            0 => None,
            _ => self.backup_action().ok(),
        };
        if let Some(a) = &pi {
            rows.extend_from_slice(a);
        }
        let res = self.eval(&rows, first + k + usize::from(pi.is_some()));
        self.batch = rows;
        let vs = res.map_err(|e| Fail::inference(&e))?;
        if let (Some(a), Some(v)) = (&pi, vs.get(first + k)) {
            self.memo = Some((a.iter().map(|x| x.to_bits()).collect(), *v));
        }
        let cands = &self.candidates;
        let pick = |i: usize, cv: &[Verdict], reason| Chosen {
            action: cands[i * ad..(i + 1) * ad].to_vec(),
            verdict: cv[i],
            reason,
            maneuver: None,
        };
        let cv = vs.get(first..first + k).unwrap_or(&[]);
        let nearest =
            filter::nearest_passing(nom, cands, cv).map(|i| pick(i, cv, Reason::NominalUnsafe));
        let least = match nearest {
            None => filter::least_violating(cv.iter().map(|v| v.b_next))
                .map(|i| pick(i, cv, Reason::BackupCandidate)),
            Some(_) => None,
        };
        Ok(Batch {
            nominal: vs.first().copied().filter(|_| with_nominal),
            nearest,
            least,
        })
    }

    /// π's action at the latest observation, clipped into the box (the
    /// action the backup applies).
    fn backup_action(&mut self) -> std::result::Result<Vec<f32>, Fail> {
        let mut a = self
            .policy_action()
            .map_err(|e| Fail::new(Reason::of_error(&e), e.to_string()))?;
        if a.iter().any(|x| !x.is_finite()) {
            return Err(Fail::new(
                Reason::NonFiniteOutput,
                format!("the policy's action {a:?} is not finite"),
            ));
        }
        let m = self.models.manifest();
        filter::clip(&mut a, &m.action_low, &m.action_high);
        Ok(a)
    }

    /// π's action at the latest observation (clipped into the box) and its
    /// verdict; applied whatever the verdict says.
    fn backup(&mut self) -> std::result::Result<Chosen, Fail> {
        let a = self.backup_action()?;
        let v = self.eval_one(&a).map_err(|e| Fail::inference(&e))?;
        Ok(Chosen {
            action: a,
            verdict: v,
            reason: Reason::BackupPolicy,
            maneuver: None,
        })
    }

    /// π's action ([`Monitor::backup`]) where the lookahead does not decide;
    /// with maneuver values in use and [`Backup::Lookahead`], the lookahead's
    /// maneuver instead unless both the best value at the latest observation
    /// and π's recovery are at least κ: outside the certified set a start near
    /// the edge of viability is lost to π's first step otherwise
    /// (ARCHITECTURE.md, "Maneuver values").
    fn policy_or_lookahead(&mut self) -> std::result::Result<Chosen, Fail> {
        let pi = self.backup()?;
        let kappa = match (self.cfg.backup, self.value_margin) {
            (Backup::Lookahead, Some(k)) => k,
            _ => return Ok(pi),
        };
        // π only where the state itself is not near the edge and π's step keeps
        // it so (a NaN value saves nothing)
        let now = self.values_now().map_err(|e| Fail::inference(&e))?;
        let best_now = now.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if best_now >= kappa && pi.verdict.recovery.is_some_and(|r| r >= kappa) {
            Ok(pi)
        } else {
            self.lookahead()
        }
    }

    /// Whether [`Backup::Lookahead`] decides this step: inside the certified
    /// set (B(now) <= 0), or outside it while a manoeuvre begun inside has run
    /// there for fewer than `horizon` steps; otherwise π does, as with
    /// [`Backup::LeastViolating`].
    fn looks_ahead(&self) -> bool {
        if self.cfg.backup != Backup::Lookahead {
            return false;
        }
        if self.b_now <= 0.0 {
            return true;
        }
        match (self.maneuver, self.value_margin) {
            (None, _) => false,
            // ranked by value, a maneuver begun inside runs on while it ranks
            // best (a full turn skirting U leaves the set and comes back)
            (Some(_), Some(_)) => true,
            (Some(_), None) => self.outside_run < self.cfg.lookahead.horizon,
        }
    }

    /// The maneuver values at the latest observation (`[K]`), computed once
    /// per observation.
    fn values_now(&mut self) -> Result<Vec<f32>> {
        if let Some(v) = &self.value_now {
            return Ok(v.clone());
        }
        let Some(last) = self.hist.back() else {
            return Err(Error::input("observation", "no observation yet"));
        };
        let mut v = Vec::new();
        self.models
            .maneuver_values_into(&last.z, &last.p, 1, &mut v)?;
        self.value_now = Some(v.clone());
        Ok(v)
    }

    /// The [`Backup::Lookahead`] maneuver at the latest observation; π's
    /// action ([`Monitor::backup`]) when no score is finite.
    ///
    /// With maneuver values in use a maneuver's score is minus its value at
    /// the latest observation ([`Monitor::values_now`]). Otherwise row `i` of one batch is the history with maneuver `i` (of the
    /// [`Lookahead::points`] grid) in its last action slot (padded as
    /// [`Monitor::check`] pads it); each step runs the world model on every
    /// row ([`Models::dynamics_into`], the path of every check), takes B of
    /// the predictions, and shifts each row's history by the prediction with
    /// maneuver `i` applied again. A row's
    /// score is the highest B along its rollout (NaN when any is not
    /// finite).
    fn lookahead(&mut self) -> std::result::Result<Chosen, Fail> {
        let ad = self.models.manifest().action_dim.max(1);
        let cands = self.maneuvers.clone();
        let (score, hysteresis) = match self.value_margin {
            // the highest value is the lowest score
            Some(_) => {
                let v = self.values_now().map_err(|e| Fail::inference(&e))?;
                (v.iter().map(|x| -x).collect(), VALUE_HYSTERESIS)
            }
            None => {
                let k = cands.len() / ad;
                let s = self.rollouts(&cands, k).map_err(|e| Fail::inference(&e))?;
                (s, self.cfg.lookahead.hysteresis)
            }
        };
        let Some(best) = filter::least_violating(score.iter().copied()) else {
            return self.backup();
        };
        let keep = self.maneuver.filter(|&j| {
            score
                .get(j)
                .is_some_and(|&s| s.is_finite() && s <= score[best] + hysteresis)
        });
        let j = keep.unwrap_or(best);
        let action = self.maneuvers[j * ad..(j + 1) * ad].to_vec();
        // the verdict recorded is the action's own check, the same bits as
        // `check(action)` (the rollout's first step agrees to ~1e-6)
        let verdict = self.eval_one(&action).map_err(|e| Fail::inference(&e))?;
        Ok(Chosen {
            action,
            verdict,
            reason: Reason::BackupLookahead,
            maneuver: Some(j),
        })
    }

    /// The rollouts of [`Monitor::lookahead`] of the `k` maneuvers
    /// (`cands`, flat `[k, A]`): each row's highest B over the horizon.
    ///
    /// A full history's first step is the one every row shares: its cached
    /// context ([`Monitor::ensure_context`], which the candidate batch has
    /// usually computed already) and one step run per chunk, the same bits
    /// as [`Models::dynamics_into`] on the copies.
    fn rollouts(&mut self, cands: &[f32], k: usize) -> Result<Vec<f32>> {
        let m = self.models.manifest();
        let (h, ad, p, ld) = (m.history, m.action_dim, m.proprio_dim, m.latent_len());
        let horizon = self.cfg.lookahead.horizon;
        let shared = self.hist.len() >= h;
        self.build_batch(cands, k);
        let (mut z, mut a, mut pr) = (self.buf_z.clone(), self.buf_a.clone(), self.buf_p.clone());
        let (mut zn, mut pn, mut b) = (Vec::new(), Vec::new(), Vec::new());
        let mut score = vec![f32::NEG_INFINITY; k];
        for step in 0..horizon {
            if step == 0 && shared {
                self.ensure_context()?;
                self.rows.resize(k, 0);
                let Some(ctx) = &self.context else {
                    return Err(Error::input("observation", "no observation yet"));
                };
                self.models
                    .step_into(ctx, &self.rows[..k], cands, &mut zn, &mut pn)?;
            } else {
                self.models
                    .dynamics_into(&z, &a, &pr, k, &mut zn, &mut pn)?;
            }
            self.models.barrier_into(&zn, &pn, k, &mut b)?;
            for (&bi, s) in b.iter().zip(score.iter_mut()) {
                *s = if bi.is_finite() && !s.is_nan() {
                    s.max(bi)
                } else {
                    f32::NAN
                };
            }
            if step + 1 == horizon {
                break;
            }
            for i in 0..k {
                shift(
                    &mut z[i * h * ld..(i + 1) * h * ld],
                    &zn[i * ld..(i + 1) * ld],
                );
                shift(&mut pr[i * h * p..(i + 1) * h * p], &pn[i * p..(i + 1) * p]);
                shift(
                    &mut a[i * h * ad..(i + 1) * h * ad],
                    &cands[i * ad..(i + 1) * ad],
                );
            }
        }
        Ok(score)
    }

    /// Commits the chosen action (after the last deadline check) and keeps
    /// its B(next) for the next observation's residual.
    fn apply(&mut self, c: Chosen, nom: &[f32], clipped: bool) -> Decision {
        if let Err(mut f) = self.deadline("at the end") {
            // the discarded choice goes into the detail; the record's verdict
            // would describe an action that is not applied
            f.detail = format!(
                "{}; discarded: {} action {:?} with B(next) {}",
                f.detail,
                c.reason.as_str(),
                c.action,
                c.verdict.b_next
            );
            return self.fallback_decision(f, clipped);
        }
        if let Some(last) = self.hist.back_mut() {
            last.a = Some(c.action.clone());
        }
        self.predicted = Some(c.verdict.b_next);
        self.maneuver = c.maneuver;
        self.outside_run = match (c.maneuver, self.b_now > 0.0) {
            (Some(_), true) => self.outside_run + 1,
            _ => 0,
        };
        let overridden = c.action != nom;
        let d = self.decision(
            c.action,
            Some(c.verdict),
            c.reason,
            overridden,
            clipped,
            String::new(),
        );
        self.finish(d)
    }

    /// One control step: observe, then filter `nominal` (or the policy action
    /// when `None`). Never fails; exactly one action and one record.
    pub fn step(&mut self, frame: &[u8], proprio: &[f32], nominal: Option<&[f32]>) -> Decision {
        if self.observe(frame, proprio).is_err() {
            return self.filter(&[]);
        }
        match nominal {
            Some(n) => self.filter(n),
            None => self.filter_policy(),
        }
    }

    /// Filter π's own action at the latest observation (what [`Monitor::step`]
    /// does without a nominal). Never fails: π failing is the fallback with
    /// its reason, a non-finite π action `non_finite_output`.
    pub fn filter_policy(&mut self) -> Decision {
        match self.policy_action() {
            Ok(a) if a.iter().all(|x| x.is_finite()) => self.filter(&a),
            Ok(a) => self.fallback_decision(
                Fail::new(
                    Reason::NonFiniteOutput,
                    format!("the policy's action {a:?} is not finite"),
                ),
                false,
            ),
            Err(e) => self.fallback_decision(Fail::new(Reason::of_error(&e), e.to_string()), false),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reason_of_error_reads_the_variant_not_the_text() {
        let nf = Error::non_finite_input("proprio", "contains non-finite values (NaN or Inf)");
        assert_eq!(Reason::of_error(&nf), Reason::NonFiniteInput);
        let shape = Error::input("frame", "non-finite, says the caller's text");
        assert_eq!(Reason::of_error(&shape), Reason::InvalidInput);
        let ort = Error::Inference {
            model: "encoder",
            message: "non-finite".into(),
        };
        assert_eq!(Reason::of_error(&ort), Reason::InferenceError);
    }

    #[test]
    fn a_failed_observation_keeps_its_reason_through_filter_policy() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny");
        let b = Bundle::open(dir).unwrap();
        let rt = Runtime::get().unwrap();
        let mut m = Monitor::from_bundle(&rt, &b, MonitorConfig::default()).unwrap();
        let frame = vec![7u8; 16 * 16 * 3];
        for (p, want) in [
            (vec![f32::NAN], Reason::NonFiniteInput),
            (vec![0.0, 1.0], Reason::InvalidInput),
        ] {
            assert!(m.observe(&frame, &p).is_err());
            let d = m.filter_policy();
            assert_eq!(d.reason, want, "{}", d.detail);
            assert_eq!(d.kind, want.kind());
            assert_eq!(d.record().decision, DecisionKind::Fallback);
        }
    }
}
