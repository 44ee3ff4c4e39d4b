//! PD controller for the pendulum: `u = clip(-kp·θ - kd·θ̇, ±max_torque)`.
//!
//! With the default gains the linearised closed loop of eq. 14 is stable
//! (discrete eigenvalues of modulus ≈ 0.88 per step); the torque limit
//! (6 N·m < m g l = 9.81 N·m) means it cannot recover from large angles,
//! which is exactly what makes U unsafe.

use crate::dynamics::{pendulum::PendulumParams, wrap_angle};

/// PD gains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PdGains {
    /// Proportional gain, N·m/rad.
    pub kp: f64,
    /// Derivative gain, N·m·s/rad.
    pub kd: f64,
}

impl Default for PdGains {
    fn default() -> Self {
        PdGains { kp: 20.0, kd: 5.0 }
    }
}

/// The reference torque at `state`, clipped to the torque limit.
pub fn reference(p: &PendulumParams, gains: &PdGains, state: &[f64; 2]) -> f64 {
    let theta = wrap_angle(state[0]);
    (-gains.kp * theta - gains.kd * state[1]).clamp(-p.max_torque, p.max_torque)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::pendulum::step;

    #[test]
    fn clipped_and_signed() {
        let p = PendulumParams::default();
        let g = PdGains::default();
        assert_eq!(reference(&p, &g, &[0.0, 0.0]), 0.0);
        assert_eq!(reference(&p, &g, &[0.1, 0.0]), -2.0);
        assert_eq!(reference(&p, &g, &[1.0, 0.0]), -6.0);
        assert_eq!(reference(&p, &g, &[-1.0, -1.0]), 6.0);
    }

    #[test]
    fn stabilises_from_c() {
        let p = PendulumParams::default();
        let g = PdGains::default();
        let mut s = [0.25, 0.25];
        for _ in 0..200 {
            s = step(&p, &s, reference(&p, &g, &s));
        }
        assert!(s[0].abs() < 1e-3 && s[1].abs() < 1e-3, "{s:?}");
    }
}
