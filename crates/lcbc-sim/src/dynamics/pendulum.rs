//! Inverted pendulum (paper eq. 14).
//!
//! State `[θ, θ̇]`: θ in radians, 0 = upright, positive θ tips the rod to the
//! right of the pivot (the renderer draws the tip at `(l·sin θ, l·cos θ)`),
//! wrapped to `[-π, π)`; θ̇ in rad/s. Action: torque in N·m, clipped to
//! `[-max_torque, max_torque]`. One step of explicit Euler:
//!
//! ```text
//! θ'  = θ  + θ̇ · Δt
//! θ̇' = θ̇ + (g/l · sin θ + u / (m l²)) · Δt
//! ```

use crate::error::{Result, SimError};
use serde::{de::Error as _, Deserialize, Deserializer, Serialize};

/// Physical and numerical parameters of the pendulum.
///
/// Serde form: a map keyed by the field names. Reading one is strict:
/// unknown keys are refused, missing keys take the defaults, and the result
/// must pass [`PendulumParams::validate`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PendulumParams {
    /// Bob mass `m`, kg.
    pub mass: f64,
    /// Rod length `l`, m.
    pub length: f64,
    /// Gravitational acceleration `g`, m/s².
    pub gravity: f64,
    /// Time step `Δt`, s.
    pub dt: f64,
    /// Torque limit, N·m: actions are clipped to `[-max_torque, max_torque]`.
    pub max_torque: f64,
}

impl Default for PendulumParams {
    fn default() -> Self {
        PendulumParams {
            mass: 1.0,
            length: 1.0,
            gravity: 9.81,
            dt: 0.05,
            max_torque: 6.0,
        }
    }
}

/// The derived reading of [`PendulumParams`], before `validate`.
#[derive(Deserialize)]
#[serde(
    remote = "PendulumParams",
    deny_unknown_fields,
    default = "PendulumParams::default"
)]
pub(crate) struct Unchecked {
    mass: f64,
    length: f64,
    gravity: f64,
    dt: f64,
    max_torque: f64,
}

impl<'de> Deserialize<'de> for PendulumParams {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let p = Unchecked::deserialize(d)?;
        p.validate().map_err(D::Error::custom)?;
        Ok(p)
    }
}

impl PendulumParams {
    /// Checks every parameter is finite and physically meaningful.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("mass", self.mass),
            ("length", self.length),
            ("dt", self.dt),
            ("max_torque", self.max_torque),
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
        if !self.gravity.is_finite() || self.gravity < 0.0 {
            return Err(SimError::InvalidParam {
                name: "gravity",
                value: self.gravity,
                reason: "must be finite and >= 0",
            });
        }
        Ok(())
    }
}

/// One explicit-Euler step of eq. 14; the torque is clipped first and θ' is
/// wrapped to `[-π, π)`.
pub fn step(p: &PendulumParams, state: &[f64; 2], torque: f64) -> [f64; 2] {
    let [theta, theta_dot] = *state;
    let u = super::clip(torque, p.max_torque);
    let accel = p.gravity / p.length * libm::sin(theta) + u / (p.mass * p.length * p.length);
    [
        super::wrap_angle(theta + theta_dot * p.dt),
        theta_dot + accel * p.dt,
    ]
}

/// Proprioception `p = θ̇`.
pub fn proprio(state: &[f64; 2]) -> f64 {
    state[1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Hand-computed values of eq. 14 with the defaults (g/l = 9.81,
    /// 1/(m l²) = 1, Δt = 0.05).
    #[test]
    fn matches_hand_computed_table() {
        let p = PendulumParams::default();
        // (θ, θ̇, u) -> (θ', θ̇')
        let s30 = 0.5; // sin(π/6)
        let table: &[([f64; 3], [f64; 2])] = &[
            ([0.0, 0.0, 0.0], [0.0, 0.0]),
            ([0.0, 1.0, 2.0], [0.05, 1.1]),
            ([PI / 6.0, 0.0, 0.0], [PI / 6.0, 9.81 * s30 * 0.05]),
            (
                [PI / 2.0, -1.0, -3.0],
                [PI / 2.0 - 0.05, -1.0 + (9.81 - 3.0) * 0.05],
            ),
            // clipping at ±6
            ([0.0, 0.0, 100.0], [0.0, 6.0 * 0.05]),
            ([0.0, 0.0, -6.5], [0.0, -6.0 * 0.05]),
            ([0.0, 2.0, 6.0], [0.1, 2.0 + 0.3]),
            // wrapping across +π and -π
            (
                [PI - 0.01, 1.0, 0.0],
                [-PI + 0.04, 1.0 + 9.81 * libm::sin(PI - 0.01) * 0.05],
            ),
            (
                [-PI + 0.01, -1.0, 0.0],
                [PI - 0.04, -1.0 + 9.81 * libm::sin(-PI + 0.01) * 0.05],
            ),
        ];
        for (input, expected) in table {
            let got = step(&p, &[input[0], input[1]], input[2]);
            for k in 0..2 {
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
    fn params_enter_the_update() {
        let p = PendulumParams {
            mass: 2.0,
            length: 0.5,
            gravity: 10.0,
            dt: 0.1,
            max_torque: 1.0,
        };
        // g/l = 20, 1/(m l^2) = 2, torque clipped to 1
        let got = step(&p, &[PI / 2.0, 0.0], 5.0);
        assert!((got[0] - PI / 2.0).abs() < 1e-12);
        assert!((got[1] - (20.0 + 2.0) * 0.1).abs() < 1e-12);
    }

    #[test]
    fn nan_action_propagates() {
        let got = step(&PendulumParams::default(), &[0.1, 0.0], f64::NAN);
        assert!(got[1].is_nan());
    }

    #[test]
    fn validate_rejects_bad_params() {
        assert!(PendulumParams::default().validate().is_ok());
        let bad = PendulumParams {
            length: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(SimError::InvalidParam { name: "length", .. })
        ));
        let bad = PendulumParams {
            dt: f64::NAN,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
