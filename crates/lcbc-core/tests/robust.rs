//! The robust check, the choice order nominal → nearest passing candidate →
//! π, and the residual with its alarm, on the analytic bundle, where every
//! answer is known in closed form:
//!
//! p' = p + 0.1 a, B = p² − 1, α = 0.5, box [-6, 6], 21-point grid (step 0.6),
//! π(p) = 12 σ(−p) − 6. A check passes iff (p + 0.1 a)² − 1 + ε <= 0.5 (p² − 1).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::PathBuf;

use lcbc_core::{Backup, Bundle, DecisionKind, Error, Monitor, MonitorConfig, Reason};
use serde_json::json;

/// A scratch copy of the analytic bundle whose manifest carries `robust.epsilon = eps`
/// (the manifest is not among the hashed files; nothing to rehash).
fn robust_bundle(eps: f64) -> PathBuf {
    let dir = common::scratch("analytic");
    common::edit_manifest(&dir, |v| {
        v["robust"] =
            json!({"epsilon": eps, "delta": 0.05, "n": 400, "calibration": {"how": "test"}});
    });
    dir
}

fn pi(p: f32) -> f32 {
    12.0 / (1.0 + p.exp()) - 6.0
}

// At p = 0.5: B(now) = -0.75, α·B(now) = -0.375; the nominal 1.0 gives
// B(next) = 0.6² - 1 = -0.64, a plain pass with a slack of 0.265.

#[test]
fn manifest_epsilon_small_keeps_the_nominal() {
    let dir = robust_bundle(0.2);
    let mut m = common::monitor_at(&dir, MonitorConfig::default());
    assert_eq!(m.epsilon(), 0.2);
    assert_eq!(m.manifest().epsilon(), 0.2);
    common::at(&mut m, 0.5);
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::NominalOk);
    assert_eq!(d.kind, DecisionKind::Kept);
    assert_eq!(d.action, vec![1.0]);
    let v = d.verdict.unwrap();
    assert!(v.ok);
    assert_eq!(v.epsilon, 0.2);
    assert!((v.b_next + 0.64).abs() < 1e-6);
}

#[test]
fn manifest_epsilon_overrides_with_the_nearest_robust_candidate() {
    // ε = 0.3: the nominal fails (−0.34 > −0.375); a passes iff
    // (0.5 + 0.1a)² <= 0.325, i.e. a <= 0.7009: grid 0.6 passes, 1.2 does not
    let dir = robust_bundle(0.3);
    let mut m = common::monitor_at(&dir, MonitorConfig::default());
    common::at(&mut m, 0.5);
    assert!(!m.check(&[1.0]).unwrap().ok, "check uses ε");
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::NominalUnsafe);
    assert_eq!(d.kind, DecisionKind::Overridden);
    assert!(d.overridden);
    assert!((d.action[0] - 0.6).abs() < 1e-5, "{:?}", d.action);
    let v = d.verdict.unwrap();
    assert!(v.ok && v.epsilon == 0.3);
    // without ε the same nominal is kept
    let mut plain = common::monitor_at(&common::fixture("analytic"), MonitorConfig::default());
    common::at(&mut plain, 0.5);
    assert_eq!(plain.epsilon(), 0.0);
    assert_eq!(plain.filter(&[1.0]).reason, Reason::NominalOk);
}

#[test]
fn manifest_epsilon_large_falls_back_to_the_policy() {
    // ε = 0.7: the lowest B(next) on the grid is −0.9996 (a = −4.8, p' = 0.02),
    // which needs ε <= 0.6246: no candidate passes, π(0.5) = −1.4695 is applied
    let dir = robust_bundle(0.7);
    let policy = || MonitorConfig {
        backup: Backup::Policy,
        ..MonitorConfig::default()
    };
    let mut m = common::monitor_at(&dir, policy());
    common::at(&mut m, 0.5);
    let cands = m.candidates().to_vec();
    let vs = m.check_many(&cands, cands.len()).unwrap();
    // the manifest's 0.7 read into f32 rounded up (never below the calibrated margin)
    assert!(f64::from(m.epsilon()) >= 0.7 && m.epsilon() - 0.7 < 1e-6);
    assert!(vs.iter().all(|v| !v.ok && v.epsilon == m.epsilon()));
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::BackupPolicy);
    assert_eq!(d.kind, DecisionKind::Backup);
    assert!((d.action[0] - pi(0.5)).abs() < 1e-5, "{:?}", d.action);
    assert!(d.overridden);
    let v = d.verdict.unwrap();
    let pn = 0.5 + 0.1 * pi(0.5);
    assert!((v.b_next - (pn * pn - 1.0)).abs() < 1e-5, "{v:?}");
    assert!(!v.ok, "applied although its robust check fails");
    assert_eq!(v.epsilon, m.epsilon());
    // π as the nominal: the backup is the nominal itself, not an override
    let mut m = common::monitor_at(&dir, policy());
    common::at(&mut m, 0.5);
    let a = m.policy_action().unwrap();
    let d = m.filter(&a);
    assert_eq!(d.reason, Reason::BackupPolicy);
    assert!(!d.overridden);
    // the least-violating backup: the candidate a = −4.8 (B(next) −0.9996) is below
    // π's (p' = 0.353, B(next) −0.875) and is applied, its failing verdict recorded
    let mut m = common::monitor_at(
        &dir,
        MonitorConfig {
            backup: Backup::LeastViolating,
            ..MonitorConfig::default()
        },
    );
    common::at(&mut m, 0.5);
    let d = m.filter(&a);
    assert_eq!(
        (d.reason, d.kind),
        (Reason::BackupCandidate, DecisionKind::Backup)
    );
    assert!(
        (d.action[0] + 4.8).abs() < 1e-5 && d.overridden,
        "{:?}",
        d.action
    );
    let v = d.verdict.unwrap();
    assert!(!v.ok && (v.b_next + 0.9996).abs() < 1e-4, "{v:?}");
}

#[test]
fn configured_epsilon_overrides_the_manifest() {
    let dir = robust_bundle(0.7);
    let cfg = MonitorConfig {
        epsilon: Some(0.0),
        ..Default::default()
    };
    let mut m = common::monitor_at(&dir, cfg);
    assert_eq!(m.epsilon(), 0.0);
    common::at(&mut m, 0.5);
    assert_eq!(m.filter(&[1.0]).reason, Reason::NominalOk);
    let cfg = MonitorConfig {
        epsilon: Some(0.3),
        ..Default::default()
    };
    let mut m = common::monitor_at(&common::fixture("analytic"), cfg);
    common::at(&mut m, 0.5);
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::NominalUnsafe);
    assert!((d.action[0] - 0.6).abs() < 1e-5);
}

#[test]
fn invalid_config_is_refused() {
    let b = Bundle::open(common::fixture("analytic")).unwrap();
    for eps in [-0.1, f32::NAN, f32::INFINITY, -f32::INFINITY] {
        let cfg = MonitorConfig {
            epsilon: Some(eps),
            ..Default::default()
        };
        let r = Monitor::from_bundle(&common::runtime(), &b, cfg.clone());
        assert!(
            matches!(
                r,
                Err(Error::Config {
                    field: "epsilon",
                    ..
                })
            ),
            "{eps}: {r:?}"
        );
        // load_with checks the config before it needs ONNX Runtime
        let r = Monitor::load_with(common::fixture("analytic"), cfg);
        assert!(matches!(
            r,
            Err(Error::Config {
                field: "epsilon",
                ..
            })
        ));
    }
    let cfg = MonitorConfig {
        residual_alarm_steps: 0,
        ..Default::default()
    };
    let r = Monitor::from_bundle(&common::runtime(), &b, cfg);
    assert!(matches!(
        r,
        Err(Error::Config {
            field: "residual_alarm_steps",
            ..
        })
    ));
}

#[test]
fn epsilon_zero_is_the_plain_condition() {
    let zero = MonitorConfig {
        epsilon: Some(0.0),
        ..Default::default()
    };
    let mut a = common::monitor_at(&common::fixture("analytic"), MonitorConfig::default());
    let mut b = common::monitor_at(&robust_bundle(0.0), MonitorConfig::default());
    let mut c = common::monitor_at(&robust_bundle(0.5), zero);
    let alpha = a.manifest().alpha;
    for (i, p) in [-2.0f32, -0.9, -0.3, 0.0, 0.5, 0.95, 1.5]
        .into_iter()
        .enumerate()
    {
        for m in [&mut a, &mut b, &mut c] {
            common::at(m, p);
        }
        let cands = a.candidates().to_vec();
        let va = a.check_many(&cands, cands.len()).unwrap();
        for v in &va {
            assert_eq!(v.ok, lcbc_core::filter::condition(v.b_now, v.b_next, alpha));
        }
        assert_eq!(va, b.check_many(&cands, cands.len()).unwrap());
        assert_eq!(va, c.check_many(&cands, cands.len()).unwrap());
        let n = [(i as f32) * 1.7 - 6.0];
        let (da, db, dc) = (a.filter(&n), b.filter(&n), c.filter(&n));
        assert_eq!(format!("{da:?}"), format!("{db:?}"), "p = {p}");
        assert_eq!(format!("{da:?}"), format!("{dc:?}"), "p = {p}");
    }
}

#[test]
fn policy_that_returns_nan_gives_the_fallback() {
    // the analytic policy is 12 σ(−p) − 6: its one 12.0 initializer made NaN
    let dir = robust_bundle(0.7);
    let path = dir.join("policy.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    let twelve = 12.0f32.to_le_bytes();
    let at_ = bytes.windows(4).position(|w| w == twelve).unwrap();
    bytes[at_..at_ + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    common::rehash(&dir);
    // (the backups that apply pi; the lookahead reaches pi only without a finite rollout)
    let cfg = MonitorConfig {
        fallback_action: Some(vec![0.25]),
        backup: Backup::LeastViolating,
        ..Default::default()
    };
    let mut m = common::monitor_at(&dir, cfg);
    common::at(&mut m, 0.5);
    assert!(m.policy_action().unwrap()[0].is_nan());
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::NonFiniteOutput, "{}", d.detail);
    assert_eq!(d.kind, DecisionKind::Fallback);
    assert_eq!(d.action, vec![0.25]);
    assert!(d.verdict.is_none() && d.detail.contains("policy"));
    // the step without a nominal (pi's own action) says the same, not non_finite_input
    let d = m.step(&common::frame(16, 1), &[0.5], None);
    assert_eq!(d.reason, Reason::NonFiniteOutput, "{}", d.detail);
    assert_eq!(d.action, vec![0.25]);
}

#[test]
fn residual_and_alarm_on_a_hand_built_sequence() {
    let cfg = MonitorConfig {
        epsilon: Some(0.05),
        residual_alarm_steps: 2,
        ..Default::default()
    };
    let mut m = common::monitor_at(&common::fixture("analytic"), cfg);
    let f = common::frame(16, 3);
    let obs = |m: &mut Monitor, p: f32| m.observe(&f, &[p]).unwrap();
    let close = |a: f32, b: f32| (a - b).abs() < 1e-5;

    common::at(&mut m, 0.5); // a full history (the filter applies pi while it is padded)
    let d = m.filter(&[1.0]); // kept; predicts p' = 0.6, B = -0.64
    assert_eq!(d.reason, Reason::NominalOk);
    assert!(
        d.residual.is_nan() && !d.residual_alarm,
        "first observation: none"
    );
    obs(&mut m, 0.6); // as predicted
    assert!(close(m.residual(), 0.0), "{}", m.residual());
    let d = m.filter(&[1.0]); // predicts p' = 0.7, B = -0.51
    assert!(close(d.residual, 0.0) && !d.residual_alarm);
    obs(&mut m, 0.8); // B = -0.36: the model was optimistic by 0.15 > ε
    let d = m.filter(&[0.0]); // predicts B = -0.36
    assert_eq!(d.reason, Reason::NominalOk);
    assert!(close(d.residual, 0.15) && !d.residual_alarm, "{d:?}");
    obs(&mut m, 0.9); // B = -0.19: 0.17 > ε again: two in a row
    let d = m.filter(&[0.0]); // predicts B = -0.19
    assert!(close(d.residual, 0.17) && d.residual_alarm, "{d:?}");
    let r = d.record();
    assert!(close(r.residual, 0.17) && r.residual_alarm);
    assert!(m.residual_alarm());
    // the prediction is not corrected: the verdict is the plain model's
    let v = d.verdict.unwrap();
    assert!(close(v.b_next, 0.81 - 1.0));
    obs(&mut m, 0.9); // as predicted: the run ends
    let d = m.filter(&[0.0]);
    assert!(close(d.residual, 0.0) && !d.residual_alarm);

    // a negative residual (the model was pessimistic) never counts
    obs(&mut m, 0.5);
    let d = m.filter(&[0.0]);
    assert!(close(d.residual, 0.25 - 0.81) && !d.residual_alarm);

    // a fallback has no verdict: no residual at the next observation
    let d = m.filter(&[]);
    assert_eq!(d.reason, Reason::InvalidInput);
    obs(&mut m, 0.9);
    assert!(m.residual().is_nan());
    // nor has an action the caller commits over the filter's
    m.filter(&[0.0]);
    m.commit(&[0.0]).unwrap();
    obs(&mut m, 0.9);
    assert!(m.residual().is_nan());
    // a failed observation has none either, and breaks the run
    m.filter(&[0.0]);
    obs(&mut m, 1.0); // 0 - (-0.19) = 0.19 > ε: run 1
    assert!(close(m.residual(), 0.19));
    m.filter(&[-1.0]); // predicts p' = 0.9, B = -0.19
    assert!(m.observe(&[0u8; 3], &[0.9]).is_err());
    assert!(m.residual().is_nan() && !m.residual_alarm());
    let d = m.filter(&[0.0]);
    assert!(d.reason.is_fallback() && d.residual.is_nan() && !d.residual_alarm);
    // reset clears the prediction and the run
    obs(&mut m, 0.5);
    m.filter(&[0.0]); // predicts B = -0.75
    obs(&mut m, 0.7); // 0.24 > ε: run 1
    m.filter(&[0.0]); // predicts B = -0.51
    m.reset();
    assert!(m.residual().is_nan() && !m.residual_alarm());
    obs(&mut m, 0.8);
    assert!(m.residual().is_nan(), "reset forgets the prediction");
    for _ in 0..2 {
        // a full history again (the filter applies pi while it is padded)
        m.commit(&[0.0]).unwrap();
        obs(&mut m, 0.8);
    }
    let d = m.filter(&[0.0]);
    obs(&mut m, 0.9); // 0.17 > ε: run 1 only (the reset broke the run)
    assert!(close(m.residual(), 0.17) && !m.residual_alarm(), "{d:?}");
    // the step counter keeps running across reset
    let d = m.filter(&[0.0]);
    assert!(d.step > 10, "{}", d.step);
}

#[test]
fn an_alarm_after_one_step_with_residual_alarm_steps_1() {
    let cfg = MonitorConfig {
        residual_alarm_steps: 1,
        ..Default::default()
    };
    let mut m = common::monitor_at(&robust_bundle(0.1), cfg);
    let f = common::frame(16, 3);
    common::at(&mut m, 0.5);
    m.filter(&[0.0]); // predicts B = -0.75
    m.observe(&f, &[0.6]).unwrap(); // 0.11 > 0.1
    let d = m.filter(&[0.0]);
    assert!(d.residual > 0.1 && d.residual_alarm, "{d:?}");
    m.observe(&f, &[0.62]).unwrap(); // -0.6156 + 0.64 = 0.0244 <= 0.1
    assert!(!m.residual_alarm());
}
