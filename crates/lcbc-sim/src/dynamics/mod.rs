//! Transition functions of the two environments.
//!
//! Each is a pure function `step(&params, &state, action) -> state`, explicit
//! Euler exactly as the paper writes it, with the action clipped to the action
//! box and angles wrapped to `[-π, π)`. Units: radians, seconds, metres,
//! newton-metres.

pub mod dubins;
pub mod pendulum;

use std::f64::consts::PI;

/// Wraps an angle to `[-π, π)`.
///
/// Exact for inputs already in range (returned unchanged). Non-finite inputs
/// come back non-finite.
pub fn wrap_angle(angle: f64) -> f64 {
    if (-PI..PI).contains(&angle) {
        return angle;
    }
    let two_pi = 2.0 * PI;
    let mut r = angle - two_pi * ((angle + PI) / two_pi).floor();
    // Rounding can land exactly on the open end or a hair below -π.
    if r >= PI {
        r -= two_pi;
    }
    if r < -PI {
        r += two_pi;
    }
    r
}

/// Clamps `x` to `[-limit, limit]`; NaN stays NaN.
pub(crate) fn clip(x: f64, limit: f64) -> f64 {
    x.clamp(-limit, limit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_keeps_in_range_values() {
        for &a in &[-PI, -1.0, 0.0, 1.0, PI - 1e-12] {
            assert_eq!(wrap_angle(a), a);
        }
    }

    #[test]
    fn wrap_maps_pi_to_minus_pi() {
        assert_eq!(wrap_angle(PI), -PI);
        assert_eq!(wrap_angle(-PI), -PI);
    }

    #[test]
    fn wrap_across_boundaries() {
        assert!((wrap_angle(PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
        assert!((wrap_angle(7.0) - (7.0 - 2.0 * PI)).abs() < 1e-12);
        assert!((wrap_angle(-20.0) - (-20.0 + 6.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn wrap_nan_stays_nan() {
        assert!(wrap_angle(f64::NAN).is_nan());
    }

    proptest::proptest! {
        #[test]
        fn wrap_always_in_range(a in -1e6f64..1e6) {
            let w = wrap_angle(a);
            proptest::prop_assert!((-PI..PI).contains(&w));
            let k = ((a - w) / (2.0 * PI)).round();
            proptest::prop_assert!((a - w - k * 2.0 * PI).abs() < 1e-6);
        }
    }
}
