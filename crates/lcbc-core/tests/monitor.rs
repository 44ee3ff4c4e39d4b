//! Monitor behaviour: the filter on a hand-checkable bundle, history and
//! warm-up semantics, deadlines, and determinism (runs, batch sizes, threads).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::Duration;

use lcbc_core::{
    Backup, Bundle, DecisionKind, Lookahead, Models, Monitor, MonitorConfig, Reason,
    SessionOptions, WarmUp,
};

fn analytic(cfg: MonitorConfig) -> Monitor {
    let b = Bundle::open(common::fixture("analytic")).unwrap();
    Monitor::from_bundle(&common::runtime(), &b, cfg).unwrap()
}

/// Observe the same frame `k` times at proprio `p` with action 0 (analytic: p stays put).
fn warm(m: &mut Monitor, p: f32, k: usize) {
    let f = common::frame(16, 1);
    for _ in 0..k {
        m.observe(&f, &[p]).unwrap();
        m.commit(&[0.0]).unwrap();
    }
}

// Analytic bundle: p' = p + 0.1 a, B = p^2 - 1, alpha = 0.5, box [-6, 6], 21-point grid.

#[test]
fn keeps_a_passing_nominal() {
    let mut m = analytic(MonitorConfig::default());
    warm(&mut m, 0.5, 3);
    let f = common::frame(16, 1);
    m.observe(&f, &[0.5]).unwrap();
    assert!((m.barrier().unwrap() + 0.75).abs() < 1e-6);
    let d = m.filter(&[1.0]);
    assert_eq!(d.kind, DecisionKind::Kept);
    assert_eq!(d.reason, Reason::NominalOk);
    assert_eq!(d.action, vec![1.0]);
    assert!(!d.overridden && !d.warming_up && !d.nominal_clipped);
    let v = d.verdict.unwrap();
    assert!((v.b_next - (0.6f32 * 0.6 - 1.0)).abs() < 1e-6);
    assert!(v.ok);
}

#[test]
fn overrides_with_nearest_certified_candidate() {
    let mut m = analytic(MonitorConfig::default());
    warm(&mut m, 0.5, 3);
    m.observe(&common::frame(16, 2), &[0.5]).unwrap();
    // pass iff (0.5 + 0.1a)^2 <= 0.625 iff a <= 2.906; grid step 0.6 -> 2.4
    let d = m.filter(&[6.0]);
    assert_eq!(d.kind, DecisionKind::Overridden);
    assert_eq!(d.reason, Reason::NominalUnsafe);
    assert!(d.overridden);
    assert!((d.action[0] - 2.4).abs() < 1e-5, "{:?}", d.action);
    assert!(d.verdict.unwrap().ok);
    // the override is committed as the applied action: next p prediction uses it
    let p = m.predict(&[0.0]).unwrap();
    assert!((p.proprio[0] - 0.5).abs() < 1e-6);
}

#[test]
fn out_of_box_nominal_is_clipped_and_flagged() {
    let mut m = analytic(MonitorConfig::default());
    warm(&mut m, 0.5, 3);
    m.observe(&common::frame(16, 2), &[-0.5]).unwrap();
    // p = -0.5: a = 100 clipped to 6 -> p' = 0.1, passes
    let d = m.filter(&[100.0]);
    assert!(d.nominal_clipped);
    assert_eq!(d.action, vec![6.0]);
    assert_eq!(d.reason, Reason::NominalOk);
    assert!(!d.overridden);
}

#[test]
fn no_passing_candidate_applies_the_least_violating_candidate() {
    // inside the certified set: p = 0.9, B = -0.19; with epsilon 0.9 no candidate passes
    // (pass iff p'^2 <= 1 - 0.095 - 0.9, and p' >= 0.3); pi's action (-2.53) gives
    // p' = 0.647, the candidate -6 gives p' = 0.3, the lowest B(next) of all: the
    // least-violating backup takes it
    let mut m = analytic(MonitorConfig {
        epsilon: Some(0.9),
        backup: Backup::LeastViolating,
        ..MonitorConfig::default()
    });
    warm(&mut m, 0.9, 3);
    let d = m.filter(&[3.0]);
    assert_eq!(d.reason, Reason::BackupCandidate);
    assert_eq!(d.reason.as_str(), "backup_candidate");
    assert_eq!(d.kind, DecisionKind::Backup);
    assert!(!d.reason.is_fallback() && d.overridden);
    assert_eq!(d.action, vec![-6.0]);
    let v = d.verdict.unwrap();
    assert!(!v.ok && v.b_now <= 0.0);
    assert!((v.b_next - (0.3f32 * 0.3 - 1.0)).abs() < 1e-4, "{v:?}");
    let pi = m.policy_action().unwrap();
    assert!(v.b_next < m.check(&pi).unwrap().b_next);
}

#[test]
fn outside_the_certified_set_the_least_violating_backup_is_pi() {
    let mut m = analytic(MonitorConfig {
        backup: Backup::LeastViolating,
        ..MonitorConfig::default()
    });
    warm(&mut m, 5.0, 3);
    // B = 24 > 0, no candidate passes; the candidate -6 (p' = 4.4) is predicted below
    // pi's action (-5.92, p' = 4.408), but outside {B <= 0} the backup is pi
    let d = m.filter(&[3.0]);
    assert_eq!(d.reason, Reason::BackupPolicy);
    let pi = 12.0 / (1.0 + 5.0f32.exp()) - 6.0;
    assert!((d.action[0] - pi).abs() < 1e-5, "{:?} vs {pi}", d.action);
    let v = d.verdict.unwrap();
    assert!(!v.ok && v.b_now > 0.0);
    assert!(m.check(&[-6.0]).unwrap().b_next < v.b_next);
}

#[test]
fn no_passing_candidate_applies_the_policy() {
    let mut m = analytic(MonitorConfig {
        backup: Backup::Policy,
        ..MonitorConfig::default()
    });
    warm(&mut m, 5.0, 3);
    // B = 24, pass iff B(next) <= 12: p' in [4.4, 5.6] gives B(next) >= 18.36, no candidate passes
    let d = m.filter(&[3.0]);
    assert_eq!(d.reason, Reason::BackupPolicy);
    assert_eq!(d.reason.as_str(), "backup_policy");
    assert_eq!(d.kind, DecisionKind::Backup);
    assert_eq!(d.kind.as_str(), "backup");
    assert!(!d.reason.is_fallback());
    let pi = 12.0 / (1.0 + 5.0f32.exp()) - 6.0;
    assert!((d.action[0] - pi).abs() < 1e-5, "{:?} vs {pi}", d.action);
    assert!(d.overridden);
    // applied although its own check fails; the verdict is recorded
    let v = d.verdict.unwrap();
    assert!(!v.ok);
    let p_next = 5.0 + 0.1 * pi;
    assert!((v.b_next - (p_next * p_next - 1.0)).abs() < 1e-4, "{v:?}");
    assert_eq!(d.record().reason, Reason::BackupPolicy);
    // π's action is the one committed
    let p = m.predict(&[0.0]).unwrap();
    assert!((p.proprio[0] - 5.0).abs() < 1e-6);
}

#[test]
fn predict_and_policy() {
    let mut m = analytic(MonitorConfig::default());
    warm(&mut m, 0.0, 1);
    m.observe(&common::frame(16, 3), &[0.25]).unwrap();
    let p = m.predict(&[2.0]).unwrap();
    assert!((p.proprio[0] - 0.45).abs() < 1e-6);
    assert_eq!(p.tokens.len(), 16 * 8);
    let a = m.policy_action().unwrap();
    let want = 12.0 / (1.0 + 0.25f32.exp()) - 6.0;
    assert!((a[0] - want).abs() < 1e-5, "{a:?} vs {want}");
}

#[test]
fn warm_up_pads_and_flags() {
    // while the history is padded the nominal's check waits for H observations and
    // the backup decides: the least-violating (and policy) backup applies pi (its
    // certificate reads only the latest observation), the lookahead its maneuver
    for backup in [Backup::LeastViolating, Backup::Lookahead] {
        let mut m = analytic(MonitorConfig {
            backup,
            ..MonitorConfig::default()
        });
        let f = common::frame(16, 1);
        for i in 0..4 {
            m.observe(&f, &[0.5]).unwrap();
            let d = m.filter(&[1.0]);
            assert_eq!(d.warming_up, i < 2, "step {i}");
            let want = match (i < 2, backup) {
                (false, _) => Reason::NominalOk,
                (true, Backup::Lookahead) => Reason::BackupLookahead,
                (true, _) => Reason::BackupPolicy,
            };
            assert_eq!(d.reason, want, "step {i}");
            if want == Reason::BackupPolicy {
                assert_eq!(d.action, m.policy_action().unwrap());
            }
            assert_eq!(d.step, i as u64);
        }
    }
}

#[test]
fn warm_up_fallback_mode() {
    let cfg = MonitorConfig {
        warm_up: WarmUp::Fallback,
        fallback_action: Some(vec![-1.0]),
        ..Default::default()
    };
    let mut m = analytic(cfg);
    let f = common::frame(16, 1);
    for i in 0..4 {
        m.observe(&f, &[0.5]).unwrap();
        let d = m.filter(&[1.0]);
        if i < 2 {
            assert_eq!(d.reason, Reason::WarmingUp);
            assert_eq!(d.kind, DecisionKind::Fallback);
            assert_eq!(d.action, vec![-1.0]);
        } else {
            assert_eq!(d.reason, Reason::NominalOk);
        }
    }
}

#[test]
fn missed_deadline_falls_back() {
    let cfg = MonitorConfig {
        deadline: Some(Duration::from_nanos(1)),
        ..Default::default()
    };
    let mut m = analytic(cfg);
    let d = m.step(&common::frame(16, 1), &[0.5], Some(&[1.0]));
    assert_eq!(d.reason, Reason::DeadlineMissed);
    assert_eq!(d.action, m.fallback_action().to_vec());
    // the fallback was not evaluated: no verdict, and the record does not borrow one
    assert!(d.verdict.is_none());
    let r = d.record();
    assert_eq!(r.reason.as_str(), "deadline_missed");
    assert!(r.b_next.is_nan());
    assert!(d.detail.contains("deadline"), "{}", d.detail);
}

#[test]
fn a_generous_deadline_changes_nothing() {
    let mut a = analytic(MonitorConfig::default());
    let mut b = analytic(MonitorConfig {
        deadline: Some(Duration::from_secs(3600)),
        ..Default::default()
    });
    for i in 0..20u8 {
        let f = common::frame(16, u64::from(i));
        let p = [0.1 * f32::from(i) - 1.0];
        let n = [f32::from(i % 7) - 3.0];
        // Debug: a NaN residual is not == itself
        let (da, db) = (a.step(&f, &p, Some(&n)), b.step(&f, &p, Some(&n)));
        assert_eq!(format!("{da:?}"), format!("{db:?}"));
    }
}

/// check(a) feeds the dynamics z_{t-H+1..t}, a_{t-H+1..t} (last = a), p_{t-H+1..t}.
#[test]
fn history_semantics_match_manual_batch() {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let rt = common::runtime();
    let mut mon = Monitor::from_bundle(&rt, &b, MonitorConfig::default()).unwrap();
    let mut models = Models::load(&rt, &b, &SessionOptions::default()).unwrap();
    let frames: Vec<Vec<u8>> = (0..4).map(|i| common::frame(16, 10 + i)).collect();
    let ps = [0.1f32, -0.2, 0.3, 0.7];
    let acts = [1.0f32, -2.0, 3.0];
    for i in 0..4 {
        mon.observe(&frames[i], &[ps[i]]).unwrap();
        if i < 3 {
            mon.commit(&[acts[i]]).unwrap();
        }
    }
    let v = mon.check(&[0.5]).unwrap();
    // manual: last 3 observations (1, 2, 3), actions (-2, 3, candidate 0.5)
    let mut z = Vec::new();
    for f in &frames[1..4] {
        z.extend(models.encode(f, 1).unwrap());
    }
    let (zn, pn) = models
        .dynamics(&z, &[-2.0, 3.0, 0.5], &ps[1..4], 1)
        .unwrap();
    let bn = models.barrier(&zn, &pn, 1).unwrap();
    let b_now = models.barrier(&z[2 * 128..], &ps[3..4], 1).unwrap();
    assert_eq!(v.b_next.to_bits(), bn[0].to_bits());
    assert_eq!(v.b_now.to_bits(), b_now[0].to_bits());
    assert_eq!(mon.barrier().unwrap().to_bits(), b_now[0].to_bits());
}

fn run_sequence(threads: usize) -> Vec<(Vec<u32>, Reason, u32, u32)> {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let cfg = MonitorConfig {
        session: SessionOptions {
            intra_threads: threads,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut m = Monitor::from_bundle(&common::runtime(), &b, cfg).unwrap();
    let mut out = Vec::new();
    for i in 0..60u64 {
        let nominal = [((i as f32) * 0.77).sin() * 8.0];
        let d = m.step(
            &common::frame(16, i),
            &[((i as f32) * 0.3).cos()],
            Some(&nominal),
        );
        let r = d.record();
        out.push((
            d.action.iter().map(|x| x.to_bits()).collect(),
            d.reason,
            r.b_now.to_bits(),
            r.b_next.to_bits(),
        ));
    }
    out
}

#[test]
fn deterministic_across_runs_and_threads() {
    let a = run_sequence(1);
    let b = run_sequence(1);
    let c = run_sequence(2);
    assert_eq!(a, b, "two runs differ");
    assert_eq!(a, c, "1 vs 2 threads differ");
    let reasons: std::collections::HashSet<_> = a.iter().map(|x| x.1).collect();
    assert!(
        reasons.len() >= 2,
        "sequence should exercise more than one path: {reasons:?}"
    );
}

#[test]
fn deterministic_across_batch_sizes() {
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    for i in 0..3 {
        m.observe(&common::frame(16, i), &[0.2 * i as f32]).unwrap();
        m.commit(&[i as f32]).unwrap();
    }
    m.observe(&common::frame(16, 9), &[0.4]).unwrap();
    let cands = m.candidates().to_vec();
    let many = m.check_many(&cands, cands.len()).unwrap();
    for (i, a) in cands.iter().enumerate() {
        let one = m.check(&[*a]).unwrap();
        assert_eq!(
            one.b_next.to_bits(),
            many[i].b_next.to_bits(),
            "candidate {i}"
        );
        assert_eq!(one.ok, many[i].ok);
    }
    let two = m.check_many(&cands[3..5], 2).unwrap();
    assert_eq!(two[0].b_next.to_bits(), many[3].b_next.to_bits());
    assert_eq!(two[1].b_next.to_bits(), many[4].b_next.to_bits());
}

#[test]
fn check_then_filter_evaluates_the_nominal_once() {
    let mut m = analytic(MonitorConfig::default());
    warm(&mut m, 0.5, 3);
    m.observe(&common::frame(16, 1), &[0.5]).unwrap();
    let v = m.check(&[1.0]).unwrap();
    let runs = m.models_mut().session_time().1;
    let d = m.filter(&[1.0]);
    assert_eq!(d.reason, Reason::NominalOk);
    assert_eq!(d.verdict, Some(v));
    assert_eq!(
        m.models_mut().session_time().1,
        runs,
        "filter re-ran the nominal"
    );
    // another action, or a new observation, is evaluated afresh
    m.check(&[1.5]).unwrap();
    assert!(m.models_mut().session_time().1 > runs);
    m.observe(&common::frame(16, 1), &[0.5]).unwrap();
    let runs = m.models_mut().session_time().1;
    m.check(&[1.5]).unwrap();
    assert!(m.models_mut().session_time().1 > runs);
}

/// The shipped bundle (if present): a single check equals its batch row, and
/// a single barrier row its row in a batch of two.
#[test]
fn shipped_bundle_single_rows_equal_batch_rows() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/pendulum");
    if !dir.join("manifest.json").is_file() {
        return;
    }
    let b = Bundle::open(&dir).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    let s = b.manifest.frame_size;
    for i in 0..3 {
        m.observe(&common::frame(s, i), &[0.3 * i as f32]).unwrap();
        m.commit(&[i as f32]).unwrap();
    }
    m.observe(&common::frame(s, 7), &[0.4]).unwrap();
    let cands = m.candidates().to_vec();
    let many = m.check_many(&cands, cands.len()).unwrap();
    for (i, a) in cands.iter().enumerate() {
        let one = m.check(&[*a]).unwrap();
        assert_eq!(
            one.b_next.to_bits(),
            many[i].b_next.to_bits(),
            "candidate {i}"
        );
    }
    let z = m.models_mut().encode(&common::frame(s, 3), 1).unwrap();
    let one = m.models_mut().barrier(&z, &[0.1], 1).unwrap();
    let two = m
        .models_mut()
        .barrier(&[z.clone(), z].concat(), &[0.1, 0.1], 2)
        .unwrap();
    assert_eq!(one[0].to_bits(), two[0].to_bits());
}

#[test]
fn every_session_run_has_the_chunk_size() {
    // batch invariance by construction: a call of n rows makes ceil(n / CHUNK_ROWS)
    // runs of CHUNK_ROWS rows each (models.rs), whatever n is
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let mut m = Models::load(&common::runtime(), &b, &SessionOptions::default()).unwrap();
    assert_eq!(m.session_time().1, 0, "loading runs nothing");
    let c = lcbc_core::models::CHUNK_ROWS;
    let z = vec![0.25f32; 16 * 8];
    for n in [1, c, c + 1, 3 * c] {
        let before = m.session_time().1;
        let zs = z.repeat(n);
        let out = m.barrier(&zs, &vec![0.1; n], n).unwrap();
        assert_eq!(out.len(), n);
        assert_eq!(m.session_time().1 - before, n.div_ceil(c) as u64, "n = {n}");
    }
    // the encoder: one frame per run
    assert_eq!(lcbc_core::models::ENCODER_CHUNK_ROWS, 1);
    let s = b.manifest.frame_size;
    for n in [1, 3, c + 1] {
        let frames: Vec<u8> = (0..n).flat_map(|i| common::frame(s, i as u64)).collect();
        let before = m.session_time().1;
        let z = m.encode(&frames, n).unwrap();
        assert_eq!(z.len(), n * b.manifest.latent_len());
        assert_eq!(m.session_time().1 - before, n as u64, "encoder, n = {n}");
    }
}

/// The decision the documented order gives, asked through `check`,
/// `check_many` and `policy_action` (one action at a time where it can).
fn reference_decision(m: &mut Monitor, nominal: f32) -> (Reason, u32, u32) {
    let v = m.check(&[nominal]).unwrap();
    if v.ok {
        return (Reason::NominalOk, nominal.to_bits(), v.b_next.to_bits());
    }
    let cands = m.candidates().to_vec();
    let vs = m.check_many(&cands, cands.len()).unwrap();
    let best = (0..cands.len()).filter(|&i| vs[i].ok).min_by(|&i, &j| {
        (cands[i] - nominal)
            .abs()
            .total_cmp(&(cands[j] - nominal).abs())
    });
    if let Some(i) = best {
        return (
            Reason::NominalUnsafe,
            cands[i].to_bits(),
            vs[i].b_next.to_bits(),
        );
    }
    let a = m.policy_action().unwrap()[0].clamp(-6.0, 6.0);
    let v = m.check(&[a]).unwrap();
    // the least-violating backup, inside the certified set only: the lowest B(next)
    // of the candidates (lowest index on a tie) when it is strictly below pi's
    let low = (0..cands.len()).fold(0, |j, i| if vs[i].b_next < vs[j].b_next { i } else { j });
    if v.b_now <= 0.0 && vs[low].b_next < v.b_next {
        return (
            Reason::BackupCandidate,
            cands[low].to_bits(),
            vs[low].b_next.to_bits(),
        );
    }
    (Reason::BackupPolicy, a.to_bits(), v.b_next.to_bits())
}

#[test]
fn a_refused_nominal_is_checked_inside_the_next_candidate_batch() {
    // after a decision that refused the nominal, the next filter checks the nominal
    // in the candidate batch: the same decisions (bits) as the documented order asked
    // one action at a time, and one chunk fewer when the nominal fails again
    let least = || MonitorConfig {
        backup: Backup::LeastViolating,
        ..MonitorConfig::default()
    };
    let (mut a, mut r) = (analytic(least()), analytic(least()));
    for m in [&mut a, &mut r] {
        warm(m, 0.5, 3);
    }
    let f = common::frame(16, 2);
    // (proprio, nominal): kept, refused, refused again, kept after a refusal, backups
    let steps = [
        (0.5, 1.0),
        (0.5, 6.0),
        (0.5, 6.0),
        (0.5, 1.0),
        (0.5, 6.0),
        (5.0, 3.0),
        (5.0, 3.0),
        (0.5, 0.0),
    ];
    let (mut runs, mut reasons) = (Vec::new(), Vec::new());
    for (i, &(p, nom)) in steps.iter().enumerate() {
        a.observe(&f, &[p]).unwrap();
        r.observe(&f, &[p]).unwrap();
        let before = a.models_mut().session_time().1;
        let d = a.filter(&[nom]);
        runs.push(a.models_mut().session_time().1 - before);
        reasons.push(d.reason);
        let want = reference_decision(&mut r, nom);
        let v = d.verdict.unwrap();
        assert_eq!(
            (d.reason, d.action[0].to_bits(), v.b_next.to_bits()),
            want,
            "step {i}"
        );
        r.commit(&d.action).unwrap();
    }
    // (the backups are at B(now) = 24 > 0: pi's, not the lower candidate)
    let (k, o, b) = (
        Reason::NominalOk,
        Reason::NominalUnsafe,
        Reason::BackupPolicy,
    );
    assert_eq!(reasons, [k, o, o, k, o, b, b, k]);
    // the refusal after a kept step: the nominal's chunk, then the batch (21 candidates
    // and pi: 6 chunks); after a refusal: nominal, 21 candidates and pi in 6 chunks
    assert_eq!(runs[2] + 2, runs[1], "{runs:?} ({reasons:?})");
    assert_eq!(runs[6], runs[2], "{runs:?}");
    // a kept nominal after a refusal costs the batch; after a kept step, one chunk
    assert!(runs[3] > runs[0], "{runs:?}");
    // after a refusal, a nominal the caller has just checked is not run again
    a.observe(&f, &[0.5]).unwrap();
    assert_eq!(a.filter(&[6.0]).reason, Reason::NominalUnsafe);
    a.observe(&f, &[0.5]).unwrap();
    let v = a.check(&[1.0]).unwrap();
    let before = a.models_mut().session_time().1;
    let d = a.filter(&[1.0]);
    assert_eq!((d.reason, d.verdict), (Reason::NominalOk, Some(v)));
    assert_eq!(
        a.models_mut().session_time().1,
        before,
        "filter re-ran the nominal"
    );
}

/// The lookahead's score of holding `c` from `p` on the analytic bundle, computed
/// by hand: the highest `(p + 0.1 c k)^2 - 1` over `k = 1..=6`.
fn lookahead_score(p: f32, c: f32) -> f32 {
    (1..=6)
        .map(|k| {
            let q = p + 0.1 * c * k as f32;
            q * q - 1.0
        })
        .fold(f32::NEG_INFINITY, f32::max)
}

/// The maneuver of a `points`-point grid over [-6, 6] with the lowest
/// [`lookahead_score`] from `p` (the lowest one on a tie).
fn best_maneuver_of(p: f32, points: usize) -> f32 {
    let step = 12.0 / (points - 1) as f32;
    let grid: Vec<f32> = (0..points).map(|i| -6.0 + step * i as f32).collect();
    let s = |c: f32| lookahead_score(p, c);
    grid.into_iter()
        .min_by(|a, b| s(*a).total_cmp(&s(*b)))
        .unwrap()
}

/// [`best_maneuver_of`] the 21-point grid the tests below roll out.
fn best_maneuver(p: f32) -> f32 {
    best_maneuver_of(p, 21)
}

/// The lookahead of the tests below: 21 maneuvers, the candidates' grid.
fn lookahead21() -> Lookahead {
    Lookahead {
        points: 21,
        ..Lookahead::default()
    }
}

#[test]
fn the_lookahead_backup_turns_back_without_overshooting() {
    // p = 0.9 with epsilon 0.9: no candidate passes. The least-violating backup
    // takes -6 (p' = 0.3, then -0.3, -0.9, ... held: |p| reaches 2.7); held for 6
    // steps, -2.4 keeps |p| <= 0.66, the lowest highest B of the grid
    assert!((best_maneuver(0.9) + 2.4).abs() < 1e-5);
    let mut m = analytic(MonitorConfig {
        epsilon: Some(0.9),
        lookahead: lookahead21(),
        ..MonitorConfig::default()
    });
    assert_eq!(m.config().backup, Backup::Lookahead);
    warm(&mut m, 0.9, 3);
    let d = m.filter(&[3.0]);
    assert_eq!(d.reason, Reason::BackupLookahead);
    assert_eq!(d.reason.as_str(), "backup_lookahead");
    assert_eq!(d.kind, DecisionKind::Backup);
    assert!(d.overridden && !d.reason.is_fallback());
    assert!((d.action[0] + 2.4).abs() < 1e-5, "{:?}", d.action);
    // the recorded verdict is the applied action's own check, bit for bit
    let v = d.verdict.unwrap();
    let c = m.check(&d.action).unwrap();
    assert_eq!(v.b_next.to_bits(), c.b_next.to_bits());
    assert!(
        !v.ok && (v.b_next - (0.66f32 * 0.66 - 1.0)).abs() < 1e-4,
        "{v:?}"
    );
}

#[test]
fn outside_the_set_the_lookahead_only_finishes_a_manoeuvre() {
    // a manoeuvre begun inside (p = 0.9) goes on outside (p = 5, B = 24: -6 held is
    // lowest) for at most `horizon` steps, then pi; with none begun, pi at once
    let pi = 12.0 / (1.0 + 5.0f32.exp()) - 6.0;
    let cfg = MonitorConfig {
        epsilon: Some(0.9),
        lookahead: Lookahead {
            horizon: 2,
            ..lookahead21()
        },
        ..MonitorConfig::default()
    };
    let mut m = analytic(cfg.clone());
    warm(&mut m, 0.9, 3);
    assert_eq!(m.filter(&[3.0]).reason, Reason::BackupLookahead);
    let f = common::frame(16, 1);
    let mut got = Vec::new();
    for _ in 0..3 {
        m.observe(&f, &[5.0]).unwrap();
        let d = m.filter(&[3.0]);
        got.push((d.reason, d.action[0]));
    }
    assert_eq!(got[0], (Reason::BackupLookahead, -6.0));
    assert_eq!(got[1], (Reason::BackupLookahead, -6.0));
    assert_eq!(got[2].0, Reason::BackupPolicy);
    assert!((got[2].1 - pi).abs() < 1e-5, "{got:?}");
    // back inside, the lookahead decides again
    m.observe(&f, &[0.9]).unwrap();
    assert_eq!(m.filter(&[3.0]).reason, Reason::BackupLookahead);
    let mut fresh = analytic(cfg);
    warm(&mut fresh, 5.0, 3);
    let d = fresh.filter(&[3.0]);
    assert_eq!(d.reason, Reason::BackupPolicy);
    assert!((d.action[0] - pi).abs() < 1e-5, "{:?}", d.action);
}

#[test]
fn the_lookahead_keeps_its_maneuver_within_the_hysteresis() {
    // from p = 0.66 (after -2.4 from 0.9) the best maneuver is -1.8, lower than
    // -2.4's by 0.378: a hysteresis of 0.05 switches, one of 0.5 keeps -2.4
    assert!((best_maneuver(0.66) + 1.8).abs() < 1e-5);
    let gap = lookahead_score(0.66, -2.4) - lookahead_score(0.66, -1.8);
    assert!((gap - 0.378).abs() < 1e-4, "{gap}");
    for (hysteresis, want) in [(0.05, -1.8), (0.5, -2.4)] {
        let mut m = analytic(MonitorConfig {
            epsilon: Some(0.9),
            lookahead: Lookahead {
                hysteresis,
                ..lookahead21()
            },
            ..MonitorConfig::default()
        });
        warm(&mut m, 0.9, 3);
        let first = m.filter(&[3.0]);
        assert!((first.action[0] + 2.4).abs() < 1e-5);
        m.observe(&common::frame(16, 1), &[0.66]).unwrap();
        let d = m.filter(&[3.0]);
        assert_eq!(d.reason, Reason::BackupLookahead);
        assert!(
            (d.action[0] - want).abs() < 1e-5,
            "{hysteresis}: {:?}",
            d.action
        );
        // reset forgets the maneuver: the best one again
        m.reset();
        warm(&mut m, 0.66, 3);
        let d = m.filter(&[3.0]);
        assert!((d.action[0] + 1.8).abs() < 1e-5, "{:?}", d.action);
    }
}

#[test]
fn the_lookahead_rolls_out_its_own_grid() {
    // from p = 0.95 (no candidate passes at epsilon 0.9), of the 3-point grid
    // {-6, 0, 6} holding 0 is lowest (|p| stays 0.95; -6 overshoots to 2.65); of
    // the default 5-point grid, -3 (p runs 0.65 .. -0.85); the candidates stay
    // the 21-point grid
    assert_eq!(best_maneuver_of(0.95, 3), 0.0);
    assert!((best_maneuver_of(0.95, 5) + 3.0).abs() < 1e-6);
    assert_eq!(Lookahead::default().points, 5);
    for (points, want) in [(3, 0.0), (5, -3.0)] {
        let mut m = analytic(MonitorConfig {
            epsilon: Some(0.9),
            lookahead: Lookahead {
                points,
                ..Lookahead::default()
            },
            ..MonitorConfig::default()
        });
        assert_eq!(m.candidates().len(), 21);
        warm(&mut m, 0.95, 3);
        let d = m.filter(&[3.0]);
        assert_eq!(d.reason, Reason::BackupLookahead);
        assert!(
            (d.action[0] - want).abs() < 1e-6,
            "{points}: {:?}",
            d.action
        );
        let c = m.check(&d.action).unwrap();
        assert_eq!(d.verdict.unwrap().b_next.to_bits(), c.b_next.to_bits());
    }
}

#[test]
fn the_lookahead_keeps_its_maneuver_of_its_own_grid() {
    // 5 maneuvers {-6, -3, 0, 3, 6}: from p = 0.95, -3 (index 1); then from
    // p = 0.65 holding 0 is best (score -0.5775) and -3's is 0.3225, higher
    // by 0.9: a hysteresis of 1 keeps -3 (the maneuver's index in its own
    // grid, not the candidates': their index 1 is -5.4), one of 0.05 switches
    let gap = lookahead_score(0.65, -3.0) - lookahead_score(0.65, 0.0);
    assert!((gap - 0.9).abs() < 1e-4, "{gap}");
    for (hysteresis, want) in [(1.0, -3.0), (0.05, 0.0)] {
        let mut m = analytic(MonitorConfig {
            epsilon: Some(0.9),
            lookahead: Lookahead {
                hysteresis,
                ..Lookahead::default()
            },
            ..MonitorConfig::default()
        });
        warm(&mut m, 0.95, 3);
        assert!((m.filter(&[3.0]).action[0] + 3.0).abs() < 1e-6);
        m.observe(&common::frame(16, 1), &[0.65]).unwrap();
        let d = m.filter(&[3.0]);
        assert_eq!(d.reason, Reason::BackupLookahead);
        assert!(
            (d.action[0] - want).abs() < 1e-6,
            "{hysteresis}: {:?}",
            d.action
        );
    }
}

#[test]
fn the_lookahead_settings_are_checked() {
    let b = Bundle::open(common::fixture("analytic")).unwrap();
    let d = Lookahead::default();
    for (horizon, hysteresis, points, field) in [
        (0, 0.05, d.points, "lookahead.horizon"),
        (1001, 0.05, d.points, "lookahead.horizon"),
        (6, f32::NAN, d.points, "lookahead.hysteresis"),
        (6, -0.1, d.points, "lookahead.hysteresis"),
        (6, 0.05, 0, "lookahead.points"),
        (
            6,
            0.05,
            lcbc_core::MAX_LOOKAHEAD_MANEUVERS + 1,
            "lookahead.points",
        ),
    ] {
        let cfg = MonitorConfig {
            lookahead: Lookahead {
                horizon,
                hysteresis,
                points,
            },
            ..MonitorConfig::default()
        };
        match Monitor::from_bundle(&common::runtime(), &b, cfg) {
            Err(lcbc_core::Error::Config { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{horizon} {hysteresis} {points}: {:?}", other.map(|_| ())),
        }
    }
    assert_eq!("lookahead".parse::<Backup>(), Ok(Backup::Lookahead));
    assert_eq!(Backup::Lookahead.as_str(), "lookahead");
    assert!("look".parse::<Backup>().unwrap_err().contains("lookahead"));
}

#[test]
fn a_zero_or_overlong_deadline_is_refused() {
    let b = Bundle::open(common::fixture("analytic")).unwrap();
    // a zero deadline (every step would miss it) and one beyond a day are refused
    for deadline in [
        Duration::ZERO,
        lcbc_core::MAX_DEADLINE + Duration::from_nanos(1),
    ] {
        let cfg = MonitorConfig {
            deadline: Some(deadline),
            ..MonitorConfig::default()
        };
        match Monitor::from_bundle(&common::runtime(), &b, cfg) {
            Err(lcbc_core::Error::Config { field, .. }) => assert_eq!(field, "deadline"),
            other => panic!("{deadline:?}: {:?}", other.map(|_| ())),
        }
    }
    let cfg = MonitorConfig {
        deadline: Some(lcbc_core::MAX_DEADLINE),
        ..MonitorConfig::default()
    };
    assert!(Monitor::from_bundle(&common::runtime(), &b, cfg).is_ok());
}

#[test]
fn a_nominal_the_caller_could_not_read_is_refused_with_its_reason() {
    let mut m = analytic(MonitorConfig::default());
    // no observation yet: that is the reason, as with filter
    let d = m.refuse_nominal("nominal: expected a numeric array, got dtype <U1");
    assert_eq!(d.reason, Reason::NotObserved);
    warm(&mut m, 0.5, 3);
    let d = m.refuse_nominal("nominal: expected a numeric array, got dtype <U1");
    assert_eq!(d.reason, Reason::InvalidInput);
    assert!(d.detail.contains("dtype <U1"), "{}", d.detail);
    assert_eq!(d.action, m.fallback_action());
    assert!(d.overridden && d.verdict.is_none());
    // the next step is a step as any other
    m.observe(&common::frame(16, 2), &[0.5]).unwrap();
    let next = m.filter(&[1.0]);
    assert_eq!(next.step, d.step + 1);
    assert_eq!(next.reason, Reason::NominalOk);
}
