//! Dubins-car sets (DESIGN §2, paper §B), over the arena `[-a, a]²` (a = 1.5
//! by default) × headings `[-π, π]`:
//!
//! * C = arena \ [-0.9, 0.9]² (any heading)
//! * U = [-0.7, 0.7]² (any heading): a square around the obstacle disc
//! * D = arena × [-π, π]

use super::{rejection, within, SetKind, MAX_TRIES};
use crate::dynamics::{dubins::DubinsParams, wrap_angle};
use crate::error::Result;
use crate::rng::Rng;
use std::f64::consts::PI;

/// Half-side of the square removed from the arena to form C, m.
pub const C_INNER_HALF: f64 = 0.9;
/// Half-side of the unsafe square U, m.
pub const U_HALF: f64 = 0.7;

/// Whether `state` lies in set `kind`.
pub fn contains(p: &DubinsParams, kind: SetKind, state: &[f64; 3]) -> bool {
    let [x, y, theta] = *state;
    let theta = wrap_angle(theta);
    let in_arena = within(x, p.arena_half) && within(y, p.arena_half) && within(theta, PI);
    match kind {
        SetKind::D => in_arena,
        SetKind::C => in_arena && !(within(x, C_INNER_HALF) && within(y, C_INNER_HALF)),
        SetKind::U => within(x, U_HALF) && within(y, U_HALF) && within(theta, PI),
    }
}

/// One state drawn uniformly from set `kind`, θ in `[-π, π)`.
pub fn sample(p: &DubinsParams, kind: SetKind, rng: &mut Rng) -> Result<[f64; 3]> {
    let a = p.arena_half;
    match kind {
        SetKind::D => Ok([rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-PI, PI)]),
        SetKind::U => Ok([
            rng.uniform(-U_HALF, U_HALF),
            rng.uniform(-U_HALF, U_HALF),
            rng.uniform(-PI, PI),
        ]),
        SetKind::C => rejection(
            "dubins",
            kind,
            MAX_TRIES,
            || [rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-PI, PI)],
            |s| contains(p, SetKind::C, s),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-12;

    #[test]
    fn c_boundaries() {
        let p = DubinsParams::default();
        let i = C_INNER_HALF;
        // the inner square's edge belongs to the removed square: not in C
        for &(x, y) in &[(i, 0.0), (-i, 0.0), (0.0, i), (0.0, -i), (i, i)] {
            assert!(!contains(&p, SetKind::C, &[x, y, 0.0]), "({x}, {y})");
        }
        assert!(contains(&p, SetKind::C, &[i + EPS, 0.0, 0.0]));
        assert!(contains(&p, SetKind::C, &[0.0, -i - EPS, 1.0]));
        // the arena's edge is in C; beyond it is not
        assert!(contains(&p, SetKind::C, &[1.5, 1.5, 0.0]));
        assert!(!contains(&p, SetKind::C, &[1.5 + EPS, 0.0, 0.0]));
        assert!(!contains(&p, SetKind::D, &[0.0, -1.5 - EPS, 0.0]));
    }

    #[test]
    fn u_boundaries() {
        let p = DubinsParams::default();
        let u = U_HALF;
        for &(x, y) in &[
            (u, 0.0),
            (-u, 0.0),
            (0.0, u),
            (0.0, -u),
            (u, -u),
            (0.0, 0.0),
        ] {
            assert!(contains(&p, SetKind::U, &[x, y, 2.0]), "({x}, {y}) is in U");
        }
        assert!(!contains(&p, SetKind::U, &[u + EPS, 0.0, 0.0]));
        assert!(!contains(&p, SetKind::U, &[0.0, -u - EPS, 0.0]));
        // the band between U and C is in neither
        assert!(!contains(&p, SetKind::U, &[0.8, 0.0, 0.0]));
        assert!(!contains(&p, SetKind::C, &[0.8, 0.0, 0.0]));
    }

    #[test]
    fn heading_is_periodic() {
        let p = DubinsParams::default();
        assert!(contains(&p, SetKind::C, &[1.2, 0.0, 3.0 * PI]));
        assert!(contains(&p, SetKind::U, &[0.0, 0.0, -7.0]));
    }

    #[test]
    fn samplers_return_members() {
        let p = DubinsParams::default();
        let mut rng = Rng::new(11);
        for kind in SetKind::ALL {
            for _ in 0..5_000 {
                let s = sample(&p, kind, &mut rng).unwrap();
                assert!(contains(&p, kind, &s), "{kind}: {s:?}");
            }
        }
    }
}
