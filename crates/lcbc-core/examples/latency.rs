//! Per-step latency of the monitor (observe + check + filter, via
//! [`Monitor::step`]) over many steps, with the share spent inside ONNX
//! Runtime's `Session::run` calls.
//!
//! ```text
//! cargo run --release -p lcbc-core --example latency -- [BUNDLE] [STEPS] [THREADS]
//! ```
//!
//! Prints one JSON object: p50/p99/p99.9/mean in µs per step, the sum of
//! session-run time per step and the overhead of the monitor over it, for two
//! nominal streams: `zero` (nominal 0: kept when it passes)
//! and `mixed` (a sinusoid over the box: some steps evaluate the 21-candidate
//! batch).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use lcbc_core::{Bundle, Monitor, MonitorConfig, Reason, Runtime, SessionOptions};

fn pct(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn frame(s: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    (0..s * s * 3)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 56) as u8
        })
        .collect()
}

fn run(mon: &mut Monitor, steps: usize, mixed: bool, frames: &[Vec<u8>]) -> serde_json::Value {
    let (t_before, n_before) = mon.models_mut().session_time();
    let mut lat = Vec::with_capacity(steps);
    let mut overridden = 0usize;
    let (lo, hi) = (mon.manifest().action_low[0], mon.manifest().action_high[0]);
    let t_all = Instant::now();
    for i in 0..steps {
        let p = [((i as f32) * 0.05).sin()];
        let nominal = if mixed {
            [((i as f32) * 0.37).sin() * hi]
        } else {
            [0.0f32.clamp(lo, hi)]
        };
        let t0 = Instant::now();
        let d = mon.step(&frames[i % frames.len()], &p, Some(&nominal));
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
        if d.reason != Reason::NominalOk {
            overridden += 1;
        }
        std::hint::black_box(&d);
    }
    let wall = t_all.elapsed().as_secs_f64() * 1e6;
    let (t_after, n_after) = mon.models_mut().session_time();
    let sess = (t_after - t_before).as_secs_f64() * 1e6;
    let total: f64 = lat.iter().sum();
    lat.sort_by(|a, b| a.total_cmp(b));
    serde_json::json!({
        "steps": steps,
        "p50_us": pct(&lat, 0.5),
        "p99_us": pct(&lat, 0.99),
        "p999_us": pct(&lat, 0.999),
        "max_us": lat[lat.len() - 1],
        "mean_us": total / steps as f64,
        "session_runs_per_step": (n_after - n_before) as f64 / steps as f64,
        "session_us_per_step": sess / steps as f64,
        "overhead_over_session_runs": (total - sess) / sess,
        "not_kept_fraction": overridden as f64 / steps as f64,
        "wall_s": wall / 1e6,
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let bundle = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/default").to_string()
    });
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let b = match Bundle::open(&bundle) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let rt = match Runtime::get() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let cfg = MonitorConfig {
        session: SessionOptions {
            intra_threads: threads,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut mon = Monitor::from_bundle(&rt, &b, cfg).unwrap();
    let s = b.manifest.frame_size;
    let frames: Vec<Vec<u8>> = (0..32).map(|i| frame(s, i)).collect();
    // warm-up
    run(&mut mon, 2000, true, &frames);
    let kept = run(&mut mon, steps, false, &frames);
    let mixed = run(&mut mon, steps, true, &frames);
    let out = serde_json::json!({
        "bundle": bundle,
        "library": rt.library().display().to_string(),
        "intra_threads": threads,
        "zero": kept,
        "mixed": mixed,
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
