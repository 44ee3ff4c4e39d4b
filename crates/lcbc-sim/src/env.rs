//! One handle over both environments, for callers that pick the env at run
//! time (the CLI, the Python layer, data generation): batched step, set
//! membership, sampling, reference actions, proprioception and rendering
//! over flat row-major `(N, state_dim)` arrays; the params to and from JSON.
//!
//! Every batched function checks shapes and finiteness first and returns a
//! [`SimError`] naming the argument; none panics.

use crate::control::{dubins::HeadingGain, pendulum::PdGains};
use crate::dynamics::{dubins::DubinsParams, pendulum::PendulumParams};
use crate::error::{ensure_finite, Result, SimError};
use crate::render::{dubins::DubinsScene, frame_len, pendulum::PendulumScene};
use crate::rng::Rng;
use crate::sets::SetKind;
use crate::{control, dynamics, render, sets};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Map, Value};
use std::fmt;
use std::str::FromStr;

/// Largest frame buffer one call produces, bytes (16 GiB).
pub const MAX_FRAME_BYTES: usize = 1 << 34;

/// Most states one call samples or generates (a data set's
/// `episodes × (steps + 1)`), a guard against typos that would allocate
/// without bound.
pub const MAX_STATES: usize = 1 << 28;

/// Batches at least this large are stepped in parallel.
const PAR_THRESHOLD: usize = 8192;

/// Which environment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EnvId {
    /// The inverted pendulum.
    Pendulum,
    /// The Dubins car with an obstacle and a goal.
    Dubins,
}

impl EnvId {
    /// Both, in a fixed order.
    pub const ALL: [EnvId; 2] = [EnvId::Pendulum, EnvId::Dubins];

    /// The env's name as users type it.
    pub fn as_str(&self) -> &'static str {
        match self {
            EnvId::Pendulum => "pendulum",
            EnvId::Dubins => "dubins",
        }
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for EnvId {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "pendulum" => Ok(EnvId::Pendulum),
            "dubins" => Ok(EnvId::Dubins),
            _ => Err(SimError::UnknownEnv(s.to_string())),
        }
    }
}

/// An environment with its parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Env {
    /// The pendulum.
    Pendulum(PendulumParams),
    /// The Dubins car.
    Dubins(DubinsParams),
}

/// Action dimension of both environments.
pub const ACTION_DIM: usize = 1;
/// Proprioception dimension of both environments.
pub const PROPRIO_DIM: usize = 1;

impl Env {
    /// The env with its default parameters.
    pub fn new(id: EnvId) -> Self {
        match id {
            EnvId::Pendulum => Env::Pendulum(PendulumParams::default()),
            EnvId::Dubins => Env::Dubins(DubinsParams::default()),
        }
    }

    /// Which env this is.
    pub fn id(&self) -> EnvId {
        match self {
            Env::Pendulum(_) => EnvId::Pendulum,
            Env::Dubins(_) => EnvId::Dubins,
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        match self {
            Env::Pendulum(p) => p.validate(),
            Env::Dubins(p) => p.validate(),
        }
    }

    /// `id` with `params` over its defaults: a JSON object keyed as
    /// [`Env::params_json`] writes it, e.g. `{"dt": 0.05}`. Strict: an unknown
    /// key, a value of the wrong type or one [`Env::validate`] refuses is an
    /// error (keys in `serde_json::Map` order, the range check last).
    pub fn from_params_json(id: EnvId, params: &Value) -> Result<Self> {
        let env = id.as_str();
        let Some(obj) = params.as_object() else {
            return Err(SimError::ParamsNotObject {
                env,
                reason: format!("got {params}"),
            });
        };
        let out = match id {
            EnvId::Pendulum => Env::Pendulum(read_params(env, obj, |v| {
                dynamics::pendulum::Unchecked::deserialize(v)
            })?),
            EnvId::Dubins => Env::Dubins(read_params(env, obj, |v| {
                dynamics::dubins::Unchecked::deserialize(v)
            })?),
        };
        out.validate()?;
        Ok(out)
    }

    /// [`Env::from_params_json`] of JSON text.
    pub fn from_params_str(id: EnvId, params: &str) -> Result<Self> {
        let v: Value = serde_json::from_str(params).map_err(|e| SimError::ParamsNotObject {
            env: id.as_str(),
            reason: format!("not JSON: {e}"),
        })?;
        Self::from_params_json(id, &v)
    }

    /// The parameters as a JSON object of every key (the params' serde form,
    /// in `serde_json::Map`'s order); a non-finite value is `null`.
    pub fn params_json(&self) -> Value {
        let v = match self {
            Env::Pendulum(p) => serde_json::to_value(p),
            Env::Dubins(p) => serde_json::to_value(p),
        };
        // plain numbers always serialise
        v.unwrap_or_default()
    }

    /// Whether one state is at the goal: a Dubins state `[x, y, θ]` whose
    /// centre is in the goal disc ([`DubinsParams::at_goal`]). Always false
    /// for the pendulum and for a state of the wrong length.
    pub fn at_goal(&self, state: &[f64]) -> bool {
        match (self, state) {
            (Env::Dubins(p), &[x, y, theta]) => p.at_goal(&[x, y, theta]),
            _ => false,
        }
    }

    /// State dimension: 2 for the pendulum `[θ, θ̇]`, 3 for Dubins `[x, y, θ]`.
    pub fn state_dim(&self) -> usize {
        match self {
            Env::Pendulum(_) => 2,
            Env::Dubins(_) => 3,
        }
    }

    /// Names of the state components, with units.
    pub fn state_names(&self) -> &'static [&'static str] {
        match self {
            Env::Pendulum(_) => &["theta_rad", "theta_dot_rad_s"],
            Env::Dubins(_) => &["x_m", "y_m", "theta_rad"],
        }
    }

    /// The action box is `[-limit, limit]`: torque (N·m) or turn rate (rad/s).
    pub fn action_limit(&self) -> f64 {
        match self {
            Env::Pendulum(p) => p.max_torque,
            Env::Dubins(p) => p.max_turn_rate,
        }
    }

    /// Number of states in a flat `(N, state_dim)` array, checking its length.
    pub fn batch_len(&self, what: &'static str, states: &[f64]) -> Result<usize> {
        let dim = self.state_dim();
        if states.len() % dim != 0 {
            return Err(SimError::Shape {
                what,
                expected: format!("(N, {dim}) {} states", self.id()),
                got: format!("{} values, not a multiple of {dim}", states.len()),
            });
        }
        Ok(states.len() / dim)
    }

    fn check_states(&self, states: &[f64]) -> Result<usize> {
        let n = self.batch_len("states", states)?;
        ensure_finite("states", states)?;
        Ok(n)
    }

    fn check_out<T>(what: &'static str, out: &[T], expected: usize) -> Result<()> {
        if out.len() != expected {
            return Err(SimError::Shape {
                what,
                expected: format!("{expected} elements"),
                got: format!("{} elements", out.len()),
            });
        }
        Ok(())
    }

    /// Steps one state (`state.len() == state_dim`, checked by the caller).
    fn step_one(&self, state: &[f64], action: f64, out: &mut [f64]) {
        match self {
            Env::Pendulum(p) => {
                let s = dynamics::pendulum::step(p, &[state[0], state[1]], action);
                out.copy_from_slice(&s);
            }
            Env::Dubins(p) => {
                let s = dynamics::dubins::step(p, &[state[0], state[1], state[2]], action);
                out.copy_from_slice(&s);
            }
        }
    }

    /// Steps every state of `(N, state_dim)` under its action `(N,)` into `out`.
    pub fn step_batch(&self, states: &[f64], actions: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.check_states(states)?;
        Self::check_out("actions", actions, n * ACTION_DIM)?;
        ensure_finite("actions", actions)?;
        Self::check_out("output states", out, states.len())?;
        let dim = self.state_dim();
        if n >= PAR_THRESHOLD {
            out.par_chunks_mut(dim)
                .zip(states.par_chunks(dim))
                .zip(actions.par_iter())
                .for_each(|((o, s), &a)| self.step_one(s, a, o));
        } else {
            for ((o, s), &a) in out.chunks_mut(dim).zip(states.chunks(dim)).zip(actions) {
                self.step_one(s, a, o);
            }
        }
        Ok(())
    }

    /// Whether one state (of the right length) is in `kind`.
    pub fn contains(&self, kind: SetKind, state: &[f64]) -> bool {
        match self {
            Env::Pendulum(_) => sets::pendulum::contains(kind, &[state[0], state[1]]),
            Env::Dubins(p) => sets::dubins::contains(p, kind, &[state[0], state[1], state[2]]),
        }
    }

    /// Set membership of every state, into `out` (`N` flags).
    pub fn contains_batch(&self, kind: SetKind, states: &[f64], out: &mut [bool]) -> Result<()> {
        let n = self.check_states(states)?;
        Self::check_out("output flags", out, n)?;
        for (o, s) in out.iter_mut().zip(states.chunks(self.state_dim())) {
            *o = self.contains(kind, s);
        }
        Ok(())
    }

    /// One state drawn uniformly from `kind` with `rng`, appended to `out`.
    pub fn sample_one(&self, kind: SetKind, rng: &mut Rng, out: &mut Vec<f64>) -> Result<()> {
        match self {
            Env::Pendulum(_) => out.extend_from_slice(&sets::pendulum::sample(kind, rng)?),
            Env::Dubins(p) => out.extend_from_slice(&sets::dubins::sample(p, kind, rng)?),
        }
        Ok(())
    }

    /// `n` states drawn uniformly from `kind`, seeded: `(n, state_dim)`;
    /// `n` is at most [`MAX_STATES`].
    pub fn sample(&self, kind: SetKind, n: usize, seed: u64) -> Result<Vec<f64>> {
        self.validate()?;
        if n > MAX_STATES {
            return Err(SimError::InvalidCount {
                name: "n",
                value: n,
                reason: "at most 2^28 states per call",
            });
        }
        let mut rng = Rng::new(seed);
        let mut out = Vec::with_capacity(n * self.state_dim());
        for _ in 0..n {
            self.sample_one(kind, &mut rng, &mut out)?;
        }
        Ok(out)
    }

    /// The reference action at one state (of the right length).
    pub fn reference_one(&self, state: &[f64]) -> f64 {
        match self {
            Env::Pendulum(p) => {
                control::pendulum::reference(p, &PdGains::default(), &[state[0], state[1]])
            }
            Env::Dubins(p) => control::dubins::reference(
                p,
                &HeadingGain::default(),
                &[state[0], state[1], state[2]],
            ),
        }
    }

    /// Reference actions of every state, into `out` (`N`).
    pub fn reference_batch(&self, states: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.check_states(states)?;
        Self::check_out("output actions", out, n * ACTION_DIM)?;
        for (o, s) in out.iter_mut().zip(states.chunks(self.state_dim())) {
            *o = self.reference_one(s);
        }
        Ok(())
    }

    /// Proprioception of one state: θ̇ (pendulum) or θ (Dubins).
    pub fn proprio_one(&self, state: &[f64]) -> f64 {
        match self {
            Env::Pendulum(_) => state[1],
            Env::Dubins(_) => state[2],
        }
    }

    /// Index of the angle θ in a state (wrapped to `[-π, π)` by every step):
    /// 0 for the pendulum, 2 for Dubins.
    pub fn angle_index(&self) -> usize {
        match self {
            Env::Pendulum(_) => 0,
            Env::Dubins(_) => 2,
        }
    }

    /// Wraps the angle of each state of a flat `(N, state_dim)` array to
    /// `[-π, π)` in place, as a step would (other components unchanged).
    pub fn wrap_states(&self, states: &mut [f64]) -> Result<()> {
        self.check_states(states)?;
        let (d, k) = (self.state_dim(), self.angle_index());
        for s in states.chunks_exact_mut(d) {
            s[k] = crate::dynamics::wrap_angle(s[k]);
        }
        Ok(())
    }

    /// A scene that renders this env's frames at `size`.
    pub fn scene(&self, size: usize) -> Result<Scene> {
        Ok(match self {
            Env::Pendulum(p) => Scene::Pendulum(PendulumScene::new(p, size)?),
            Env::Dubins(p) => Scene::Dubins(DubinsScene::new(p, size)?),
        })
    }

    /// Bytes of `n` frames of side `size`, refusing more than
    /// [`MAX_FRAME_BYTES`] (render in chunks instead).
    pub fn frames_bytes(n: usize, size: usize) -> Result<usize> {
        render::check_size(size)?;
        match n.checked_mul(frame_len(size)) {
            Some(b) if b <= MAX_FRAME_BYTES => Ok(b),
            _ => Err(SimError::InvalidCount {
                name: "frames",
                value: n,
                reason: "the frames would exceed 16 GiB; render or generate in chunks",
            }),
        }
    }

    /// Renders every state of `(N, state_dim)` into a new buffer of
    /// `N·size·size·3` bytes, in parallel over frames.
    pub fn render_frames(&self, states: &[f64], size: usize) -> Result<Vec<u8>> {
        self.check_states(states)?;
        self.scene(size)?.render_frames(states)
    }

    /// Renders every state of `(N, state_dim)` into `out` (`N·size·size·3`
    /// bytes), in parallel over frames.
    pub fn render_batch(&self, states: &[f64], size: usize, out: &mut [u8]) -> Result<()> {
        let n = self.check_states(states)?;
        render::check_size(size)?;
        Self::check_out("output frames", out, n * frame_len(size))?;
        let scene = self.scene(size)?;
        scene.render_batch(states, out)
    }
}

/// Params read from `obj` by `read` (the derived reading, unchecked), each
/// key on its own first so that an error names it.
fn read_params<P: Serialize + Default>(
    env: &'static str,
    obj: &Map<String, Value>,
    read: impl Fn(Value) -> serde_json::Result<P>,
) -> Result<P> {
    let defaults = match serde_json::to_value(P::default()) {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    };
    for (key, value) in obj {
        let Some(default) = defaults.get(key) else {
            return Err(SimError::UnknownParam {
                env,
                key: key.clone(),
                expected: defaults.keys().cloned().collect(),
            });
        };
        let one = Map::from_iter([(key.clone(), value.clone())]);
        if read(Value::Object(one)).is_err() {
            return Err(SimError::ParamType {
                env,
                key: key.clone(),
                expected: if default.is_array() {
                    "a pair of numbers [x, y]"
                } else {
                    "a number"
                },
                got: value.to_string(),
            });
        }
    }
    // every key passed on its own, so this does not fail
    read(Value::Object(obj.clone())).map_err(|e| SimError::ParamsNotObject {
        env,
        reason: e.to_string(),
    })
}

/// A renderer for one env at one frame size.
#[derive(Clone, Debug)]
pub enum Scene {
    /// Pendulum frames.
    Pendulum(PendulumScene),
    /// Dubins frames.
    Dubins(DubinsScene),
}

impl Scene {
    /// Frame side in pixels.
    pub fn size(&self) -> usize {
        match self {
            Scene::Pendulum(s) => s.size(),
            Scene::Dubins(s) => s.size(),
        }
    }

    fn state_dim(&self) -> usize {
        match self {
            Scene::Pendulum(_) => 2,
            Scene::Dubins(_) => 3,
        }
    }

    fn check_state(&self, state: &[f64]) -> Result<()> {
        if state.len() != self.state_dim() {
            return Err(SimError::Shape {
                what: "state",
                expected: format!("{} values", self.state_dim()),
                got: format!("{} values", state.len()),
            });
        }
        Ok(())
    }

    /// Renders one state into one frame buffer.
    pub fn render_into(&self, state: &[f64], out: &mut [u8]) -> Result<()> {
        self.check_state(state)?;
        match self {
            Scene::Pendulum(s) => s.render_into(&[state[0], state[1]], out),
            Scene::Dubins(s) => s.render_into(&[state[0], state[1], state[2]], out),
        }
    }

    fn draw_foreground(&self, state: &[f64], out: &mut [u8]) -> Result<()> {
        self.check_state(state)?;
        match self {
            Scene::Pendulum(s) => s.draw_foreground(&[state[0], state[1]], out),
            Scene::Dubins(s) => s.draw_foreground(&[state[0], state[1], state[2]], out),
        }
    }

    /// Renders `(N, state_dim)` states into a new buffer of `N` frames: the
    /// backgrounds are written in one pass, then the states are drawn in
    /// parallel. The same bytes as [`Self::render_batch`], with one pass over
    /// memory fewer.
    pub fn render_frames(&self, states: &[f64]) -> Result<Vec<u8>> {
        let dim = self.state_dim();
        if states.len() % dim != 0 {
            return Err(SimError::Shape {
                what: "states",
                expected: format!("a multiple of {dim} values"),
                got: format!("{} values", states.len()),
            });
        }
        let n = states.len() / dim;
        Env::frames_bytes(n, self.size())?;
        let mut out = match self {
            Scene::Pendulum(s) => s.background_frames(n),
            Scene::Dubins(s) => s.background_frames(n),
        };
        let len = frame_len(self.size());
        if n == 1 {
            self.draw_foreground(states, &mut out)?;
        } else {
            out.par_chunks_mut(len)
                .zip(states.par_chunks(dim))
                .try_for_each(|(frame, s)| self.draw_foreground(s, frame))?;
        }
        Ok(out)
    }

    /// Renders `(N, state_dim)` states into `N` frames, in parallel.
    pub fn render_batch(&self, states: &[f64], out: &mut [u8]) -> Result<()> {
        let dim = self.state_dim();
        let len = frame_len(self.size());
        if states.len() % dim != 0 || out.len() != states.len() / dim * len {
            return Err(SimError::Shape {
                what: "frames",
                expected: format!(
                    "{} bytes for {} states",
                    states.len() / dim * len,
                    states.len() / dim
                ),
                got: format!("{} bytes", out.len()),
            });
        }
        out.par_chunks_mut(len)
            .zip(states.par_chunks(dim))
            .try_for_each(|(frame, s)| self.render_into(s, frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_states_wraps_the_angle_only() {
        let pi = std::f64::consts::PI;
        let mut s = [pi, 7.0, -pi - 0.5, -9.0];
        Env::new(EnvId::Pendulum).wrap_states(&mut s).unwrap();
        assert_eq!(s[0], -pi);
        assert_eq!(s[1], 7.0);
        assert!((s[2] - (pi - 0.5)).abs() < 1e-12 && s[3] == -9.0);
        let mut d = [5.0, -5.0, 3.0 * pi];
        Env::new(EnvId::Dubins).wrap_states(&mut d).unwrap();
        assert_eq!(&d[..2], &[5.0, -5.0]);
        assert!((-pi..pi).contains(&d[2]));
        assert!(Env::new(EnvId::Dubins).wrap_states(&mut [0.0; 2]).is_err());
        assert!(Env::new(EnvId::Pendulum)
            .wrap_states(&mut [f64::NAN, 0.0])
            .is_err());
    }

    /// The form the reports wrote before `params_json` moved here.
    fn report_form(env: &Env) -> Value {
        match env {
            Env::Pendulum(p) => serde_json::json!({
                "mass": p.mass, "length": p.length, "gravity": p.gravity,
                "dt": p.dt, "max_torque": p.max_torque,
            }),
            Env::Dubins(p) => serde_json::json!({
                "speed": p.speed, "dt": p.dt, "max_turn_rate": p.max_turn_rate,
                "arena_half": p.arena_half, "obstacle_radius": p.obstacle_radius,
                "goal": p.goal, "goal_radius": p.goal_radius,
            }),
        }
    }

    fn odd_envs() -> [Env; 4] {
        [
            Env::new(EnvId::Pendulum),
            Env::new(EnvId::Dubins),
            Env::Pendulum(PendulumParams {
                mass: 0.1 + 0.2,
                length: 1e-300,
                gravity: 0.0,
                dt: 1.0 / 3.0,
                max_torque: 123456789.125,
            }),
            Env::Dubins(DubinsParams {
                speed: 0.7,
                goal: [-0.3, 1.0 / 7.0],
                arena_half: 2.0,
                ..Default::default()
            }),
        ]
    }

    #[test]
    fn params_json_is_the_report_form_and_round_trips() {
        for env in odd_envs() {
            let (v, old) = (env.params_json(), report_form(&env));
            assert_eq!(v, old);
            let text = serde_json::to_string(&v).unwrap();
            assert_eq!(text, serde_json::to_string(&old).unwrap());
            let pretty = serde_json::to_string_pretty(&v).unwrap();
            assert_eq!(pretty, serde_json::to_string_pretty(&old).unwrap());
            assert_eq!(Env::from_params_json(env.id(), &v), Ok(env));
            assert_eq!(Env::from_params_str(env.id(), &text), Ok(env));
            assert_eq!(Env::from_params_str(env.id(), &pretty), Ok(env));
        }
        let nan = Env::Pendulum(PendulumParams {
            dt: f64::NAN,
            ..Default::default()
        });
        assert_eq!(nan.params_json(), report_form(&nan));
        assert_eq!(nan.params_json()["dt"], Value::Null);
    }

    #[test]
    fn params_missing_keys_take_the_defaults() {
        for id in EnvId::ALL {
            assert_eq!(Env::from_params_str(id, "{}"), Ok(Env::new(id)));
        }
        let env = Env::from_params_str(EnvId::Pendulum, r#"{"dt": 0.1, "mass": 2}"#);
        let want = PendulumParams {
            dt: 0.1,
            mass: 2.0,
            ..Default::default()
        };
        assert_eq!(env, Ok(Env::Pendulum(want)));
        let env = Env::from_params_str(EnvId::Dubins, r#"{"goal": [1, -1.25]}"#);
        let want = DubinsParams {
            goal: [1.0, -1.25],
            ..Default::default()
        };
        assert_eq!(env, Ok(Env::Dubins(want)));
    }

    #[test]
    fn params_unknown_key_is_refused() {
        let e = Env::from_params_str(EnvId::Pendulum, r#"{"dt": 0.1, "m": 1.0}"#).unwrap_err();
        assert!(
            matches!(&e, SimError::UnknownParam { env: "pendulum", key, expected }
                if key == "m" && expected.len() == 5 && expected.iter().any(|k| k == "mass")),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("unknown pendulum parameter \"m\""),
            "{e}"
        );
        // a key of the other env
        let e = Env::from_params_str(EnvId::Dubins, r#"{"mass": 1.0}"#).unwrap_err();
        assert!(matches!(&e, SimError::UnknownParam { env: "dubins", key, .. } if key == "mass"));
    }

    #[test]
    fn params_of_the_wrong_type_are_refused() {
        for (id, text, bad) in [
            (EnvId::Pendulum, r#"{"length": "long"}"#, "length"),
            (EnvId::Pendulum, r#"{"dt": null}"#, "dt"),
            (EnvId::Pendulum, r#"{"mass": true}"#, "mass"),
            (EnvId::Dubins, r#"{"goal": [1.0, 2.0, 3.0]}"#, "goal"),
            (EnvId::Dubins, r#"{"goal": [1.0, null]}"#, "goal"),
            (EnvId::Dubins, r#"{"goal": 1.0}"#, "goal"),
            (EnvId::Dubins, r#"{"speed": [1.0]}"#, "speed"),
        ] {
            let e = Env::from_params_str(id, text).unwrap_err();
            assert!(
                matches!(&e, SimError::ParamType { key, .. } if key == bad),
                "{text}: {e:?}"
            );
        }
        let e = Env::from_params_str(EnvId::Pendulum, r#"{"length": "long"}"#).unwrap_err();
        assert_eq!(
            e.to_string(),
            "pendulum parameter \"length\" must be a number, got \"long\""
        );
        for (id, text) in [
            (EnvId::Pendulum, "[1.0]"),
            (EnvId::Dubins, "3"),
            (EnvId::Dubins, "null"),
            (EnvId::Pendulum, "{dt: 1}"),
            (EnvId::Pendulum, ""),
        ] {
            let e = Env::from_params_str(id, text).unwrap_err();
            assert!(
                matches!(e, SimError::ParamsNotObject { .. }),
                "{text}: {e:?}"
            );
        }
    }

    #[test]
    fn params_out_of_range_or_non_finite_are_refused() {
        for (id, text, name) in [
            (EnvId::Pendulum, r#"{"length": 0}"#, "length"),
            (EnvId::Pendulum, r#"{"gravity": -1.0}"#, "gravity"),
            (EnvId::Dubins, r#"{"dt": -0.05}"#, "dt"),
            (EnvId::Dubins, r#"{"goal": [3.0, 0.0]}"#, "goal_x"),
            // the goal is checked against the arena given with it
            (
                EnvId::Dubins,
                r#"{"arena_half": 1.0, "goal": [0.5, 1.1]}"#,
                "goal_y",
            ),
        ] {
            let e = Env::from_params_str(id, text).unwrap_err();
            assert!(
                matches!(e, SimError::InvalidParam { name: n, .. } if n == name),
                "{text}: {e:?}"
            );
        }
        // JSON has no NaN or Inf: a number too large for f64 is not JSON
        let e = Env::from_params_str(EnvId::Pendulum, r#"{"dt": 1e999}"#).unwrap_err();
        assert!(matches!(e, SimError::ParamsNotObject { .. }), "{e:?}");
        // a NaN written out becomes null, which is not a number
        let nan = Env::Dubins(DubinsParams {
            speed: f64::NAN,
            ..Default::default()
        });
        let e = Env::from_params_json(EnvId::Dubins, &nan.params_json()).unwrap_err();
        assert!(matches!(e, SimError::ParamType { key, .. } if key == "speed"));
    }

    #[test]
    fn params_deserialize_is_strict_in_any_format() {
        use serde::de::value::{Error, MapDeserializer};
        use serde::Deserialize;
        let read = |kv: Vec<(&'static str, f64)>| {
            PendulumParams::deserialize(MapDeserializer::<_, Error>::new(kv.into_iter()))
        };
        assert_eq!(read(vec![("dt", 0.1)]).unwrap().dt, 0.1);
        for bad in [
            vec![("dt", f64::NAN)],
            vec![("mass", f64::INFINITY)],
            vec![("length", -1.0)],
            vec![("masss", 1.0)],
        ] {
            assert!(read(bad.clone()).is_err(), "{bad:?}");
        }
        let strict = |v: Value| serde_json::from_value::<DubinsParams>(v);
        assert!(strict(serde_json::json!({"goal": [2.0, 0.0]})).is_err());
        assert!(strict(serde_json::json!({"v": 1.0})).is_err());
        assert_eq!(
            strict(serde_json::json!({})).unwrap(),
            DubinsParams::default()
        );
    }

    #[test]
    fn at_goal_is_the_dubins_goal_disc() {
        let d = Env::new(EnvId::Dubins);
        assert!(d.at_goal(&[1.2, 1.2, 0.0]));
        assert!(d.at_goal(&[1.25, 1.2, 3.0]));
        assert!(!d.at_goal(&[1.31, 1.2, 0.0]));
        assert!(!d.at_goal(&[1.2, 1.2]));
        assert!(!d.at_goal(&[]));
        assert!(!Env::new(EnvId::Pendulum).at_goal(&[1.2, 1.2]));
    }

    #[test]
    fn parses_env_names() {
        assert_eq!("pendulum".parse::<EnvId>(), Ok(EnvId::Pendulum));
        assert_eq!("Dubins".parse::<EnvId>(), Ok(EnvId::Dubins));
        assert!(matches!(
            "cartpole".parse::<EnvId>(),
            Err(SimError::UnknownEnv(_))
        ));
    }

    #[test]
    fn batch_equals_single_and_parallel_equals_serial() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let n = PAR_THRESHOLD + 5;
            let states = env.sample(SetKind::D, n, 1).unwrap();
            let actions: Vec<f64> = (0..n).map(|k| (k as f64 * 0.37).sin() * 10.0).collect();
            let mut big = vec![0.0; states.len()];
            env.step_batch(&states, &actions, &mut big).unwrap();
            let dim = env.state_dim();
            for k in [0, 17, n - 1] {
                let mut one = vec![0.0; dim];
                env.step_batch(
                    &states[k * dim..(k + 1) * dim],
                    &actions[k..k + 1],
                    &mut one,
                )
                .unwrap();
                assert_eq!(one, &big[k * dim..(k + 1) * dim]);
            }
        }
    }

    #[test]
    fn bad_shapes_and_values_are_errors() {
        let env = Env::new(EnvId::Dubins);
        let mut out = vec![0.0; 3];
        assert!(matches!(
            env.step_batch(&[0.0; 4], &[0.0], &mut out),
            Err(SimError::Shape { what: "states", .. })
        ));
        assert!(matches!(
            env.step_batch(&[0.0; 3], &[0.0, 1.0], &mut out),
            Err(SimError::Shape {
                what: "actions",
                ..
            })
        ));
        assert!(matches!(
            env.step_batch(&[0.0, f64::NAN, 0.0], &[0.0], &mut out),
            Err(SimError::NonFinite {
                what: "states",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            env.step_batch(&[0.0; 3], &[f64::INFINITY], &mut out),
            Err(SimError::NonFinite {
                what: "actions",
                ..
            })
        ));
        let mut frames = vec![0u8; 10];
        assert!(env.render_batch(&[0.0; 3], 16, &mut frames).is_err());
        assert!(matches!(
            env.render_batch(&[0.0; 3], 8, &mut frames),
            Err(SimError::FrameSize { size: 8, .. })
        ));
    }

    #[test]
    fn batch_render_equals_single_render() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let states = env.sample(SetKind::D, 9, 5).unwrap();
            let mut frames = vec![0u8; 9 * frame_len(24)];
            env.render_batch(&states, 24, &mut frames).unwrap();
            let scene = env.scene(24).unwrap();
            assert_eq!(env.render_frames(&states, 24).unwrap(), frames);
            let dim = env.state_dim();
            for k in 0..9 {
                let mut one = vec![0u8; frame_len(24)];
                scene
                    .render_into(&states[k * dim..(k + 1) * dim], &mut one)
                    .unwrap();
                assert_eq!(one, &frames[k * frame_len(24)..(k + 1) * frame_len(24)]);
            }
        }
    }
}
