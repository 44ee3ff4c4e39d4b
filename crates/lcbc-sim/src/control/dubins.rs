//! P controller on heading for the Dubins car: turn towards the goal,
//! `u = clip(k · wrap(atan2(g_y - y, g_x - x) - θ), ±max_turn_rate)`.
//! It ignores the obstacle, so from starts whose straight line to the goal
//! crosses the obstacle it drives into U.

use crate::dynamics::{dubins::DubinsParams, wrap_angle};

/// Heading gain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadingGain {
    /// Proportional gain on the heading error, 1/s.
    pub k: f64,
}

impl Default for HeadingGain {
    fn default() -> Self {
        HeadingGain { k: 4.0 }
    }
}

/// The reference turn rate at `state`, clipped to the turn-rate limit.
pub fn reference(p: &DubinsParams, gain: &HeadingGain, state: &[f64; 3]) -> f64 {
    let desired = libm::atan2(p.goal[1] - state[1], p.goal[0] - state[0]);
    let error = wrap_angle(desired - state[2]);
    (gain.k * error).clamp(-p.max_turn_rate, p.max_turn_rate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::dubins::step;

    #[test]
    fn turns_towards_goal() {
        let p = DubinsParams::default();
        let g = HeadingGain::default();
        // goal straight ahead: no turn
        let ahead = libm::atan2(1.2, 1.2);
        assert!(reference(&p, &g, &[0.0, 0.0, ahead]).abs() < 1e-12);
        // goal to the left: turn left (positive), saturated
        assert_eq!(reference(&p, &g, &[0.0, 0.0, -PI_2]), 2.0);
        assert_eq!(reference(&p, &g, &[0.0, 0.0, PI_2 + 1.0]), -2.0);
    }
    const PI_2: f64 = std::f64::consts::FRAC_PI_2;

    #[test]
    fn reaches_goal_from_a_clear_start() {
        let p = DubinsParams::default();
        let g = HeadingGain::default();
        let mut s = [1.2, -1.2, 0.0];
        let mut reached = false;
        for _ in 0..200 {
            s = step(&p, &s, reference(&p, &g, &s));
            if p.at_goal(&s) {
                reached = true;
                break;
            }
        }
        assert!(reached, "{s:?}");
    }
}
