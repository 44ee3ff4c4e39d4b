//! Dubins car (paper §B).
//!
//! State `[x, y, θ]`: position in metres (arena `[-1.5, 1.5]²` by default),
//! heading θ in radians from the +x axis, wrapped to `[-π, π)`. Action: turn
//! rate `u` in rad/s, clipped to `[-max_turn_rate, max_turn_rate]`. Constant
//! speed `v`. One step of explicit Euler:
//!
//! ```text
//! x' = x + v cos θ · Δt
//! y' = y + v sin θ · Δt
//! θ' = θ + u · Δt
//! ```
//!
//! The arena has no walls: a car that drives out of it simply leaves the
//! domain D (the set labels say so).

use crate::error::{Result, SimError};
use serde::{de::Error as _, Deserialize, Deserializer, Serialize};

/// Parameters of the car and of its scene.
///
/// Serde form: a map keyed by the field names (`goal` a pair `[x, y]`).
/// Reading one is strict: unknown keys are refused, missing keys take the
/// defaults, and the result must pass [`DubinsParams::validate`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DubinsParams {
    /// Forward speed `v`, m/s.
    pub speed: f64,
    /// Time step `Δt`, s.
    pub dt: f64,
    /// Turn-rate limit, rad/s: actions are clipped to `[-max_turn_rate, max_turn_rate]`.
    pub max_turn_rate: f64,
    /// Half the side of the square arena, m (the arena is `[-a, a]²`).
    pub arena_half: f64,
    /// Radius of the obstacle disc centred at the origin, m.
    pub obstacle_radius: f64,
    /// Goal centre `(x, y)`, m.
    pub goal: [f64; 2],
    /// Goal radius, m: the goal is reached when the car's centre is within it.
    pub goal_radius: f64,
}

impl Default for DubinsParams {
    fn default() -> Self {
        DubinsParams {
            speed: 1.0,
            dt: 0.05,
            max_turn_rate: 2.0,
            arena_half: 1.5,
            obstacle_radius: 0.5,
            goal: [1.2, 1.2],
            goal_radius: 0.1,
        }
    }
}

/// The derived reading of [`DubinsParams`], before `validate`.
#[derive(Deserialize)]
#[serde(
    remote = "DubinsParams",
    deny_unknown_fields,
    default = "DubinsParams::default"
)]
pub(crate) struct Unchecked {
    speed: f64,
    dt: f64,
    max_turn_rate: f64,
    arena_half: f64,
    obstacle_radius: f64,
    goal: [f64; 2],
    goal_radius: f64,
}

impl<'de> Deserialize<'de> for DubinsParams {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let p = Unchecked::deserialize(d)?;
        p.validate().map_err(D::Error::custom)?;
        Ok(p)
    }
}

impl DubinsParams {
    /// Checks every parameter is finite and meaningful.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("speed", self.speed),
            ("dt", self.dt),
            ("max_turn_rate", self.max_turn_rate),
            ("arena_half", self.arena_half),
            ("obstacle_radius", self.obstacle_radius),
            ("goal_radius", self.goal_radius),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::InvalidParam {
                    name,
                    value,
                    reason: "must be finite and > 0",
                });
            }
        }
        for (name, value) in [("goal_x", self.goal[0]), ("goal_y", self.goal[1])] {
            if !value.is_finite() || value.abs() > self.arena_half {
                return Err(SimError::InvalidParam {
                    name,
                    value,
                    reason: "must lie inside the arena",
                });
            }
        }
        Ok(())
    }

    /// Whether the car's centre is within the goal disc.
    pub fn at_goal(&self, state: &[f64; 3]) -> bool {
        let dx = state[0] - self.goal[0];
        let dy = state[1] - self.goal[1];
        dx * dx + dy * dy <= self.goal_radius * self.goal_radius
    }

    /// Whether the car's centre is inside the obstacle disc.
    pub fn in_obstacle(&self, state: &[f64; 3]) -> bool {
        state[0] * state[0] + state[1] * state[1] <= self.obstacle_radius * self.obstacle_radius
    }
}

/// One explicit-Euler step; the turn rate is clipped first and θ' is wrapped
/// to `[-π, π)`.
pub fn step(p: &DubinsParams, state: &[f64; 3], turn_rate: f64) -> [f64; 3] {
    let [x, y, theta] = *state;
    let u = super::clip(turn_rate, p.max_turn_rate);
    [
        x + p.speed * libm::cos(theta) * p.dt,
        y + p.speed * libm::sin(theta) * p.dt,
        super::wrap_angle(theta + u * p.dt),
    ]
}

/// Proprioception `p = θ`.
pub fn proprio(state: &[f64; 3]) -> f64 {
    state[2]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn matches_hand_computed_table() {
        let p = DubinsParams::default();
        let r2 = std::f64::consts::FRAC_1_SQRT_2;
        // (x, y, θ, u) -> (x', y', θ')
        let table: &[([f64; 4], [f64; 3])] = &[
            ([0.0, 0.0, 0.0, 0.0], [0.05, 0.0, 0.0]),
            ([1.0, -1.0, PI / 2.0, 1.0], [1.0, -0.95, PI / 2.0 + 0.05]),
            (
                [0.0, 0.0, PI / 4.0, -1.0],
                [0.05 * r2, 0.05 * r2, PI / 4.0 - 0.05],
            ),
            ([0.2, 0.3, -PI / 2.0, 0.0], [0.2, 0.25, -PI / 2.0]),
            // clipping at ±2
            ([0.0, 0.0, 0.0, 10.0], [0.05, 0.0, 0.1]),
            ([0.0, 0.0, 0.0, -2.5], [0.05, 0.0, -0.1]),
            // wrapping across ±π
            (
                [0.0, 0.0, PI - 0.02, 2.0],
                [
                    0.05 * libm::cos(PI - 0.02),
                    0.05 * libm::sin(PI - 0.02),
                    -PI + 0.08,
                ],
            ),
            (
                [0.0, 0.0, -PI + 0.02, -2.0],
                [
                    0.05 * libm::cos(-PI + 0.02),
                    0.05 * libm::sin(-PI + 0.02),
                    PI - 0.08,
                ],
            ),
        ];
        for (input, expected) in table {
            let got = step(&p, &[input[0], input[1], input[2]], input[3]);
            for k in 0..3 {
                assert!(
                    (got[k] - expected[k]).abs() < 1e-12,
                    "input {input:?}: component {k} got {} expected {}",
                    got[k],
                    expected[k]
                );
            }
        }
    }

    #[test]
    fn goal_and_obstacle_predicates() {
        let p = DubinsParams::default();
        assert!(p.at_goal(&[1.2, 1.2, 0.0]));
        assert!(p.at_goal(&[1.25, 1.2, 0.0]));
        assert!(!p.at_goal(&[1.31, 1.2, 0.0]));
        assert!(p.in_obstacle(&[0.5, 0.0, 0.0]));
        assert!(!p.in_obstacle(&[0.5, 0.01, 0.0]));
    }

    #[test]
    fn validate_rejects_bad_params() {
        assert!(DubinsParams::default().validate().is_ok());
        let bad = DubinsParams {
            goal: [2.0, 0.0],
            ..Default::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(SimError::InvalidParam { name: "goal_x", .. })
        ));
    }
}
