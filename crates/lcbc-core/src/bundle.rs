//! The bundle: the contract between `train/` and the run-time monitor
//! (`docs/bundle.md` is its specification: the files, `manifest.json`, the
//! tensor names and shapes, `parity.json`, and what loading checks).
//!
//! [`Bundle::open`] reads and checks a bundle folder: every file a regular
//! file under its size cap, its sha256 against the manifest, the manifest
//! parsed by serde with every field's path in the errors ([`Manifest::parse`])
//! and checked against the model contract; [`ParitySet`] holds the reference
//! inputs and outputs. Nothing here runs a model.

use std::collections::BTreeMap;
use std::fmt;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use serde::de::{self, value::MapAccessDeserializer, MapAccess, Unexpected, Visitor};
use serde::{Deserialize, Deserializer};
use serde_json::Value;
use serde_path_to_error::Segment;
use sha2::{Digest, Sha256};

use crate::error::{BundleError, Result};

/// The newest manifest format version this build reads (it reads every
/// version from 1 to this one).
pub const FORMAT_VERSION: u32 = 3;
/// The first format version with the split dynamics (`dynamics_context`,
/// `dynamics_step`; `docs/bundle.md`, "Format version 2").
pub const SPLIT_VERSION: u32 = 2;
/// The first format version that may carry maneuver values
/// (`maneuver_value`, `maneuver_values`; `docs/bundle.md`, "Format version 3").
pub const MANEUVER_VERSION: u32 = 3;
/// Most maneuvers of `maneuver_values.actions`.
pub const MAX_MANEUVERS: usize = 1024;
/// Largest cache row of the split dynamics, floats.
pub const MAX_CACHE_LEN: usize = 1 << 24;

/// Largest `frame_size` (the renderer's largest frame), pixels.
pub const MAX_FRAME_SIZE: usize = 4096;
/// Largest `history`.
pub const MAX_HISTORY: usize = 64;
/// Largest `proprio_dim` and `action_dim`.
pub const MAX_VECTOR_DIM: usize = 64;
/// Largest latent, `tokens.count · tokens.dim` floats.
pub const MAX_LATENT_LEN: usize = 1 << 20;
/// Largest dynamics row, `history · tokens.count · tokens.dim` floats.
pub const MAX_DYNAMICS_ROW: usize = 1 << 22;
/// Most entries of `files`.
pub const MAX_FILES: usize = 64;
/// Largest `manifest.json`, bytes.
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
/// Largest model or parity file (or any other file `files` lists), bytes.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// The environment a bundle was trained for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvId {
    /// The inverted pendulum (`"pendulum"`).
    Pendulum,
    /// The Dubins car (`"dubins"`).
    Dubins,
}

impl EnvId {
    /// The manifest spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            EnvId::Pendulum => "pendulum",
            EnvId::Dubins => "dubins",
        }
    }
}

/// The models of a bundle: the four every bundle has, the two of the split
/// dynamics (format version 2), and the optional maneuver values (format
/// version 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Frame encoder.
    Encoder,
    /// Latent transition model (the full graph).
    Dynamics,
    /// Barrier certificate B(z, p).
    Barrier,
    /// Policy π(z, p).
    Policy,
    /// The split dynamics' context model: the first H-1 frames → the cache.
    DynamicsContext,
    /// The split dynamics' candidate model: the cache and the last frame → the prediction.
    DynamicsStep,
    /// The maneuver values V(z, p): for each maneuver of `maneuver_values`,
    /// the predicted worst clearance from U while it is held.
    ManeuverValue,
}

impl Role {
    /// The four roles every bundle has, in manifest order.
    pub const ALL: [Role; 4] = [Role::Encoder, Role::Dynamics, Role::Barrier, Role::Policy];
    /// The two roles of the split dynamics (format version 2).
    pub const SPLIT: [Role; 2] = [Role::DynamicsContext, Role::DynamicsStep];

    /// The manifest key.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Encoder => "encoder",
            Role::Dynamics => "dynamics",
            Role::Barrier => "barrier",
            Role::Policy => "policy",
            Role::DynamicsContext => "dynamics_context",
            Role::DynamicsStep => "dynamics_step",
            Role::ManeuverValue => "maneuver_value",
        }
    }
}

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// `uint8`.
    U8,
    /// `float32`.
    F32,
}

impl DType {
    /// The manifest spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            DType::U8 => "uint8",
            DType::F32 => "float32",
        }
    }
}

/// One dimension of a declared shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A dynamic (symbolic) size, e.g. the batch.
    Dynamic(String),
}

/// A declared input or output.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSpec {
    /// Tensor name in the graph.
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Shape.
    pub shape: Vec<Dim>,
}

/// One model entry of the manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Its role.
    pub role: Role,
    /// File name inside the bundle.
    pub file: String,
    /// Declared inputs.
    pub inputs: Vec<TensorSpec>,
    /// Declared outputs.
    pub outputs: Vec<TensorSpec>,
}

/// `(name, dtype, dims after the batch dim)` of each tensor the contract requires.
pub type Signature = Vec<(&'static str, DType, Vec<usize>)>;

/// The parsed, checked `manifest.json`.
#[derive(Debug, Clone)]
pub struct Manifest {
    /// Format version (1 ..= [`FORMAT_VERSION`]).
    pub format_version: u32,
    /// Optional bundle name.
    pub name: Option<String>,
    /// Environment id.
    pub env: EnvId,
    /// Environment parameters (free-form).
    pub env_params: Value,
    /// Frame side S in pixels.
    pub frame_size: usize,
    /// Tokens per frame T.
    pub token_count: usize,
    /// Token width D.
    pub token_dim: usize,
    /// Proprioception width P.
    pub proprio_dim: usize,
    /// Action width A.
    pub action_dim: usize,
    /// Action box lower corner (A values).
    pub action_low: Vec<f32>,
    /// Action box upper corner (A values).
    pub action_high: Vec<f32>,
    /// History length H.
    pub history: usize,
    /// Decay α of the barrier condition.
    pub alpha: f32,
    /// The four models, in [`Role::ALL`] order.
    pub models: [ModelSpec; 4],
    /// The split dynamics (format version 2), in [`Role::SPLIT`] order.
    pub split: Option<[ModelSpec; 2]>,
    /// The dims of one cache row after the batch dim (the context model's
    /// output, the step model's input); empty without the split.
    pub cache_dims: Vec<usize>,
    /// Parity set file name.
    pub parity: String,
    /// sha256 (lower-case hex) of every file, by file name.
    pub files: BTreeMap<String, String>,
    /// Training config and metrics (free-form).
    pub training: Value,
    /// The calibrated margin of the run-time check, when the bundle has one.
    pub robust: Option<Robust>,
    /// The maneuver values, when the bundle has them (format version 3).
    pub maneuver_values: Option<ManeuverValues>,
}

/// The maneuver values of a bundle (manifest fields `models.maneuver_value`
/// and `maneuver_values`; ARCHITECTURE.md, "Maneuver values"): a model that
/// reads one observation's tokens and proprio and predicts, for each
/// maneuver (a constant action), the worst clearance from U while it is held
/// for `hold_steps` steps; the lookahead ranks its maneuvers by them, and the
/// filter accepts an action only where the best value at its prediction is at
/// least `margin`.
#[derive(Debug, Clone, PartialEq)]
pub struct ManeuverValues {
    /// The model's entry.
    pub spec: ModelSpec,
    /// The maneuvers, flat `[K, A]`, inside the action box.
    pub actions: Vec<f32>,
    /// K, the number of maneuvers (the model's output width).
    pub count: usize,
    /// Steps each maneuver is held for in the value's definition.
    pub hold_steps: u64,
    /// The calibrated margin κ (rounded up into f32): an action is accepted
    /// only where the best value at its prediction is at least κ.
    pub margin: f32,
    /// How the values and κ were defined and calibrated (free-form).
    pub definition: Value,
}
/// The calibrated margin of the run-time check (manifest field `robust`).
#[derive(Debug, Clone, PartialEq)]
pub struct Robust {
    /// The margin ε added to `B_model(next)`: finite, `>= 0`.
    pub epsilon: f32,
    /// Miscoverage δ of the conformal quantile, in `(0, 1)`.
    pub delta: f64,
    /// Number of calibration transitions.
    pub n: u64,
    /// How the calibration set was drawn (free-form).
    pub calibration: Value,
}

impl Manifest {
    /// The margin of the run-time check: `robust.epsilon`, or 0 without one.
    pub fn epsilon(&self) -> f32 {
        self.robust.as_ref().map_or(0.0, |r| r.epsilon)
    }
}

impl Manifest {
    /// The spec of one model: `None` for a split role of a bundle without the split.
    pub fn model(&self, role: Role) -> Option<&ModelSpec> {
        match role {
            Role::DynamicsContext => self.split.as_ref().map(|s| &s[0]),
            Role::DynamicsStep => self.split.as_ref().map(|s| &s[1]),
            Role::ManeuverValue => self.maneuver_values.as_ref().map(|v| &v.spec),
            _ => self.models.get(role as usize),
        }
    }

    /// Every model the bundle has: the four, then the split's two and the
    /// maneuver values when present.
    pub fn all_models(&self) -> impl Iterator<Item = &ModelSpec> {
        self.models
            .iter()
            .chain(self.split.iter().flatten())
            .chain(self.maneuver_values.iter().map(|v| &v.spec))
    }

    /// Floats of one cache row of the split dynamics (0 without it).
    pub fn cache_len(&self) -> usize {
        if self.split.is_none() {
            return 0;
        }
        self.cache_dims.iter().product()
    }

    /// Bytes of one frame (S·S·3).
    pub fn frame_len(&self) -> usize {
        self.frame_size * self.frame_size * 3
    }

    /// Floats of one latent (T·D).
    pub fn latent_len(&self) -> usize {
        self.token_count * self.token_dim
    }

    /// Parse and check a manifest (no file access): serde reads the types
    /// and the presence of the fields (an error names the field's path),
    /// then the values are checked against the limits and the contract.
    pub fn parse(text: &str, file: &Path) -> Result<Manifest, BundleError> {
        let v: Value = serde_json::from_str(text).map_err(|e| BundleError::Json {
            file: file.to_path_buf(),
            message: e.to_string(),
        })?;
        // the version first: another version may have another schema
        let Obj(RawVersion { format_version }) = typed(&v, file)?;
        if !(1..=i64::from(FORMAT_VERSION)).contains(&format_version) {
            return Err(BundleError::UnsupportedVersion {
                file: file.to_path_buf(),
                found: format_version,
                supported: FORMAT_VERSION,
            });
        }
        let Obj(raw): Obj<RawManifest> = typed(&v, file)?;
        // `ensure!(ok, field, reason...)`: unless `ok`, the field is invalid for that reason
        macro_rules! ensure {
            ($ok:expr, $field:expr, $($reason:tt)+) => {
                if !$ok {
                    let (file, field) = (file.to_path_buf(), $field.to_string());
                    let reason = format!($($reason)+);
                    return Err(BundleError::InvalidField { file, field, reason });
                }
            };
        }
        let id = raw.env.0.id;
        let known = [EnvId::Pendulum, EnvId::Dubins];
        let env = known.into_iter().find(|e| e.as_str() == id);
        let env = env.ok_or_else(|| BundleError::UnknownEnv {
            file: file.to_path_buf(),
            found: id.clone(),
        })?;
        let in_range = |field: &str, n: usize, lo: usize, hi: usize| {
            let ok = (lo..=hi).contains(&n);
            ensure!(ok, field, "must be in {lo}..={hi}, found {n}");
            Ok(n)
        };
        let frame_size = in_range("frame_size", raw.frame_size, 16, MAX_FRAME_SIZE)?;
        let token_count = in_range("tokens.count", raw.tokens.0.count, 1, MAX_LATENT_LEN)?;
        let token_dim = in_range("tokens.dim", raw.tokens.0.dim, 1, MAX_LATENT_LEN)?;
        let (latent, most) = (token_count.saturating_mul(token_dim), MAX_LATENT_LEN);
        let ok = latent <= most;
        ensure!(ok, "tokens", "count * dim is {latent}, at most {most}");
        let proprio_dim = in_range("proprio_dim", raw.proprio_dim, 1, MAX_VECTOR_DIM)?;
        let action_dim = in_range("action_dim", raw.action_dim, 1, MAX_VECTOR_DIM)?;
        // checked in the precision they are used in (f32): 1e39 is finite in f64 only
        let corner = |field: &str, xs: &[f64]| {
            let (n, a) = (xs.len(), action_dim);
            ensure!(n == a, field, "must have {a} values (action_dim), has {n}");
            let ys: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
            let ok = ys.iter().all(|y| y.is_finite());
            let why = "must hold numbers finite in float32";
            ensure!(ok, field, "{why}, found {xs:?}");
            Ok(ys)
        };
        let action_low = corner("action_box.low", &raw.action_box.0.low)?;
        let action_high = corner("action_box.high", &raw.action_box.0.high)?;
        let corners = || action_low.iter().zip(&action_high);
        let ok = corners().all(|(l, h)| l < h);
        ensure!(ok, "action_box", "every low must be < high");
        // the monitor computes the centre (the fallback) and the candidate
        // grid, low + (high - low)·t, in f32: both must stay finite
        let ok = corners().all(|(l, h)| (h - l).is_finite() && (l + h).is_finite());
        let why = "high - low and low + high must be finite in float32";
        ensure!(ok, "action_box", "{why}");
        let history = in_range("history", raw.history, 1, MAX_HISTORY)?;
        let (row, most) = (history.saturating_mul(latent), MAX_DYNAMICS_ROW);
        let what = "history * tokens.count * tokens.dim";
        ensure!(row <= most, "history", "{what} is {row}, at most {most}");
        let (alpha, found) = (raw.alpha as f32, raw.alpha);
        let ok = alpha > 0.0 && alpha <= 1.0;
        let why = "must be in (0, 1] in float32";
        ensure!(ok, "alpha", "{why}, found {found:?} ({alpha:?} as float32)");
        let (n, most) = (raw.files.len(), MAX_FILES);
        ensure!(n <= most, "files", "lists {n} files, at most {most}");
        let mut files = BTreeMap::new();
        for (name, hash) in raw.files {
            let field = format!("files.{name}");
            let ok = hash.len() == 64 && hash.bytes().all(|b| b.is_ascii_hexdigit());
            ensure!(ok, &field, "must be 64 hex digits (sha256), found {hash:?}");
            ensure!(plain(&name), &field, "{NOT_PLAIN}, found {name:?}");
            files.insert(name, hash.to_ascii_lowercase());
        }
        let m = raw.models.0;
        let models = [
            m.encoder.0.spec(Role::Encoder),
            m.dynamics.0.spec(Role::Dynamics),
            m.barrier.0.spec(Role::Barrier),
            m.policy.0.spec(Role::Policy),
        ];
        let version = format_version as u32; // in 1..=FORMAT_VERSION (checked above)
        let split = match (m.dynamics_context, m.dynamics_step) {
            (Some(Obj(c)), Some(Obj(s))) => {
                let why = format!("the split dynamics needs format_version >= {SPLIT_VERSION}");
                ensure!(version >= SPLIT_VERSION, "models.dynamics_context", "{why}");
                let why = "the split dynamics needs history >= 2";
                ensure!(
                    history >= 2,
                    "models.dynamics_context",
                    "{why}, found {history}"
                );
                Some([c.spec(Role::DynamicsContext), s.spec(Role::DynamicsStep)])
            }
            (None, None) => {
                let why = format!("format_version {version} requires the split dynamics");
                ensure!(version < SPLIT_VERSION, "models.dynamics_context", "{why}");
                None
            }
            (c, _) => {
                let (file, field) = match c {
                    Some(_) => (file.to_path_buf(), "models.dynamics_step".to_string()),
                    None => (file.to_path_buf(), "models.dynamics_context".to_string()),
                };
                return Err(BundleError::MissingField { file, field });
            }
        };
        // the cache's dims: the context model's declared `cache` output, all fixed
        let mut cache_dims = Vec::new();
        if let Some([ctx, _]) = &split {
            let field = "models.dynamics_context.outputs";
            let cache = ctx.outputs.iter().find(|t| t.name == "cache");
            let dims = cache.and_then(|t| match t.shape.split_first() {
                Some((Dim::Dynamic(_), rest)) => rest
                    .iter()
                    .map(|d| match d {
                        Dim::Fixed(n) if *n >= 1 => Some(*n),
                        _ => None,
                    })
                    .collect::<Option<Vec<usize>>>(),
                _ => None,
            });
            let why = "must hold a tensor `cache` of shape [\"N\", d1, ...] with fixed dims >= 1";
            ensure!(dims.as_ref().is_some_and(|d| !d.is_empty()), field, "{why}");
            cache_dims = dims.unwrap_or_default();
            let len = cache_dims
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .filter(|&n| n <= MAX_CACHE_LEN);
            let most = MAX_CACHE_LEN;
            ensure!(
                len.is_some(),
                field,
                "the cache row must hold at most {most} floats"
            );
        }
        // the parity set and every model: a plain file name, listed in `files`
        let model_files = models
            .iter()
            .chain(split.iter().flatten())
            .map(|m| (format!("models.{}.file", m.role.as_str()), &m.file));
        for (field, name) in std::iter::once(("parity".into(), &raw.parity)).chain(model_files) {
            ensure!(plain(name), &field, "{NOT_PLAIN}, found {name:?}");
            if !files.contains_key(name) {
                let (file, field) = (file.to_path_buf(), format!("files.{name}"));
                return Err(BundleError::MissingField { file, field });
            }
        }
        let robust = match raw.robust {
            None => None,
            Some(Obj(r)) => {
                // into f32 rounded up, never down: a margin below the calibrated one is optimistic
                let (e, mut epsilon) = (r.epsilon, r.epsilon as f32);
                if f64::from(epsilon) < e {
                    epsilon = f32::from_bits(epsilon.to_bits() + 1);
                }
                let ok = e >= 0.0 && epsilon.is_finite();
                let why = "must be >= 0 and finite in float32";
                ensure!(ok, "robust.epsilon", "{why}, found {e:?}");
                let (ok, d) = (r.delta > 0.0 && r.delta < 1.0, r.delta);
                ensure!(ok, "robust.delta", "must be in (0, 1), found {d:?}");
                ensure!(r.n >= 1, "robust.n", "must be >= 1, found {}", r.n);
                Some(Robust {
                    epsilon,
                    delta: r.delta,
                    n: r.n,
                    calibration: r.calibration,
                })
            }
        };
        let maneuver_values = match (m.maneuver_value, raw.maneuver_values) {
            (None, None) => None,
            (Some(Obj(spec)), Some(Obj(mv))) => {
                let field = "models.maneuver_value";
                let why = format!("maneuver values need format_version >= {MANEUVER_VERSION}");
                ensure!(version >= MANEUVER_VERSION, field, "{why}");
                let (k, most) = (mv.actions.len(), MAX_MANEUVERS);
                ensure!(
                    (1..=most).contains(&k),
                    "maneuver_values.actions",
                    "must hold 1..={most} maneuvers, holds {k}"
                );
                let mut actions = Vec::with_capacity(k * action_dim);
                for (i, row) in mv.actions.iter().enumerate() {
                    let field = format!("maneuver_values.actions[{i}]");
                    let n = row.len();
                    ensure!(
                        n == action_dim,
                        &field,
                        "must have {action_dim} values (action_dim), has {n}"
                    );
                    for (j, &x) in row.iter().enumerate() {
                        let y = x as f32;
                        let inside = y.is_finite() && y >= action_low[j] && y <= action_high[j];
                        ensure!(
                            inside,
                            &field,
                            "must lie inside the action box, found {row:?}"
                        );
                        actions.push(y);
                    }
                }
                let field = "maneuver_values.hold_steps";
                ensure!(
                    mv.hold_steps >= 1,
                    field,
                    "must be >= 1, found {}",
                    mv.hold_steps
                );
                // into f32 rounded up, never down: a smaller margin accepts more
                let (e, mut margin) = (mv.margin, mv.margin as f32);
                if f64::from(margin) < e {
                    margin = f32::from_bits(margin.to_bits() + 1);
                }
                let ok = e >= 0.0 && margin.is_finite();
                let why = "must be >= 0 and finite in float32";
                ensure!(ok, "maneuver_values.margin", "{why}, found {e:?}");
                Some(ManeuverValues {
                    spec: spec.spec(Role::ManeuverValue),
                    actions,
                    count: k,
                    hold_steps: mv.hold_steps,
                    margin,
                    definition: mv.definition.unwrap_or_default(),
                })
            }
            (Some(_), None) => {
                let (file, field) = (file.to_path_buf(), "maneuver_values".to_string());
                return Err(BundleError::MissingField { file, field });
            }
            (None, Some(_)) => {
                let (file, field) = (file.to_path_buf(), "models.maneuver_value".to_string());
                return Err(BundleError::MissingField { file, field });
            }
        };
        if let Some(mv) = &maneuver_values {
            let (field, name) = ("models.maneuver_value.file", &mv.spec.file);
            ensure!(plain(name), field, "{NOT_PLAIN}, found {name:?}");
            if !files.contains_key(name) {
                let (file, field) = (file.to_path_buf(), format!("files.{name}"));
                return Err(BundleError::MissingField { file, field });
            }
        }
        let m = Manifest {
            format_version: version,
            name: raw.name,
            env,
            env_params: Value::Object(raw.env.0.params),
            frame_size,
            token_count,
            token_dim,
            proprio_dim,
            action_dim,
            action_low,
            action_high,
            history,
            alpha,
            models,
            split,
            cache_dims,
            parity: raw.parity,
            files,
            // the whole object, not only the two fields the schema requires
            training: v.get("training").cloned().unwrap_or_default(),
            robust,
            maneuver_values,
        };
        m.check_contract(file)?;
        Ok(m)
    }

    /// The signatures the contract requires for `role`, given the declared dims.
    /// The barrier output may also be `[N]`; [`Manifest::parse`] accepts both.
    /// The split roles' `cache` has [`Manifest::cache_dims`].
    pub fn expected(&self, role: Role) -> (Signature, Signature) {
        let (s, t, d, h, a, p) = (
            self.frame_size,
            self.token_count,
            self.token_dim,
            self.history,
            self.action_dim,
            self.proprio_dim,
        );
        use DType::*;
        match role {
            Role::Encoder => (
                vec![("frames", U8, vec![s, s, 3])],
                vec![("tokens", F32, vec![t, d])],
            ),
            Role::Dynamics => (
                vec![
                    ("tokens", F32, vec![h, t, d]),
                    ("actions", F32, vec![h, a]),
                    ("proprio", F32, vec![h, p]),
                ],
                vec![
                    ("next_tokens", F32, vec![t, d]),
                    ("next_proprio", F32, vec![p]),
                ],
            ),
            Role::Barrier => (
                vec![("tokens", F32, vec![t, d]), ("proprio", F32, vec![p])],
                vec![("barrier", F32, vec![1])],
            ),
            Role::Policy => (
                vec![("tokens", F32, vec![t, d]), ("proprio", F32, vec![p])],
                vec![("action", F32, vec![a])],
            ),
            Role::DynamicsContext => {
                let c = h.saturating_sub(1);
                (
                    vec![
                        ("tokens", F32, vec![c, t, d]),
                        ("actions", F32, vec![c, a]),
                        ("proprio", F32, vec![c, p]),
                    ],
                    vec![("cache", F32, self.cache_dims.clone())],
                )
            }
            Role::ManeuverValue => {
                let k = self.maneuver_values.as_ref().map_or(0, |v| v.count);
                (
                    vec![("tokens", F32, vec![t, d]), ("proprio", F32, vec![p])],
                    vec![("value", F32, vec![k])],
                )
            }
            Role::DynamicsStep => (
                vec![
                    ("cache", F32, self.cache_dims.clone()),
                    ("tokens", F32, vec![t, d]),
                    ("actions", F32, vec![a]),
                    ("proprio", F32, vec![p]),
                ],
                vec![
                    ("next_tokens", F32, vec![t, d]),
                    ("next_proprio", F32, vec![p]),
                ],
            ),
        }
    }

    /// Check the declared signatures against the contract (names, dtypes, dims; dynamic batch).
    fn check_contract(&self, file: &Path) -> Result<(), BundleError> {
        for spec in self.all_models() {
            let role = spec.role;
            let (ins, outs) = self.expected(role);
            for (kind, declared, expected) in [
                ("inputs", &spec.inputs, ins),
                ("outputs", &spec.outputs, outs),
            ] {
                let base = format!("models.{}.{}", role.as_str(), kind);
                if declared.len() != expected.len() {
                    return Err(BundleError::InvalidField {
                        file: file.to_path_buf(),
                        field: base,
                        reason: format!(
                            "has {} entries, the contract has {}",
                            declared.len(),
                            expected.len()
                        ),
                    });
                }
                for (i, (name, dtype, dims)) in expected.iter().enumerate() {
                    let Some(ts) = declared.iter().find(|t| t.name == *name) else {
                        return Err(BundleError::InvalidField {
                            file: file.to_path_buf(),
                            field: format!("{base}[{i}].name"),
                            reason: format!("the contract requires a tensor named `{name}`"),
                        });
                    };
                    let j = declared.iter().position(|t| t.name == *name).unwrap_or(i);
                    let field = format!("{base}[{j}]");
                    if ts.dtype != *dtype {
                        return Err(BundleError::InvalidField {
                            file: file.to_path_buf(),
                            field: format!("{field}.dtype"),
                            reason: format!(
                                "is {}, the contract requires {}",
                                ts.dtype.as_str(),
                                dtype.as_str()
                            ),
                        });
                    }
                    let shape_ok = match ts.shape.split_first() {
                        Some((Dim::Dynamic(_), rest)) => {
                            let fixed: Option<Vec<usize>> = rest
                                .iter()
                                .map(|d| match d {
                                    Dim::Fixed(n) => Some(*n),
                                    Dim::Dynamic(_) => None,
                                })
                                .collect();
                            match fixed {
                                Some(f) => {
                                    f == *dims
                                        || (role == Role::Barrier
                                            && kind == "outputs"
                                            && f.is_empty())
                                }
                                None => false,
                            }
                        }
                        _ => false,
                    };
                    if !shape_ok {
                        return Err(BundleError::InvalidField {
                            file: file.to_path_buf(),
                            field: format!("{field}.shape"),
                            reason: format!(
                                "is {}, the contract requires [\"N\", {}]",
                                fmt_shape(&ts.shape),
                                fmt_dims(dims)
                            ),
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

pub(crate) fn fmt_shape(s: &[Dim]) -> String {
    let parts: Vec<String> = s
        .iter()
        .map(|d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::Dynamic(x) => format!("\"{x}\""),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

fn fmt_dims(d: &[usize]) -> String {
    d.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

const NOT_PLAIN: &str = "must be a plain file name inside the bundle";

/// Whether `name` is a plain file name inside the bundle (no folder, no `..`).
fn plain(name: &str) -> bool {
    let mut parts = Path::new(name).components();
    let first = parts.next();
    matches!(first, Some(std::path::Component::Normal(_))) && parts.next().is_none()
}

// ---- the manifest as written: serde checks types and presence, `parse` the values ----

/// Deserializes `v` as `T`; an error names the field's path (see [`field_error`]).
fn typed<'v, T: Deserialize<'v>>(v: &'v Value, file: &Path) -> Result<T, BundleError> {
    serde_path_to_error::deserialize(v).map_err(|e| field_error(file, &e))
}

/// The manifest error of serde's error at path `p`: "missing field `x`" is
/// `MissingField("p.x")`; a `null` for a field counts as missing too,
/// `MissingField("p")`; any other is `InvalidField("p")` (`<root>` for the
/// document) with serde's reason in JSON's words.
fn field_error(file: &Path, e: &serde_path_to_error::Error<serde_json::Error>) -> BundleError {
    let path = Some(e.path().to_string()).filter(|p| p != ".");
    let msg = e.inner().to_string();
    let file = file.to_path_buf();
    let tail = msg.strip_prefix("missing field `");
    if let Some(x) = tail.and_then(|m| m.strip_suffix('`')) {
        let field = path.map_or(x.to_string(), |p| format!("{p}.{x}"));
        return BundleError::MissingField { file, field };
    }
    let keyed = matches!(e.path().iter().next_back(), Some(Segment::Map { .. }));
    let field = path.unwrap_or_else(|| "<root>".into());
    if keyed && msg.starts_with("invalid type: null,") {
        return BundleError::MissingField { file, field };
    }
    let reason = [
        ("type: sequence,", "type: array,"),
        ("type: map,", "type: object,"),
        ("expected a sequence", "expected an array"),
        ("expected a map", "expected an object"),
        ("expected usize", "expected a non-negative integer"),
        ("expected u64", "expected a non-negative integer"),
        ("expected i64", "expected an integer"),
        ("expected f64", "expected a number"),
    ]
    .iter()
    .fold(msg, |m, (rust, json)| m.replace(rust, json));
    BundleError::InvalidField {
        file,
        field,
        reason,
    }
}

/// A JSON object read as `T` (serde's derive would also take an array, positionally).
struct Obj<T>(T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Obj<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Object<T>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for Object<T> {
            type Value = T;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
                T::deserialize(MapAccessDeserializer::new(map))
            }
        }
        d.deserialize_map(Object(PhantomData)).map(Obj)
    }
}

// Unknown fields are accepted (and ignored) everywhere, as they always were.

#[derive(Deserialize)]
struct RawVersion {
    format_version: i64,
}

#[derive(Deserialize)]
struct RawManifest {
    name: Option<String>,
    env: Obj<RawEnv>,
    frame_size: usize,
    tokens: Obj<RawTokens>,
    proprio_dim: usize,
    action_dim: usize,
    action_box: Obj<RawBox>,
    history: usize,
    alpha: f64,
    parity: String,
    files: BTreeMap<String, String>,
    #[allow(dead_code)] // checked only: `Manifest::training` is the whole object
    training: Obj<RawTraining>,
    models: Obj<RawModels>,
    robust: Option<Obj<RawRobust>>,
    maneuver_values: Option<Obj<RawManeuvers>>,
}

#[derive(Deserialize)]
struct RawManeuvers {
    actions: Vec<Vec<f64>>,
    hold_steps: u64,
    margin: f64,
    definition: Option<Value>,
}

#[derive(Deserialize)]
struct RawEnv {
    id: String,
    params: serde_json::Map<String, Value>,
}

#[derive(Deserialize)]
struct RawTokens {
    count: usize,
    dim: usize,
}

#[derive(Deserialize)]
struct RawBox {
    low: Vec<f64>,
    high: Vec<f64>,
}

#[derive(Deserialize)]
#[allow(dead_code)] // checked only
struct RawTraining {
    config: serde_json::Map<String, Value>,
    metrics: serde_json::Map<String, Value>,
}

#[derive(Deserialize)]
struct RawModels {
    encoder: Obj<RawModel>,
    dynamics: Obj<RawModel>,
    barrier: Obj<RawModel>,
    policy: Obj<RawModel>,
    dynamics_context: Option<Obj<RawModel>>,
    dynamics_step: Option<Obj<RawModel>>,
    maneuver_value: Option<Obj<RawModel>>,
}

#[derive(Deserialize)]
struct RawModel {
    file: String,
    inputs: Vec<Obj<RawTensor>>,
    outputs: Vec<Obj<RawTensor>>,
}

impl RawModel {
    fn spec(self, role: Role) -> ModelSpec {
        let specs = |ts: Vec<Obj<RawTensor>>| {
            let spec = |Obj(t): Obj<RawTensor>| TensorSpec {
                name: t.name,
                dtype: t.dtype,
                shape: t.shape.into_iter().map(|RawDim(d)| d).collect(),
            };
            ts.into_iter().map(spec).collect()
        };
        let (file, inputs, outputs) = (self.file, specs(self.inputs), specs(self.outputs));
        ModelSpec {
            role,
            file,
            inputs,
            outputs,
        }
    }
}

#[derive(Deserialize)]
struct RawTensor {
    name: String,
    #[serde(deserialize_with = "dtype")]
    dtype: DType,
    shape: Vec<RawDim>,
}

fn dtype<'de, D: Deserializer<'de>>(d: D) -> Result<DType, D::Error> {
    let s = String::deserialize(d)?;
    let known = [DType::U8, DType::F32];
    let dtype = known.into_iter().find(|t| t.as_str() == s);
    let expected = &"\"uint8\" or \"float32\"";
    dtype.ok_or_else(|| de::Error::invalid_value(Unexpected::Str(&s), expected))
}

/// A dim: a non-negative integer (fixed) or a string (dynamic).
struct RawDim(Dim);

impl<'de> Deserialize<'de> for RawDim {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        match (v.as_u64().and_then(|n| usize::try_from(n).ok()), v) {
            (Some(n), _) => Ok(RawDim(Dim::Fixed(n))),
            (None, Value::String(s)) => Ok(RawDim(Dim::Dynamic(s))),
            (None, v) => Err(de::Error::custom(format!(
                "expected a dim (a non-negative integer or a name), found {v}"
            ))),
        }
    }
}

#[derive(Deserialize)]
struct RawRobust {
    epsilon: f64,
    delta: f64,
    n: u64,
    #[serde(default)]
    calibration: Value,
}

/// A bundle whose manifest and file hashes have been checked; model bytes are held in memory
/// (so the bytes hashed are the bytes loaded).
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The bundle folder.
    pub dir: PathBuf,
    /// The checked manifest.
    pub manifest: Manifest,
    /// By role (`Role as usize`); empty for a role the bundle does not have.
    model_bytes: [Vec<u8>; 7],
    parity_bytes: Vec<u8>,
}

impl Bundle {
    /// Open `dir`: parse and check the manifest, read every file it lists and check its sha256.
    ///
    /// Only regular files are read, each up to its limit (module docs,
    /// "Limits"); the model and parity bytes are kept, the other listed files
    /// are only hashed.
    pub fn open(dir: impl AsRef<Path>) -> Result<Bundle, BundleError> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(BundleError::NotAFolder { path: dir });
        }
        let mpath = dir.join("manifest.json");
        let bytes = read_regular(&mpath, MAX_MANIFEST_BYTES)?;
        let text = String::from_utf8(bytes).map_err(|e| BundleError::Json {
            file: mpath.clone(),
            message: format!("not UTF-8: {e}"),
        })?;
        if text.trim().is_empty() {
            return Err(BundleError::EmptyFile { file: mpath });
        }
        let manifest = Manifest::parse(&text, &mpath)?;
        let keep = |name: &str| {
            name == manifest.parity.as_str() || manifest.all_models().any(|m| m.file == name)
        };
        let mut blobs: BTreeMap<String, Vec<u8>> = BTreeMap::new();
        for (name, expected) in &manifest.files {
            let path = dir.join(name);
            let bytes = read_regular(&path, MAX_FILE_BYTES)?;
            if bytes.is_empty() {
                return Err(BundleError::EmptyFile { file: path });
            }
            let actual = sha256_hex(&bytes);
            if &actual != expected {
                return Err(BundleError::HashMismatch {
                    file: path,
                    name: name.clone(),
                    expected: expected.clone(),
                    actual,
                });
            }
            if keep(name) {
                blobs.insert(name.clone(), bytes);
            }
        }
        let take = |role: Role| {
            let file = manifest.model(role).map(|m| m.file.as_str());
            file.and_then(|f| blobs.get(f)).cloned().unwrap_or_default()
        };
        let model_bytes = [
            Role::Encoder,
            Role::Dynamics,
            Role::Barrier,
            Role::Policy,
            Role::DynamicsContext,
            Role::DynamicsStep,
            Role::ManeuverValue,
        ]
        .map(take);
        let parity_bytes = blobs.get(&manifest.parity).cloned().unwrap_or_default();
        drop(blobs);
        Ok(Bundle {
            dir,
            manifest,
            model_bytes,
            parity_bytes,
        })
    }

    /// The (hash-checked) bytes of one model file.
    pub fn model_bytes(&self, role: Role) -> &[u8] {
        self.model_bytes
            .get(role as usize)
            .map_or(&[][..], |b| b.as_slice())
    }

    /// Path of one model file (the folder itself for a role the bundle does not have).
    pub fn model_path(&self, role: Role) -> PathBuf {
        match self.manifest.model(role) {
            Some(m) => self.dir.join(&m.file),
            None => self.dir.clone(),
        }
    }

    /// Parse the parity set.
    pub fn parity(&self) -> Result<ParitySet, BundleError> {
        let file = self.dir.join(&self.manifest.parity);
        ParitySet::parse(&self.parity_bytes, &file)
    }
}

/// `O_NONBLOCK`: opening a FIFO must not wait for a writer.
#[cfg(any(target_os = "linux", target_os = "android"))]
const O_NONBLOCK: i32 = 0o4000;
#[cfg(any(target_os = "macos", target_os = "ios", target_os = "freebsd"))]
const O_NONBLOCK: i32 = 0x0004;
#[cfg(not(any(
    target_os = "linux",
    target_os = "android",
    target_os = "macos",
    target_os = "ios",
    target_os = "freebsd"
)))]
const O_NONBLOCK: i32 = 0;

/// Reads `path` if it is a regular file (symlinks followed) of at most
/// `limit` bytes. Anything else (a FIFO, a device such as `/dev/zero`, a
/// folder) is refused before it is read; the check is repeated on the open
/// handle, which is opened non-blocking, so a file swapped in between
/// cannot hang or flood the read.
pub fn read_regular(path: &Path, limit: u64) -> Result<Vec<u8>, BundleError> {
    use std::io::Read;
    let missing = |e: std::io::Error| BundleError::MissingFile {
        file: path.to_path_buf(),
        message: e.to_string(),
    };
    let check = |md: &std::fs::Metadata| -> Result<(), BundleError> {
        if !md.is_file() {
            return Err(BundleError::NotARegularFile {
                file: path.to_path_buf(),
            });
        }
        if md.len() > limit {
            return Err(BundleError::TooLarge {
                file: path.to_path_buf(),
                size: md.len(),
                limit,
            });
        }
        Ok(())
    };
    check(&std::fs::metadata(path).map_err(missing)?)?;
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.custom_flags(O_NONBLOCK);
    }
    let file = opts.open(path).map_err(missing)?;
    let md = file.metadata().map_err(missing)?;
    check(&md)?;
    let mut bytes = Vec::new();
    // `limit + 1`: a file that grew past the limit since its metadata is refused, not cut
    file.take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(missing)?;
    if bytes.len() as u64 > limit {
        return Err(BundleError::TooLarge {
            file: path.to_path_buf(),
            size: bytes.len() as u64,
            limit,
        });
    }
    Ok(bytes)
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in d {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// A tensor of the parity set: `{"dtype": "uint8"|"float32", "shape": [...], "data": [...]}` (row-major).
#[derive(Debug, Clone, Deserialize)]
pub struct ParityTensor {
    /// `"uint8"` or `"float32"`.
    pub dtype: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f64>,
}

impl ParityTensor {
    /// Values as f32.
    pub fn f32(&self) -> Vec<f32> {
        self.data.iter().map(|&x| x as f32).collect()
    }
    /// Values as u8 (saturating).
    pub fn u8(&self) -> Vec<u8> {
        self.data
            .iter()
            .map(|&x| x.clamp(0.0, 255.0) as u8)
            .collect()
    }
}

/// Inputs and reference outputs of one model.
#[derive(Debug, Clone, Deserialize)]
pub struct ParityCase {
    /// Inputs by tensor name.
    pub inputs: BTreeMap<String, ParityTensor>,
    /// Reference outputs by tensor name.
    pub outputs: BTreeMap<String, ParityTensor>,
}

/// `parity.json`: per model, inputs and reference outputs, with the tolerance
/// `|got - ref| <= atol + rtol * |ref|`.
#[derive(Debug, Clone, Deserialize)]
pub struct ParitySet {
    /// Absolute tolerance.
    pub atol: f64,
    /// Relative tolerance.
    pub rtol: f64,
    /// Encoder case.
    pub encoder: ParityCase,
    /// Dynamics case.
    pub dynamics: ParityCase,
    /// Barrier case.
    pub barrier: ParityCase,
    /// Policy case.
    pub policy: ParityCase,
    /// The split's context case (format version 2).
    #[serde(default)]
    pub dynamics_context: Option<ParityCase>,
    /// The split's step case (format version 2).
    #[serde(default)]
    pub dynamics_step: Option<ParityCase>,
    /// The maneuver values' case (format version 3, bundles that have them).
    #[serde(default)]
    pub maneuver_value: Option<ParityCase>,
}

impl ParitySet {
    /// Parse and check a parity set (`file` names it in errors): every
    /// tensor's shape must hold exactly its data (the product is computed
    /// without overflow) and its dtype must be known.
    pub fn parse(bytes: &[u8], file: &Path) -> Result<ParitySet, BundleError> {
        let p: ParitySet = serde_json::from_slice(bytes).map_err(|e| BundleError::Parity {
            file: file.to_path_buf(),
            field: "<document>".into(),
            reason: e.to_string(),
        })?;
        let split = [
            ("dynamics_context", p.dynamics_context.as_ref()),
            ("dynamics_step", p.dynamics_step.as_ref()),
            ("maneuver_value", p.maneuver_value.as_ref()),
        ];
        let split = split.into_iter().filter_map(|(r, c)| c.map(|c| (r, c)));
        for (role, case) in [
            ("encoder", &p.encoder),
            ("dynamics", &p.dynamics),
            ("barrier", &p.barrier),
            ("policy", &p.policy),
        ]
        .into_iter()
        .chain(split)
        {
            for (name, t) in case.inputs.iter().chain(case.outputs.iter()) {
                let n = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                if n != Some(t.data.len()) || !(t.dtype == "uint8" || t.dtype == "float32") {
                    return Err(BundleError::Parity {
                        file: file.to_path_buf(),
                        field: format!("{role}.{name}"),
                        reason: "shape does not match data length or dtype unknown".into(),
                    });
                }
            }
        }
        Ok(p)
    }

    /// The case of one role (`None` for a split role the set does not have).
    pub fn case(&self, role: Role) -> Option<&ParityCase> {
        match role {
            Role::Encoder => Some(&self.encoder),
            Role::Dynamics => Some(&self.dynamics),
            Role::Barrier => Some(&self.barrier),
            Role::Policy => Some(&self.policy),
            Role::DynamicsContext => self.dynamics_context.as_ref(),
            Role::DynamicsStep => self.dynamics_step.as_ref(),
            Role::ManeuverValue => self.maneuver_value.as_ref(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
    }

    #[test]
    fn opens_tiny_fixture() {
        let b = Bundle::open(fixture()).unwrap();
        assert_eq!(b.manifest.env, EnvId::Pendulum);
        assert_eq!(b.manifest.frame_len(), 16 * 16 * 3);
        assert_eq!(b.manifest.history, 3);
        let p = b.parity().unwrap();
        assert_eq!(p.encoder.inputs["frames"].shape, vec![4, 16, 16, 3]);
    }

    #[test]
    fn sha256_known_value() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn rejects_path_traversal() {
        let text = std::fs::read_to_string(fixture().join("manifest.json")).unwrap();
        let bad = text.replace(
            "\"file\": \"encoder.onnx\"",
            "\"file\": \"../encoder.onnx\"",
        );
        let e = Manifest::parse(&bad, Path::new("manifest.json")).unwrap_err();
        assert!(
            matches!(e, BundleError::InvalidField { ref field, .. } if field == "models.encoder.file"),
            "{e}"
        );
    }
}
