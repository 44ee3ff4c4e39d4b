//! The typed reports: [`VerifyReport`] (what `report.json` holds) and
//! [`SimulateReport`] (what `summary.json` holds), with their blocks.
//!
//! The files, stdout's `--json` and the Python dicts hold these structs
//! serialized. The files go through [`to_json`], a [`Json`] value whose
//! objects keep their keys sorted: the key order on disk is alphabetical
//! whatever the order the fields are declared in here (the format as it has
//! always been written). `None` is `null`, except where a field is said to be
//! absent. Rates are `null` over zero points; the `*_upper_95` bounds are
//! one-sided 95 % Clopper–Pearson upper bounds (1 over zero points).
//! What each block measures is in [`crate::verify`] and [`crate::simulate`].

use crate::Json;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// `report` as JSON, every object's keys sorted (how the files are written).
pub fn to_json<T: Serialize>(report: &T) -> Result<Json> {
    serde_json::to_value(report).context("JSON encoding failed")
}

/// `report` as the files hold it: [`to_json`], pretty-printed.
pub fn to_pretty<T: Serialize>(report: &T) -> Result<String> {
    serde_json::to_string_pretty(&to_json(report)?).context("JSON encoding failed")
}

/// The report of `lcbc verify` (`report.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerifyReport {
    /// `"verify"`.
    pub command: String,
    /// Where the models ran: ONNX Runtime's execution provider (`cpu`, `cuda`).
    pub provider: String,
    /// The lcbc version that wrote it.
    pub lcbc_version: String,
    /// The environment's name.
    pub env: String,
    /// The true system's parameters.
    pub params: Json,
    /// The bundle checked.
    pub bundle: BundleInfo,
    /// The state grid.
    pub grid: GridInfo,
    /// The seed (of the samples; the grid has no randomness).
    pub seed: u64,
    /// α of the condition, from the bundle.
    pub alpha: f64,
    /// The condition checked, in words.
    pub condition: String,
    /// Confidence of the upper bounds.
    pub confidence: f64,
    /// How the histories were built.
    pub history: HistoryInfo,
    /// B(now), both dynamics, the classification and the world model's error over the grid.
    #[serde(flatten)]
    pub points: PointBlocks,
    /// The verdict (grid and samples).
    pub verdict: Verdict,
    /// The actions checked per cell.
    pub actions: ActionsInfo,
    /// The candidates' checks over the grid (`--actions grid`, else `None`).
    pub candidates: Option<Candidates>,
    /// The share of C certified.
    pub coverage: Coverage,
    /// The same blocks over the random samples (`--samples`, else `None`).
    pub samples: Option<Samples>,
    /// The true parameters against the bundle's recorded ones.
    pub params_check: Json,
}

/// The bundle of a verify run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BundleInfo {
    /// Its folder (canonical where possible).
    pub path: PathBuf,
    /// Its manifest's name.
    pub name: Option<String>,
    /// Its manifest's format version.
    pub format_version: u32,
    /// Side of its frames, pixels.
    pub frame_size: usize,
    /// History length H.
    pub history: usize,
    /// sha256 of `manifest.json`.
    pub manifest_sha256: String,
    /// sha256 of every file, by name.
    pub files: BTreeMap<String, String>,
}

/// The state grid of a verify run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridInfo {
    /// Points per axis.
    pub shape: Vec<usize>,
    /// Number of cells.
    pub cells: usize,
    /// Cell order, in words.
    pub order: String,
    /// The axes.
    pub axes: Vec<Axis>,
}

/// One grid axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    /// The state variable.
    pub name: String,
    /// Number of points.
    pub points: usize,
    /// First value.
    pub first: Option<f64>,
    /// Last value.
    pub last: Option<f64>,
}

/// How the histories were built.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistoryInfo {
    /// History length H.
    pub length: usize,
    /// The constant previous action.
    pub previous_action: f64,
    /// The method, in words.
    pub method: String,
    /// Cells whose history failed its check.
    pub failed: usize,
}

/// The blocks every set of points reports (flattened into its parent).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointBlocks {
    /// B(now).
    pub b_now: BNow,
    /// π's step under the world model.
    pub model: Dynamics,
    /// π's step under the true dynamics.
    #[serde(rename = "true")]
    pub truth: Dynamics,
    /// How C and U are classified.
    pub classification: Classification,
    /// `|B_model(next) − B_true(next)|`.
    pub world_model_error: WorldModelError,
}

/// B(now) over the points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BNow {
    /// Points with a finite B(now).
    pub finite: usize,
    /// Points without.
    pub non_finite: usize,
    /// Least finite B(now).
    pub min: Option<f64>,
    /// Greatest finite B(now).
    pub max: Option<f64>,
    /// Points certified (valid history, finite `B(now) <= 0`).
    pub certified_cells: usize,
}

/// π's step under one dynamics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dynamics {
    /// Over all points.
    pub all: Counts,
    /// Over the certified points.
    pub inside: Counts,
    /// Certified points whose next B is finite and > 0.
    pub leaving: Leaving,
}

/// Pass / violation / error counts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Points counted.
    pub cells: usize,
    /// Condition holds.
    pub pass: usize,
    /// Finite values, condition fails.
    pub violation: usize,
    /// A value not finite or not evaluated.
    pub error: usize,
    /// `pass + violation`.
    pub checked: usize,
    /// `violation / checked`.
    pub violation_rate: Option<f64>,
    /// Its upper bound.
    pub violation_rate_upper_95: f64,
}

/// The certified points leaving `{B <= 0}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Leaving {
    /// Points leaving.
    pub cells: usize,
    /// Certified points with a finite next B.
    pub of: usize,
    /// `cells / of`.
    pub rate: Option<f64>,
    /// Its upper bound.
    pub rate_upper_95: f64,
}

/// The classification of C and U by B(now).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Classification {
    /// C's points (right: `B <= 0`).
    pub c: SetClass,
    /// U's points (right: `B > 0`).
    pub u: SetClass,
}

/// The points of one set by the sign of B(now).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetClass {
    /// Points in the set.
    pub cells: usize,
    /// With a finite `B <= 0` (and a valid history).
    pub b_le_0: usize,
    /// With a finite `B > 0` (and a valid history).
    pub b_gt_0: usize,
    /// Without a finite B(now) or a valid history.
    pub error: usize,
    /// The share classified right.
    pub share: Option<f64>,
}

/// The world model's error on π's step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldModelError {
    /// Over all points.
    pub all: ErrorStats,
    /// Over the certified points.
    pub inside: ErrorStats,
}

/// `|B_model(next) − B_true(next)|` over the points with both finite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Points with both finite.
    pub cells: usize,
    /// Mean.
    pub mean: Option<f64>,
    /// 95th percentile (nearest rank).
    pub p95: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
}

/// The verdict of the run: the grid's fields, then the run's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The verdict's fields over the grid, but `holds`: the run's (grid and samples).
    #[serde(flatten)]
    pub fields: PointVerdict<GridCriteria>,
    /// Whether the grid's criteria hold.
    pub grid_holds: bool,
    /// The exit code (0 holds, 1 violated).
    pub exit_code: u8,
}

/// The verdict's fields over one set of points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointVerdict<C> {
    /// Whether the certificate holds.
    pub holds: bool,
    /// Each criterion.
    pub criteria: C,
    /// Certified points whose true step violates the condition or is not finite.
    pub true_violations_or_errors_inside: usize,
    /// Points of U certified.
    pub u_cells_certified: usize,
    /// Points without a valid history or a finite B(now).
    pub cells_without_finite_b_now: usize,
    /// Points with any error.
    pub error_cells: usize,
    /// The error points by what failed.
    pub error_cells_by_kind: ErrorCells,
    /// Whether no point is certified.
    pub certified_set_empty: bool,
    /// Certified pairs passing the robust check and failing the true
    /// condition or not finite (`--actions grid`, else `None`).
    pub sound_violations_or_errors_inside: Option<usize>,
    /// The coverage shares.
    pub coverage: CoverageShares,
}

/// The criteria over one set of points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Criteria {
    /// (a) π's true step passes at every certified point.
    pub no_true_violation_inside: bool,
    /// (b) no point of U certified.
    pub no_u_cell_certified: bool,
    /// (c) every point evaluated.
    pub all_cells_evaluated: bool,
    /// (d) some point certified.
    pub certified_set_nonempty: bool,
    /// (e) soundness (`--actions grid`, else `None`).
    pub sound_inside: Option<bool>,
}

/// The grid's criteria and the samples' verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridCriteria {
    /// The grid's criteria.
    #[serde(flatten)]
    pub grid: Criteria,
    /// Whether the samples' criteria hold (`--samples`, else `None`).
    pub samples_hold: Option<bool>,
}

/// The error points of a set, by what failed (a point may count in several).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorCells {
    /// Points with any error.
    pub total: usize,
    /// The history failed its check.
    pub history: usize,
    /// B(now) not finite.
    pub b_now: usize,
    /// π's action not finite.
    pub action: usize,
    /// B_model(next) not finite.
    pub model_next: usize,
    /// B_true(next) not finite.
    pub true_next: usize,
    /// Some candidate's B_model(next) or B_true(next) not finite.
    pub candidates: usize,
}

/// The coverage shares in a verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoverageShares {
    /// Share of C certified.
    pub c: Option<f64>,
    /// Share of C's viable points certified.
    pub viable_c: Option<f64>,
}

/// The actions checked per cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionsInfo {
    /// `"policy"` or `"grid"`.
    pub mode: String,
    /// Candidates per action dim (`--actions grid`, else `None`).
    pub grid_points: Option<usize>,
    /// Candidates per cell K.
    pub candidates: usize,
    /// The candidate actions, `[K, A]` flat.
    pub candidate_actions: Vec<f64>,
    /// ε of the robust check.
    pub epsilon: f64,
    /// Where ε comes from, in words.
    pub epsilon_source: String,
    /// The bundle's robust section (`None` without one).
    pub robust: Option<RobustInfo>,
    /// The robust model check, in words.
    pub robust_condition: String,
    /// The true condition, in words.
    pub true_condition: String,
}

/// A bundle's robust section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustInfo {
    /// ε.
    pub epsilon: f64,
    /// Its miscoverage δ.
    pub delta: f64,
    /// Calibration transitions.
    pub n: u64,
    /// How they were drawn (free-form).
    pub calibration: Json,
}

/// The candidates' checks over the certified points' (point, candidate) pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidates {
    /// Candidates per point K.
    pub candidates_per_cell: usize,
    /// Certified points.
    pub cells_inside: usize,
    /// Their pairs.
    pub pairs_inside: usize,
    /// The pairs the filter would certify, judged by the true dynamics.
    pub soundness: Soundness,
    /// The certified points where some candidate passes the robust check.
    pub feasibility: Feasibility,
    /// `B_model − B_true` over the pairs.
    pub world_model_error: CandidateError,
}

/// Soundness of the robust check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Soundness {
    /// Pairs whose robust check passes.
    pub pairs: usize,
    /// Of these, true condition holds.
    pub pass: usize,
    /// True condition fails.
    pub violation: usize,
    /// True B(next) not finite.
    pub error: usize,
    /// `pass + violation`.
    pub checked: usize,
    /// `violation / checked`.
    pub violation_rate: Option<f64>,
    /// Its upper bound.
    pub violation_rate_upper_95: f64,
    /// Points with a violation or an error.
    pub cells_with_violation_or_error: usize,
    /// In words.
    pub definition: String,
}

/// Feasibility of the robust check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feasibility {
    /// Certified points.
    pub cells: usize,
    /// With a candidate passing the robust check.
    pub feasible: usize,
    /// Without (the monitor applies its backup, `lcbc_core::Backup`).
    pub infeasible: usize,
    /// `infeasible / cells`.
    pub infeasible_rate: Option<f64>,
    /// Its upper bound.
    pub infeasible_rate_upper_95: f64,
    /// With a candidate passing the true condition.
    pub cells_with_a_true_passing_candidate: usize,
    /// Infeasible cells where π's action fails the true condition (or is
    /// not finite): the backup `policy`'s violations.
    pub backup_policy_true_violations: usize,
    /// Infeasible cells where the least-violating backup (the
    /// lowest B_model(next) among π's action and the candidates, π's on a
    /// tie) fails the true condition (or is not finite).
    pub backup_least_violating_true_violations: usize,
    /// Infeasible cells where the least-violating backup takes a candidate.
    pub backup_least_violating_takes_a_candidate: usize,
    /// In words.
    pub definition: String,
}

/// The world model's error over the candidate pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateError {
    /// Pairs with both values finite.
    pub pairs: usize,
    /// `B_model − B_true`.
    pub signed: SignedStats,
    /// `|B_model − B_true|`.
    pub abs: AbsStats,
    /// Pairs with `B_true − B_model > ε`.
    pub true_exceeds_model_by_more_than_epsilon: usize,
    /// In words.
    pub definition: String,
}

/// Order statistics of a signed error (nearest rank).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SignedStats {
    /// Mean.
    pub mean: Option<f64>,
    /// 1st percentile.
    pub p01: Option<f64>,
    /// 5th percentile.
    pub p05: Option<f64>,
    /// 95th percentile.
    pub p95: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
    /// Minimum.
    pub min: Option<f64>,
}

/// Order statistics of an absolute error (nearest rank).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AbsStats {
    /// Mean.
    pub mean: Option<f64>,
    /// 95th percentile.
    pub p95: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
    /// Maximum.
    pub max: Option<f64>,
}

/// The share of C (and of C's viable points) certified.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Points in C.
    pub c_cells: usize,
    /// Of these, certified.
    pub c_certified: usize,
    /// `c_certified / c_cells`.
    pub share: Option<f64>,
    /// Viable points in C.
    pub viable_c_cells: usize,
    /// Of these, certified.
    pub viable_c_certified: usize,
    /// `viable_c_certified / viable_c_cells`.
    pub viable_share: Option<f64>,
    /// Points of C not viable.
    pub non_viable_c_cells: usize,
    /// Viable points.
    pub viable_cells: usize,
    /// The viability test, in words.
    pub viability_test: String,
}

/// The random samples' blocks and verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Samples {
    /// Number of samples.
    pub n: usize,
    /// Their seed.
    pub seed: u64,
    /// How they were drawn.
    pub method: String,
    /// B(now), both dynamics, the classification and the world model's error.
    #[serde(flatten)]
    pub points: PointBlocks,
    /// The candidates' checks (`--actions grid`, else `None`).
    pub candidates: Option<Candidates>,
    /// Their verdict.
    pub verdict: PointVerdict<Criteria>,
    /// Their coverage.
    pub coverage: Coverage,
}

/// Wall times and settings of a verify run (stdout's `timing`, never in `report.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// The whole run, files included.
    pub seconds: f64,
    /// Options, bundle and grid.
    pub setup_seconds: f64,
    /// The sweep.
    pub sweep_seconds: f64,
    /// Inside ONNX Runtime, summed over the workers.
    pub onnx_session_seconds: f64,
    /// Points per second of sweep.
    pub cells_per_second: f64,
    /// Worker threads.
    pub threads: usize,
    /// Points per batch.
    pub batch: usize,
}

/// The files of `verify --out` (stdout's `files`, never in `report.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerifyFiles {
    /// `b.png`.
    pub b_png: Heatmap,
    /// `cells.csv`.
    pub cells_csv: PathBuf,
    /// `margin_model.png`.
    pub margin_model_png: Heatmap,
    /// `margin_true.png`.
    pub margin_true_png: Heatmap,
    /// `report.json`.
    pub report_json: PathBuf,
    /// `samples.csv` (absent without `--samples`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples_csv: Option<PathBuf>,
}

/// One heatmap file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Heatmap {
    /// Its path.
    pub path: PathBuf,
    /// Where its colours saturate.
    pub colour_scale_abs_max: f64,
}

/// The summary of `lcbc simulate` (`summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulateReport {
    /// `"simulate"`.
    pub command: String,
    /// Where the models ran: ONNX Runtime's execution provider (`cpu`, `cuda`).
    pub provider: String,
    /// The lcbc version that wrote it.
    pub lcbc_version: String,
    /// The environment's name.
    pub env: String,
    /// The true system's parameters.
    pub params: Json,
    /// `"learned"`, `"filtered"` or `"reference"`.
    pub controller: String,
    /// The nominal fed to the filter (filtered only, else `None`).
    pub nominal: Option<String>,
    /// The filter's backup, `lookahead`, `least_violating` or `policy` (filtered only,
    /// else `None`).
    pub backup: Option<String>,
    /// The lookahead backup's settings (with `backup` = `lookahead` only;
    /// written only then).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub lookahead: Option<LookaheadInfo>,
    /// The bundle's maneuver values, when the filter uses them (written only
    /// then).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub maneuver_values: Option<ManeuverValuesInfo>,
    /// The initial set (`C`, `U`, `D` or `crossing`).
    pub init: String,
    /// With crossing starts, the heading tolerance.
    pub heading_to_goal: Option<f64>,
    /// With crossing starts, whether only viable ones were drawn (written
    /// only when true).
    #[serde(skip_serializing_if = "std::ops::Not::not", default)]
    pub viable_starts: bool,
    /// Steps per episode.
    pub steps: usize,
    /// The seed.
    pub seed: u64,
    /// Counts over the episodes.
    pub summary: SimulateCounts,
    /// One record per episode.
    pub per_episode: Vec<EpisodeRecord>,
    /// `bundle`, `alpha`, `epsilon` (absent without a bundle).
    #[serde(flatten)]
    pub monitor: Option<MonitorInfo>,
    /// The true parameters against the bundle's (absent without a bundle).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub params_check: Option<Json>,
    /// The files written (absent without `--out`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub files: Option<SimulateFiles>,
}

/// The bundle in the loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MonitorInfo {
    /// The bundle.
    pub bundle: BundleRef,
    /// Its α.
    pub alpha: f64,
    /// The monitor's ε.
    pub epsilon: f64,
}

/// A bundle by folder, name and files.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BundleRef {
    /// Its folder (canonical where possible).
    pub path: PathBuf,
    /// Its manifest's name.
    pub name: Option<String>,
    /// sha256 of every file, by name.
    pub files: BTreeMap<String, String>,
}

/// The lookahead backup's settings in a simulate report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LookaheadInfo {
    /// World-model steps per rollout.
    pub horizon: usize,
    /// How much lower another manoeuvre's score must be to replace the
    /// current one (the f32 in force, as its shortest decimal).
    pub hysteresis: f64,
    /// Grid points per action dim of the manoeuvres rolled out.
    pub points: usize,
}

/// The maneuver values the filter used in a simulate report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManeuverValuesInfo {
    /// Maneuvers the lookahead ranks by value.
    pub maneuvers: usize,
    /// κ: an action passes only where the recovery at its prediction is at
    /// least this (the f32 in force, as its shortest decimal).
    pub margin: f64,
    /// How much higher another maneuver's value must be to replace the
    /// running one.
    pub hysteresis: f64,
}

/// Counts over the episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulateCounts {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes with a state in U.
    pub entered_u: usize,
    /// Episodes with a state in C.
    pub reached_c: usize,
    /// Episodes ending in C.
    pub ends_in_c: usize,
    /// Episodes with a state outside D.
    pub left_d: usize,
    /// Episodes reaching the goal (Dubins; absent for the pendulum).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reached_goal: Option<usize>,
    /// The monitor's totals (absent without a bundle).
    #[serde(flatten)]
    pub monitor: Option<MonitorTotals>,
}

/// The monitor's totals over the episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MonitorTotals {
    /// The decisions' counts.
    #[serde(flatten)]
    pub counts: DecisionCounts,
    /// Steps under the monitor.
    pub decisions: usize,
    /// Least finite B.
    pub b_min: Option<f32>,
    /// Greatest finite B.
    pub b_max: Option<f32>,
    /// Steps inside `{B <= 0}` whose next B violates `B(next) <= α·B(now)`.
    pub delta_b_violations_inside: usize,
}

/// The filter's decisions over some steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionCounts {
    /// Steps whose applied action is not the nominal.
    pub overrides: usize,
    /// Nominal kept.
    pub kept: usize,
    /// Overridden by the nearest candidate.
    pub overridden: usize,
    /// The backup (neither the nominal nor any candidate passed): π's action
    /// or another (`backup_candidate`: the least-violating backup's candidate,
    /// or the lookahead's maneuver).
    pub backup: usize,
    /// Of `backup`, the steps that applied the least-violating candidate or the
    /// lookahead's maneuver rather than π's action.
    pub backup_candidate: usize,
    /// The fallback (the monitor failed).
    pub fallbacks: usize,
    /// Residual alarm raised.
    pub residual_alarms: usize,
}

/// One episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Its index.
    pub episode: usize,
    /// Its start.
    pub initial_state: Vec<f64>,
    /// Steps run.
    pub steps: usize,
    /// Whether a state was in U.
    pub entered_u: bool,
    /// The first such step.
    pub first_u_step: Option<usize>,
    /// Whether a state was in C.
    pub reached_c: bool,
    /// The first such step.
    pub first_c_step: Option<usize>,
    /// Whether the last state is in C.
    pub ends_in_c: bool,
    /// Whether a state was outside D.
    pub left_d: bool,
    /// The first such step.
    pub first_left_d_step: Option<usize>,
    /// Whether it reached the goal (Dubins, else `None`).
    pub reached_goal: Option<bool>,
    /// The step it did.
    pub goal_step: Option<usize>,
    /// The monitor's view (absent without a bundle).
    #[serde(flatten)]
    pub monitor: Option<EpisodeMonitor>,
}

/// The monitor's view of one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMonitor {
    /// The decisions' counts.
    #[serde(flatten)]
    pub counts: DecisionCounts,
    /// Least finite B.
    pub b_min: Option<f32>,
    /// Greatest finite B.
    pub b_max: Option<f32>,
    /// B at the start, when finite.
    pub b_start: Option<f32>,
    /// Steps inside `{B <= 0}` whose next B violates `B(next) <= α·B(now)`.
    pub delta_b_violations_inside: usize,
}

/// The files of `simulate --out`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulateFiles {
    /// `episode0.gif`.
    pub episode0_gif: PathBuf,
    /// `summary.json`.
    pub summary_json: PathBuf,
    /// `trajectories.csv`.
    pub trajectories_csv: PathBuf,
    /// `trajectories.png`.
    pub trajectories_png: PathBuf,
}
