//! Property tests of the simulation layer's invariants.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lcbc_sim::dynamics::{dubins, pendulum};
use lcbc_sim::rng::Rng;
use lcbc_sim::{Env, EnvId, SetKind};
use proptest::prelude::*;
use std::f64::consts::PI;

proptest! {
    #[test]
    fn pendulum_step_wraps_and_clips(th in -10.0f64..10.0, thd in -10.0f64..10.0, u in -100.0f64..100.0) {
        let p = pendulum::PendulumParams::default();
        let s = pendulum::step(&p, &[th, thd], u);
        prop_assert!((-PI..PI).contains(&s[0]));
        prop_assert_eq!(s, pendulum::step(&p, &[th, thd], u.clamp(-6.0, 6.0)));
    }

    #[test]
    fn dubins_step_moves_at_constant_speed(x in -2.0f64..2.0, y in -2.0f64..2.0, th in -4.0f64..4.0, u in -50.0f64..50.0) {
        let p = dubins::DubinsParams::default();
        let s = dubins::step(&p, &[x, y, th], u);
        let dist = ((s[0] - x).powi(2) + (s[1] - y).powi(2)).sqrt();
        prop_assert!((dist - p.speed * p.dt).abs() < 1e-12);
        prop_assert!((-PI..PI).contains(&s[2]));
        prop_assert_eq!(s, dubins::step(&p, &[x, y, th], u.clamp(-2.0, 2.0)));
    }

    #[test]
    fn samples_are_members(seed in any::<u64>(), env in 0usize..2, kind in 0usize..3) {
        let env = Env::new(EnvId::ALL[env]);
        let kind = SetKind::ALL[kind];
        let mut rng = Rng::new(seed);
        let mut s = Vec::new();
        for _ in 0..20 {
            s.clear();
            env.sample_one(kind, &mut rng, &mut s).unwrap();
            prop_assert!(env.contains(kind, &s));
            prop_assert!(env.contains(SetKind::D, &s));
        }
    }

    #[test]
    fn c_and_u_are_disjoint(env in 0usize..2, a in -4.0f64..4.0, b in -4.0f64..4.0, c in -4.0f64..4.0) {
        let env = Env::new(EnvId::ALL[env]);
        let s = [a, b, c];
        let s = &s[..env.state_dim()];
        prop_assert!(!(env.contains(SetKind::C, s) && env.contains(SetKind::U, s)));
    }

    #[test]
    fn any_finite_state_renders_deterministically(env in 0usize..2, a in -1e3f64..1e3, b in -1e3f64..1e3, c in -1e3f64..1e3, size in 16usize..80) {
        let env = Env::new(EnvId::ALL[env]);
        let s = [a, b, c];
        let s = &s[..env.state_dim()];
        let f1 = env.render_frames(s, size).unwrap();
        let mut f2 = vec![0u8; f1.len()];
        env.render_batch(s, size, &mut f2).unwrap();
        prop_assert_eq!(f1, f2);
    }
}
