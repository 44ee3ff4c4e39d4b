//! Histories consistent with the true dynamics, for `verify`.
//!
//! A world model reads the last H frames, so a grid cell `x_t` needs a past
//! `x_{t-H+1}, …, x_{t-1}` that the real system could have produced. We
//! integrate the true dynamics *backwards* under a constant, documented
//! previous action `u` (default 0; clipped to the action box like any action):
//! `x_{k-1}` is the state with `step(x_{k-1}, u) = x_k`.
//!
//! * **Dubins** (closed form): `θ_{k-1} = wrap(θ_k − u·Δt)`,
//!   `x_{k-1} = x_k − v·cos θ_{k-1}·Δt`, `y_{k-1} = y_k − v·sin θ_{k-1}·Δt`.
//! * **Pendulum** (explicit Euler has no closed-form inverse): with
//!   `ω = θ̇_{k-1}`, `θ_{k-1} = θ_k − ω·Δt` and
//!   `ω = θ̇_k − (g/l·sin(θ_k − ω·Δt) + u/(m l²))·Δt`, a fixed point of a
//!   contraction with constant `g/l·Δt² ≈ 0.0245` (defaults). We iterate from
//!   `ω = θ̇_k` until the update is below `1e-15·(1 + |ω|)` (at most 200
//!   iterations), then wrap `θ_{k-1}`.
//!
//! Every step back is checked by stepping forward again: the forward image
//! must match `x_k` within `1e-9` (angles compared modulo 2π); otherwise the
//! cell's history is reported as failed (an error cell) rather than used. The
//! last entry of the history is the grid state itself, bit for bit.

use lcbc_sim::dynamics::{self, dubins, pendulum, wrap_angle};
use lcbc_sim::Env;

/// Largest allowed mismatch of the forward check.
pub const FORWARD_TOLERANCE: f64 = 1e-9;
const MAX_ITERATIONS: usize = 200;

/// The state `x_{k-1}` with `step(x_{k-1}, u) = x_k`, or `None` if the
/// backward solve does not pass the forward check.
pub fn previous_state(env: &Env, state: &[f64], u: f64) -> Option<Vec<f64>> {
    let prev = match env {
        Env::Pendulum(p) => {
            let (theta, theta_dot) = (state[0], state[1]);
            let u = u.clamp(-p.max_torque, p.max_torque);
            let k = u / (p.mass * p.length * p.length);
            let g = p.gravity / p.length;
            let mut w = theta_dot;
            let mut converged = false;
            for _ in 0..MAX_ITERATIONS {
                let next = theta_dot - (g * libm::sin(theta - w * p.dt) + k) * p.dt;
                let step = (next - w).abs();
                w = next;
                if step <= 1e-15 * (1.0 + w.abs()) {
                    converged = true;
                    break;
                }
            }
            if !converged {
                return None;
            }
            vec![wrap_angle(theta - w * p.dt), w]
        }
        Env::Dubins(p) => {
            let u = u.clamp(-p.max_turn_rate, p.max_turn_rate);
            let th = wrap_angle(state[2] - u * p.dt);
            vec![
                state[0] - p.speed * libm::cos(th) * p.dt,
                state[1] - p.speed * libm::sin(th) * p.dt,
                th,
            ]
        }
    };
    if !prev.iter().all(|v| v.is_finite()) {
        return None;
    }
    let fwd = forward(env, &prev, u);
    matches(env, &fwd, state).then_some(prev)
}

/// One true step (the env's own transition function).
pub fn forward(env: &Env, state: &[f64], u: f64) -> Vec<f64> {
    match env {
        Env::Pendulum(p) => pendulum::step(p, &[state[0], state[1]], u).to_vec(),
        Env::Dubins(p) => dubins::step(p, &[state[0], state[1], state[2]], u).to_vec(),
    }
}

fn matches(env: &Env, a: &[f64], b: &[f64]) -> bool {
    let angle_ok = |x: f64, y: f64| dynamics::wrap_angle(x - y).abs() <= FORWARD_TOLERANCE;
    let ok = |x: f64, y: f64| (x - y).abs() <= FORWARD_TOLERANCE;
    match env {
        Env::Pendulum(_) => angle_ok(a[0], b[0]) && ok(a[1], b[1]),
        Env::Dubins(_) => ok(a[0], b[0]) && ok(a[1], b[1]) && angle_ok(a[2], b[2]),
    }
}

/// The `h` states `x_{t-h+1}, …, x_t` (oldest first, flat `[h, dim]`) ending
/// exactly at `state`, or `None` when a backward step fails its check.
pub fn history(env: &Env, state: &[f64], h: usize, u: f64) -> Option<Vec<f64>> {
    let dim = env.state_dim();
    let mut back = vec![state.to_vec()];
    for _ in 1..h {
        let prev = previous_state(env, back.last()?, u)?;
        back.push(prev);
    }
    let mut out = Vec::with_capacity(h * dim);
    for s in back.iter().rev() {
        out.extend_from_slice(s);
    }
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use lcbc_sim::EnvId;

    #[test]
    fn stepping_the_history_forward_reproduces_it() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let states: Vec<Vec<f64>> = match id {
                EnvId::Pendulum => vec![
                    vec![0.0, 0.0],
                    vec![3.1, 3.5],
                    vec![-std::f64::consts::PI, -3.5],
                    vec![std::f64::consts::PI, 1.0],
                    vec![0.3, -2.0],
                ],
                EnvId::Dubins => vec![
                    vec![0.0, 0.0, 0.0],
                    vec![1.5, -1.5, -std::f64::consts::PI],
                    vec![-0.3, 0.9, 2.5],
                ],
            };
            for u in [0.0, 1.5, -100.0] {
                for s in &states {
                    let h = history(&env, s, 4, u).unwrap();
                    let dim = env.state_dim();
                    assert_eq!(&h[3 * dim..], s.as_slice(), "last entry is the grid state");
                    for k in 0..3 {
                        let f = forward(&env, &h[k * dim..(k + 1) * dim], u);
                        assert!(matches(&env, &f, &h[(k + 1) * dim..(k + 2) * dim]));
                    }
                }
            }
        }
    }

    #[test]
    fn pendulum_inverse_is_tight() {
        let env = Env::new(EnvId::Pendulum);
        let x = [1.0, 2.0];
        let prev = previous_state(&env, &x, 0.5).unwrap();
        let f = forward(&env, &prev, 0.5);
        assert!((f[1] - x[1]).abs() < 1e-14);
        assert!((f[0] - x[0]).abs() < 1e-14);
    }

    #[test]
    fn history_of_one_is_the_state() {
        let env = Env::new(EnvId::Dubins);
        assert_eq!(
            history(&env, &[0.1, 0.2, 0.3], 1, 0.0).unwrap(),
            vec![0.1, 0.2, 0.3]
        );
        assert!(history(&env, &[f64::NAN, 0.2, 0.3], 2, 0.0).is_none());
    }
}
