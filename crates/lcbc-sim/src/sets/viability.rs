//! Viability: whether some control keeps a state out of U for all time
//! under the true dynamics, by a conservative test (a state it calls viable
//! is viable; some viable states may be missed).
//!
//! "Out of U" is judged at the steps, as [`crate::data`] and `lcbc simulate`
//! judge entering U; the tails below are checked continuously, which only
//! makes the test stricter.
//!
//! **Dubins car.** Three open-loop controls have a closed-form future:
//!
//! * a constant turn rate `u = ±max_turn_rate`: the explicit-Euler positions
//!   are the vertices of a regular polygon (side `v·Δt`, turning `u·Δt` per
//!   step), so all of them, forever, lie on its circumcircle, radius
//!   `R = v·Δt / (2 sin(|u|·Δt/2))` (0.5002 m at the defaults). The control
//!   is accepted when that whole circle misses U (the closed square): the
//!   square lies outside the circle's disc, or inside it.
//! * `u = 0`: the positions lie on a ray, accepted when the whole ray misses U.
//!
//! A state is viable when one of these three accepts it, or when the
//! reference controller ([`crate::control::dubins`]), rolled out for at most
//! [`REFERENCE_STEPS`] steps, reaches without entering U a state that one of
//! the three accepts (the prefix is checked at its steps, the tail for all
//! time). The square is grown by [`TOLERANCE`] so that rounding in the
//! simulated polygon cannot matter. Leaving the arena is not judged: only U.
//!
//! **Pendulum.** The PD reference ([`crate::control::pendulum`]) is rolled out
//! for at most [`PENDULUM_STEPS`] steps; the state is viable when the rollout
//! never enters U and reaches the box `|θ|, |θ̇| <= ` [`PENDULUM_SETTLED`]
//! around the upright equilibrium, where the unsaturated PD loop contracts
//! (linearised spectral radius ≈ 0.88 per step, the nonlinearity is
//! `O(θ³)`; the tests check numerically that trajectories from that box stay
//! within ten times it). Constant torques are not tried: under any torque in
//! the box the upright equilibrium is unstable and the stable one hangs in U.

use super::{dubins as dubins_sets, pendulum as pendulum_sets, SetKind};
use crate::control::{dubins::HeadingGain, pendulum::PdGains};
use crate::dynamics::{dubins, dubins::DubinsParams, pendulum, pendulum::PendulumParams};
use crate::env::Env;

/// Steps of the reference controller's rollout for the Dubins car (the
/// default episode length of `lcbc simulate`; at the defaults more than
/// three full turning circles, 63 steps each).
pub const REFERENCE_STEPS: usize = 200;
/// Steps of the PD rollout for the pendulum (20 s at the default Δt).
pub const PENDULUM_STEPS: usize = 400;
/// Half-width of the settled box around the pendulum's upright equilibrium.
pub const PENDULUM_SETTLED: f64 = 1e-3;
/// Margin added to U's half-side in the Dubins tail tests, m.
pub const TOLERANCE: f64 = 1e-9;

/// Whether `state` (of `env`'s dimension) is viable by the conservative test
/// of the module docs, with the env's default reference gains. A non-finite
/// state, or one of the wrong length, is not viable.
pub fn viable(env: &Env, state: &[f64]) -> bool {
    if !state.iter().all(|v| v.is_finite()) {
        return false;
    }
    match (env, state) {
        (Env::Pendulum(p), &[th, w]) => pendulum_viable(p, &PdGains::default(), &[th, w]),
        (Env::Dubins(p), &[x, y, th]) => dubins_viable(p, &HeadingGain::default(), &[x, y, th]),
        _ => false,
    }
}

/// The Dubins test of the module docs.
pub fn dubins_viable(p: &DubinsParams, gain: &HeadingGain, state: &[f64; 3]) -> bool {
    let mut s = *state;
    for k in 0..=REFERENCE_STEPS {
        if dubins_sets::contains(p, SetKind::U, &s) {
            return false;
        }
        if dubins_tail_ok(p, &s) {
            return true;
        }
        if k < REFERENCE_STEPS {
            s = dubins::step(p, &s, crate::control::dubins::reference(p, gain, &s));
        }
    }
    false
}

/// Whether one of the constant turn rates `{−max, 0, +max}` keeps every
/// future position of the car out of U (grown by [`TOLERANCE`]).
pub fn dubins_tail_ok(p: &DubinsParams, state: &[f64; 3]) -> bool {
    let h = dubins_sets::U_HALF + TOLERANCE;
    let [x, y, th] = *state;
    let (dx, dy) = (libm::cos(th), libm::sin(th));
    if !ray_hits_square(x, y, dx, dy, h) {
        return true;
    }
    let l = p.speed * p.dt;
    let phi = p.max_turn_rate * p.dt;
    let half = 0.5 * phi;
    let s = libm::sin(half);
    if s.is_nan() || s <= 0.0 {
        return false;
    }
    let r = l / (2.0 * s);
    let apothem = l / (2.0 * libm::tan(half));
    for sign in [1.0, -1.0] {
        // centre: the first edge's midpoint, then the apothem along the inward normal
        let cx = x + 0.5 * l * dx - sign * apothem * dy;
        let cy = y + 0.5 * l * dy + sign * apothem * dx;
        let ox = (cx.abs() - h).max(0.0);
        let oy = (cy.abs() - h).max(0.0);
        let near = (ox * ox + oy * oy).sqrt();
        let fx = cx.abs() + h;
        let fy = cy.abs() + h;
        let far = (fx * fx + fy * fy).sqrt();
        if near > r + TOLERANCE || far < r - TOLERANCE {
            return true;
        }
    }
    false
}

/// Whether the ray `(x, y) + t·(dx, dy)`, `t >= 0`, meets the closed square
/// `[-h, h]²` (slab test).
fn ray_hits_square(x: f64, y: f64, dx: f64, dy: f64, h: f64) -> bool {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for (o, d) in [(x, dx), (y, dy)] {
        if d == 0.0 {
            if o.abs() > h {
                return false;
            }
            continue;
        }
        let a = (-h - o) / d;
        let b = (h - o) / d;
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// The pendulum test of the module docs.
pub fn pendulum_viable(p: &PendulumParams, gains: &PdGains, state: &[f64; 2]) -> bool {
    let mut s = *state;
    for k in 0..=PENDULUM_STEPS {
        if pendulum_sets::contains(SetKind::U, &s) {
            return false;
        }
        let th = crate::dynamics::wrap_angle(s[0]);
        if th.abs() <= PENDULUM_SETTLED && s[1].abs() <= PENDULUM_SETTLED {
            return true;
        }
        if k < PENDULUM_STEPS {
            s = pendulum::step(p, &s, crate::control::pendulum::reference(p, gains, &s));
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvId;
    use std::f64::consts::PI;

    /// Every step state of `steps` steps under `u` (constant) avoids U.
    fn dubins_constant_avoids(p: &DubinsParams, s: [f64; 3], u: f64, steps: usize) -> bool {
        let mut s = s;
        for _ in 0..=steps {
            if dubins_sets::contains(p, SetKind::U, &s) {
                return false;
            }
            s = dubins::step(p, &s, u);
        }
        true
    }

    #[test]
    fn accepted_tails_really_avoid_u() {
        // soundness of the tail test: wherever it accepts, one of the three
        // constant controls avoids U for many turning circles
        let p = DubinsParams::default();
        let mut rng = crate::rng::Rng::new(3);
        let (mut accepted, mut rejected) = (0, 0);
        for _ in 0..3000 {
            let s = [
                rng.uniform(-1.5, 1.5),
                rng.uniform(-1.5, 1.5),
                rng.uniform(-PI, PI),
            ];
            if dubins_tail_ok(&p, &s) {
                accepted += 1;
                assert!(
                    [-2.0, 0.0, 2.0]
                        .iter()
                        .any(|&u| dubins_constant_avoids(&p, s, u, 2000)),
                    "{s:?}"
                );
            } else {
                rejected += 1;
            }
        }
        assert!(accepted > 1000 && rejected > 100, "{accepted} {rejected}");
    }

    #[test]
    fn the_polygon_lies_on_the_circle() {
        let p = DubinsParams::default();
        let (l, phi) = (p.speed * p.dt, p.max_turn_rate * p.dt);
        let r = l / (2.0 * (0.5 * phi).sin());
        assert!((r - 0.500_208).abs() < 1e-6, "{r}");
        let mut s: [f64; 3] = [1.2, -0.3, 0.7];
        let apo = l / (2.0 * (0.5 * phi).tan());
        let c = [
            s[0] + 0.5 * l * s[2].cos() - apo * s[2].sin(),
            s[1] + 0.5 * l * s[2].sin() + apo * s[2].cos(),
        ];
        for _ in 0..500 {
            let d = ((s[0] - c[0]).powi(2) + (s[1] - c[1]).powi(2)).sqrt();
            assert!((d - r).abs() < 1e-12, "{d}");
            s = dubins::step(&p, &s, 2.0);
        }
    }

    #[test]
    fn dubins_cases_by_hand() {
        let env = Env::new(EnvId::Dubins);
        // in U: never viable
        assert!(!viable(&env, &[0.0, 0.0, 0.0]));
        // heading straight away from U
        assert!(viable(&env, &[1.2, 0.0, 0.0]));
        // 0.25 m from U, heading straight at it: no turn of radius 0.5 escapes
        assert!(!viable(&env, &[0.95, 0.0, PI]));
        // 0.8 m away heading at it: a hard turn has room
        assert!(viable(&env, &[1.5, 0.0, PI]));
        // NaN or a wrong length is not viable
        assert!(!viable(&env, &[f64::NAN, 0.0, 0.0]));
        assert!(!viable(&env, &[1.2, 0.0]));
    }

    #[test]
    fn pendulum_c_is_viable_u_is_not() {
        let env = Env::new(EnvId::Pendulum);
        for th in [-PI / 12.0, 0.0, PI / 12.0] {
            for w in [-0.25, 0.0, 0.25] {
                assert!(viable(&env, &[th, w]), "({th}, {w})");
            }
        }
        assert!(!viable(&env, &[PI, 0.0]));
        assert!(!viable(&env, &[0.0, 3.0]));
        // inside the safe box but falling fast: the torque limit cannot catch it
        assert!(!viable(&env, &[1.4, 1.4]));
    }

    #[test]
    fn the_settled_box_stays_small() {
        let p = PendulumParams::default();
        let g = PdGains::default();
        let e = PENDULUM_SETTLED;
        for th in [-e, 0.0, e] {
            for w in [-e, 0.0, e] {
                let mut s = [th, w];
                for _ in 0..5000 {
                    s = pendulum::step(&p, &s, crate::control::pendulum::reference(&p, &g, &s));
                    assert!(s[0].abs() <= 10.0 * e && s[1].abs() <= 10.0 * e, "{s:?}");
                }
            }
        }
    }
}
