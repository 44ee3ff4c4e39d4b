//! The bundle: the contract between `train/` and the run-time monitor.
//!
//! A bundle is a folder:
//!
//! ```text
//! manifest.json    this schema (format_version 1)
//! encoder.onnx     frames  uint8   [N,S,S,3]                 -> tokens       float32 [N,T,D]
//! dynamics.onnx    tokens  float32 [N,H,T,D],
//!                  actions float32 [N,H,A],
//!                  proprio float32 [N,H,P]                   -> next_tokens  float32 [N,T,D],
//!                                                               next_proprio float32 [N,P]
//! barrier.onnx     tokens  float32 [N,T,D], proprio [N,P]    -> barrier      float32 [N,1] or [N]
//! policy.onnx      tokens  float32 [N,T,D], proprio [N,P]    -> action       float32 [N,A] (in the action box)
//! parity.json      inputs and reference outputs of each model (see [`ParitySet`])
//! ```
//!
//! The tensor names above are fixed by the contract. `N` is a dynamic batch dim
//! in every model; the normalisation of frames lives inside the encoder graph.
//!
//! `manifest.json` (every field required unless marked optional):
//!
//! ```json
//! {
//!   "format_version": 1,
//!   "name": "pendulum-small",                      // optional
//!   "env": {"id": "pendulum", "params": {...}},     // id: "pendulum" | "dubins"; params: free-form object
//!   "frame_size": 64,                               // S
//!   "tokens": {"count": 64, "dim": 64},             // T, D
//!   "proprio_dim": 1,                               // P
//!   "action_dim": 1,                                // A
//!   "action_box": {"low": [-6.0], "high": [6.0]},   // A values each, low < high
//!   "history": 3,                                   // H >= 1
//!   "alpha": 0.9,                                   // ok <=> B(next) <= alpha * B(now); 0 < alpha <= 1
//!   "models": {
//!     "encoder":  {"file": "encoder.onnx",
//!                  "inputs":  [{"name": "frames", "dtype": "uint8", "shape": ["N", 64, 64, 3]}],
//!                  "outputs": [{"name": "tokens", "dtype": "float32", "shape": ["N", 64, 64]}]},
//!     "dynamics": {...}, "barrier": {...}, "policy": {...}
//!   },
//!   "parity": "parity.json",
//!   "files": {"encoder.onnx": "<sha256 hex>", ..., "parity.json": "<sha256 hex>"},
//!   "training": {"config": {...}, "metrics": {...}},  // free-form objects
//!   "robust": {"epsilon": 0.004, "delta": 0.01, "n": 4000,   // optional (see below)
//!              "calibration": {...}}                         // free-form
//! }
//! ```
//!
//! `robust` (optional) is the calibrated margin of the run-time check
//! (ARCHITECTURE.md, "The certificate"): the monitor's check is
//! `B_model(next) + epsilon <= alpha * B(now)`, where `epsilon` is a
//! split-conformal `(1 - delta)` quantile of the one-sided residual
//! `B_true(next) - B_model(next)` (only an optimistic model makes a robust pass
//! wrong) over `n` calibration transitions disjoint from training, read into f32
//! rounded up. `epsilon` must be
//! finite and `>= 0`, `delta` in `(0, 1)`, `n >= 1`. A bundle without it is
//! checked with `epsilon = 0` (the plain condition), and says so.
//!
//! Shapes list integers for fixed dims and strings for dynamic ones (the batch
//! dim must be dynamic).
//!
//! # Limits
//!
//! Every size a manifest controls is bounded before anything is allocated
//! for it: `frame_size` in `16..=`[`MAX_FRAME_SIZE`], `history` in
//! `1..=`[`MAX_HISTORY`], `proprio_dim` and `action_dim` in
//! `1..=`[`MAX_VECTOR_DIM`], `tokens.count · tokens.dim <=`
//! [`MAX_LATENT_LEN`] and `history · tokens.count · tokens.dim <=`
//! [`MAX_DYNAMICS_ROW`] (one dynamics row), at most [`MAX_FILES`] entries in
//! `files`. Every number is checked in the precision it is used in:
//! `action_box` and `alpha` are used as f32, so a value finite in f64 but not
//! in f32 (`1e39`) is refused, and so is a box whose width `high - low` or
//! sum `low + high` (the centre) overflows f32.
//!
//! Files are read only when they are regular files (after symlinks): a FIFO,
//! a device (`/dev/zero`) or a folder is refused before it is read (a FIFO is
//! opened non-blocking, so swapping one in after the check cannot hang the
//! read either), and no more than [`MAX_MANIFEST_BYTES`] (the manifest) or
//! [`MAX_FILE_BYTES`] (every other file) are read. [`Bundle::open`] checks, before any number is
//! computed: the schema and version, that every file the manifest names is
//! listed in `files` with a matching sha256, and that the declared signatures
//! agree with the declared dims; [`crate::Models::load`] then checks each ONNX
//! model's actual inputs and outputs (names, dtypes, shapes) against the
//! manifest. Each failure is a distinct [`BundleError`] naming file and field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::error::{BundleError, Result};

/// The manifest format version this build reads.
pub const FORMAT_VERSION: u32 = 1;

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

/// The four models of a bundle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Frame encoder.
    Encoder,
    /// Latent transition model.
    Dynamics,
    /// Barrier certificate B(z, p).
    Barrier,
    /// Policy π(z, p).
    Policy,
}

impl Role {
    /// All roles, in manifest order.
    pub const ALL: [Role; 4] = [Role::Encoder, Role::Dynamics, Role::Barrier, Role::Policy];

    /// The manifest key.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Encoder => "encoder",
            Role::Dynamics => "dynamics",
            Role::Barrier => "barrier",
            Role::Policy => "policy",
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
    /// Format version (== [`FORMAT_VERSION`]).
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
    /// Parity set file name.
    pub parity: String,
    /// sha256 (lower-case hex) of every file, by file name.
    pub files: BTreeMap<String, String>,
    /// Training config and metrics (free-form).
    pub training: Value,
    /// The calibrated margin of the run-time check, when the bundle has one.
    pub robust: Option<Robust>,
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
    /// The spec of one model.
    pub fn model(&self, role: Role) -> &ModelSpec {
        &self.models[role as usize]
    }

    /// Bytes of one frame (S·S·3).
    pub fn frame_len(&self) -> usize {
        self.frame_size * self.frame_size * 3
    }

    /// Floats of one latent (T·D).
    pub fn latent_len(&self) -> usize {
        self.token_count * self.token_dim
    }

    /// Parse and check a manifest (no file access).
    pub fn parse(text: &str, file: &Path) -> Result<Manifest, BundleError> {
        let v: Value = serde_json::from_str(text).map_err(|e| BundleError::Json {
            file: file.to_path_buf(),
            message: e.to_string(),
        })?;
        let f = Fields { file };
        let root = f.object(&v, "")?;
        let version = f.int(root, "format_version")?;
        if version != i64::from(FORMAT_VERSION) {
            return Err(BundleError::UnsupportedVersion {
                file: file.to_path_buf(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let name = match root.get("name") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(_) => return Err(f.invalid("name", "must be a string")),
        };
        let env = f.object(f.req(root, "env")?, "env")?;
        let env_id = f.string(env, "env.id")?;
        let env_id = match env_id.as_str() {
            "pendulum" => EnvId::Pendulum,
            "dubins" => EnvId::Dubins,
            other => {
                return Err(BundleError::UnknownEnv {
                    file: file.to_path_buf(),
                    found: other.to_string(),
                })
            }
        };
        let env_params = f.req(env, "env.params")?.clone();
        if !env_params.is_object() {
            return Err(f.invalid("env.params", "must be an object"));
        }
        let frame_size = f.positive(root, "frame_size")?;
        if !(16..=MAX_FRAME_SIZE).contains(&frame_size) {
            return Err(f.invalid("frame_size", &format!("must be in 16..={MAX_FRAME_SIZE}")));
        }
        let tokens = f.object(f.req(root, "tokens")?, "tokens")?;
        let token_count = f.positive(tokens, "tokens.count")?;
        let token_dim = f.positive(tokens, "tokens.dim")?;
        let latent = token_count.saturating_mul(token_dim);
        if latent > MAX_LATENT_LEN {
            return Err(f.invalid(
                "tokens",
                &format!("count * dim is {latent}, at most {MAX_LATENT_LEN}"),
            ));
        }
        let proprio_dim = f.positive(root, "proprio_dim")?;
        let action_dim = f.positive(root, "action_dim")?;
        for (field, v) in [("proprio_dim", proprio_dim), ("action_dim", action_dim)] {
            if v > MAX_VECTOR_DIM {
                return Err(f.invalid(field, &format!("must be in 1..={MAX_VECTOR_DIM}")));
            }
        }
        let bx = f.object(f.req(root, "action_box")?, "action_box")?;
        let action_low = f.floats(bx, "action_box.low", action_dim)?;
        let action_high = f.floats(bx, "action_box.high", action_dim)?;
        if action_low.iter().zip(&action_high).any(|(l, h)| l >= h) {
            return Err(f.invalid("action_box", "every low must be < high"));
        }
        // the monitor computes the centre (the fallback) and the candidate
        // grid, low + (high - low)·t, in f32: both must stay finite
        if action_low
            .iter()
            .zip(&action_high)
            .any(|(l, h)| !(h - l).is_finite() || !(l + h).is_finite())
        {
            return Err(f.invalid(
                "action_box",
                "high - low and low + high must be finite in float32",
            ));
        }
        let history = f.positive(root, "history")?;
        if history > MAX_HISTORY {
            return Err(f.invalid("history", &format!("must be in 1..={MAX_HISTORY}")));
        }
        let row = history.saturating_mul(latent);
        if row > MAX_DYNAMICS_ROW {
            return Err(f.invalid(
                "history",
                &format!(
                    "history * tokens.count * tokens.dim is {row}, at most {MAX_DYNAMICS_ROW}"
                ),
            ));
        }
        let alpha = f.float(root, "alpha")?;
        if !(alpha > 0.0 && alpha <= 1.0) {
            return Err(f.invalid("alpha", "must be in (0, 1]"));
        }
        let parity = f.string(root, "parity")?;
        let files_v = f.object(f.req(root, "files")?, "files")?;
        if files_v.len() > MAX_FILES {
            return Err(f.invalid(
                "files",
                &format!("lists {} files, at most {MAX_FILES}", files_v.len()),
            ));
        }
        let mut files = BTreeMap::new();
        for (k, h) in files_v {
            let field = format!("files.{k}");
            let h = h
                .as_str()
                .ok_or_else(|| f.invalid(&field, "must be a sha256 hex string"))?;
            if h.len() != 64 || !h.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(f.invalid(&field, "must be 64 hex digits"));
            }
            check_file_name(&f, &field, k)?;
            files.insert(k.clone(), h.to_ascii_lowercase());
        }
        check_file_name(&f, "parity", &parity)?;
        if !files.contains_key(&parity) {
            return Err(f.missing(&format!("files.{parity}")));
        }
        let training = f.req(root, "training")?.clone();
        let tr = f.object(&training, "training")?;
        for k in ["config", "metrics"] {
            if !f.req(tr, &format!("training.{k}"))?.is_object() {
                return Err(f.invalid(&format!("training.{k}"), "must be an object"));
            }
        }
        let models_v = f.object(f.req(root, "models")?, "models")?;
        let mut models = Vec::with_capacity(4);
        for role in Role::ALL {
            let spec = f.model(models_v, role)?;
            check_file_name(&f, &format!("models.{}.file", role.as_str()), &spec.file)?;
            if !files.contains_key(&spec.file) {
                return Err(f.missing(&format!("files.{}", spec.file)));
            }
            models.push(spec);
        }
        let models: [ModelSpec; 4] = models
            .try_into()
            .map_err(|_| f.invalid("models", "expected four models"))?;
        let robust = match root.get("robust") {
            None | Some(Value::Null) => None,
            Some(v) => Some(f.robust(v)?),
        };
        let m = Manifest {
            format_version: FORMAT_VERSION,
            name,
            env: env_id,
            env_params,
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
            parity,
            files,
            training,
            robust,
        };
        m.check_contract(file)?;
        Ok(m)
    }

    /// The signatures the contract requires for `role`, given the declared dims.
    /// The barrier output may also be `[N]`; [`Manifest::parse`] accepts both.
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
        }
    }

    /// Check the declared signatures against the contract (names, dtypes, dims; dynamic batch).
    fn check_contract(&self, file: &Path) -> Result<(), BundleError> {
        for role in Role::ALL {
            let spec = self.model(role);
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

fn check_file_name(f: &Fields<'_>, field: &str, name: &str) -> Result<(), BundleError> {
    let p = Path::new(name);
    let plain = p.components().count() == 1
        && matches!(p.components().next(), Some(std::path::Component::Normal(_)));
    if name.is_empty() || !plain {
        return Err(f.invalid(field, "must be a plain file name inside the bundle"));
    }
    Ok(())
}

/// Typed field access over a JSON document, with errors naming file and field.
struct Fields<'a> {
    file: &'a Path,
}

type Obj = serde_json::Map<String, Value>;

impl Fields<'_> {
    fn missing(&self, field: &str) -> BundleError {
        BundleError::MissingField {
            file: self.file.to_path_buf(),
            field: field.to_string(),
        }
    }
    fn invalid(&self, field: &str, reason: &str) -> BundleError {
        BundleError::InvalidField {
            file: self.file.to_path_buf(),
            field: field.to_string(),
            reason: reason.to_string(),
        }
    }
    fn leaf(field: &str) -> &str {
        field.rsplit('.').next().unwrap_or(field)
    }
    fn req<'v>(&self, o: &'v Obj, field: &str) -> Result<&'v Value, BundleError> {
        match o.get(Self::leaf(field)) {
            None | Some(Value::Null) => Err(self.missing(field)),
            Some(v) => Ok(v),
        }
    }
    fn object<'v>(&self, v: &'v Value, field: &str) -> Result<&'v Obj, BundleError> {
        v.as_object().ok_or_else(|| {
            self.invalid(
                if field.is_empty() { "<root>" } else { field },
                "must be an object",
            )
        })
    }
    fn int(&self, o: &Obj, field: &str) -> Result<i64, BundleError> {
        self.req(o, field)?
            .as_i64()
            .ok_or_else(|| self.invalid(field, "must be an integer"))
    }
    fn positive(&self, o: &Obj, field: &str) -> Result<usize, BundleError> {
        let n = self.int(o, field)?;
        if n <= 0 || n > 1 << 20 {
            return Err(self.invalid(field, "must be a positive integer"));
        }
        usize::try_from(n).map_err(|_| self.invalid(field, "must be a positive integer"))
    }
    fn float(&self, o: &Obj, field: &str) -> Result<f32, BundleError> {
        let x = self
            .req(o, field)?
            .as_f64()
            .ok_or_else(|| self.invalid(field, "must be a number"))?;
        // checked in the precision it is used in (f32): 1e39 is finite in f64 only
        let y = x as f32;
        if !x.is_finite() || !y.is_finite() {
            return Err(self.invalid(field, "must be finite in float32"));
        }
        Ok(y)
    }
    fn robust(&self, v: &Value) -> Result<Robust, BundleError> {
        let o = self.object(v, "robust")?;
        let eps = self
            .req(o, "robust.epsilon")?
            .as_f64()
            .ok_or_else(|| self.invalid("robust.epsilon", "must be a number"))?;
        // checked in the precision it is used in (f32)
        if !(eps >= 0.0 && (eps as f32).is_finite()) {
            return Err(self.invalid("robust.epsilon", "must be finite and >= 0"));
        }
        let delta = self
            .req(o, "robust.delta")?
            .as_f64()
            .ok_or_else(|| self.invalid("robust.delta", "must be a number"))?;
        if !(delta > 0.0 && delta < 1.0) {
            return Err(self.invalid("robust.delta", "must be in (0, 1)"));
        }
        let n = self
            .req(o, "robust.n")?
            .as_u64()
            .filter(|&n| n >= 1)
            .ok_or_else(|| self.invalid("robust.n", "must be a positive integer"))?;
        let calibration = o.get("calibration").cloned().unwrap_or(Value::Null);
        // rounded up, never down: a margin below the calibrated one would be optimistic
        let mut e32 = eps as f32;
        if f64::from(e32) < eps {
            e32 = f32::from_bits(e32.to_bits() + 1);
        }
        if !e32.is_finite() {
            return Err(self.invalid("robust.epsilon", "must be finite and >= 0"));
        }
        Ok(Robust {
            epsilon: e32,
            delta,
            n,
            calibration,
        })
    }
    fn string(&self, o: &Obj, field: &str) -> Result<String, BundleError> {
        self.req(o, field)?
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| self.invalid(field, "must be a string"))
    }
    fn floats(&self, o: &Obj, field: &str, n: usize) -> Result<Vec<f32>, BundleError> {
        let a = self
            .req(o, field)?
            .as_array()
            .ok_or_else(|| self.invalid(field, "must be an array of numbers"))?;
        if a.len() != n {
            return Err(self.invalid(
                field,
                &format!("must have {n} values (action_dim), has {}", a.len()),
            ));
        }
        // checked in the precision they are used in (f32): 1e39 is finite in f64 only
        a.iter()
            .map(|x| match x.as_f64().map(|v| v as f32) {
                Some(v) if v.is_finite() => Ok(v),
                _ => Err(self.invalid(field, "must hold numbers finite in float32")),
            })
            .collect()
    }
    fn model(&self, models: &Obj, role: Role) -> Result<ModelSpec, BundleError> {
        let base = format!("models.{}", role.as_str());
        let m = match models.get(role.as_str()) {
            None | Some(Value::Null) => return Err(self.missing(&base)),
            Some(v) => self.object(v, &base)?,
        };
        let file = match m.get("file") {
            None | Some(Value::Null) => return Err(self.missing(&format!("{base}.file"))),
            Some(v) => v
                .as_str()
                .ok_or_else(|| self.invalid(&format!("{base}.file"), "must be a string"))?
                .to_string(),
        };
        let inputs = self.tensors(m, &format!("{base}.inputs"))?;
        let outputs = self.tensors(m, &format!("{base}.outputs"))?;
        Ok(ModelSpec {
            role,
            file,
            inputs,
            outputs,
        })
    }
    fn tensors(&self, m: &Obj, field: &str) -> Result<Vec<TensorSpec>, BundleError> {
        let arr = self
            .req(m, field)?
            .as_array()
            .ok_or_else(|| self.invalid(field, "must be an array"))?;
        let mut out = Vec::with_capacity(arr.len());
        for (i, t) in arr.iter().enumerate() {
            let base = format!("{field}[{i}]");
            let o = self.object(t, &base)?;
            let get = |k: &str| match o.get(k) {
                None | Some(Value::Null) => Err(self.missing(&format!("{base}.{k}"))),
                Some(v) => Ok(v),
            };
            let name = get("name")?
                .as_str()
                .ok_or_else(|| self.invalid(&format!("{base}.name"), "must be a string"))?
                .to_string();
            let dtype = match get("dtype")?.as_str() {
                Some("uint8") => DType::U8,
                Some("float32") => DType::F32,
                _ => {
                    return Err(
                        self.invalid(&format!("{base}.dtype"), "must be \"uint8\" or \"float32\"")
                    )
                }
            };
            let shape =
                get("shape")?
                    .as_array()
                    .ok_or_else(|| self.invalid(&format!("{base}.shape"), "must be an array"))?
                    .iter()
                    .map(|d| match d {
                        Value::String(s) => Ok(Dim::Dynamic(s.clone())),
                        Value::Number(n) => n
                            .as_u64()
                            .and_then(|n| usize::try_from(n).ok())
                            .map(Dim::Fixed)
                            .ok_or_else(|| {
                                self.invalid(
                                    &format!("{base}.shape"),
                                    "dims must be non-negative integers or names",
                                )
                            }),
                        _ => Err(self
                            .invalid(&format!("{base}.shape"), "dims must be integers or names")),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
            out.push(TensorSpec { name, dtype, shape });
        }
        Ok(out)
    }
}

/// A bundle whose manifest and file hashes have been checked; model bytes are held in memory
/// (so the bytes hashed are the bytes loaded).
#[derive(Debug, Clone)]
pub struct Bundle {
    /// The bundle folder.
    pub dir: PathBuf,
    /// The checked manifest.
    pub manifest: Manifest,
    model_bytes: [Vec<u8>; 4],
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
            name == manifest.parity.as_str() || manifest.models.iter().any(|m| m.file == name)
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
        let take = |name: &str| blobs.get(name).cloned().unwrap_or_default();
        let model_bytes = [
            take(&manifest.models[0].file),
            take(&manifest.models[1].file),
            take(&manifest.models[2].file),
            take(&manifest.models[3].file),
        ];
        let parity_bytes = take(&manifest.parity);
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
        &self.model_bytes[role as usize]
    }

    /// Path of one model file.
    pub fn model_path(&self, role: Role) -> PathBuf {
        self.dir.join(&self.manifest.model(role).file)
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
        for (role, case) in [
            ("encoder", &p.encoder),
            ("dynamics", &p.dynamics),
            ("barrier", &p.barrier),
            ("policy", &p.policy),
        ] {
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

    /// The case of one role.
    pub fn case(&self, role: Role) -> &ParityCase {
        match role {
            Role::Encoder => &self.encoder,
            Role::Dynamics => &self.dynamics,
            Role::Barrier => &self.barrier,
            Role::Policy => &self.policy,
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
