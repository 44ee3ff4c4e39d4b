//! Soak: 100 000 monitor steps with bounded memory (RSS growth after warm-up
//! stays under a few MiB) and exactly one decision per step.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use lcbc_core::{Bundle, Monitor, MonitorConfig, Reason};

fn rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = s.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4)
}

#[test]
fn soak_100k_steps_bounded_memory() {
    let steps: u64 = std::env::var("LCBC_SOAK_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let b = Bundle::open(common::fixture("tiny")).unwrap();
    let mut m = Monitor::from_bundle(&common::runtime(), &b, MonitorConfig::default()).unwrap();
    let frames: Vec<Vec<u8>> = (0..16).map(|i| common::frame(16, i)).collect();
    let mut counts = std::collections::HashMap::<Reason, u64>::new();
    let mut rss_warm = None;
    for i in 0..steps {
        let nominal = [((i as f32) * 0.37).sin() * 7.0];
        let p = [((i as f32) * 0.05).cos() * 2.0];
        let d = m.step(&frames[(i % 16) as usize], &p, Some(&nominal));
        assert_eq!(d.step, i);
        assert!(d.action[0].is_finite());
        *counts.entry(d.reason).or_default() += 1;
        if i == steps / 10 {
            rss_warm = rss_kib();
        }
    }
    eprintln!("reasons: {counts:?}");
    if let (Some(a), Some(b)) = (rss_warm, rss_kib()) {
        eprintln!("rss after 10%: {a} KiB, at end: {b} KiB");
        assert!(b <= a + 4096, "memory grew from {a} KiB to {b} KiB");
    }
}
