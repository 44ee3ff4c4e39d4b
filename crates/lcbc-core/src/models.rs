//! The ONNX models of a bundle (four, six with the split dynamics) as ONNX
//! Runtime sessions, with batched evaluation over flat row-major buffers.
//!
//! [`Models::load`] builds one session per model from the hash-checked bytes
//! and checks each session's inputs and outputs (names, dtypes, shapes)
//! against the manifest before anything runs. Every call takes a batch of `n`
//! rows, checks buffer lengths, and checks the output sizes it gets back; it is
//! what the [`crate::Monitor`] uses per step and what `verify` uses to sweep a
//! grid.
//!
//! # Binding by name
//!
//! Every input is fed, and every output read, by its contract name
//! (`tokens`, `actions`, `proprio`, ... see [`crate::bundle`]), never by its
//! position in the manifest or in the graph: a manifest that lists the
//! dynamics inputs as `[tokens, proprio, actions]` gets the same results as
//! one in contract order. The names are checked at load: the manifest's
//! declared names are exactly the contract's ([`Manifest::parse`]) and the
//! graph's are exactly the manifest's ([`Models::load`]).
//!
//! # Batch invariance
//!
//! Results are bit-identical whatever the batch size, by construction: every
//! session run of a model has one fixed number of rows, its chunk
//! ([`CHUNK_ROWS`]; the encoder's [`ENCODER_CHUNK_ROWS`], the split's
//! context's [`CONTEXT_CHUNK_ROWS`]). A call of `n` rows runs `ceil(n /
//! chunk)` times, the last chunk padded to the full size by repeating its
//! last row (the padding's outputs are dropped). A row's result
//! therefore comes from the same graph at the same shape whatever `n` is, so
//! ONNX Runtime picks the same kernels (its MLAS library has, for instance, a
//! one-row GEMV path whose rounding differs from its GEMM) and the same
//! thread partition. What is left is that the models compute each row on its
//! own, which the contract requires (no op mixes rows) and which the tests
//! check to the bit: every position in a chunk, and batch sizes 1 to 64, for
//! each model, `Monitor::check`, `check_many` and `filter`, and `verify
//! --batch`.
//!
//! The cost is that a single row pays for [`CHUNK_ROWS`] rows; for the
//! shipped models one chunk costs about as much as two single-row runs. The
//! encoder runs one frame at a time: a monitor step observes one frame, and a
//! frame is already T rows of the encoder's matrices.

use std::time::Instant;

use ort::session::{Session, SessionInputValue, SessionInputs, SessionOutputs};
use ort::value::{TensorElementType, TensorRef, ValueType};

use crate::bundle::{fmt_shape, Bundle, DType, Dim, Manifest, Role, TensorSpec};
use crate::error::{BundleError, Error, Result};
use crate::runtime::{Runtime, SessionOptions};

/// Rows of every session run (see the module docs, "Batch invariance"),
/// except the split's context model's.
pub const CHUNK_ROWS: usize = 4;
/// Rows of every run of the split's context model: one history per run (a
/// monitor step has one; the context's matrices still have (H-1)·T rows).
pub const CONTEXT_CHUNK_ROWS: usize = 1;
/// Frames of every encoder run: one (a monitor step observes one frame; the
/// encoder's matrices still have T rows per frame).
pub const ENCODER_CHUNK_ROWS: usize = 1;

struct Model {
    session: Session,
    /// The contract's input names, in contract order.
    inputs: Vec<&'static str>,
    /// The contract's output names, in contract order.
    outputs: Vec<&'static str>,
}

/// The loaded models of one bundle.
pub struct Models {
    manifest: Manifest,
    encoder: Model,
    dynamics: Model,
    barrier: Model,
    policy: Model,
    /// The split dynamics (format version 2): context and step models.
    split: Option<[Model; 2]>,
    /// The maneuver values (format version 3, bundles that have them).
    value: Option<Model>,
    runtime: Runtime,
    pad_frames: Vec<u8>,
    pad: [Vec<f32>; 4],
    clock: Clock,
}

/// Time spent inside ONNX Runtime's `Session::run`, and the number of runs.
#[derive(Default)]
struct Clock {
    time: std::time::Duration,
    runs: u64,
}

impl Clock {
    /// Runs `session` (model role `model`), counting the run when it succeeds.
    fn run<'s, 'i, 'v: 'i, const N: usize>(
        &mut self,
        model: &'static str,
        session: &'s mut Session,
        inputs: impl Into<SessionInputs<'i, 'v, N>>,
    ) -> Result<SessionOutputs<'s>> {
        let t0 = Instant::now();
        let outs = session.run(inputs).map_err(ort_err(model))?;
        self.time += t0.elapsed();
        self.runs += 1;
        Ok(outs)
    }
}

impl std::fmt::Debug for Models {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Models")
            .field("bundle", &self.manifest.name)
            .field("runtime", &self.runtime)
            .finish()
    }
}

fn dtype_of(t: TensorElementType) -> Option<DType> {
    match t {
        TensorElementType::Uint8 => Some(DType::U8),
        TensorElementType::Float32 => Some(DType::F32),
        _ => None,
    }
}

/// The largest of one row's maneuver values; NaN when any is not finite.
fn best_value(row: &[f32]) -> f32 {
    row.iter()
        .try_fold(f32::NEG_INFINITY, |m, &v| v.is_finite().then_some(m.max(v)))
        .unwrap_or(f32::NAN)
}

fn no_maneuver_values() -> Error {
    Error::input("maneuver_values", "the bundle has no maneuver values")
}

/// Check one session outlet list against the manifest's declared tensors.
fn check_outlets(
    file: &std::path::Path,
    field: &str,
    actual: &[ort::value::Outlet],
    declared: &[TensorSpec],
) -> Result<Vec<String>, BundleError> {
    let sig = |reason: String, f: String| BundleError::Signature {
        file: file.to_path_buf(),
        field: f,
        reason,
    };
    if actual.len() != declared.len() {
        let names: Vec<&str> = actual.iter().map(|o| o.name()).collect();
        return Err(sig(
            format!(
                "declares {} tensors, the model has {} ({names:?})",
                declared.len(),
                actual.len()
            ),
            field.to_string(),
        ));
    }
    for (i, d) in declared.iter().enumerate() {
        let f = format!("{field}[{i}]");
        let Some(o) = actual.iter().find(|o| o.name() == d.name) else {
            let names: Vec<&str> = actual.iter().map(|o| o.name()).collect();
            return Err(sig(
                format!("names `{}`, the model has {names:?}", d.name),
                format!("{f}.name"),
            ));
        };
        let ValueType::Tensor { ty, shape, .. } = o.dtype() else {
            return Err(sig("is not a tensor in the model".into(), f));
        };
        match dtype_of(*ty) {
            Some(t) if t == d.dtype => {}
            _ => {
                return Err(sig(
                    format!("is {}, the model has {ty:?}", d.dtype.as_str()),
                    format!("{f}.dtype"),
                ))
            }
        }
        let dims: &[i64] = shape;
        let ok = dims.len() == d.shape.len()
            && dims.iter().zip(&d.shape).all(|(a, e)| match e {
                Dim::Fixed(n) => i64::try_from(*n).map(|n| n == *a).unwrap_or(false),
                Dim::Dynamic(_) => *a < 0,
            });
        if !ok {
            return Err(sig(
                format!(
                    "is {}, the model has {dims:?} (-1 = dynamic)",
                    fmt_shape(&d.shape)
                ),
                format!("{f}.shape"),
            ));
        }
    }
    Ok(declared.iter().map(|d| d.name.clone()).collect())
}

impl Model {
    fn load(rt: &Runtime, bundle: &Bundle, role: Role, opts: &SessionOptions) -> Result<Model> {
        let file = bundle.model_path(role);
        let spec = bundle
            .manifest
            .model(role)
            .ok_or_else(|| BundleError::MissingField {
                file: bundle.dir.join("manifest.json"),
                field: format!("models.{}", role.as_str()),
            })?;
        let mut builder = rt.builder(opts)?;
        let session = builder
            .commit_from_memory(bundle.model_bytes(role))
            .map_err(|e| BundleError::BadModel {
                file: file.clone(),
                message: e.to_string(),
            })?;
        let base = format!("models.{}", role.as_str());
        check_outlets(
            &file,
            &format!("{base}.inputs"),
            session.inputs(),
            &spec.inputs,
        )?;
        check_outlets(
            &file,
            &format!("{base}.outputs"),
            session.outputs(),
            &spec.outputs,
        )?;
        // bound by the contract's names (module docs): the manifest lists
        // exactly these names (checked when it was parsed), in any order
        let (ins, outs) = bundle.manifest.expected(role);
        let inputs: Vec<&'static str> = ins.iter().map(|x| x.0).collect();
        let outputs: Vec<&'static str> = outs.iter().map(|x| x.0).collect();
        for (kind, names, declared) in [
            ("inputs", &inputs, &spec.inputs),
            ("outputs", &outputs, &spec.outputs),
        ] {
            let mut a: Vec<&str> = names.clone();
            let mut b: Vec<&str> = declared.iter().map(|t| t.name.as_str()).collect();
            a.sort_unstable();
            b.sort_unstable();
            if a != b {
                return Err(BundleError::Signature {
                    file,
                    field: format!("{base}.{kind}"),
                    reason: format!("names {b:?}, the contract requires {a:?}"),
                }
                .into());
            }
        }
        Ok(Model {
            session,
            inputs,
            outputs,
        })
    }

    /// Runs the model on `n` rows of `ins` (bound to the contract's input
    /// names, in order) in chunks of `size` rows, the last padded; `each`
    /// gets a chunk's outputs, the output names and its real rows.
    #[allow(clippy::too_many_arguments)]
    fn run_chunks(
        &mut self,
        name: &'static str,
        ins: &[In<'_>],
        n: usize,
        size: usize,
        pads: &mut [Vec<f32>; 4],
        clock: &mut Clock,
        mut each: impl FnMut(&SessionOutputs<'_>, &[&'static str], usize, &mut Clock) -> Result<()>,
    ) -> Result<()> {
        let e = ort_err(name);
        for c in (0..n).step_by(size) {
            let r = size.min(n - c);
            let mut values: Vec<(&'static str, SessionInputValue<'_>)> =
                Vec::with_capacity(ins.len());
            for ((x, pad), key) in ins.iter().zip(pads.iter_mut()).zip(&self.inputs) {
                let rows = x.chunk(c, r, size, pad);
                let t =
                    TensorRef::from_array_view((chunk_shape(size, &x.dims), rows)).map_err(&e)?;
                values.push((*key, t.into()));
            }
            let outs = clock.run(name, &mut self.session, values)?;
            each(&outs, &self.outputs, r, clock)?;
        }
        Ok(())
    }
}

/// `n · per_row`, or an input error when it overflows.
fn rows_len(what: &str, n: usize, per_row: usize) -> Result<usize> {
    n.checked_mul(per_row)
        .ok_or_else(|| Error::input(what, format!("{n} rows of {per_row} values overflow")))
}

fn need(what: &str, got: usize, n: usize, per_row: usize) -> Result<()> {
    let want = rows_len(what, n, per_row)?;
    if got != want {
        return Err(Error::input(
            what,
            format!("has {got} values, expected {want}"),
        ));
    }
    Ok(())
}

fn ort_err(model: &'static str) -> impl Fn(ort::Error) -> Error {
    move |e| Error::Inference {
        model,
        message: e.to_string(),
    }
}

/// Rows `c..c + r` of `data` (rows of `len` values), padded to `size`
/// rows by repeating the last one (in `pad`) when `r` is short.
fn chunk<'b, T: Copy>(
    data: &'b [T],
    len: usize,
    c: usize,
    r: usize,
    size: usize,
    pad: &'b mut Vec<T>,
) -> &'b [T] {
    let rows = &data[c * len..(c + r) * len];
    if r == size {
        return rows;
    }
    pad.clear();
    pad.extend_from_slice(rows);
    let last = &rows[(r - 1) * len..];
    for _ in r..size {
        pad.extend_from_slice(last);
    }
    pad
}

/// `[size, dims...]`.
fn chunk_shape(size: usize, dims: &[usize]) -> Vec<usize> {
    let mut s = Vec::with_capacity(dims.len() + 1);
    s.push(size);
    s.extend_from_slice(dims);
    s
}

/// Output `name` of a chunk run (`CHUNK_ROWS` rows of `per_row` values).
fn output<'o>(
    model: &'static str,
    name: &str,
    outs: &'o SessionOutputs<'_>,
    per_row: usize,
) -> Result<&'o [f32]> {
    output_rows(model, name, outs, CHUNK_ROWS, per_row)
}

/// Output `name` of a chunk run of `rows` rows of `per_row` values.
fn output_rows<'o>(
    model: &'static str,
    name: &str,
    outs: &'o SessionOutputs<'_>,
    rows: usize,
    per_row: usize,
) -> Result<&'o [f32]> {
    let v = outs.get(name).ok_or_else(|| Error::Inference {
        model,
        message: format!("output `{name}` missing"),
    })?;
    let (_, data) = v.try_extract_tensor::<f32>().map_err(ort_err(model))?;
    let expected = rows * per_row;
    if data.len() != expected {
        return Err(Error::OutputShape {
            model,
            output: name.to_string(),
            expected,
            got: data.len(),
        });
    }
    Ok(data)
}

/// One f32 input of a chunk run: its rows and the dims of one row; with
/// `of`, run row `i` is `data`'s row `of[i]` (rows shared between run rows,
/// such as one history's cache for every candidate action).
struct In<'a> {
    data: &'a [f32],
    dims: Vec<usize>,
    of: Option<&'a [usize]>,
}

impl<'a> In<'a> {
    fn rows(data: &'a [f32], dims: Vec<usize>) -> In<'a> {
        In {
            data,
            dims,
            of: None,
        }
    }

    fn len(&self) -> usize {
        self.dims.iter().product()
    }

    /// Run rows `c..c + r`, padded to `size` rows (see [`chunk`]).
    fn chunk<'b>(&'b self, c: usize, r: usize, size: usize, pad: &'b mut Vec<f32>) -> &'b [f32] {
        let len = self.len();
        let Some(of) = self.of else {
            return chunk(self.data, len, c, r, size, pad);
        };
        pad.clear();
        for i in (c..c + r).chain(std::iter::repeat_n(c + r - 1, size - r)) {
            let j = of[i];
            pad.extend_from_slice(&self.data[j * len..(j + 1) * len]);
        }
        pad
    }
}

impl Models {
    /// Build the four sessions and check their signatures against the manifest.
    pub fn load(runtime: &Runtime, bundle: &Bundle, opts: &SessionOptions) -> Result<Models> {
        Ok(Models {
            manifest: bundle.manifest.clone(),
            encoder: Model::load(runtime, bundle, Role::Encoder, opts)?,
            dynamics: Model::load(runtime, bundle, Role::Dynamics, opts)?,
            barrier: Model::load(runtime, bundle, Role::Barrier, opts)?,
            policy: Model::load(runtime, bundle, Role::Policy, opts)?,
            runtime: runtime.clone(),
            pad_frames: Vec::new(),
            split: match bundle.manifest.split {
                Some(_) => Some([
                    Model::load(runtime, bundle, Role::DynamicsContext, opts)?,
                    Model::load(runtime, bundle, Role::DynamicsStep, opts)?,
                ]),
                None => None,
            },
            value: match bundle.manifest.maneuver_values {
                Some(_) => Some(Model::load(runtime, bundle, Role::ManeuverValue, opts)?),
                None => None,
            },
            pad: Default::default(),
            clock: Clock::default(),
        })
    }

    /// Whether the bundle has maneuver values (format version 3).
    pub fn has_maneuver_values(&self) -> bool {
        self.value.is_some()
    }

    /// Total wall time spent inside ONNX Runtime `Session::run` calls, and their
    /// number, since load (for overhead accounting in benchmarks).
    pub fn session_time(&self) -> (std::time::Duration, u64) {
        (self.clock.time, self.clock.runs)
    }

    /// The manifest of the bundle these models came from.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Encode `n` frames (`uint8 [n,S,S,3]`) into tokens (`[n,T,D]`), written to `out`.
    pub fn encode_into(&mut self, frames: &[u8], n: usize, out: &mut Vec<f32>) -> Result<()> {
        let s = self.manifest.frame_size;
        let (flen, ld) = (self.manifest.frame_len(), self.manifest.latent_len());
        need("frames", frames.len(), n, flen)?;
        out.clear();
        let m = &mut self.encoder;
        let e = ort_err("encoder");
        let size = ENCODER_CHUNK_ROWS;
        for c in (0..n).step_by(size) {
            let r = size.min(n - c);
            let x = chunk(frames, flen, c, r, size, &mut self.pad_frames);
            let t = TensorRef::from_array_view(([size, s, s, 3], x)).map_err(&e)?;
            let outs = self
                .clock
                .run("encoder", &mut m.session, ort::inputs![m.inputs[0] => t])?;
            let z = output_rows("encoder", m.outputs[0], &outs, size, ld)?;
            out.extend_from_slice(&z[..r * ld]);
        }
        Ok(())
    }

    /// Encode `n` frames; returns `[n,T,D]` row-major.
    pub fn encode(&mut self, frames: &[u8], n: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.encode_into(frames, n, &mut out)?;
        Ok(out)
    }

    /// Encode `n` frames like [`Models::encode`], running the encoder once per
    /// distinct frame: byte-identical frames (found by hash, confirmed byte
    /// by byte) share one encoding. The encoder is batch-invariant (module
    /// docs), so the tokens are the same bits as encoding every frame.
    /// `n` is at most what `frames` holds, so the bookkeeping is bounded by
    /// the caller's own buffer.
    pub fn encode_distinct(&mut self, frames: &[u8], n: usize) -> Result<Vec<f32>> {
        use std::collections::HashMap;
        use std::hash::{Hash, Hasher};
        let flen = self.manifest.frame_len();
        need("frames", frames.len(), n, flen)?;
        let frame = |i: usize| &frames[i * flen..(i + 1) * flen];
        // representative of each frame, and the distinct frames in first-seen order
        let mut first: HashMap<u64, Vec<usize>> = HashMap::with_capacity(n);
        let mut slot = Vec::with_capacity(n);
        let mut distinct: Vec<usize> = Vec::with_capacity(n);
        for i in 0..n {
            let mut hs = std::collections::hash_map::DefaultHasher::new();
            frame(i).hash(&mut hs);
            let reps = first.entry(hs.finish()).or_default();
            match reps.iter().find(|&&u| frame(distinct[u]) == frame(i)) {
                Some(&u) => slot.push(u),
                None => {
                    reps.push(distinct.len());
                    slot.push(distinct.len());
                    distinct.push(i);
                }
            }
        }
        if distinct.len() == n {
            return self.encode(frames, n);
        }
        let mut packed = Vec::with_capacity(distinct.len() * flen);
        for &i in &distinct {
            packed.extend_from_slice(frame(i));
        }
        let z = self.encode(&packed, distinct.len())?;
        let ld = self.manifest.latent_len();
        let mut out = Vec::with_capacity(n * ld);
        for &u in &slot {
            out.extend_from_slice(&z[u * ld..(u + 1) * ld]);
        }
        Ok(out)
    }

    /// One step of the latent dynamics for `n` rows: `tokens [n,H,T,D]`,
    /// `actions [n,H,A]`, `proprio [n,H,P]` → (`next_tokens [n,T,D]`, `next_proprio [n,P]`).
    ///
    /// With the split dynamics (format version 2) this is [`Models::context`]
    /// of each row and [`Models::step_into`] with its last action, the path
    /// every check takes; [`Models::dynamics_full_into`] runs the full graph.
    pub fn dynamics_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let (ctx, last, of) = self.context_of_rows(tokens, actions, proprio, n)?;
        self.step_into(&ctx, &of, &last, next_tokens, next_proprio)
    }

    /// The full graph `dynamics.onnx` on `n` rows (shapes as
    /// [`Models::dynamics_into`]), whether or not the bundle has the split:
    /// for parity and for comparisons with the split.
    pub fn dynamics_full_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let ins = self.dynamics_inputs(tokens, actions, proprio, n)?;
        let (ld, p) = (self.manifest.latent_len(), self.manifest.proprio_dim);
        next_tokens.clear();
        next_proprio.clear();
        let (pad, clock) = (&mut self.pad, &mut self.clock);
        self.dynamics.run_chunks(
            "dynamics",
            &ins,
            n,
            CHUNK_ROWS,
            pad,
            clock,
            |outs, names, r, _| {
                let zn = output("dynamics", names[0], outs, ld)?;
                let pn = output("dynamics", names[1], outs, p)?;
                next_tokens.extend_from_slice(&zn[..r * ld]);
                next_proprio.extend_from_slice(&pn[..r * p]);
                Ok(())
            },
        )
    }

    /// The dynamics inputs of `n` rows, checked for length.
    fn dynamics_inputs<'a>(
        &self,
        tokens: &'a [f32],
        actions: &'a [f32],
        proprio: &'a [f32],
        n: usize,
    ) -> Result<[In<'a>; 3]> {
        let mf = &self.manifest;
        let (h, t, d, a, p) = (
            mf.history,
            mf.token_count,
            mf.token_dim,
            mf.action_dim,
            mf.proprio_dim,
        );
        let ins = [
            In::rows(tokens, vec![h, t, d]),
            In::rows(actions, vec![h, a]),
            In::rows(proprio, vec![h, p]),
        ];
        for (name, x) in ["tokens", "actions", "proprio"].iter().zip(&ins) {
            need(name, x.data.len(), n, x.len())?;
        }
        Ok(ins)
    }

    /// [`Models::context`] of `n` full rows, their last actions and the
    /// identity row map.
    fn context_of_rows(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
    ) -> Result<(Context, Vec<f32>, Vec<usize>)> {
        self.dynamics_inputs(tokens, actions, proprio, n)?;
        let (h, a) = (self.manifest.history, self.manifest.action_dim);
        let mut past = Vec::with_capacity(n * (h - 1) * a);
        let mut last = Vec::with_capacity(n * a);
        for row in actions.chunks_exact(h * a) {
            past.extend_from_slice(&row[..(h - 1) * a]);
            last.extend_from_slice(&row[(h - 1) * a..]);
        }
        let ctx = self.context(tokens, &past, proprio, n)?;
        Ok((ctx, last, (0..n).collect()))
    }

    /// One step of the latent dynamics; returns (`next_tokens`, `next_proprio`).
    pub fn dynamics(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        self.dynamics_into(tokens, actions, proprio, n, &mut a, &mut b)?;
        Ok((a, b))
    }

    /// B at the dynamics' prediction for `n` rows (`[n]` into `out`), the
    /// rows as [`Models::dynamics_into`].
    pub fn dynamics_barrier_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let (ctx, last, of) = self.context_of_rows(tokens, actions, proprio, n)?;
        self.step_barrier_into(&ctx, &of, &last, out)
    }

    /// Whether the bundle has the split dynamics (format version 2).
    pub fn has_split(&self) -> bool {
        self.split.is_some()
    }

    /// The part of a world-model step that does not depend on the action
    /// applied at the last frame, for `n` histories: `tokens [n,H,T,D]`,
    /// `past_actions [n,H-1,A]` (the actions applied at the first H-1
    /// frames), `proprio [n,H,P]`.
    ///
    /// With the split dynamics this runs the context model once per
    /// history (chunks of [`CONTEXT_CHUNK_ROWS`]); without it the history is
    /// kept for the full graph. Either way [`Models::step_into`] and
    /// [`Models::step_barrier_into`] complete the step for any actions, and
    /// every check (the monitor's and verify's) goes through this pair.
    pub fn context(
        &mut self,
        tokens: &[f32],
        past_actions: &[f32],
        proprio: &[f32],
        n: usize,
    ) -> Result<Context> {
        let mf = &self.manifest;
        let (h, a, p, ld) = (mf.history, mf.action_dim, mf.proprio_dim, mf.latent_len());
        need("tokens", tokens.len(), n, h * ld)?;
        need("past_actions", past_actions.len(), n, (h - 1) * a)?;
        need("proprio", proprio.len(), n, h * p)?;
        let last = |x: &[f32], len: usize| -> Vec<f32> {
            x.chunks_exact(h * len)
                .flat_map(|row| &row[(h - 1) * len..])
                .copied()
                .collect()
        };
        let Some([cm, _]) = self.split.as_mut() else {
            return Ok(Context {
                n,
                split: false,
                cache: Vec::new(),
                tokens: tokens.to_vec(),
                proprio: proprio.to_vec(),
                past: past_actions.to_vec(),
            });
        };
        let first = |x: &[f32], len: usize| -> Vec<f32> {
            x.chunks_exact(h * len)
                .flat_map(|row| &row[..(h - 1) * len])
                .copied()
                .collect()
        };
        let (t, d, cl) = (mf.token_count, mf.token_dim, mf.cache_len());
        let (z0, p0) = (first(tokens, ld), first(proprio, p));
        let ins = [
            In::rows(&z0, vec![h - 1, t, d]),
            In::rows(past_actions, vec![h - 1, a]),
            In::rows(&p0, vec![h - 1, p]),
        ];
        let mut cache = Vec::with_capacity(rows_len("cache", n, cl)?);
        let (pad, clock) = (&mut self.pad, &mut self.clock);
        let size = CONTEXT_CHUNK_ROWS;
        cm.run_chunks(
            "dynamics_context",
            &ins,
            n,
            size,
            pad,
            clock,
            |outs, names, r, _| {
                let c = output_rows("dynamics_context", names[0], outs, size, cl)?;
                cache.extend_from_slice(&c[..r * cl]);
                Ok(())
            },
        )?;
        Ok(Context {
            n,
            split: true,
            cache,
            tokens: last(tokens, ld),
            proprio: last(proprio, p),
            past: Vec::new(),
        })
    }

    /// The world model's prediction for `k = of.len()` rows: row `i` is
    /// history `of[i]` of `ctx` with `actions[i]` (`[k,A]`) at its last
    /// frame → `next_tokens [k,T,D]`, `next_proprio [k,P]`.
    pub fn step_into(
        &mut self,
        ctx: &Context,
        of: &[usize],
        actions: &[f32],
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let (ld, p) = (self.manifest.latent_len(), self.manifest.proprio_dim);
        next_tokens.clear();
        next_proprio.clear();
        self.step_chunks(ctx, of, actions, |zn, pn, r, _, _| {
            next_tokens.extend_from_slice(&zn[..r * ld]);
            next_proprio.extend_from_slice(&pn[..r * p]);
            Ok(())
        })
    }

    /// B at the world model's prediction for the rows of
    /// [`Models::step_into`] (`[k]` into `out`): per chunk one step run and
    /// one barrier run, the step's outputs fed to the barrier without a copy
    /// (the monitor's and verify's hot path).
    pub fn step_barrier_into(
        &mut self,
        ctx: &Context,
        of: &[usize],
        actions: &[f32],
        out: &mut Vec<f32>,
    ) -> Result<()> {
        self.step_heads(ctx, of, actions, out, None)
    }

    /// [`Models::step_barrier_into`] and, for a bundle with maneuver values,
    /// the recovery of each prediction ([`Models::recovery_into`]) into
    /// `recovery` (cleared and left empty without them), the values model
    /// run on the same chunk. The barrier values are the same bits as
    /// [`Models::step_barrier_into`]'s.
    pub fn step_barrier_recovery_into(
        &mut self,
        ctx: &Context,
        of: &[usize],
        actions: &[f32],
        out: &mut Vec<f32>,
        recovery: &mut Vec<f32>,
    ) -> Result<()> {
        recovery.clear();
        self.step_heads(ctx, of, actions, out, Some(recovery))
    }

    /// The heads on each chunk's prediction: B into `out`, and with
    /// `recovery` and a values model the recovery of each row.
    fn step_heads(
        &mut self,
        ctx: &Context,
        of: &[usize],
        actions: &[f32],
        out: &mut Vec<f32>,
        mut recovery: Option<&mut Vec<f32>>,
    ) -> Result<()> {
        let (t, d, p) = (
            self.manifest.token_count,
            self.manifest.token_dim,
            self.manifest.proprio_dim,
        );
        let k = self
            .manifest
            .maneuver_values
            .as_ref()
            .map_or(1, |v| v.count.max(1));
        // taken out for the chunks' closure, put back below
        let mut vm = recovery.as_ref().and_then(|_| self.value.take());
        out.clear();
        let (eb, ev) = (ort_err("barrier"), ort_err("maneuver_value"));
        let res = self.step_chunks(ctx, of, actions, |zn, pn, r, bm, clock| {
            let bt = TensorRef::from_array_view(([CHUNK_ROWS, t, d], zn)).map_err(&eb)?;
            let bp = TensorRef::from_array_view(([CHUNK_ROWS, p], pn)).map_err(&eb)?;
            let bouts = clock.run(
                "barrier",
                &mut bm.session,
                ort::inputs![bm.inputs[0] => bt, bm.inputs[1] => bp],
            )?;
            let b = output("barrier", bm.outputs[0], &bouts, 1)?;
            out.extend_from_slice(&b[..r]);
            let (Some(vm), Some(rec)) = (vm.as_mut(), recovery.as_deref_mut()) else {
                return Ok(());
            };
            let vt = TensorRef::from_array_view(([CHUNK_ROWS, t, d], zn)).map_err(&ev)?;
            let vp = TensorRef::from_array_view(([CHUNK_ROWS, p], pn)).map_err(&ev)?;
            let vouts = clock.run(
                "maneuver_value",
                &mut vm.session,
                ort::inputs![vm.inputs[0] => vt, vm.inputs[1] => vp],
            )?;
            let v = output("maneuver_value", vm.outputs[0], &vouts, k)?;
            rec.extend(v[..r * k].chunks(k).map(best_value));
            Ok(())
        });
        if vm.is_some() {
            self.value = vm;
        }
        res
    }

    /// The rows of [`Models::step_into`] in chunks of [`CHUNK_ROWS`]: `each`
    /// gets a chunk's predicted tokens and proprio (all [`CHUNK_ROWS`] rows),
    /// its real rows, the barrier model and the clock.
    fn step_chunks(
        &mut self,
        ctx: &Context,
        of: &[usize],
        actions: &[f32],
        mut each: impl FnMut(&[f32], &[f32], usize, &mut Model, &mut Clock) -> Result<()>,
    ) -> Result<()> {
        let mf = &self.manifest;
        let (h, t, d, a, p) = (
            mf.history,
            mf.token_count,
            mf.token_dim,
            mf.action_dim,
            mf.proprio_dim,
        );
        let k = of.len();
        need("actions", actions.len(), k, a)?;
        if ctx.split != self.split.is_some() || ctx.cache.len() != ctx.n * mf.cache_len() {
            return Err(Error::input(
                "context",
                "comes from a bundle with another dynamics layout",
            ));
        }
        if let Some(&bad) = of.iter().find(|&&j| j >= ctx.n) {
            let n = ctx.n;
            return Err(Error::input(
                "of",
                format!("names history {bad}, the context holds {n}"),
            ));
        }
        let (ld, cdims) = (t * d, mf.cache_dims.clone());
        let (pad, clock, bm) = (&mut self.pad, &mut self.clock, &mut self.barrier);
        let mut full_actions = Vec::new();
        let (name, model, ins) = match self.split.as_mut() {
            Some([_, sm]) => {
                let mut cache = In::rows(&ctx.cache, cdims);
                cache.of = Some(of);
                let mut z = In::rows(&ctx.tokens, vec![t, d]);
                z.of = Some(of);
                let mut pr = In::rows(&ctx.proprio, vec![p]);
                pr.of = Some(of);
                let ins = vec![cache, z, In::rows(actions, vec![a]), pr];
                ("dynamics_step", sm, ins)
            }
            None => {
                full_actions.reserve(k * h * a);
                for (i, &j) in of.iter().enumerate() {
                    let past = (h - 1) * a;
                    full_actions.extend_from_slice(&ctx.past[j * past..(j + 1) * past]);
                    full_actions.extend_from_slice(&actions[i * a..(i + 1) * a]);
                }
                let mut z = In::rows(&ctx.tokens, vec![h, t, d]);
                z.of = Some(of);
                let mut pr = In::rows(&ctx.proprio, vec![h, p]);
                pr.of = Some(of);
                let ins = vec![z, In::rows(&full_actions, vec![h, a]), pr];
                ("dynamics", &mut self.dynamics, ins)
            }
        };
        model.run_chunks(
            name,
            &ins,
            k,
            CHUNK_ROWS,
            pad,
            clock,
            |outs, names, r, clock| {
                let zn = output(name, names[0], outs, ld)?;
                let pn = output(name, names[1], outs, p)?;
                each(zn, pn, r, bm, clock)
            },
        )
    }

    fn head_into(
        &mut self,
        role: Role,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        width: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let mf = &self.manifest;
        let (t, d, p) = (mf.token_count, mf.token_dim, mf.proprio_dim);
        let ins = [In::rows(tokens, vec![t, d]), In::rows(proprio, vec![p])];
        for (name, x) in ["tokens", "proprio"].iter().zip(&ins) {
            need(name, x.data.len(), n, x.len())?;
        }
        let (name, m) = match role {
            Role::Barrier => ("barrier", &mut self.barrier),
            Role::ManeuverValue => match self.value.as_mut() {
                Some(v) => ("maneuver_value", v),
                None => return Err(no_maneuver_values()),
            },
            _ => ("policy", &mut self.policy),
        };
        out.clear();
        let (pad, clock) = (&mut self.pad, &mut self.clock);
        m.run_chunks(
            name,
            &ins,
            n,
            CHUNK_ROWS,
            pad,
            clock,
            |outs, names, r, _| {
                let o = output(name, names[0], outs, width)?;
                out.extend_from_slice(&o[..r * width]);
                Ok(())
            },
        )
    }

    /// Barrier values B(z, p) of `n` rows (`tokens [n,T,D]`, `proprio [n,P]`) → `[n]`.
    pub fn barrier_into(
        &mut self,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        self.head_into(Role::Barrier, tokens, proprio, n, 1, out)
    }

    /// Maneuver values V(z, p) of `n` rows → `[n, K]` (K maneuvers of the
    /// manifest's `maneuver_values`); an input error for a bundle without them.
    pub fn maneuver_values_into(
        &mut self,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let Some(mv) = &self.manifest.maneuver_values else {
            return Err(no_maneuver_values());
        };
        let k = mv.count;
        self.head_into(Role::ManeuverValue, tokens, proprio, n, k, out)
    }

    /// The recovery of `n` rows: the best (largest) maneuver value of each
    /// (NaN where any value is not finite), into `out`.
    pub fn recovery_into(
        &mut self,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        scratch: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        self.maneuver_values_into(tokens, proprio, n, scratch)?;
        let k = self
            .manifest
            .maneuver_values
            .as_ref()
            .map_or(1, |v| v.count.max(1));
        out.clear();
        out.extend(scratch.chunks(k).map(best_value));
        Ok(())
    }

    /// Barrier values of `n` rows.
    pub fn barrier(&mut self, tokens: &[f32], proprio: &[f32], n: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.barrier_into(tokens, proprio, n, &mut out)?;
        Ok(out)
    }

    /// Policy actions π(z, p) of `n` rows → `[n,A]`.
    pub fn policy_into(
        &mut self,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let a = self.manifest.action_dim;
        self.head_into(Role::Policy, tokens, proprio, n, a, out)
    }

    /// Policy actions of `n` rows.
    pub fn policy(&mut self, tokens: &[f32], proprio: &[f32], n: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.policy_into(tokens, proprio, n, &mut out)?;
        Ok(out)
    }

    /// Everything `verify` needs for `n` cells in one call per model: given the
    /// last H frames of each cell (`frames [n,H,S,S,3]`), the proprio history
    /// (`[n,H,P]`) and the actions applied before the last frame (`[n,H-1,A]`),
    /// returns B now, the policy action, and B next under the world model with
    /// the policy action in the last slot.
    pub fn evaluate_batch(
        &mut self,
        frames: &[u8],
        proprio: &[f32],
        past_actions: &[f32],
        n: usize,
    ) -> Result<BatchEval> {
        let mf = &self.manifest;
        let (h, a, p, ld) = (mf.history, mf.action_dim, mf.proprio_dim, mf.latent_len());
        need("frames", frames.len(), n, h * mf.frame_len())?;
        need("proprio", proprio.len(), n, h * p)?;
        need("past_actions", past_actions.len(), n, (h - 1) * a)?;
        let tokens = self.encode_distinct(frames, n * h)?;
        let mut z_now = Vec::with_capacity(n * ld);
        let mut p_now = Vec::with_capacity(n * p);
        for i in 0..n {
            let last = i * h + h - 1;
            z_now.extend_from_slice(&tokens[last * ld..(last + 1) * ld]);
            p_now.extend_from_slice(&proprio[last * p..(last + 1) * p]);
        }
        let b_now = self.barrier(&z_now, &p_now, n)?;
        let action = self.policy(&z_now, &p_now, n)?;
        let mut acts = Vec::with_capacity(n * h * a);
        for i in 0..n {
            acts.extend_from_slice(&past_actions[i * (h - 1) * a..(i + 1) * (h - 1) * a]);
            acts.extend_from_slice(&action[i * a..(i + 1) * a]);
        }
        let (zn, pn) = self.dynamics(&tokens, &acts, proprio, n)?;
        let b_next = self.barrier(&zn, &pn, n)?;
        Ok(BatchEval {
            b_now,
            action,
            b_next,
            next_proprio: pn,
        })
    }
}

/// The part of a world-model step that does not depend on the last
/// frame's action, for `n` histories ([`Models::context`]).
#[derive(Debug, Clone, Default)]
pub struct Context {
    n: usize,
    /// Whether it came from the split dynamics.
    split: bool,
    /// Split: the cache rows, `[n, cache]`; otherwise empty.
    cache: Vec<f32>,
    /// Split: the last frame's tokens `[n,T,D]`; otherwise the history's `[n,H,T,D]`.
    tokens: Vec<f32>,
    /// Split: the last proprio `[n,P]`; otherwise the history's `[n,H,P]`.
    proprio: Vec<f32>,
    /// Without the split: the actions of the first H-1 frames, `[n,H-1,A]`.
    past: Vec<f32>,
}

impl Context {
    /// The number of histories.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether it holds no history.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The split's cache rows, `[n, cache]` (empty without the split).
    pub fn cache(&self) -> &[f32] {
        &self.cache
    }
}

/// Result of [`Models::evaluate_batch`].
#[derive(Debug, Clone, PartialEq)]
pub struct BatchEval {
    /// B(z_t, p_t), `[n]`.
    pub b_now: Vec<f32>,
    /// π(z_t, p_t), `[n,A]`.
    pub action: Vec<f32>,
    /// B(d(z, a, p)), `[n]`.
    pub b_next: Vec<f32>,
    /// Predicted next proprio, `[n,P]`.
    pub next_proprio: Vec<f32>,
}
