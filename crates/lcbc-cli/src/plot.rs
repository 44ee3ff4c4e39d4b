//! State-plane plots drawn with lcbc-sim's own rasteriser: the sets C and U
//! as shaded regions and each episode's trajectory as a line, start points in
//! black and end points in the episode's colour.
//!
//! Pendulum: θ (x axis, [-π, π]) against θ̇ (y axis, [-3.5, 3.5]).
//! Dubins: the arena, x against y, with the obstacle and the goal.

use lcbc_sim::dynamics::dubins::DubinsParams;
use lcbc_sim::render::{Canvas, Px, Rgb};
use lcbc_sim::sets::{dubins as dsets, pendulum as psets};
use lcbc_sim::{Env, SimError};
use std::f64::consts::PI;

/// Side of the square plot, pixels.
pub const PLOT_SIZE: usize = 640;
const MARGIN: f64 = 24.0;

const U_FILL: Rgb = Rgb([250, 214, 214]);
const C_FILL: Rgb = Rgb([204, 236, 204]);
const NEUTRAL: Rgb = Rgb([255, 255, 255]);
const FRAME: Rgb = Rgb([90, 90, 90]);
const AXIS: Rgb = Rgb([200, 200, 200]);
const PALETTE: [Rgb; 6] = [
    Rgb([31, 119, 180]),
    Rgb([255, 127, 14]),
    Rgb([44, 160, 44]),
    Rgb([148, 103, 189]),
    Rgb([140, 86, 75]),
    Rgb([23, 190, 207]),
];

/// Maps a state to its point in the plotted plane.
type Projection = fn(&[f64]) -> [f64; 2];

/// Maps a world rectangle onto the plot area.
struct Axes {
    x: (f64, f64),
    y: (f64, f64),
}

impl Axes {
    fn px(&self, p: [f64; 2]) -> Px {
        let span = PLOT_SIZE as f64 - 2.0 * MARGIN;
        [
            MARGIN + (p[0] - self.x.0) / (self.x.1 - self.x.0) * span,
            MARGIN + (self.y.1 - p[1]) / (self.y.1 - self.y.0) * span,
        ]
    }
    fn rect(&self, c: &mut Canvas, a: [f64; 2], b: [f64; 2], colour: Rgb) {
        c.rect(self.px(a), self.px(b), colour);
    }
    fn frame(&self, c: &mut Canvas) {
        let (x0, x1, y0, y1) = (self.x.0, self.x.1, self.y.0, self.y.1);
        for (a, b) in [
            ([x0, y0], [x1, y0]),
            ([x1, y0], [x1, y1]),
            ([x1, y1], [x0, y1]),
            ([x0, y1], [x0, y0]),
        ] {
            c.capsule(self.px(a), self.px(b), 0.75, FRAME);
        }
    }
}

/// Draws the trajectories `(states of each episode, flat (T+1, dim))` of
/// `env` over its state plane; returns RGB8 bytes of a `PLOT_SIZE²` image.
pub fn state_plane(env: &Env, episodes: &[&[f64]]) -> Result<Vec<u8>, SimError> {
    let mut buf = vec![0u8; PLOT_SIZE * PLOT_SIZE * 3];
    let mut c = Canvas::new(&mut buf, PLOT_SIZE, PLOT_SIZE)?;
    c.fill(NEUTRAL);
    let dim = env.state_dim();
    let (axes, proj): (Axes, Projection) = match env {
        Env::Pendulum(_) => (pendulum_background(&mut c), |s| {
            [lcbc_sim::dynamics::wrap_angle(s[0]), s[1]]
        }),
        Env::Dubins(p) => (dubins_background(&mut c, p), |s| [s[0], s[1]]),
    };
    let wraps = matches!(env, Env::Pendulum(_));
    for (k, states) in episodes.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let pts: Vec<[f64; 2]> = states.chunks_exact(dim).map(proj).collect();
        for w in pts.windows(2) {
            // a pendulum crossing θ = ±π reappears on the other side
            if wraps && (w[1][0] - w[0][0]).abs() > PI {
                continue;
            }
            c.capsule(axes.px(w[0]), axes.px(w[1]), 1.1, colour);
        }
        if let (Some(first), Some(last)) = (pts.first(), pts.last()) {
            c.disc(axes.px(*first), 3.0, Rgb([0, 0, 0]));
            c.disc(axes.px(*last), 3.5, colour);
        }
    }
    axes.frame(&mut c);
    Ok(buf)
}

fn pendulum_background(c: &mut Canvas) -> Axes {
    let th = psets::THETA_DOT_MAX;
    let axes = Axes {
        x: (-PI, PI),
        y: (-th, th),
    };
    let [sa, sb] = psets::SAFE_BOX_HALF;
    let [ca, cb] = psets::C_HALF;
    axes.rect(c, [-PI, -th], [PI, th], U_FILL);
    axes.rect(c, [-sa, -sb], [sa, sb], NEUTRAL);
    axes.rect(c, [-ca, -cb], [ca, cb], C_FILL);
    c.capsule(axes.px([-PI, 0.0]), axes.px([PI, 0.0]), 0.5, AXIS);
    c.capsule(axes.px([0.0, -th]), axes.px([0.0, th]), 0.5, AXIS);
    axes
}

fn dubins_background(c: &mut Canvas, p: &DubinsParams) -> Axes {
    let a = p.arena_half;
    let axes = Axes {
        x: (-a, a),
        y: (-a, a),
    };
    let (i, u) = (dsets::C_INNER_HALF, dsets::U_HALF);
    axes.rect(c, [-a, -a], [a, a], C_FILL);
    axes.rect(c, [-i, -i], [i, i], NEUTRAL);
    axes.rect(c, [-u, -u], [u, u], U_FILL);
    let scale = (PLOT_SIZE as f64 - 2.0 * MARGIN) / (2.0 * a);
    c.disc(
        axes.px([0.0, 0.0]),
        p.obstacle_radius * scale,
        Rgb([225, 150, 150]),
    );
    c.disc(axes.px(p.goal), p.goal_radius * scale, Rgb([60, 170, 60]));
    axes
}

#[cfg(test)]
mod tests {
    use super::*;
    use lcbc_sim::EnvId;

    #[test]
    fn draws_trajectories_over_the_sets() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let empty = state_plane(&env, &[]).unwrap();
            let states = match id {
                EnvId::Pendulum => vec![2.0, 2.0, 1.0, 1.0, 0.0, 0.0],
                EnvId::Dubins => vec![-1.2, -1.2, 0.0, -1.0, 1.0, 0.0, 1.0, 1.0, 0.0],
            };
            let drawn = state_plane(&env, &[&states]).unwrap();
            assert_eq!(drawn.len(), PLOT_SIZE * PLOT_SIZE * 3);
            assert_ne!(empty, drawn);
        }
    }
}
