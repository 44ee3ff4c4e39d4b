//! The split dynamics (format version 2): every check goes through the
//! context and step models, and gives the full graph's numbers.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Bundle, Models, Monitor, MonitorConfig, SessionOptions};

fn models(dir: &std::path::Path) -> Models {
    let b = Bundle::open(dir).unwrap();
    Models::load(&common::runtime(), &b, &SessionOptions::default()).unwrap()
}

fn shipped(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(name)
}

/// Seeded values in `[lo, hi)`.
fn values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect()
}

/// `dynamics_into` (context + step) against `dynamics_full_into` on `n`
/// random rows: the largest difference.
fn split_vs_full(m: &mut Models, n: usize, seed: u64) -> f32 {
    let mf = m.manifest().clone();
    let (h, ld, a, p) = (mf.history, mf.latent_len(), mf.action_dim, mf.proprio_dim);
    let z = values(n * h * ld, seed, -1.0, 1.0);
    let acts = values(n * h * a, seed + 1, mf.action_low[0], mf.action_high[0]);
    let pro = values(n * h * p, seed + 2, -2.0, 2.0);
    let (mut z1, mut p1, mut z2, mut p2) = (vec![], vec![], vec![], vec![]);
    m.dynamics_into(&z, &acts, &pro, n, &mut z1, &mut p1)
        .unwrap();
    m.dynamics_full_into(&z, &acts, &pro, n, &mut z2, &mut p2)
        .unwrap();
    assert_eq!((z1.len(), p1.len()), (n * ld, n * p));
    z1.iter()
        .zip(&z2)
        .chain(p1.iter().zip(&p2))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn the_split_fixture_gives_the_full_graphs_bits() {
    let mut m = models(&common::fixture("split"));
    assert!(m.has_split());
    for n in [1, 3, 4, 9] {
        assert_eq!(split_vs_full(&mut m, n, n as u64), 0.0, "n = {n}");
    }
    // a bundle without the split runs the full graph on both paths
    let mut t = models(&common::fixture("tiny"));
    assert!(!t.has_split());
    assert_eq!(split_vs_full(&mut t, 5, 7), 0.0);
}

#[test]
fn a_context_from_elsewhere_or_a_bad_row_is_an_input_error() {
    let mut split = models(&common::fixture("split"));
    let mut tiny = models(&common::fixture("tiny"));
    let mf = tiny.manifest().clone();
    let (h, ld) = (mf.history, mf.latent_len());
    let ctx = tiny
        .context(&vec![0.0; h * ld], &vec![0.0; h - 1], &vec![0.0; h], 1)
        .unwrap();
    let mut out = Vec::new();
    let e = split
        .step_barrier_into(&ctx, &[0], &[0.0], &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("context"), "{e}");
    let e = tiny
        .step_barrier_into(&ctx, &[1], &[0.0], &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("history 1"), "{e}");
    let e = tiny
        .step_barrier_into(&ctx, &[0, 0], &[0.0], &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("actions"), "{e}");
}

/// The monitor on the split fixture answers with the tiny bundle's bits
/// (the same models, the full graph): while warming up (the full graph by
/// rule) and with a full history (the split).
#[test]
fn the_monitor_on_the_split_fixture_answers_like_the_full_graph() {
    let cfg = || MonitorConfig::default();
    let mut a = Monitor::load_with(common::fixture("split"), cfg()).unwrap();
    let mut b = Monitor::load_with(common::fixture("tiny"), cfg()).unwrap();
    let s = a.manifest().frame_size;
    let cands = a.candidates().to_vec();
    for step in 0..6u64 {
        let frame = common::frame(s, step);
        let pro = [0.3 * step as f32 - 0.8];
        a.observe(&frame, &pro).unwrap();
        b.observe(&frame, &pro).unwrap();
        let va = a.check_many(&cands, cands.len()).unwrap();
        let vb = b.check_many(&cands, cands.len()).unwrap();
        for (i, (x, y)) in va.iter().zip(&vb).enumerate() {
            assert_eq!(
                x.b_next.to_bits(),
                y.b_next.to_bits(),
                "step {step} cand {i}"
            );
            // check(a) is check_many's bits (batch invariance through the split)
            let one = a.check(&cands[i..i + 1]).unwrap();
            assert_eq!(one.b_next.to_bits(), x.b_next.to_bits());
        }
        let pa = a.predict(&[1.5]).unwrap();
        let pb = b.predict(&[1.5]).unwrap();
        assert_eq!(pa.tokens, pb.tokens);
        assert_eq!(pa.proprio, pb.proprio);
        let (da, db) = (a.filter(&[2.0]), b.filter(&[2.0]));
        assert_eq!(da.action, db.action);
        assert_eq!(da.reason, db.reason);
    }
}

/// The shipped bundles carry the split; on random rows it equals the full
/// graph to the exporter's bound (1e-5), and the monitor's verdicts are
/// the same bits whichever call asks.
#[test]
fn the_shipped_bundles_split_equals_their_full_graph() {
    for name in ["pendulum", "dubins"] {
        let mut m = models(&shipped(name));
        assert!(m.has_split(), "{name}");
        for n in [1, 6] {
            let worst = split_vs_full(&mut m, n, 11 + n as u64);
            assert!(worst <= 1e-5, "{name}: split vs full {worst}");
        }
        let mut mon = Monitor::load(shipped(name)).unwrap();
        let s = mon.manifest().frame_size;
        let cands = mon.candidates().to_vec();
        for step in 0..4u64 {
            mon.observe(&common::frame(s, step), &[0.1 * step as f32])
                .unwrap();
        }
        let all = mon.check_many(&cands, cands.len()).unwrap();
        for (i, v) in all.iter().enumerate() {
            let one = mon.check(&cands[i..i + 1]).unwrap();
            assert_eq!(one.b_next.to_bits(), v.b_next.to_bits(), "{name} {i}");
        }
    }
}

/// π's action rides along in the candidate batch: the verdict a backup
/// decision records is the bits a separate check of that action gives.
#[test]
fn a_backup_verdict_is_the_bits_of_its_own_check() {
    let mut a = Monitor::load(shipped("pendulum")).unwrap();
    let mut b = Monitor::load(shipped("pendulum")).unwrap();
    let s = a.manifest().frame_size;
    let mut backups = 0;
    for step in 0..40u64 {
        let frame = common::frame(s, step % 7);
        let pro = [0.4 * (step % 5) as f32 - 1.0];
        a.observe(&frame, &pro).unwrap();
        b.observe(&frame, &pro).unwrap();
        let d = a.filter(&[6.0]);
        if d.kind == lcbc_core::DecisionKind::Backup && !d.warming_up {
            let v = b.check(&d.action).unwrap();
            assert_eq!(
                d.verdict.unwrap().b_next.to_bits(),
                v.b_next.to_bits(),
                "step {step}"
            );
            backups += 1;
        }
        b.commit(&d.action).unwrap();
    }
    assert!(backups > 0, "no backup decision to compare");
}
