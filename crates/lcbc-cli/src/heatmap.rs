//! Heatmaps of `verify`: a scalar per grid cell over the state plane, in a
//! diverging colour map (blue < 0 < red, white at 0, saturated at ±`scale`,
//! grey for non-finite values), with the sets outlined (C green, U red) and
//! the zero level set of B in black. Drawn with lcbc-sim's [`Canvas`]; no
//! plotting library.
//!
//! Pendulum: one panel, θ (x axis) × θ̇ (y axis). Dubins: one panel per grid
//! heading (x × y), laid out left to right, top to bottom in heading order,
//! with the heading drawn as an arrow in the panel's corner.

use crate::plot::{draw_zero_level, Axes, Field, LEVEL};
use lcbc_sim::render::{Canvas, Rgb};
use lcbc_sim::sets::{dubins as dsets, pendulum as psets};
use lcbc_sim::{Env, SimError};

const NAN_GREY: Rgb = Rgb([150, 150, 150]);
const C_LINE: Rgb = Rgb([20, 140, 20]);
const U_LINE: Rgb = Rgb([200, 30, 30]);
const BLUE: [f64; 3] = [40.0, 70.0, 190.0];
const RED: [f64; 3] = [190.0, 20.0, 35.0];

/// Diverging colour of `v` at saturation `scale > 0`.
pub fn colour(v: f64, scale: f64) -> Rgb {
    if !v.is_finite() {
        return NAN_GREY;
    }
    let t = (v / scale).clamp(-1.0, 1.0);
    let end = if t < 0.0 { BLUE } else { RED };
    let t = t.abs();
    let mix = |k: usize| (255.0 + (end[k] - 255.0) * t).round() as u8;
    Rgb([mix(0), mix(1), mix(2)])
}

/// The largest finite `|v|` (1 when there is none or it is 0): the colour scale.
pub fn abs_max(values: &[f64]) -> f64 {
    let m = values
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if m > 0.0 {
        m
    } else {
        1.0
    }
}

/// One panel: `values` and `b` over the plane (same grid), and for Dubins the heading.
pub struct Panel<'a> {
    /// The plotted quantity.
    pub values: Field<'a>,
    /// B on the same grid, for the zero level set.
    pub b: Field<'a>,
    /// Heading of a Dubins panel, rad.
    pub heading: Option<f64>,
}

/// Renders `panels` (each `side²` pixels) into one RGB8 image of
/// `cols × rows` panels; returns `(width, height, bytes)`.
pub fn render(
    env: &Env,
    panels: &[Panel],
    side: usize,
    scale: f64,
) -> Result<(usize, usize, Vec<u8>), SimError> {
    let cols = match panels.len() {
        0 | 1 => 1,
        2..=4 => 2,
        5..=9 => 3,
        _ => 4,
    };
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (cols * side, rows * side);
    let mut buf = vec![255u8; w * h * 3];
    let margin = (side as f64 * 0.04).round().max(4.0);
    let span = side as f64 - 2.0 * margin;
    for (k, p) in panels.iter().enumerate() {
        let (px0, py0) = ((k % cols) * side, (k / cols) * side);
        let axes = Axes {
            x: p.values.x,
            y: p.values.y,
            origin: [px0 as f64 + margin, py0 as f64 + margin],
            span,
        };
        paint_cells(&mut buf, w, &axes, &p.values, scale);
        let mut c = Canvas::new(&mut buf, w, h)?;
        outline_sets(&mut c, &axes, env);
        draw_zero_level(&mut c, &axes, &p.b, LEVEL);
        if let Some(th) = p.heading {
            let (x0, x1, y1) = (axes.x.0, axes.x.1, axes.y.1);
            let r = 0.08 * (x1 - x0);
            let centre = [x0 + 1.4 * r, y1 - 1.4 * r];
            let tip = [centre[0] + r * th.cos(), centre[1] + r * th.sin()];
            c.capsule(axes.px(centre), axes.px(tip), 1.5, Rgb([0, 0, 0]));
            c.disc(axes.px(tip), 3.0, Rgb([0, 0, 0]));
        }
        axes.frame(&mut c);
    }
    Ok((w, h, buf))
}

/// Fills the plot area: every pixel takes the colour of its nearest grid point.
fn paint_cells(buf: &mut [u8], width: usize, axes: &Axes, f: &Field, scale: f64) {
    let (ox, oy, span) = (axes.origin[0], axes.origin[1], axes.span);
    let x0 = ox.round() as usize;
    let y0 = oy.round() as usize;
    let n = span.round() as usize;
    for py in y0..y0 + n {
        // pixel centre to [0, 1] along the axis; y runs downwards
        let v = 1.0 - ((py as f64 + 0.5 - oy) / span).clamp(0.0, 1.0);
        let j = (v * (f.ny - 1) as f64).round() as usize;
        for px in x0..x0 + n {
            let u = ((px as f64 + 0.5 - ox) / span).clamp(0.0, 1.0);
            let i = (u * (f.nx - 1) as f64).round() as usize;
            let val = f.values.get(i * f.ny + j).copied().unwrap_or(f64::NAN);
            let Rgb(rgb) = colour(val, scale);
            let o = (py * width + px) * 3;
            if let Some(dst) = buf.get_mut(o..o + 3) {
                dst.copy_from_slice(&rgb);
            }
        }
    }
}

fn outline_sets(c: &mut Canvas, axes: &Axes, env: &Env) {
    match env {
        Env::Pendulum(_) => {
            let [ca, cb] = psets::C_HALF;
            let [sa, sb] = psets::SAFE_BOX_HALF;
            axes.outline(c, [-ca, -cb], [ca, cb], 1.2, C_LINE);
            // U is everything outside the safe box
            axes.outline(c, [-sa, -sb], [sa, sb], 1.2, U_LINE);
        }
        Env::Dubins(p) => {
            let (i, u) = (dsets::C_INNER_HALF, dsets::U_HALF);
            // C is the arena outside the inner square; U the central square
            axes.outline(c, [-i, -i], [i, i], 1.2, C_LINE);
            axes.outline(c, [-u, -u], [u, u], 1.2, U_LINE);
            axes.circle(c, [0.0, 0.0], p.obstacle_radius, 0.8, U_LINE);
            axes.circle(c, p.goal, p.goal_radius, 0.8, C_LINE);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use lcbc_sim::EnvId;

    #[test]
    fn colour_map_is_diverging() {
        assert_eq!(colour(0.0, 1.0), Rgb([255, 255, 255]));
        assert_eq!(colour(-5.0, 1.0), Rgb([40, 70, 190]));
        assert_eq!(colour(1.0, 1.0), Rgb([190, 20, 35]));
        assert_eq!(colour(f64::NAN, 1.0), NAN_GREY);
        assert_eq!(abs_max(&[f64::NAN, -3.0, 2.0]), 3.0);
        assert_eq!(abs_max(&[]), 1.0);
    }

    #[test]
    fn renders_panels() {
        let v: Vec<f64> = (0..25).map(|k| k as f64 - 12.0).collect();
        let f = || Field {
            values: &v,
            nx: 5,
            ny: 5,
            x: (-1.0, 1.0),
            y: (-1.0, 1.0),
        };
        for id in EnvId::ALL {
            let env = Env::new(id);
            let panels: Vec<Panel> = (0..3)
                .map(|k| Panel {
                    values: f(),
                    b: f(),
                    heading: Some(k as f64),
                })
                .collect();
            let (w, h, buf) = render(&env, &panels, 100, 12.0).unwrap();
            assert_eq!((w, h), (200, 200));
            assert_eq!(buf.len(), w * h * 3);
        }
    }
}
