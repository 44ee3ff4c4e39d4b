//! The four ONNX models of a bundle as ONNX Runtime sessions, with batched
//! evaluation over flat row-major buffers.
//!
//! [`Models::load`] builds one session per model from the hash-checked bytes
//! and checks each session's inputs and outputs (names, dtypes, shapes)
//! against the manifest before anything runs. Every call takes a batch of `n`
//! rows, checks buffer lengths, and checks the output sizes it gets back; it is
//! what the [`crate::Monitor`] uses per step and what `verify` uses to sweep a
//! grid in one call per model.
//!
//! Batch invariance: results are bit-identical whatever the batch size. The
//! dynamics, barrier and policy run a single row as two identical rows
//! (ONNX Runtime's one-row GEMV kernel rounds differently from its GEMM); the
//! encoder works on `N·T >= 2` token rows already and runs as is.

use std::time::Instant;

use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};

use crate::bundle::{fmt_shape, Bundle, DType, Dim, Manifest, Role, TensorSpec};
use crate::error::{BundleError, Error, Result};
use crate::runtime::{Runtime, SessionOptions};

struct Model {
    session: Session,
    inputs: Vec<String>,
    outputs: Vec<String>,
}

/// The loaded models of one bundle.
pub struct Models {
    manifest: Manifest,
    encoder: Model,
    dynamics: Model,
    barrier: Model,
    policy: Model,
    runtime: Runtime,
    pad: [Vec<f32>; 3],
    session_time: std::time::Duration,
    session_runs: u64,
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
        let spec = bundle.manifest.model(role);
        let mut builder = rt.builder(opts).map_err(|m| Error::Config {
            field: "session_options",
            reason: m,
        })?;
        let session = builder
            .commit_from_memory(bundle.model_bytes(role))
            .map_err(|e| BundleError::BadModel {
                file: file.clone(),
                message: e.to_string(),
            })?;
        let base = format!("models.{}", role.as_str());
        let inputs = check_outlets(
            &file,
            &format!("{base}.inputs"),
            session.inputs(),
            &spec.inputs,
        )?;
        let outputs = check_outlets(
            &file,
            &format!("{base}.outputs"),
            session.outputs(),
            &spec.outputs,
        )?;
        Ok(Model {
            session,
            inputs,
            outputs,
        })
    }
}

/// `src` twice, in `buf`: single-row calls run as two identical rows so that
/// they take the same GEMM kernels as batched calls (ONNX Runtime's MLAS has a
/// separate GEMV path for one row whose rounding differs), which makes results
/// bit-identical across batch sizes.
fn dup<'b>(buf: &'b mut Vec<f32>, src: &[f32]) -> &'b [f32] {
    buf.clear();
    buf.extend_from_slice(src);
    buf.extend_from_slice(src);
    buf
}

fn need(what: &str, got: usize, want: usize) -> Result<()> {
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

/// Copy output `idx` of `outs` into `dst` (resized), checking the element count.
fn take(
    model: &'static str,
    name: &str,
    outs: &ort::session::SessionOutputs<'_>,
    expected: usize,
    dst: &mut Vec<f32>,
) -> Result<()> {
    let v = outs.get(name).ok_or_else(|| Error::Inference {
        model,
        message: format!("output `{name}` missing"),
    })?;
    let (_, data) = v.try_extract_tensor::<f32>().map_err(ort_err(model))?;
    if data.len() != expected {
        return Err(Error::OutputShape {
            model,
            output: name.to_string(),
            expected,
            got: data.len(),
        });
    }
    dst.clear();
    dst.extend_from_slice(data);
    Ok(())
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
            pad: [Vec::new(), Vec::new(), Vec::new()],
            session_time: std::time::Duration::ZERO,
            session_runs: 0,
        })
    }

    /// Total wall time spent inside ONNX Runtime `Session::run` calls, and their
    /// number, since load (for overhead accounting in benchmarks).
    pub fn session_time(&self) -> (std::time::Duration, u64) {
        (self.session_time, self.session_runs)
    }

    /// The manifest of the bundle these models came from.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Encode `n` frames (`uint8 [n,S,S,3]`) into tokens (`[n,T,D]`), written to `out`.
    pub fn encode_into(&mut self, frames: &[u8], n: usize, out: &mut Vec<f32>) -> Result<()> {
        let s = self.manifest.frame_size;
        need("frames", frames.len(), n * s * s * 3)?;
        let m = &mut self.encoder;
        let t = TensorRef::from_array_view(([n, s, s, 3], frames)).map_err(ort_err("encoder"))?;
        let t0 = Instant::now();
        let outs = m
            .session
            .run(ort::inputs![m.inputs[0].as_str() => t])
            .map_err(ort_err("encoder"))?;
        self.session_time += t0.elapsed();
        self.session_runs += 1;
        take(
            "encoder",
            &m.outputs[0],
            &outs,
            n * self.manifest.latent_len(),
            out,
        )
    }

    /// Encode `n` frames; returns `[n,T,D]` row-major.
    pub fn encode(&mut self, frames: &[u8], n: usize) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        self.encode_into(frames, n, &mut out)?;
        Ok(out)
    }

    /// One step of the latent dynamics for `n` rows: `tokens [n,H,T,D]`,
    /// `actions [n,H,A]`, `proprio [n,H,P]` → (`next_tokens [n,T,D]`, `next_proprio [n,P]`).
    pub fn dynamics_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let (h, t, d, a, p) = self.dynamics_dims(tokens, actions, proprio, n)?;
        let (tokens, actions, proprio, nr) = if n == 1 {
            let [x, y, z] = &mut self.pad;
            (dup(x, tokens), dup(y, actions), dup(z, proprio), 2)
        } else {
            (tokens, actions, proprio, n)
        };
        let m = &mut self.dynamics;
        let e = ort_err("dynamics");
        let tt = TensorRef::from_array_view(([nr, h, t, d], tokens)).map_err(&e)?;
        let ta = TensorRef::from_array_view(([nr, h, a], actions)).map_err(&e)?;
        let tp = TensorRef::from_array_view(([nr, h, p], proprio)).map_err(&e)?;
        let t0 = Instant::now();
        let outs = m
            .session
            .run(ort::inputs![
                m.inputs[0].as_str() => tt,
                m.inputs[1].as_str() => ta,
                m.inputs[2].as_str() => tp,
            ])
            .map_err(&e)?;
        self.session_time += t0.elapsed();
        self.session_runs += 1;
        take("dynamics", &m.outputs[0], &outs, nr * t * d, next_tokens)?;
        take("dynamics", &m.outputs[1], &outs, nr * p, next_proprio)?;
        next_tokens.truncate(n * t * d);
        next_proprio.truncate(n * p);
        Ok(())
    }

    /// `(H, T, D, A, P)` after checking the dynamics inputs hold `n` rows.
    fn dynamics_dims(
        &self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
    ) -> Result<(usize, usize, usize, usize, usize)> {
        let mf = &self.manifest;
        let (h, t, d, a, p) = (
            mf.history,
            mf.token_count,
            mf.token_dim,
            mf.action_dim,
            mf.proprio_dim,
        );
        need("tokens", tokens.len(), n * h * t * d)?;
        need("actions", actions.len(), n * h * a)?;
        need("proprio", proprio.len(), n * h * p)?;
        Ok((h, t, d, a, p))
    }

    /// B at the dynamics' prediction for `n >= 2` rows, in one dynamics run and one
    /// barrier run, feeding the dynamics outputs to the barrier without a copy.
    /// (The monitor's hot path; `n == 1` goes through the padded calls.)
    pub fn dynamics_barrier_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        if n < 2 {
            let (mut z, mut p) = (Vec::new(), Vec::new());
            self.dynamics_into(tokens, actions, proprio, n, &mut z, &mut p)?;
            return self.barrier_into(&z, &p, n, out);
        }
        let (h, t, d, a, p) = self.dynamics_dims(tokens, actions, proprio, n)?;
        let e = ort_err("dynamics");
        let tt = TensorRef::from_array_view(([n, h, t, d], tokens)).map_err(&e)?;
        let ta = TensorRef::from_array_view(([n, h, a], actions)).map_err(&e)?;
        let tp = TensorRef::from_array_view(([n, h, p], proprio)).map_err(&e)?;
        let dm = &mut self.dynamics;
        let t0 = Instant::now();
        let outs = dm
            .session
            .run(ort::inputs![
                dm.inputs[0].as_str() => tt,
                dm.inputs[1].as_str() => ta,
                dm.inputs[2].as_str() => tp,
            ])
            .map_err(&e)?;
        self.session_time += t0.elapsed();
        self.session_runs += 1;
        let get = |name: &str, len: usize| -> Result<&[f32]> {
            let v = outs.get(name).ok_or_else(|| Error::Inference {
                model: "dynamics",
                message: format!("output `{name}` missing"),
            })?;
            let (_, data) = v.try_extract_tensor::<f32>().map_err(ort_err("dynamics"))?;
            if data.len() != len {
                return Err(Error::OutputShape {
                    model: "dynamics",
                    output: name.to_string(),
                    expected: len,
                    got: data.len(),
                });
            }
            Ok(data)
        };
        let zn = get(&dm.outputs[0], n * t * d)?;
        let pn = get(&dm.outputs[1], n * p)?;
        let eb = ort_err("barrier");
        let bt = TensorRef::from_array_view(([n, t, d], zn)).map_err(&eb)?;
        let bp = TensorRef::from_array_view(([n, p], pn)).map_err(&eb)?;
        let bm = &mut self.barrier;
        let t1 = Instant::now();
        let bouts = bm
            .session
            .run(ort::inputs![
                bm.inputs[0].as_str() => bt,
                bm.inputs[1].as_str() => bp,
            ])
            .map_err(&eb)?;
        self.session_time += t1.elapsed();
        self.session_runs += 1;
        take("barrier", &bm.outputs[0], &bouts, n, out)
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
        need("tokens", tokens.len(), n * t * d)?;
        need("proprio", proprio.len(), n * p)?;
        let (tokens, proprio, nr) = if n == 1 {
            let [x, y, _] = &mut self.pad;
            (dup(x, tokens), dup(y, proprio), 2)
        } else {
            (tokens, proprio, n)
        };
        let (name, m) = match role {
            Role::Barrier => ("barrier", &mut self.barrier),
            _ => ("policy", &mut self.policy),
        };
        let e = ort_err(name);
        let tt = TensorRef::from_array_view(([nr, t, d], tokens)).map_err(&e)?;
        let tp = TensorRef::from_array_view(([nr, p], proprio)).map_err(&e)?;
        let t0 = Instant::now();
        let outs = m
            .session
            .run(ort::inputs![
                m.inputs[0].as_str() => tt,
                m.inputs[1].as_str() => tp,
            ])
            .map_err(&e)?;
        self.session_time += t0.elapsed();
        self.session_runs += 1;
        take(name, &m.outputs[0], &outs, nr * width, out)?;
        out.truncate(n * width);
        Ok(())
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
        need("frames", frames.len(), n * h * mf.frame_len())?;
        need("proprio", proprio.len(), n * h * p)?;
        need("past_actions", past_actions.len(), n * (h - 1) * a)?;
        let tokens = self.encode(frames, n * h)?;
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
