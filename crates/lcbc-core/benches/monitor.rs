//! Criterion benches of the monitor: one full step (observe + check + filter)
//! on the `tiny` and `default` fixture bundles, and the batched candidate check.
//! The ≥100 000-step percentile run is `examples/latency.rs` (see benches/run_bench.sh).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use lcbc_core::{Bundle, Monitor, MonitorConfig, Runtime};

fn frame(s: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_add(1);
    (0..s * s * 3)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 56) as u8
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let rt = Runtime::get().unwrap();
    for name in ["tiny", "default"] {
        let b = Bundle::open(
            concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/").to_string() + name,
        )
        .unwrap();
        let mut m = Monitor::from_bundle(&rt, &b, MonitorConfig::default()).unwrap();
        let s = b.manifest.frame_size;
        let frames: Vec<Vec<u8>> = (0..8).map(|i| frame(s, i)).collect();
        let mut i = 0usize;
        c.bench_function(&format!("{name}/step_zero_nominal"), |bch| {
            bch.iter(|| {
                i += 1;
                m.step(&frames[i % 8], &[0.1], Some(&[0.0]))
            })
        });
        let cands = m.candidates().to_vec();
        c.bench_function(&format!("{name}/check_many_21"), |bch| {
            bch.iter(|| m.check_many(&cands, cands.len()).unwrap())
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
