//! Renders one pendulum frame size many times (for profiling the rasteriser).
//! `cargo run --release -p lcbc-sim --example render_loop -- 500 20000`

fn main() -> Result<(), lcbc_sim::SimError> {
    let mut args = std::env::args().skip(1);
    let size: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(500);
    let reps: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(10_000);
    let p = lcbc_sim::dynamics::pendulum::PendulumParams::default();
    let scene = lcbc_sim::render::pendulum::PendulumScene::new(&p, size)?;
    let mut buf = vec![0u8; lcbc_sim::render::frame_len(size)];
    let t = std::time::Instant::now();
    for k in 0..reps {
        scene.render_into(&[0.7 + k as f64 * 1e-6, 0.0], &mut buf)?;
    }
    println!(
        "{size}px: {:.2} us/frame",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
    Ok(())
}
