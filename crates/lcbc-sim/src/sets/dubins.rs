//! Dubins-car sets (ARCHITECTURE.md, paper §B), over the arena `[-a, a]²` (a = 1.5
//! by default) × headings `[-π, π]`:
//!
//! * C = arena \ [-0.9, 0.9]² (any heading)
//! * U = [-0.7, 0.7]² (any heading): a square around the obstacle disc
//! * D = arena × [-π, π]
//!
//! [`crosses_obstacle`] and [`sample_crossing`] pick out the starts in C whose
//! straight line to the goal runs through the obstacle disc: the hard starts,
//! from which the goal cannot be reached without steering round the obstacle.

use super::{rejection, within, SetKind, MAX_TRIES};
use crate::dynamics::{dubins::DubinsParams, wrap_angle};
use crate::error::{Result, SimError};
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

/// Whether the straight segment from the car's position to the goal meets
/// the obstacle disc (closed, radius `obstacle_radius`, centred at the
/// origin, as [`DubinsParams::in_obstacle`]). The heading plays no part.
pub fn crosses_obstacle(p: &DubinsParams, state: &[f64; 3]) -> bool {
    let (x, y) = (state[0], state[1]);
    let (dx, dy) = (p.goal[0] - x, p.goal[1] - y);
    let len2 = dx * dx + dy * dy;
    // the segment's point nearest the origin
    let t = if len2 > 0.0 {
        (-(x * dx + y * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (x + t * dx, y + t * dy);
    cx * cx + cy * cy <= p.obstacle_radius * p.obstacle_radius
}

/// One start in C whose segment to the goal crosses the obstacle
/// ([`crosses_obstacle`]): the position uniform over those, by rejection
/// from the arena (at most 10 000 draws, then [`SimError::SamplingFailed`]
/// with set `crossing`); the heading uniform in `[-π, π)`, or with
/// `heading_tol = Some(tol)` uniform within `±tol` of the direction to the
/// goal (wrapped to `[-π, π)`). `tol` must be finite and in `[0, π]`.
pub fn sample_crossing(
    p: &DubinsParams,
    heading_tol: Option<f64>,
    rng: &mut Rng,
) -> Result<[f64; 3]> {
    if let Some(tol) = heading_tol {
        if !(tol.is_finite() && (0.0..=PI).contains(&tol)) {
            return Err(SimError::InvalidParam {
                name: "heading_to_goal",
                value: tol,
                reason: "must be finite and in [0, π] (radians)",
            });
        }
    }
    let a = p.arena_half;
    for _ in 0..MAX_TRIES {
        let (x, y) = (rng.uniform(-a, a), rng.uniform(-a, a));
        let s = [x, y, 0.0];
        if !(contains(p, SetKind::C, &s) && crosses_obstacle(p, &s)) {
            continue;
        }
        let theta = match heading_tol {
            None => rng.uniform(-PI, PI),
            Some(tol) => {
                let to_goal = libm::atan2(p.goal[1] - y, p.goal[0] - x);
                wrap_angle(to_goal + rng.uniform(-tol, tol))
            }
        };
        return Ok([x, y, theta]);
    }
    Err(SimError::SamplingFailed {
        env: "dubins",
        set: "crossing",
        tries: MAX_TRIES,
    })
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

    #[test]
    fn crossing_segments() {
        let p = DubinsParams::default();
        // goal (1.2, 1.2), disc r = 0.5 at the origin
        assert!(crosses_obstacle(&p, &[-1.2, -1.2, 0.0]));
        assert!(crosses_obstacle(&p, &[-1.4, -0.2, 2.0]));
        assert!(!crosses_obstacle(&p, &[1.2, -1.2, 0.0])); // x = 1.2: 1.2 from the centre
        assert!(!crosses_obstacle(&p, &[-1.2, 1.2, 0.0]));
        // the nearest point is an end: the segment stops short of the disc
        assert!(!crosses_obstacle(&p, &[0.6, 0.6, 0.0]));
        // tangent from below: y = -0.5 line to a goal on it meets the closed disc
        let q = DubinsParams {
            goal: [1.2, -0.5],
            ..p
        };
        assert!(crosses_obstacle(&q, &[-1.2, -0.5, 0.0]));
        assert!(!crosses_obstacle(
            &DubinsParams {
                goal: [1.2, -0.51],
                ..p
            },
            &[-1.2, -0.51, 0.0]
        ));
    }

    #[test]
    fn crossing_sampler() {
        let p = DubinsParams::default();
        let mut rng = Rng::new(5);
        for _ in 0..2_000 {
            let s = sample_crossing(&p, None, &mut rng).unwrap();
            assert!(
                contains(&p, SetKind::C, &s) && crosses_obstacle(&p, &s),
                "{s:?}"
            );
            assert!((-PI..PI).contains(&s[2]));
        }
        let tol = 0.3;
        for _ in 0..2_000 {
            let s = sample_crossing(&p, Some(tol), &mut rng).unwrap();
            assert!(
                contains(&p, SetKind::C, &s) && crosses_obstacle(&p, &s),
                "{s:?}"
            );
            let to_goal = libm::atan2(p.goal[1] - s[1], p.goal[0] - s[0]);
            assert!(wrap_angle(s[2] - to_goal).abs() <= tol + 1e-12, "{s:?}");
        }
        // the same seed, the same starts
        let a = sample_crossing(&p, Some(tol), &mut Rng::new(9)).unwrap();
        assert_eq!(a, sample_crossing(&p, Some(tol), &mut Rng::new(9)).unwrap());
        for bad in [-0.1, 4.0, f64::NAN] {
            assert!(matches!(
                sample_crossing(&p, Some(bad), &mut rng),
                Err(SimError::InvalidParam { .. })
            ));
        }
        // a pin-prick obstacle: (almost) no segment meets it
        let tiny = DubinsParams {
            obstacle_radius: 1e-12,
            ..p
        };
        assert!(matches!(
            sample_crossing(&tiny, None, &mut rng),
            Err(SimError::SamplingFailed {
                set: "crossing",
                ..
            })
        ));
    }
}
