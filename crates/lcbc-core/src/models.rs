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
//! Batch invariance: results are bit-identical whatever the batch size. A
//! model whose graph multiplies an `[N, K]` matrix can take ONNX Runtime's
//! one-row GEMV kernel at `N = 1`, which rounds differently from its GEMM. At
//! load, each of the dynamics, barrier and policy is probed: [`PROBE_ROWS`]
//! deterministic rows are run as one batch and one row at a time, and if every
//! single-row output equals its batch row to the bit the model runs single
//! rows as they are; otherwise (the models of the test fixtures) a single row
//! runs as two identical rows, which takes the GEMM path. Which models pass
//! is a property of the graph and ONNX Runtime's kernels, so it is measured,
//! not assumed (the shipped pendulum dynamics, barrier and policy pass; the
//! shipped Dubins dynamics does not and runs doubled). The encoder works on
//! `N·T >= 2` token rows and runs as is.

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
    /// One row gives the same bits as that row in a batch (see the module docs).
    single_row_exact: bool,
}

/// Rows of the load-time batch-invariance probe.
pub const PROBE_ROWS: usize = 4;

/// Deterministic probe values in `[lo, hi)` (a fixed LCG; no randomness).
fn probe_values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1);
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (x >> 40) as f32 / (1u64 << 24) as f32;
            lo + (hi - lo) * u
        })
        .collect()
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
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
            single_row_exact: false,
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
        let mut m = Models {
            manifest: bundle.manifest.clone(),
            encoder: Model::load(runtime, bundle, Role::Encoder, opts)?,
            dynamics: Model::load(runtime, bundle, Role::Dynamics, opts)?,
            barrier: Model::load(runtime, bundle, Role::Barrier, opts)?,
            policy: Model::load(runtime, bundle, Role::Policy, opts)?,
            runtime: runtime.clone(),
            pad: [Vec::new(), Vec::new(), Vec::new()],
            session_time: std::time::Duration::ZERO,
            session_runs: 0,
        };
        m.probe_single_rows();
        Ok(m)
    }

    /// The load-time batch-invariance probe (module docs). A probe that fails
    /// to run leaves the model on the two-row path; the error shows up again
    /// on the first real call.
    fn probe_single_rows(&mut self) {
        let mf = &self.manifest;
        let (h, ld, a, p, r) = (
            mf.history,
            mf.latent_len(),
            mf.action_dim,
            mf.proprio_dim,
            PROBE_ROWS,
        );
        let tokens = probe_values(r * h * ld, 1, -2.0, 2.0);
        let mut actions = probe_values(r * h * a, 2, 0.0, 1.0);
        for (i, x) in actions.iter_mut().enumerate() {
            let (lo, hi) = (mf.action_low[i % a], mf.action_high[i % a]);
            *x = lo + (hi - lo) * *x;
        }
        let proprio = probe_values(r * h * p, 3, -2.0, 2.0);
        // each model on its own: the flags start false, so every batch below
        // runs as is and every single row as two rows until decided
        let rows = |buf: &[f32], width: usize, i: usize| buf[i * width..(i + 1) * width].to_vec();
        let run_dyn = |m: &mut Models, n: usize, z: &[f32], ac: &[f32], pr: &[f32]| {
            let (mut zn, mut pn) = (Vec::new(), Vec::new());
            m.run_dynamics(z, ac, pr, n, false, &mut zn, &mut pn)
                .map(|_| (zn, pn))
        };
        let dyn_ok = (|| -> Result<bool> {
            let (zb, pb) = run_dyn(self, r, &tokens, &actions, &proprio)?;
            for i in 0..r {
                let (z1, p1) = run_dyn(
                    self,
                    1,
                    &rows(&tokens, h * ld, i),
                    &rows(&actions, h * a, i),
                    &rows(&proprio, h * p, i),
                )?;
                if !same_bits(&z1, &zb[i * ld..(i + 1) * ld])
                    || !same_bits(&p1, &pb[i * p..(i + 1) * p])
                {
                    return Ok(false);
                }
            }
            Ok(true)
        })()
        .unwrap_or(false);
        let z_now = &tokens[..r * ld];
        let p_now = &proprio[..r * p];
        let head_ok = |m: &mut Models, role: Role, width: usize| -> bool {
            (|| -> Result<bool> {
                let mut ob = Vec::new();
                m.run_head(role, z_now, p_now, r, width, false, &mut ob)?;
                for i in 0..r {
                    let mut o1 = Vec::new();
                    m.run_head(
                        role,
                        &rows(z_now, ld, i),
                        &rows(p_now, p, i),
                        1,
                        width,
                        false,
                        &mut o1,
                    )?;
                    if !same_bits(&o1, &ob[i * width..(i + 1) * width]) {
                        return Ok(false);
                    }
                }
                Ok(true)
            })()
            .unwrap_or(false)
        };
        let bar_ok = head_ok(self, Role::Barrier, 1);
        let pol_ok = head_ok(self, Role::Policy, a);
        self.dynamics.single_row_exact = dyn_ok;
        self.barrier.single_row_exact = bar_ok;
        self.policy.single_row_exact = pol_ok;
        // the probe is not part of the caller's session time
        self.session_time = std::time::Duration::ZERO;
        self.session_runs = 0;
    }

    /// Whether `role` runs single rows as they are (true) or as two identical
    /// rows (false), as decided by the load-time probe (module docs).
    pub fn single_row_exact(&self, role: Role) -> bool {
        match role {
            Role::Encoder => true,
            Role::Dynamics => self.dynamics.single_row_exact,
            Role::Barrier => self.barrier.single_row_exact,
            Role::Policy => self.policy.single_row_exact,
        }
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

    /// Encode `n` frames like [`Models::encode`], running the encoder once per
    /// distinct frame: byte-identical frames (found by hash, confirmed byte
    /// by byte) share one encoding. The encoder is batch-invariant (module
    /// docs), so the tokens are the same bits as encoding every frame.
    pub fn encode_distinct(&mut self, frames: &[u8], n: usize) -> Result<Vec<f32>> {
        use std::collections::HashMap;
        use std::hash::{Hash, Hasher};
        let flen = self.manifest.frame_len();
        need("frames", frames.len(), n * flen)?;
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
    pub fn dynamics_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let pad = !self.dynamics.single_row_exact;
        self.run_dynamics(tokens, actions, proprio, n, pad, next_tokens, next_proprio)
    }

    /// [`Models::dynamics_into`], a single row doubled iff `pad_single`.
    #[allow(clippy::too_many_arguments)]
    fn run_dynamics(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        pad_single: bool,
        next_tokens: &mut Vec<f32>,
        next_proprio: &mut Vec<f32>,
    ) -> Result<()> {
        let (h, t, d, a, p) = self.dynamics_dims(tokens, actions, proprio, n)?;
        let (tokens, actions, proprio, nr) = if n == 1 && pad_single {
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

    /// B at the dynamics' prediction for `n` rows (`[n]` into `out`), in one
    /// dynamics run and one barrier run, feeding the dynamics outputs to the
    /// barrier without a copy (the monitor's hot path). A single row runs as
    /// two identical rows unless both models passed the probe (module docs).
    pub fn dynamics_barrier_into(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        if n == 1 && !(self.dynamics.single_row_exact && self.barrier.single_row_exact) {
            self.dynamics_dims(tokens, actions, proprio, n)?;
            let mut pad = std::mem::take(&mut self.pad);
            let [x, y, z] = &mut pad;
            let r = self.fused_dynamics_barrier(
                dup(x, tokens),
                dup(y, actions),
                dup(z, proprio),
                2,
                out,
            );
            self.pad = pad;
            r?;
            out.truncate(1);
            return Ok(());
        }
        self.fused_dynamics_barrier(tokens, actions, proprio, n, out)
    }

    fn fused_dynamics_barrier(
        &mut self,
        tokens: &[f32],
        actions: &[f32],
        proprio: &[f32],
        n: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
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
        let pad = !self.single_row_exact(role);
        self.run_head(role, tokens, proprio, n, width, pad, out)
    }

    /// [`Models::head_into`], a single row doubled iff `pad_single`.
    #[allow(clippy::too_many_arguments)]
    fn run_head(
        &mut self,
        role: Role,
        tokens: &[f32],
        proprio: &[f32],
        n: usize,
        width: usize,
        pad_single: bool,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let mf = &self.manifest;
        let (t, d, p) = (mf.token_count, mf.token_dim, mf.proprio_dim);
        need("tokens", tokens.len(), n * t * d)?;
        need("proprio", proprio.len(), n * p)?;
        let (tokens, proprio, nr) = if n == 1 && pad_single {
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
