//! The README's Rust example (section "Rust"), kept compiling by `cargo test`;
//! `tests/readme.rs` checks that the README shows this program.
use std::process::ExitCode;
use std::time::Duration;

use lcbc_core::{Monitor, MonitorConfig, Reason};

fn main() -> ExitCode {
    let cfg = MonitorConfig {
        deadline: Some(Duration::from_millis(20)),
        ..Default::default()
    };
    // typed errors, never a panic; print them with Display: the message says how to fix it
    let mut monitor = match Monitor::load_with("models/pendulum", cfg) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    // your camera's S×S×3 RGB frame; this black one reads as far outside the
    // certified set, so every step here applies the backup (examples/closed_loop.rs
    // renders true frames with lcbc-sim)
    let frame = vec![0u8; 64 * 64 * 3];
    let proprio = [0.0f32]; // and proprioception (pendulum: θ̇)
    for _ in 0..10 {
        let nominal = [1.5f32]; // your controller's action
        let d = monitor.step(&frame, &proprio, Some(&nominal)); // never fails
        println!("apply {:?}", d.action); // in the box, finite
        if d.reason != Reason::NominalOk {
            println!("{:?}", d.record()); // step, B now, B next, ΔB, reason
        }
    }
    ExitCode::SUCCESS
}
