//! Pendulum sets (ARCHITECTURE.md, paper eq. 16), over X = [-π, π] × [-3.5, 3.5]:
//!
//! * C = [-π/12, π/12] × [-0.25, 0.25]
//! * U = X \ ([-π/2, π/2] × [-1.5, 1.5])
//! * D = X

use super::{rejection, within, SetKind, MAX_TRIES};
use crate::dynamics::wrap_angle;
use crate::error::Result;
use crate::rng::Rng;
use std::f64::consts::PI;

/// Half-width of X in θ̇, rad/s.
pub const THETA_DOT_MAX: f64 = 3.5;
/// Half-widths of C: (θ, θ̇).
pub const C_HALF: [f64; 2] = [PI / 12.0, 0.25];
/// Half-widths of the box whose complement in X is U: (θ, θ̇).
pub const SAFE_BOX_HALF: [f64; 2] = [PI / 2.0, 1.5];

/// Whether `state` lies in set `kind`.
pub fn contains(kind: SetKind, state: &[f64; 2]) -> bool {
    let theta = wrap_angle(state[0]);
    let theta_dot = state[1];
    let in_x = within(theta, PI) && within(theta_dot, THETA_DOT_MAX);
    match kind {
        SetKind::D => in_x,
        SetKind::C => within(theta, C_HALF[0]) && within(theta_dot, C_HALF[1]),
        SetKind::U => {
            in_x && !(within(theta, SAFE_BOX_HALF[0]) && within(theta_dot, SAFE_BOX_HALF[1]))
        }
    }
}

/// One state drawn uniformly from set `kind`, θ in `[-π, π)`.
pub fn sample(kind: SetKind, rng: &mut Rng) -> Result<[f64; 2]> {
    match kind {
        SetKind::C => Ok([
            rng.uniform(-C_HALF[0], C_HALF[0]),
            rng.uniform(-C_HALF[1], C_HALF[1]),
        ]),
        SetKind::D => Ok([
            rng.uniform(-PI, PI),
            rng.uniform(-THETA_DOT_MAX, THETA_DOT_MAX),
        ]),
        SetKind::U => rejection(
            "pendulum",
            kind,
            MAX_TRIES,
            || {
                [
                    rng.uniform(-PI, PI),
                    rng.uniform(-THETA_DOT_MAX, THETA_DOT_MAX),
                ]
            },
            |s| contains(SetKind::U, s),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn next_up(x: f64) -> f64 {
        x + x.abs().max(1.0) * 1e-12
    }
    fn next_down(x: f64) -> f64 {
        x - x.abs().max(1.0) * 1e-12
    }

    #[test]
    fn c_boundaries() {
        let [a, b] = C_HALF;
        for &(th, thd) in &[(a, b), (-a, -b), (a, -b), (-a, b), (0.0, b), (a, 0.0)] {
            assert!(
                contains(SetKind::C, &[th, thd]),
                "({th}, {thd}) on the edge is in C"
            );
        }
        assert!(!contains(SetKind::C, &[next_up(a), 0.0]));
        assert!(!contains(SetKind::C, &[next_down(-a), 0.0]));
        assert!(!contains(SetKind::C, &[0.0, next_up(b)]));
        assert!(!contains(SetKind::C, &[0.0, next_down(-b)]));
    }

    #[test]
    fn u_boundaries() {
        let [a, b] = SAFE_BOX_HALF;
        // on the removed box's edge: not unsafe
        for &(th, thd) in &[(a, 0.0), (-a, 0.0), (0.0, b), (0.0, -b), (a, b), (-a, -b)] {
            assert!(
                !contains(SetKind::U, &[th, thd]),
                "({th}, {thd}) on the edge is not in U"
            );
        }
        // just outside it: unsafe
        assert!(contains(SetKind::U, &[next_up(a), 0.0]));
        assert!(contains(SetKind::U, &[next_down(-a), 0.0]));
        assert!(contains(SetKind::U, &[0.0, next_up(b)]));
        assert!(contains(SetKind::U, &[0.0, next_down(-b)]));
        // the outer edge of X is in U, beyond it is outside X
        assert!(contains(SetKind::U, &[0.0, THETA_DOT_MAX]));
        assert!(!contains(SetKind::U, &[0.0, next_up(THETA_DOT_MAX)]));
        assert!(!contains(SetKind::D, &[0.0, next_down(-THETA_DOT_MAX)]));
        // hanging down is unsafe, from either side of the wrap
        assert!(contains(SetKind::U, &[-PI, 0.0]));
        assert!(contains(SetKind::U, &[PI, 0.0]));
        assert!(contains(SetKind::U, &[PI + 0.5, 0.0]));
    }

    #[test]
    fn angles_are_periodic() {
        assert!(contains(SetKind::C, &[2.0 * PI, 0.0]));
        assert!(contains(SetKind::C, &[-2.0 * PI + 0.1, 0.0]));
        assert!(!contains(SetKind::U, &[2.0 * PI + 0.1, 0.0]));
    }

    #[test]
    fn samplers_return_members() {
        let mut rng = Rng::new(3);
        for kind in SetKind::ALL {
            for _ in 0..5_000 {
                let s = sample(kind, &mut rng).unwrap();
                assert!(contains(kind, &s), "{kind}: {s:?}");
                assert!((-PI..PI).contains(&s[0]));
            }
        }
    }
}
