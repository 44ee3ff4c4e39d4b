//! Dataset generation: seeded episodes of states, actions, proprioception,
//! set labels and (optionally) rendered frames.
//!
//! Two kinds, after the paper's training scheme (§III-E):
//!
//! * **random-action episodes** for the world model (paper: 50 000
//!   transitions): initial states uniform in a set (D by default), actions
//!   uniform over the action box;
//! * **reference trajectories** for the barrier and the controller (paper:
//!   about 250), driven by the env's reference controller.
//!
//! Episode `e` is a pure function of `(env, spec, seed, e)`: its random
//! stream is [`Rng::stream`]`(seed, e)`. So any range of episodes can be made
//! on its own, in parallel, and [`EpisodeStream`] yields the data chunk by
//! chunk (224-px frames need not sit in memory at once) with the very same
//! bytes as one big call.

use crate::env::{Env, ACTION_DIM, PROPRIO_DIM};
use crate::error::{Result, SimError};
use crate::render::frame_len;
use crate::rng::Rng;
use crate::sets::SetKind;
use rayon::prelude::*;
use std::ops::Range;

/// Who picks the actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// Uniform over the action box, independently at every step.
    RandomUniform,
    /// The env's reference controller.
    Reference,
}

impl Policy {
    /// The policy's name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Policy::RandomUniform => "random",
            Policy::Reference => "reference",
        }
    }
}

/// What to generate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeSpec {
    /// Number of episodes.
    pub episodes: usize,
    /// Transitions per episode (each episode has `steps + 1` states).
    pub steps: usize,
    /// Frame side in pixels, or `None` for no frames.
    pub frame_size: Option<usize>,
    /// Seed of the whole data set.
    pub seed: u64,
    /// The set initial states are drawn from.
    pub init: SetKind,
    /// Who picks the actions.
    pub policy: Policy,
}

pub use crate::env::MAX_STATES;

impl EpisodeSpec {
    /// The paper's world-model data: 1000 random-action episodes of 50 steps
    /// (50 000 transitions), 64-px frames, starts uniform in D.
    pub fn world_model(seed: u64) -> Self {
        EpisodeSpec {
            episodes: 1000,
            steps: 50,
            frame_size: Some(64),
            seed,
            init: SetKind::D,
            policy: Policy::RandomUniform,
        }
    }

    /// The paper's barrier/controller data: 250 reference trajectories of 100
    /// steps, 64-px frames, starts uniform in D.
    pub fn reference(seed: u64) -> Self {
        EpisodeSpec {
            episodes: 250,
            steps: 100,
            frame_size: Some(64),
            seed,
            init: SetKind::D,
            policy: Policy::Reference,
        }
    }

    /// Checks counts and the frame size.
    pub fn validate(&self) -> Result<()> {
        if self.steps == 0 {
            return Err(SimError::InvalidCount {
                name: "steps",
                value: 0,
                reason: "an episode needs at least one transition",
            });
        }
        let states = self.episodes.checked_mul(self.steps + 1);
        if states.is_none_or(|s| s > MAX_STATES) {
            return Err(SimError::InvalidCount {
                name: "episodes",
                value: self.episodes,
                reason: "episodes × (steps + 1) exceeds 2^28 states",
            });
        }
        if let Some(size) = self.frame_size {
            crate::render::check_size(size)?;
        }
        Ok(())
    }
}

/// A block of consecutive episodes. Arrays are flat and row-major, episode
/// first: `states (E, T+1, state_dim)`, `actions (E, T, 1)`, `proprio
/// (E, T+1, 1)`, `frames (E, T+1, S, S, 3)`, labels `(E, T+1)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Episodes {
    /// Index of the first episode in the whole data set.
    pub first: usize,
    /// Number of episodes here.
    pub count: usize,
    /// Transitions per episode.
    pub steps: usize,
    /// State dimension.
    pub state_dim: usize,
    /// States.
    pub states: Vec<f64>,
    /// Applied actions (after clipping to the action box).
    pub actions: Vec<f64>,
    /// Proprioception.
    pub proprio: Vec<f64>,
    /// Frames, if asked for.
    pub frames: Option<Vec<u8>>,
    /// Whether each state is in C.
    pub in_c: Vec<bool>,
    /// Whether each state is in U.
    pub in_u: Vec<bool>,
    /// Whether each state is in D.
    pub in_d: Vec<bool>,
}

struct One {
    states: Vec<f64>,
    actions: Vec<f64>,
    frames: Option<Vec<u8>>,
}

fn one_episode(
    env: &Env,
    spec: &EpisodeSpec,
    scene: Option<&crate::env::Scene>,
    e: usize,
) -> Result<One> {
    let dim = env.state_dim();
    let mut rng = Rng::stream(spec.seed, e as u64);
    let mut states = Vec::with_capacity((spec.steps + 1) * dim);
    env.sample_one(spec.init, &mut rng, &mut states)?;
    let mut actions = Vec::with_capacity(spec.steps * ACTION_DIM);
    let limit = env.action_limit();
    let mut next = vec![0.0; dim];
    for t in 0..spec.steps {
        let s = &states[t * dim..(t + 1) * dim];
        let a = match spec.policy {
            Policy::RandomUniform => rng.uniform(-limit, limit),
            Policy::Reference => env.reference_one(s),
        };
        env.step_batch(s, &[a], &mut next)?;
        actions.push(a.clamp(-limit, limit));
        states.extend_from_slice(&next);
    }
    let frames = match scene {
        None => None,
        Some(scene) => {
            let len = frame_len(scene.size());
            let mut f = vec![0u8; (spec.steps + 1) * len];
            for (frame, s) in f.chunks_exact_mut(len).zip(states.chunks_exact(dim)) {
                scene.render_into(s, frame)?;
            }
            Some(f)
        }
    };
    Ok(One {
        states,
        actions,
        frames,
    })
}

/// Generates episodes `range` of `spec`, in parallel over episodes.
pub fn generate(env: &Env, spec: &EpisodeSpec, range: Range<usize>) -> Result<Episodes> {
    env.validate()?;
    spec.validate()?;
    if range.start > range.end || range.end > spec.episodes {
        return Err(SimError::InvalidCount {
            name: "episode range end",
            value: range.end,
            reason: "must satisfy start <= end <= episodes",
        });
    }
    if let Some(size) = spec.frame_size {
        Env::frames_bytes(range.len() * (spec.steps + 1), size)?;
    }
    let scene = spec.frame_size.map(|s| env.scene(s)).transpose()?;
    let parts: Vec<One> = range
        .clone()
        .into_par_iter()
        .map(|e| one_episode(env, spec, scene.as_ref(), e))
        .collect::<Result<_>>()?;
    let count = parts.len();
    let dim = env.state_dim();
    let n_states = count * (spec.steps + 1);
    let mut out = Episodes {
        first: range.start,
        count,
        steps: spec.steps,
        state_dim: dim,
        states: Vec::with_capacity(n_states * dim),
        actions: Vec::with_capacity(count * spec.steps),
        proprio: Vec::with_capacity(n_states * PROPRIO_DIM),
        frames: scene
            .as_ref()
            .map(|s| Vec::with_capacity(n_states * frame_len(s.size()))),
        in_c: Vec::with_capacity(n_states),
        in_u: Vec::with_capacity(n_states),
        in_d: Vec::with_capacity(n_states),
    };
    for part in parts {
        out.states.extend_from_slice(&part.states);
        out.actions.extend_from_slice(&part.actions);
        if let (Some(all), Some(f)) = (out.frames.as_mut(), part.frames) {
            all.extend_from_slice(&f);
        }
    }
    for s in out.states.chunks_exact(dim) {
        out.proprio.push(env.proprio_one(s));
        out.in_c.push(env.contains(SetKind::C, s));
        out.in_u.push(env.contains(SetKind::U, s));
        out.in_d.push(env.contains(SetKind::D, s));
    }
    Ok(out)
}

/// Yields a data set in chunks of at most `chunk` episodes.
#[derive(Clone, Debug)]
pub struct EpisodeStream {
    env: Env,
    spec: EpisodeSpec,
    chunk: usize,
    next: usize,
}

impl EpisodeStream {
    /// A stream over all of `spec`'s episodes.
    pub fn new(env: Env, spec: EpisodeSpec, chunk: usize) -> Result<Self> {
        env.validate()?;
        spec.validate()?;
        if chunk == 0 {
            return Err(SimError::InvalidCount {
                name: "chunk",
                value: 0,
                reason: "must be at least one episode",
            });
        }
        Ok(EpisodeStream {
            env,
            spec,
            chunk,
            next: 0,
        })
    }
}

impl Iterator for EpisodeStream {
    type Item = Result<Episodes>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.spec.episodes {
            return None;
        }
        let end = (self.next + self.chunk).min(self.spec.episodes);
        let range = self.next..end;
        self.next = end;
        Some(generate(&self.env, &self.spec, range))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvId;

    fn spec(policy: Policy) -> EpisodeSpec {
        EpisodeSpec {
            episodes: 7,
            steps: 5,
            frame_size: Some(16),
            seed: 42,
            init: SetKind::D,
            policy,
        }
    }

    #[test]
    fn chunks_equal_one_call() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let spec = spec(Policy::RandomUniform);
            let whole = generate(&env, &spec, 0..7).unwrap();
            let chunks: Vec<Episodes> = EpisodeStream::new(env, spec, 3)
                .unwrap()
                .collect::<Result<_>>()
                .unwrap();
            assert_eq!(chunks.len(), 3);
            let states: Vec<f64> = chunks.iter().flat_map(|c| c.states.clone()).collect();
            let frames: Vec<u8> = chunks
                .iter()
                .flat_map(|c| c.frames.clone().unwrap())
                .collect();
            assert_eq!(states, whole.states);
            assert_eq!(frames, whole.frames.unwrap());
        }
    }

    #[test]
    fn same_seed_same_data_other_seed_other_data() {
        let env = Env::new(EnvId::Pendulum);
        let a = generate(&env, &spec(Policy::RandomUniform), 0..7).unwrap();
        let b = generate(&env, &spec(Policy::RandomUniform), 0..7).unwrap();
        assert_eq!(a, b);
        let c = generate(
            &env,
            &EpisodeSpec {
                seed: 43,
                ..spec(Policy::RandomUniform)
            },
            0..7,
        )
        .unwrap();
        assert_ne!(a.states, c.states);
    }

    #[test]
    fn episodes_follow_the_dynamics_and_labels_match() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            for policy in [Policy::RandomUniform, Policy::Reference] {
                let d = generate(&env, &spec(policy), 0..7).unwrap();
                let dim = env.state_dim();
                assert_eq!(d.states.len(), 7 * 6 * dim);
                assert_eq!(d.actions.len(), 7 * 5);
                assert_eq!(d.frames.as_ref().unwrap().len(), 7 * 6 * frame_len(16));
                for e in 0..7 {
                    for t in 0..5 {
                        let s = &d.states[(e * 6 + t) * dim..(e * 6 + t + 1) * dim];
                        let a = d.actions[e * 5 + t];
                        assert!(a.abs() <= env.action_limit());
                        if policy == Policy::Reference {
                            assert_eq!(a, env.reference_one(s));
                        }
                        let mut next = vec![0.0; dim];
                        env.step_batch(s, &[a], &mut next).unwrap();
                        assert_eq!(
                            next,
                            &d.states[(e * 6 + t + 1) * dim..(e * 6 + t + 2) * dim]
                        );
                    }
                }
                for (k, s) in d.states.chunks(dim).enumerate() {
                    assert_eq!(d.in_c[k], env.contains(SetKind::C, s));
                    assert_eq!(d.in_u[k], env.contains(SetKind::U, s));
                    assert_eq!(d.in_d[k], env.contains(SetKind::D, s));
                    assert_eq!(d.proprio[k], env.proprio_one(s));
                }
                // initial states come from the chosen set
                for e in 0..7 {
                    assert!(d.in_d[e * 6]);
                }
            }
        }
    }

    #[test]
    fn paper_sizes() {
        let wm = EpisodeSpec::world_model(0);
        assert_eq!(wm.episodes * wm.steps, 50_000);
        assert_eq!(EpisodeSpec::reference(0).episodes, 250);
    }

    #[test]
    fn bad_specs_are_errors() {
        let env = Env::new(EnvId::Pendulum);
        let bad = EpisodeSpec {
            steps: 0,
            ..spec(Policy::Reference)
        };
        assert!(generate(&env, &bad, 0..1).is_err());
        let huge = EpisodeSpec {
            episodes: usize::MAX,
            ..spec(Policy::Reference)
        };
        assert!(generate(&env, &huge, 0..1).is_err());
        assert!(generate(&env, &spec(Policy::Reference), 3..9).is_err());
        assert!(EpisodeStream::new(env, spec(Policy::Reference), 0).is_err());
        let bad_size = EpisodeSpec {
            frame_size: Some(3),
            ..spec(Policy::Reference)
        };
        assert!(generate(&env, &bad_size, 0..1).is_err());
    }
}
