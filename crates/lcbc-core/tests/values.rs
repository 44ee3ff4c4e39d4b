//! Maneuver values on the `values` fixture, where every answer is known in
//! closed form: the analytic bundle (p' = p + 0.1 a, B = p² − 1, α = 0.5, box
//! [-6, 6], 21-point grid of step 0.6) with the maneuvers −6 and +6 valued
//! V = [1 − (p − 0.3)², 1 − (p + 0.3)²] and κ = 0.9, so the recovery at a
//! prediction p' is 1 − (|p'| − 0.3)² and passes iff |p'| ≤ 0.616.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Bundle, BundleError, MonitorConfig, Reason, Role};
use serde_json::json;

fn recovery(p_next: f32) -> f32 {
    1.0 - (p_next.abs() - 0.3).powi(2)
}

fn off() -> MonitorConfig {
    MonitorConfig {
        maneuver_values: false,
        ..MonitorConfig::default()
    }
}

#[test]
fn the_manifest_carries_the_maneuvers_and_the_margin() {
    let b = Bundle::open(common::fixture("values")).unwrap();
    let mv = b.manifest.maneuver_values.as_ref().unwrap();
    assert_eq!((mv.count, mv.hold_steps), (2, 10));
    assert_eq!(mv.actions, vec![-6.0, 6.0]);
    assert!((mv.margin - 0.9).abs() < 1e-6 && f64::from(mv.margin) >= 0.9);
    assert_eq!(b.manifest.format_version, 3);
    assert!(b.manifest.model(Role::ManeuverValue).is_some());
    assert!(b.parity().unwrap().case(Role::ManeuverValue).is_some());
    let m = common::monitor_at(&common::fixture("values"), MonitorConfig::default());
    assert_eq!(m.maneuver_values().map(|v| v.count), Some(2));
    assert!(common::monitor_at(&common::fixture("values"), off())
        .maneuver_values()
        .is_none());
}

#[test]
fn the_values_model_matches_its_parity_case() {
    let b = Bundle::open(common::fixture("values")).unwrap();
    let ps = b.parity().unwrap();
    let c = ps.case(Role::ManeuverValue).unwrap();
    let mut models = lcbc_core::Models::load(&common::runtime(), &b, &Default::default()).unwrap();
    let (tok, pro) = (&c.inputs["tokens"], &c.inputs["proprio"]);
    let n = tok.shape[0];
    let mut out = Vec::new();
    models
        .maneuver_values_into(&tok.f32(), &pro.f32(), n, &mut out)
        .unwrap();
    let want = &c.outputs["value"].data;
    assert_eq!(out.len(), want.len());
    for (g, w) in out.iter().zip(want) {
        assert!((f64::from(*g) - w).abs() <= ps.atol + ps.rtol * w.abs());
    }
    // and the closed form
    for (i, p) in pro.f32().iter().enumerate() {
        let v = [1.0 - (p - 0.3).powi(2), 1.0 - (p + 0.3).powi(2)];
        assert!((out[2 * i] - v[0]).abs() < 1e-5 && (out[2 * i + 1] - v[1]).abs() < 1e-5);
    }
}

// At p = 0.2: B(now) = -0.96, α·B(now) = -0.48. The nominal 5 gives p' = 0.7:
// B(next) = -0.51 passes the robust check, but its recovery 0.84 < κ = 0.9.

#[test]
fn an_action_whose_prediction_leaves_no_saving_maneuver_is_refused() {
    let dir = common::fixture("values");
    let mut m = common::monitor_at(&dir, MonitorConfig::default());
    common::at(&mut m, 0.2);
    let v = m.check(&[5.0]).unwrap();
    assert!((v.b_next + 0.51).abs() < 1e-5, "{v:?}");
    assert!((v.recovery.unwrap() - recovery(0.7)).abs() < 1e-5, "{v:?}");
    assert!(!v.ok, "the gate refuses it: {v:?}");
    // the nearest candidate passing both: 4.8, 4.2 fail the gate, 5.4 and 6 the
    // robust check; 3.6 (p' = 0.56) passes
    let d = m.filter(&[5.0]);
    assert_eq!(d.reason, Reason::NominalUnsafe);
    assert_eq!(d.action, vec![3.6]);
    let dv = d.verdict.unwrap();
    assert!(
        dv.ok && (dv.recovery.unwrap() - recovery(0.56)).abs() < 1e-5,
        "{dv:?}"
    );
    // the same verdict bits in a batch
    let many = m.check_many(&[5.0, 3.6], 2).unwrap();
    assert_eq!(many[0], v);
    assert_eq!(many[1], dv);

    // without the values: the robust check alone keeps the nominal
    let mut m = common::monitor_at(&dir, off());
    common::at(&mut m, 0.2);
    let d = m.filter(&[5.0]);
    assert_eq!((d.reason, d.action.clone()), (Reason::NominalOk, vec![5.0]));
    assert_eq!(d.verdict.unwrap().recovery, None);
}

#[test]
fn a_padded_history_is_gated_as_well() {
    let mut m = common::monitor_at(&common::fixture("values"), MonitorConfig::default());
    m.observe(&common::frame(16, 1), &[0.2]).unwrap();
    let v = m.check(&[5.0]).unwrap();
    assert!(
        !v.ok && (v.recovery.unwrap() - recovery(0.7)).abs() < 1e-5,
        "{v:?}"
    );
    assert!(m.check(&[3.6]).unwrap().ok);
}

#[test]
fn the_lookahead_ranks_the_maneuvers_by_value() {
    // ε = 10: no candidate passes, the lookahead decides inside the set
    let cfg = |values| MonitorConfig {
        epsilon: Some(10.0),
        maneuver_values: values,
        ..MonitorConfig::default()
    };
    for (p, want) in [(0.5f32, -6.0f32), (-0.5, 6.0)] {
        let mut m = common::monitor_at(&common::fixture("values"), cfg(true));
        common::at(&mut m, p);
        let d = m.filter(&[0.0]);
        assert_eq!(d.reason, Reason::BackupLookahead, "p = {p}");
        assert_eq!(d.action, vec![want], "p = {p}");
    }
    // the rollouts instead (5 maneuvers -6, -3, 0, 3, 6 held 6 steps): holding 0
    // keeps B at -0.75, every other rollout rises higher
    let mut m = common::monitor_at(&common::fixture("values"), cfg(false));
    common::at(&mut m, 0.5);
    let d = m.filter(&[0.0]);
    assert_eq!(
        (d.reason, d.action.clone()),
        (Reason::BackupLookahead, vec![0.0])
    );
}

#[test]
fn a_maneuver_ranked_by_value_runs_on_outside_the_set() {
    let f = common::frame(16, 1);
    let run = |values: bool| {
        let mut m = common::monitor_at(
            &common::fixture("values"),
            MonitorConfig {
                epsilon: Some(10.0),
                maneuver_values: values,
                ..MonitorConfig::default()
            },
        );
        common::at(&mut m, 0.5);
        let d = m.filter(&[0.0]);
        assert_eq!(d.reason, Reason::BackupLookahead);
        // B(1.5) = 1.25 > 0: outside the certified set, ten steps
        (0..10)
            .map(|_| {
                m.observe(&f, &[1.5]).unwrap();
                m.filter(&[0.0]).reason
            })
            .collect::<Vec<_>>()
    };
    assert!(run(true).iter().all(|&r| r == Reason::BackupLookahead));
    // the rollouts finish a maneuver outside for at most `horizon` (6) steps, then π
    let without = run(false);
    assert!(without[..6].iter().all(|&r| r == Reason::BackupLookahead));
    assert!(without[6..].iter().all(|&r| r == Reason::BackupPolicy));
}

fn refused(edit: impl FnOnce(&mut serde_json::Value)) -> BundleError {
    let dir = common::scratch("values");
    common::edit_manifest(&dir, edit);
    Bundle::open(&dir).unwrap_err()
}

fn field_of(e: &BundleError) -> String {
    match e {
        BundleError::InvalidField { field, .. } | BundleError::MissingField { field, .. } => {
            field.clone()
        }
        other => panic!("not a field error: {other}"),
    }
}

#[test]
fn a_bad_maneuver_values_entry_is_refused_by_field() {
    let e = refused(|v| v["format_version"] = json!(2));
    assert_eq!(field_of(&e), "models.maneuver_value", "{e}");
    let e = refused(|v| {
        v.as_object_mut().unwrap().remove("maneuver_values");
    });
    assert!(matches!(e, BundleError::MissingField { .. }), "{e}");
    assert_eq!(field_of(&e), "maneuver_values");
    let e = refused(|v| {
        v["models"]
            .as_object_mut()
            .unwrap()
            .remove("maneuver_value");
    });
    assert_eq!(field_of(&e), "models.maneuver_value", "{e}");
    let e = refused(|v| v["maneuver_values"]["actions"] = json!([[-6.0], [7.0]]));
    assert_eq!(field_of(&e), "maneuver_values.actions[1]", "{e}");
    let e = refused(|v| v["maneuver_values"]["actions"] = json!([[-6.0, 1.0], [6.0]]));
    assert_eq!(field_of(&e), "maneuver_values.actions[0]", "{e}");
    let e = refused(|v| v["maneuver_values"]["actions"] = json!([]));
    assert_eq!(field_of(&e), "maneuver_values.actions", "{e}");
    let e = refused(|v| v["maneuver_values"]["margin"] = json!(-0.1));
    assert_eq!(field_of(&e), "maneuver_values.margin", "{e}");
    let e = refused(|v| v["maneuver_values"]["hold_steps"] = json!(0));
    assert_eq!(field_of(&e), "maneuver_values.hold_steps", "{e}");
    // three maneuvers against a model with two outputs: the contract's shape
    let e = refused(|v| v["maneuver_values"]["actions"] = json!([[-6.0], [0.0], [6.0]]));
    assert_eq!(
        field_of(&e),
        "models.maneuver_value.outputs[0].shape",
        "{e}"
    );
}

#[test]
fn outside_the_set_pis_action_must_leave_a_saving_maneuver() {
    // p = 1.5: B = 1.25 > 0, no maneuver running. π(1.5) = -3.81 gives p' = 1.119,
    // recovery 1 - 0.819² = 0.33 < κ: the lookahead's best maneuver (-6) instead
    let pi = 12.0 / (1.0 + 1.5f32.exp()) - 6.0;
    // ε = 10: no candidate passes either way
    let cfg = |values| MonitorConfig {
        epsilon: Some(10.0),
        maneuver_values: values,
        ..MonitorConfig::default()
    };
    let mut m = common::monitor_at(&common::fixture("values"), cfg(true));
    common::at(&mut m, 1.5);
    let d = m.filter(&[6.0]);
    assert_eq!(
        (d.reason, d.action.clone()),
        (Reason::BackupLookahead, vec![-6.0])
    );
    let v = m.check(&[pi]).unwrap();
    assert!(
        (v.recovery.unwrap() - recovery(1.5 + 0.1 * pi)).abs() < 1e-4,
        "{v:?}"
    );
    // without the values, π
    let mut m = common::monitor_at(&common::fixture("values"), cfg(false));
    common::at(&mut m, 1.5);
    let d = m.filter(&[6.0]);
    assert_eq!(d.reason, Reason::BackupPolicy);
    assert!((d.action[0] - pi).abs() < 1e-5);
}
