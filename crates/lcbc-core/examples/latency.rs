//! Per-step latency of the monitor (observe + check + filter, via
//! [`Monitor::step`]) over many steps, with the share spent inside ONNX
//! Runtime's `Session::run` calls.
//!
//! ```text
//! cargo run --release -p lcbc-core --example latency -- \
//!     [BUNDLE] [STEPS] [THREADS] [FRAMES.u8 PROPRIO.f32] [WARM_UP] [TRACE]
//! ```
//!
//! The inputs cycle over K (frame, proprio) pairs: raw `uint8 [K,S,S,3]` and
//! little-endian `f32 [K,P]` files (what `benches/monitor_vs_torch.py`
//! writes, so both sides see the same inputs), or, without files, frames
//! rendered by lcbc-sim for 64 states sampled from D (seed 0). Default bundle:
//! the shipped `models/pendulum`.
//!
//! Prints one JSON object: p50/p99/p99.9/mean in µs per step, the sum of
//! session-run time per step and the overhead of the monitor over it, for two
//! nominal streams: `zero` (nominal 0: kept when it passes) and `mixed` (a
//! sinusoid over the box: more steps evaluate the 21-candidate batch). Each
//! stream starts from an empty history, after `WARM_UP` steps of itself; the
//! first `TRACE` decisions (action, reason) are printed for comparison.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use lcbc_core::{Bundle, Monitor, MonitorConfig, Reason, Runtime, SessionOptions};

fn pct(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

struct Inputs {
    frames: Vec<Vec<u8>>,
    proprio: Vec<Vec<f32>>,
}

fn nominal(mixed: bool, i: usize, hi: f32) -> [f32; 1] {
    if mixed {
        [((i as f32) * 0.37).sin() * hi]
    } else {
        [0.0]
    }
}

fn run(
    mon: &mut Monitor,
    steps: usize,
    warm_up: usize,
    trace_len: usize,
    mixed: bool,
    inp: &Inputs,
) -> serde_json::Value {
    let hi = mon.manifest().action_high[0];
    let k = inp.frames.len();
    mon.reset();
    for i in 0..warm_up {
        let d = mon.step(
            &inp.frames[i % k],
            &inp.proprio[i % k],
            Some(&nominal(mixed, i, hi)),
        );
        std::hint::black_box(&d);
    }
    mon.reset();
    let (t_before, n_before) = mon.models_mut().session_time();
    let mut lat = Vec::with_capacity(steps);
    let mut trace = Vec::with_capacity(trace_len.min(steps));
    let mut overridden = 0usize;
    let t_all = Instant::now();
    for i in 0..steps {
        let nom = nominal(mixed, i, hi);
        let t0 = Instant::now();
        let d = mon.step(&inp.frames[i % k], &inp.proprio[i % k], Some(&nom));
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
        if d.reason != Reason::NominalOk {
            overridden += 1;
        }
        if i < trace_len {
            trace.push(serde_json::json!([d.action[0], d.reason.as_str()]));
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
        "trace": trace,
    })
}

fn inputs(b: &Bundle, files: Option<(&String, &String)>) -> Inputs {
    let m = &b.manifest;
    let (flen, p) = (m.frame_len(), m.proprio_dim);
    let (fbytes, pvals): (Vec<u8>, Vec<f32>) = match files {
        Some((f, pf)) => {
            let fb = std::fs::read(f).expect("frames file");
            let pb = std::fs::read(pf).expect("proprio file");
            let pv = pb
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (fb, pv)
        }
        None => {
            let id: lcbc_sim::EnvId = m.env.as_str().parse().expect("env id");
            let env = lcbc_sim::Env::new(id);
            let states = env.sample(lcbc_sim::SetKind::D, 64, 0).expect("sample");
            let frames = env.render_frames(&states, m.frame_size).expect("render");
            let dim = env.state_dim();
            let pv = states
                .chunks_exact(dim)
                .map(|s| env.proprio_one(s) as f32)
                .collect();
            (frames, pv)
        }
    };
    let k = fbytes.len() / flen;
    assert!(
        k > 0 && fbytes.len() == k * flen && pvals.len() == k * p,
        "input sizes"
    );
    Inputs {
        frames: fbytes.chunks_exact(flen).map(<[u8]>::to_vec).collect(),
        proprio: pvals.chunks_exact(p).map(<[f32]>::to_vec).collect(),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let bundle = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/pendulum").to_string()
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
    let file = |i: usize| args.get(i).filter(|s| !s.is_empty());
    let inp = inputs(&b, file(4).zip(file(5)));
    let warm_up: usize = args.get(6).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let trace: usize = args.get(7).and_then(|s| s.parse().ok()).unwrap_or(0);
    let kept = run(&mut mon, steps, warm_up, trace, false, &inp);
    let mixed = run(&mut mon, steps, warm_up, trace, true, &inp);
    let out = serde_json::json!({
        "bundle": bundle,
        "library": rt.library().display().to_string(),
        "intra_threads": threads,
        "chunk_rows": lcbc_core::models::CHUNK_ROWS,
        "zero": kept,
        "mixed": mixed,
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
