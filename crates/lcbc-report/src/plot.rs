//! State-plane plots drawn with lcbc-sim's own rasteriser: the sets C and U
//! as shaded regions and each episode's trajectory as a line, start points in
//! black and end points in the episode's colour.
//!
//! Pendulum: θ (x axis, [-π, π]) against θ̇ (y axis, [-3.5, 3.5]).
//! Dubins: the arena, x against y, with the obstacle and the goal.
//!
//! Both axes carry ticks and a label, drawn with [`crate::text`].
//!
//! Also the shared pieces of the verify heatmaps: [`Axes`] (world to pixel,
//! ticks and labels in its margins), [`Field`] (a scalar field on a grid)
//! and its zero level set by marching squares.

use crate::text::{self, Dir};
use lcbc_sim::dynamics::dubins::DubinsParams;
use lcbc_sim::render::{Canvas, Px, Rgb};
use lcbc_sim::sets::{dubins as dsets, pendulum as psets};
use lcbc_sim::{Env, SimError};
use std::f64::consts::PI;

/// Side of the square plot area of the state-plane plot, pixels.
pub const PLOT_SIZE: usize = 592;
/// Scale of the state-plane plot's text (glyphs 5·scale × 7·scale pixels).
const TEXT_SCALE: usize = 2;
/// Colour of ticks, tick labels and axis labels.
pub(crate) const INK: Rgb = Rgb([40, 40, 40]);
/// Gap between a tick mark's end, its label and the axis label, pixels.
const GAP: usize = 6;
/// Length of a tick mark, pixels.
const TICK: f64 = 5.0;
/// At most this many ticks per axis.
const MAX_TICKS: usize = 8;

const U_FILL: Rgb = Rgb([250, 214, 214]);
const C_FILL: Rgb = Rgb([204, 236, 204]);
/// The ground of the plots (white).
pub(crate) const NEUTRAL: Rgb = Rgb([255, 255, 255]);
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

/// Maps a world rectangle onto a square plot area of a canvas.
pub(crate) struct Axes {
    pub x: (f64, f64),
    pub y: (f64, f64),
    /// Top-left pixel of the plot area.
    pub origin: [f64; 2],
    /// Side of the plot area, pixels.
    pub span: f64,
}

/// Room around a plot area for its ticks and labels, pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Margins {
    pub left: usize,
    pub top: usize,
    pub right: usize,
    pub bottom: usize,
}

impl Margins {
    /// The margins [`Axes::annotate`] needs for the world rectangle `x × y`
    /// at text `scale`, with room for a title line above when `titled`.
    pub fn for_axes(x: (f64, f64), y: (f64, f64), scale: usize, titled: bool) -> Margins {
        let widest = |r: (f64, f64)| {
            let (t, step) = text::ticks(r.0, r.1, MAX_TICKS);
            t.iter()
                .map(|v| text::width(&text::tick_label(*v, step), scale))
                .max()
                .unwrap_or(0)
        };
        let h = text::height(scale);
        let tick = TICK as usize;
        Margins {
            left: tick + GAP + widest(y) + GAP + h + GAP,
            // half a y tick label can stand above the top tick
            top: GAP.max(h / 2 + 2) + if titled { h + GAP } else { 0 },
            right: widest(x) / 2 + GAP,
            bottom: tick + GAP + h + GAP + h + GAP,
        }
    }
}

impl Axes {
    /// Axes over `x × y` with a `span²` plot area in the layout cell whose
    /// top-left pixel is `at`, the area starting `m.left` right of and
    /// `m.top` below that pixel.
    pub fn placed(x: (f64, f64), y: (f64, f64), at: [usize; 2], m: Margins, span: usize) -> Axes {
        Axes {
            x,
            y,
            origin: [(at[0] + m.left) as f64, (at[1] + m.top) as f64],
            span: span as f64,
        }
    }
    pub fn px(&self, p: [f64; 2]) -> Px {
        [
            self.origin[0] + (p[0] - self.x.0) / (self.x.1 - self.x.0) * self.span,
            self.origin[1] + (self.y.1 - p[1]) / (self.y.1 - self.y.0) * self.span,
        ]
    }
    pub fn rect(&self, c: &mut Canvas, a: [f64; 2], b: [f64; 2], colour: Rgb) {
        c.rect(self.px(a), self.px(b), colour);
    }
    /// The outline of the world rectangle `a`–`b`.
    pub fn outline(&self, c: &mut Canvas, a: [f64; 2], b: [f64; 2], width: f64, colour: Rgb) {
        outline_px(c, self.px(a), self.px(b), width, colour);
    }
    /// The outline of a world circle.
    pub fn circle(&self, c: &mut Canvas, centre: [f64; 2], r: f64, width: f64, colour: Rgb) {
        let n = 64;
        let at = |k: usize| {
            let t = 2.0 * PI * k as f64 / n as f64;
            self.px([centre[0] + r * t.cos(), centre[1] + r * t.sin()])
        };
        for k in 0..n {
            c.capsule(at(k), at(k + 1), width, colour);
        }
    }
    pub fn frame(&self, c: &mut Canvas) {
        self.outline(c, [self.x.0, self.y.0], [self.x.1, self.y.1], 0.75, FRAME);
    }

    /// Ticks with their values on the bottom and left edges, and the axis
    /// labels, in the margins of [`Margins::for_axes`] (same `scale`).
    pub fn annotate(&self, c: &mut Canvas, labels: (&str, &str), scale: usize) {
        let h = text::height(scale) as f64;
        let gap = GAP as f64;
        let (xt, xs) = text::ticks(self.x.0, self.x.1, MAX_TICKS);
        let below = self.origin[1] + self.span;
        for t in &xt {
            let [px, _] = self.px([*t, self.y.0]);
            c.capsule([px, below], [px, below + TICK], 0.6, INK);
            let l = text::tick_label(*t, xs);
            let w = text::width(&l, scale) as f64;
            let left = (px - w / 2.0).round();
            text::draw(c, left, below + TICK + gap, &l, scale, Dir::Right, INK);
        }
        let (yt, ys) = text::ticks(self.y.0, self.y.1, MAX_TICKS);
        let mut widest = 0.0f64;
        for t in &yt {
            let [_, py] = self.px([self.x.0, *t]);
            let x0 = self.origin[0];
            c.capsule([x0 - TICK, py], [x0, py], 0.6, INK);
            let l = text::tick_label(*t, ys);
            let w = text::width(&l, scale) as f64;
            widest = widest.max(w);
            let top = (py - h / 2.0).round();
            text::draw(c, x0 - TICK - gap - w, top, &l, scale, Dir::Right, INK);
        }
        let (xl, yl) = labels;
        let centre = self.origin[0] + self.span / 2.0;
        let wx = text::width(xl, scale) as f64;
        let y_label = below + TICK + gap + h + gap;
        text::draw(
            c,
            (centre - wx / 2.0).round(),
            y_label,
            xl,
            scale,
            Dir::Right,
            INK,
        );
        let wy = text::width(yl, scale) as f64;
        let x_label = self.origin[0] - TICK - gap - widest - gap - h;
        let middle = self.origin[1] + self.span / 2.0;
        text::draw(
            c,
            x_label,
            (middle + wy / 2.0).round(),
            yl,
            scale,
            Dir::Up,
            INK,
        );
    }
}

/// The outline of the pixel rectangle with corners `a` and `b`.
pub(crate) fn outline_px(c: &mut Canvas, a: Px, b: Px, width: f64, colour: Rgb) {
    let ([x0, y0], [x1, y1]) = (a, b);
    for (p, q) in [
        ([x0, y0], [x1, y0]),
        ([x1, y0], [x1, y1]),
        ([x1, y1], [x0, y1]),
        ([x0, y1], [x0, y0]),
    ] {
        c.capsule(p, q, width, colour);
    }
}

/// Paints every pixel outside the plot areas of `areas` `colour`: what a
/// drawing spilled over the margins (a trajectory leaving the plane, a set
/// larger than a narrow grid's range) goes, and the ticks and labels drawn
/// next land on a clean ground.
pub(crate) fn clear_outside(buf: &mut [u8], width: usize, areas: &[Axes], colour: Rgb) {
    let rects: Vec<[usize; 4]> = areas
        .iter()
        .map(|a| {
            let (x0, y0) = (a.origin[0].floor().max(0.0), a.origin[1].floor().max(0.0));
            let (x1, y1) = ((a.origin[0] + a.span).ceil(), (a.origin[1] + a.span).ceil());
            [
                x0 as usize,
                y0 as usize,
                x1.max(0.0) as usize,
                y1.max(0.0) as usize,
            ]
        })
        .collect();
    if width == 0 {
        return;
    }
    for (k, px) in buf.chunks_exact_mut(3).enumerate() {
        let (x, y) = (k % width, k / width);
        if !rects
            .iter()
            .any(|r| x >= r[0] && x < r[2] && y >= r[1] && y < r[3])
        {
            px.copy_from_slice(&colour.0);
        }
    }
}

/// The axis labels of `env`'s state plane: (x, y).
pub(crate) fn axis_labels(env: &Env) -> (&'static str, &'static str) {
    match env {
        Env::Pendulum(_) => ("θ (rad)", "dθ/dt (rad/s)"),
        Env::Dubins(_) => ("x (m)", "y (m)"),
    }
}

/// The world rectangle of `env`'s state plane: (x range, y range).
fn plane_ranges(env: &Env) -> ((f64, f64), (f64, f64)) {
    match env {
        Env::Pendulum(_) => {
            let th = psets::THETA_DOT_MAX;
            ((-PI, PI), (-th, th))
        }
        Env::Dubins(p) => {
            let a = p.arena_half;
            ((-a, a), (-a, a))
        }
    }
}

/// A scalar field sampled on a regular grid over a state plane: `values[i *
/// ny + j]` at `(x.0 + i·dx, y.0 + j·dy)`, `nx, ny >= 2`.
pub(crate) struct Field<'a> {
    pub values: &'a [f64],
    pub nx: usize,
    pub ny: usize,
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Field<'_> {
    fn at(&self, i: usize, j: usize) -> f64 {
        self.values[i * self.ny + j]
    }
    fn point(&self, i: f64, j: f64) -> [f64; 2] {
        [
            self.x.0 + i * (self.x.1 - self.x.0) / (self.nx - 1) as f64,
            self.y.0 + j * (self.y.1 - self.y.0) / (self.ny - 1) as f64,
        ]
    }

    /// Segments of the zero level set `{v = 0}` (marching squares, linear
    /// interpolation along cell edges; squares with a non-finite corner are
    /// skipped), in world coordinates.
    pub fn zero_level(&self) -> Vec<([f64; 2], [f64; 2])> {
        let mut out = Vec::new();
        if self.nx < 2 || self.ny < 2 || self.values.len() != self.nx * self.ny {
            return out;
        }
        for i in 0..self.nx - 1 {
            for j in 0..self.ny - 1 {
                let c = [
                    (0.0, 0.0, self.at(i, j)),
                    (1.0, 0.0, self.at(i + 1, j)),
                    (1.0, 1.0, self.at(i + 1, j + 1)),
                    (0.0, 1.0, self.at(i, j + 1)),
                ];
                if c.iter().any(|v| !v.2.is_finite()) {
                    continue;
                }
                let mut cross = Vec::with_capacity(4);
                for k in 0..4 {
                    let (a, b) = (c[k], c[(k + 1) % 4]);
                    if (a.2 <= 0.0) != (b.2 <= 0.0) {
                        let t = a.2 / (a.2 - b.2);
                        let t = if t.is_finite() {
                            t.clamp(0.0, 1.0)
                        } else {
                            0.5
                        };
                        cross.push(self.point(
                            i as f64 + a.0 + t * (b.0 - a.0),
                            j as f64 + a.1 + t * (b.1 - a.1),
                        ));
                    }
                }
                for pair in cross.chunks_exact(2) {
                    out.push((pair[0], pair[1]));
                }
            }
        }
        out
    }
}

/// Draws the zero level set of `b` on `c`.
pub(crate) fn draw_zero_level(c: &mut Canvas, axes: &Axes, b: &Field, colour: Rgb) {
    for (p, q) in b.zero_level() {
        c.capsule(axes.px(p), axes.px(q), 1.0, colour);
    }
}

/// Colour of the zero level set of B.
pub(crate) const LEVEL: Rgb = Rgb([0, 0, 0]);

/// Draws the trajectories `(states of each episode, flat (T+1, dim))` of
/// `env` over its state plane (a `PLOT_SIZE²` plot area with ticks and axis
/// labels around it), with the zero level set of B when `level` is given;
/// returns `(width, height, RGB8 bytes)`.
pub fn state_plane(
    env: &Env,
    episodes: &[&[f64]],
    level: Option<&Field>,
) -> Result<(usize, usize, Vec<u8>), SimError> {
    let (xr, yr) = plane_ranges(env);
    let m = Margins::for_axes(xr, yr, TEXT_SCALE, false);
    let (w, h) = (m.left + PLOT_SIZE + m.right, m.top + PLOT_SIZE + m.bottom);
    let mut buf = vec![0u8; w * h * 3];
    let mut c = Canvas::new(&mut buf, w, h)?;
    c.fill(NEUTRAL);
    let axes = Axes::placed(xr, yr, [0, 0], m, PLOT_SIZE);
    let dim = env.state_dim();
    let proj: Projection = match env {
        Env::Pendulum(_) => {
            pendulum_background(&mut c, &axes);
            |s| [lcbc_sim::dynamics::wrap_angle(s[0]), s[1]]
        }
        Env::Dubins(p) => {
            dubins_background(&mut c, &axes, p);
            |s| [s[0], s[1]]
        }
    };
    if let Some(b) = level {
        draw_zero_level(&mut c, &axes, b, LEVEL);
    }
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
    // a trajectory leaving the plane (|θ̇| > 3.5) does not cross the labels
    clear_outside(&mut buf, w, std::slice::from_ref(&axes), NEUTRAL);
    let mut c = Canvas::new(&mut buf, w, h)?;
    axes.frame(&mut c);
    axes.annotate(&mut c, axis_labels(env), TEXT_SCALE);
    Ok((w, h, buf))
}

fn pendulum_background(c: &mut Canvas, axes: &Axes) {
    let th = psets::THETA_DOT_MAX;
    let [sa, sb] = psets::SAFE_BOX_HALF;
    let [ca, cb] = psets::C_HALF;
    axes.rect(c, [-PI, -th], [PI, th], U_FILL);
    axes.rect(c, [-sa, -sb], [sa, sb], NEUTRAL);
    axes.rect(c, [-ca, -cb], [ca, cb], C_FILL);
    c.capsule(axes.px([-PI, 0.0]), axes.px([PI, 0.0]), 0.5, AXIS);
    c.capsule(axes.px([0.0, -th]), axes.px([0.0, th]), 0.5, AXIS);
}

fn dubins_background(c: &mut Canvas, axes: &Axes, p: &DubinsParams) {
    let a = p.arena_half;
    let (i, u) = (dsets::C_INNER_HALF, dsets::U_HALF);
    axes.rect(c, [-a, -a], [a, a], C_FILL);
    axes.rect(c, [-i, -i], [i, i], NEUTRAL);
    axes.rect(c, [-u, -u], [u, u], U_FILL);
    let scale = axes.span / (2.0 * a);
    c.disc(
        axes.px([0.0, 0.0]),
        p.obstacle_radius * scale,
        Rgb([225, 150, 150]),
    );
    c.disc(axes.px(p.goal), p.goal_radius * scale, Rgb([60, 170, 60]));
}

#[cfg(test)]
mod tests {
    use super::*;
    use lcbc_sim::EnvId;

    #[test]
    fn draws_trajectories_over_the_sets() {
        for id in EnvId::ALL {
            let env = Env::new(id);
            let (w, h, empty) = state_plane(&env, &[], None).unwrap();
            let states = match id {
                EnvId::Pendulum => vec![2.0, 2.0, 1.0, 1.0, 0.0, 0.0],
                EnvId::Dubins => vec![-1.2, -1.2, 0.0, -1.0, 1.0, 0.0, 1.0, 1.0, 0.0],
            };
            let (_, _, drawn) = state_plane(&env, &[&states], None).unwrap();
            assert!(w > PLOT_SIZE && h > PLOT_SIZE);
            assert_eq!(drawn.len(), w * h * 3);
            assert_ne!(empty, drawn);
            let (xl, yl) = axis_labels(&env);
            assert!(text::drawable(xl) && text::drawable(yl));
            // ink left of and below the plot area: the ticks and labels
            let m = Margins::for_axes(
                plane_ranges(&env).0,
                plane_ranges(&env).1,
                TEXT_SCALE,
                false,
            );
            let dark = |x0: usize, x1: usize, y0: usize, y1: usize| {
                (y0..y1).any(|y| (x0..x1).any(|x| drawn[(y * w + x) * 3] < 100))
            };
            // left of the tick marks and below them: the labels' text
            let t = TICK as usize + 2;
            assert!(dark(0, m.left - t, m.top, m.top + PLOT_SIZE));
            assert!(dark(m.left, m.left + PLOT_SIZE, m.top + PLOT_SIZE + t, h));
            // nothing is cut at the image's edges
            assert!(!dark(0, w, 0, 1) && !dark(0, w, h - 1, h));
            assert!(!dark(0, 1, 0, h) && !dark(w - 1, w, 0, h));
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod clip_tests {
    use super::*;

    #[test]
    fn a_trajectory_leaving_the_plane_does_not_cross_the_labels() {
        let env = Env::new(lcbc_sim::EnvId::Pendulum);
        // θ̇ from 0 down to -6, past the plane's -3.5
        let states: Vec<f64> = (0..=12).flat_map(|k| [0.5, -0.5 * k as f64]).collect();
        let (w, h, buf) = state_plane(&env, &[&states], None).unwrap();
        let (xr, yr) = plane_ranges(&env);
        let m = Margins::for_axes(xr, yr, TEXT_SCALE, false);
        let Rgb(blue) = PALETTE[0];
        let is_line = |x: usize, y: usize| buf[(y * w + x) * 3..(y * w + x) * 3 + 3] == blue;
        let below = m.top + PLOT_SIZE + 1;
        assert!((m.top..below).any(|y| (0..w).any(|x| is_line(x, y))));
        assert!((below..h).all(|y| (0..w).all(|x| !is_line(x, y))));
    }
}

#[cfg(test)]
mod level_tests {
    use super::*;

    #[test]
    #[allow(clippy::unwrap_used)]
    fn zero_level_of_a_circle_lies_on_the_circle() {
        let n = 41;
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let x = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
                let y = -1.0 + 2.0 * j as f64 / (n - 1) as f64;
                v.push(x * x + y * y - 0.25);
            }
        }
        let f = Field {
            values: &v,
            nx: n,
            ny: n,
            x: (-1.0, 1.0),
            y: (-1.0, 1.0),
        };
        let segs = f.zero_level();
        assert!(segs.len() > 20);
        for (p, q) in segs {
            for r in [p, q] {
                assert!(((r[0] * r[0] + r[1] * r[1]).sqrt() - 0.5).abs() < 0.01);
            }
        }
    }
}
