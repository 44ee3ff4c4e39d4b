//! Benchmarks of lcbc-sim: one frame of each scene at 64, 224 and 500 px; the
//! same scenes drawn with tiny-skia (a benchmark-only dependency) for
//! comparison; batched rendering; batched stepping throughput.
//!
//! Run with `cargo bench -p lcbc-sim` (or `scripts/bench.sh` for everything).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use lcbc_sim::dynamics::{dubins::DubinsParams, pendulum::PendulumParams};
use lcbc_sim::render::{dubins as rd, frame_len, pendulum as rp};
use lcbc_sim::{Env, EnvId, SetKind};
use std::hint::black_box;
use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

const PENDULUM_STATE: [f64; 2] = [0.7, -1.3];
const DUBINS_STATE: [f64; 3] = [-0.9, 0.6, 0.8];

fn paint(c: lcbc_sim::render::Rgb) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(c.0[0], c.0[1], c.0[2], 255));
    p.anti_alias = true;
    p
}

/// The pendulum scene of `lcbc_sim::render::pendulum`, drawn with tiny-skia.
fn skia_pendulum(pixmap: &mut Pixmap, size: usize, theta: f64) {
    let l = 1.0;
    let half = size as f32 / 2.0;
    let scale = half / (rp::WINDOW_HALF as f32 * l);
    pixmap.fill(Color::WHITE);
    let tip = (
        half + (theta.sin() as f32) * scale,
        half - (theta.cos() as f32) * scale,
    );
    let mut pb = PathBuilder::new();
    pb.move_to(half, half);
    pb.line_to(tip.0, tip.1);
    let rod = pb.finish().unwrap();
    let stroke = Stroke {
        width: 2.0 * rp::ROD_HALF_WIDTH as f32 * scale,
        line_cap: LineCap::Round,
        ..Stroke::default()
    };
    pixmap.stroke_path(&rod, &paint(rp::ROD), &stroke, Transform::identity(), None);
    let axle = PathBuilder::from_circle(half, half, rp::AXLE_RADIUS as f32 * scale).unwrap();
    pixmap.fill_path(
        &axle,
        &paint(rp::AXLE),
        FillRule::Winding,
        Transform::identity(),
        None,
    );
}

/// The Dubins scene of `lcbc_sim::render::dubins`, drawn with tiny-skia
/// (everything every frame, as a drawing library would).
fn skia_dubins(pixmap: &mut Pixmap, size: usize, p: &DubinsParams, s: [f64; 3]) {
    let a = p.arena_half as f32;
    let scale = size as f32 / (2.0 * a);
    let px = |x: f64, y: f64| ((x as f32 + a) * scale, (a - y as f32) * scale);
    let bg = rd::BACKGROUND.0;
    pixmap.fill(Color::from_rgba8(bg[0], bg[1], bg[2], 255));
    let (ox, oy) = px(0.0, 0.0);
    let obstacle = PathBuilder::from_circle(ox, oy, p.obstacle_radius as f32 * scale).unwrap();
    pixmap.fill_path(
        &obstacle,
        &paint(rd::OBSTACLE),
        FillRule::Winding,
        Transform::identity(),
        None,
    );
    let (gx, gy) = px(p.goal[0], p.goal[1]);
    let goal = PathBuilder::from_circle(gx, gy, p.goal_radius as f32 * scale).unwrap();
    pixmap.fill_path(
        &goal,
        &paint(rd::GOAL),
        FillRule::Winding,
        Transform::identity(),
        None,
    );
    let (sn, cs) = (s[2].sin(), s[2].cos());
    let (hl, hw) = (rd::CAR_HALF_LENGTH, rd::CAR_HALF_WIDTH);
    let nose = px(s[0] + hl * cs, s[1] + hl * sn);
    let (bx, by) = (s[0] - hl * cs, s[1] - hl * sn);
    let left = px(bx - hw * sn, by + hw * cs);
    let right = px(bx + hw * sn, by - hw * cs);
    let mut pb = PathBuilder::new();
    pb.move_to(nose.0, nose.1);
    pb.line_to(left.0, left.1);
    pb.line_to(right.0, right.1);
    pb.close();
    let car = pb.finish().unwrap();
    pixmap.fill_path(
        &car,
        &paint(rd::CAR),
        FillRule::Winding,
        Transform::identity(),
        None,
    );
}

fn render_frames(c: &mut Criterion) {
    let pp = PendulumParams::default();
    let dp = DubinsParams::default();
    let mut g = c.benchmark_group("frame");
    for size in [64usize, 224, 500] {
        let pscene = rp::PendulumScene::new(&pp, size).unwrap();
        let dscene = rd::DubinsScene::new(&dp, size).unwrap();
        let mut buf = vec![0u8; frame_len(size)];
        g.bench_with_input(BenchmarkId::new("lcbc/pendulum", size), &size, |b, _| {
            b.iter(|| {
                pscene
                    .render_into(black_box(&PENDULUM_STATE), &mut buf)
                    .unwrap()
            })
        });
        g.bench_with_input(BenchmarkId::new("lcbc/dubins", size), &size, |b, _| {
            b.iter(|| {
                dscene
                    .render_into(black_box(&DUBINS_STATE), &mut buf)
                    .unwrap()
            })
        });
        let mut pixmap = Pixmap::new(size as u32, size as u32).unwrap();
        g.bench_with_input(
            BenchmarkId::new("tiny-skia/pendulum", size),
            &size,
            |b, &s| b.iter(|| skia_pendulum(&mut pixmap, s, black_box(PENDULUM_STATE[0]))),
        );
        g.bench_with_input(
            BenchmarkId::new("tiny-skia/dubins", size),
            &size,
            |b, &s| b.iter(|| skia_dubins(&mut pixmap, s, &dp, black_box(DUBINS_STATE))),
        );
    }
    g.finish();
}

fn render_batches(c: &mut Criterion) {
    let mut g = c.benchmark_group("render_batch");
    let n = 256;
    g.throughput(Throughput::Elements(n as u64));
    for id in EnvId::ALL {
        let env = Env::new(id);
        let states = env.sample(SetKind::D, n, 0).unwrap();
        for size in [64usize, 224] {
            let mut out = vec![0u8; n * frame_len(size)];
            g.bench_function(BenchmarkId::new(id.as_str(), size), |b| {
                b.iter(|| {
                    env.render_batch(black_box(&states), size, &mut out)
                        .unwrap()
                })
            });
        }
    }
    g.finish();
}

fn step_batches(c: &mut Criterion) {
    let mut g = c.benchmark_group("step_batch");
    let n = 100_000;
    g.throughput(Throughput::Elements(n as u64));
    for id in EnvId::ALL {
        let env = Env::new(id);
        let states = env.sample(SetKind::D, n, 0).unwrap();
        let actions: Vec<f64> = (0..n).map(|k| (k as f64).sin() * 3.0).collect();
        let mut out = vec![0.0; states.len()];
        g.bench_function(id.as_str(), |b| {
            b.iter(|| {
                env.step_batch(black_box(&states), &actions, &mut out)
                    .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, render_frames, render_batches, step_batches);
criterion_main!(benches);
