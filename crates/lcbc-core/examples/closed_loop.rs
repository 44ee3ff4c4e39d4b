//! A Rust controller with the monitor in the loop: the pendulum from
//! `lcbc-sim` is rendered, observed, its PD reference action filtered, and
//! the filtered torque applied.
//!
//! ```text
//! cargo run -p lcbc-core --example closed_loop -- [BUNDLE] [STEPS]
//! ```
//!
//! BUNDLE defaults to the `default` test fixture (random weights: the
//! decisions show the plumbing, not a trained certificate); pass a trained
//! pendulum bundle (e.g. `models/pendulum`) for meaningful ones.

use std::collections::BTreeMap;
use std::process::ExitCode;

use lcbc_core::{Monitor, MonitorConfig};
use lcbc_sim::control::pendulum::{reference, PdGains};
use lcbc_sim::dynamics::pendulum::{proprio, step, PendulumParams};
use lcbc_sim::render::pendulum::PendulumScene;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let bundle = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/default").to_string()
    });
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    match run(&bundle, steps) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(bundle: &str, steps: usize) -> Result<(), Box<dyn std::error::Error>> {
    let mut monitor = Monitor::load_with(bundle, MonitorConfig::default())?;
    let params = PendulumParams::default();
    let scene = PendulumScene::new(&params, monitor.manifest().frame_size)?;
    let gains = PdGains::default();
    let mut state = [0.2f64, 0.0];
    let mut frame = vec![0u8; lcbc_sim::render::frame_len(scene.size())];
    let mut reasons: BTreeMap<&'static str, usize> = BTreeMap::new();
    for t in 0..steps {
        scene.render_into(&state, &mut frame)?;
        let nominal = reference(&params, &gains, &state) as f32;
        let d = monitor.step(&frame, &[proprio(&state) as f32], Some(&[nominal]));
        *reasons.entry(d.reason.as_str()).or_default() += 1;
        if t < 5 || t % 50 == 0 {
            let r = d.record();
            println!(
                "step {:4}  θ={:+.3} θ̇={:+.3}  nominal={:+.3} applied={:+.3}  B={:+.4} B'={:+.4}  {}",
                r.step, state[0], state[1], nominal, d.action[0], r.b_now, r.b_next, r.reason.as_str()
            );
        }
        state = step(&params, &state, f64::from(d.action[0]));
    }
    println!(
        "final state θ={:+.4} θ̇={:+.4}; decisions: {reasons:?}",
        state[0], state[1]
    );
    Ok(())
}
