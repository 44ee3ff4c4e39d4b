//! Heatmaps of `verify`: a scalar per grid cell over the state plane, in a
//! diverging colour map (blue < 0 < red, white at 0, saturated at ±`scale`,
//! grey for non-finite values), with the sets outlined (C green, U red) and
//! the zero level set of B in black. Drawn with lcbc-sim's [`Canvas`]; no
//! plotting library.
//!
//! Pendulum: one panel, θ (x axis) × θ̇ (y axis). Dubins: one panel per grid
//! heading (x × y), laid out left to right, top to bottom in heading order,
//! with the heading as the panel's title and as an arrow in its corner.
//! Each panel has ticks and axis labels; the image has a title and a colour
//! bar with its scale.

use crate::plot::{
    axis_labels, clear_outside, draw_zero_level, outline_px, Axes, Field, Margins, INK, LEVEL,
    NEUTRAL,
};
use crate::text::{self, Dir};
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

/// Scale of the title and colour-bar text.
const TITLE_SCALE: usize = 2;
/// Width of the colour bar, pixels.
const BAR: usize = 16;
/// Gap between the pieces of the layout, pixels.
const GAP: usize = 8;
/// Gap between a Dubins panel's title and its plot area, pixels.
const PANEL_TITLE_GAP: usize = 6;
/// Label of the colour bar's swatch for NaN and ±inf.
const NOT_FINITE: &str = "not finite";

/// Title of the heatmap of B.
pub const TITLE_B: &str = "B(now)";
/// Title of the heatmap of B(next) − α·B(now) under the world model.
pub const TITLE_MARGIN_MODEL: &str = "B(next) − α·B(now), next state from the world model";
/// Title of the heatmap of B(next) − α·B(now) under the true dynamics.
pub const TITLE_MARGIN_TRUE: &str = "B(next) − α·B(now), true next state";

/// Renders `panels` (each a `span²` plot area with its ticks, labels and,
/// for a heading, a title) into one RGB8 image: `title` on top, the panels
/// in rows of up to 4, the colour bar (±`scale`, and the grey of a
/// non-finite value) on the right. Returns `(width, height, bytes)`.
pub fn render(
    env: &Env,
    panels: &[Panel],
    span: usize,
    scale: f64,
    title: &str,
) -> Result<(usize, usize, Vec<u8>), SimError> {
    let cols = match panels.len() {
        0 | 1 => 1,
        2..=4 => 2,
        5..=9 => 3,
        _ => 4,
    };
    let rows = panels.len().div_ceil(cols).max(1);
    // tick text at scale 2 on a large plot area, 1 on the small Dubins panels
    let ts = if span >= 480 { 2 } else { 1 };
    let (xr, yr) = panels
        .first()
        .map_or(((0.0, 1.0), (0.0, 1.0)), |p| (p.values.x, p.values.y));
    let titled = panels.iter().any(|p| p.heading.is_some());
    let m = Margins::for_axes(xr, yr, ts, titled);
    let (cell_w, cell_h) = (m.left + span + m.right, m.top + span + m.bottom);
    let th = text::height(TITLE_SCALE);
    let head = GAP + th + GAP;
    let labels = bar_labels(scale);
    let label_w = labels
        .iter()
        .map(|(_, l)| text::width(l, TITLE_SCALE))
        .chain([text::width(NOT_FINITE, TITLE_SCALE)])
        .max()
        .unwrap_or(0);
    let bar_w = GAP + BAR + GAP + label_w + GAP;
    // room below the bar for the swatch of a non-finite value
    let below = m.top + span + th + GAP + BAR + GAP;
    let (w, h) = (cols * cell_w + bar_w, head + (rows * cell_h).max(below));
    let mut buf = vec![255u8; w * h * 3];
    let place = |k: usize, p: &Panel| {
        let at = [(k % cols) * cell_w, head + (k / cols) * cell_h];
        Axes::placed(p.values.x, p.values.y, at, m, span)
    };
    let areas: Vec<Axes> = panels
        .iter()
        .enumerate()
        .map(|(k, p)| place(k, p))
        .collect();
    for (axes, p) in areas.iter().zip(panels) {
        paint_cells(&mut buf, w, axes, &p.values, scale);
    }
    // what lies inside the plot areas: the sets, the zero level, the heading
    let mut c = Canvas::new(&mut buf, w, h)?;
    for (axes, p) in areas.iter().zip(panels) {
        outline_sets(&mut c, axes, env);
        draw_zero_level(&mut c, axes, &p.b, LEVEL);
        if let Some(th) = p.heading {
            let (x0, x1, y1) = (axes.x.0, axes.x.1, axes.y.1);
            let r = 0.08 * (x1 - x0);
            let centre = [x0 + 1.4 * r, y1 - 1.4 * r];
            let tip = [centre[0] + r * th.cos(), centre[1] + r * th.sin()];
            c.capsule(axes.px(centre), axes.px(tip), 1.5, Rgb([0, 0, 0]));
            c.disc(axes.px(tip), 3.0, Rgb([0, 0, 0]));
        }
    }
    // a set larger than a narrow grid's range spills over: clip it away
    clear_outside(&mut buf, w, &areas, NEUTRAL);
    let bar_x = cols * cell_w + GAP;
    let bar_top = head + m.top;
    paint_bar(&mut buf, w, [bar_x, bar_top], span, scale);
    let mut c = Canvas::new(&mut buf, w, h)?;
    let (g, ink) = (GAP as f64, INK);
    text::draw(&mut c, g, g, title, TITLE_SCALE, Dir::Right, ink);
    for (axes, p) in areas.iter().zip(panels) {
        if let Some(th) = p.heading {
            let top = axes.origin[1] - (text::height(ts) + PANEL_TITLE_GAP) as f64;
            text::draw(
                &mut c,
                axes.origin[0],
                top,
                &heading_label(th),
                ts,
                Dir::Right,
                ink,
            );
        }
        axes.frame(&mut c);
        axes.annotate(&mut c, axis_labels(env), ts);
    }
    // the bar's frame, its value labels and the swatch of a non-finite value
    let (bx0, bx1) = (bar_x as f64, (bar_x + BAR) as f64);
    let (by0, by1) = (bar_top as f64, (bar_top + span) as f64);
    outline_px(&mut c, [bx0, by0], [bx1, by1], 0.5, ink);
    let lx = bx1 + g;
    for (frac, l) in &labels {
        let y = by0 + frac * span as f64;
        c.capsule([bx1, y], [bx1 + 4.0, y], 0.5, ink);
        let top = (y - th as f64 / 2.0).round();
        text::draw(&mut c, lx, top, l, TITLE_SCALE, Dir::Right, ink);
    }
    let sw = by1 + (th + GAP) as f64;
    c.rect([bx0, sw], [bx1, sw + BAR as f64], NAN_GREY);
    let top = (sw + (BAR as f64 - th as f64) / 2.0).round();
    text::draw(&mut c, lx, top, NOT_FINITE, TITLE_SCALE, Dir::Right, ink);
    Ok((w, h, buf))
}

/// The colour bar's labels: (fraction of the bar from its top, text) for
/// +scale, +scale/2, 0, −scale/2 and −scale.
fn bar_labels(scale: f64) -> Vec<(f64, String)> {
    [1.0, 0.5, 0.0, -0.5, -1.0]
        .iter()
        .map(|t| {
            let v = t * scale;
            let l = text::value_label(v);
            let l = if v > 0.0 { format!("+{l}") } else { l };
            ((1.0 - t) / 2.0, l)
        })
        .collect()
}

/// A Dubins panel's title: its heading in degrees, to 0.1°.
fn heading_label(th: f64) -> String {
    let d = format!("{:.1}", th.to_degrees());
    let d = d.strip_suffix(".0").unwrap_or(&d);
    let d = if d == "-0" { "0" } else { d };
    format!("heading {d}°")
}

/// Paints the colour bar: `scale` at the top, `-scale` at the bottom.
fn paint_bar(buf: &mut [u8], width: usize, at: [usize; 2], span: usize, scale: f64) {
    for dy in 0..span {
        let t = 1.0 - 2.0 * (dy as f64 + 0.5) / span as f64;
        let Rgb(rgb) = colour(t * scale, scale);
        for dx in 0..BAR {
            let o = ((at[1] + dy) * width + at[0] + dx) * 3;
            if let Some(dst) = buf.get_mut(o..o + 3) {
                dst.copy_from_slice(&rgb);
            }
        }
    }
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
    fn labels_have_glyphs() {
        let l = bar_labels(0.25);
        let texts: Vec<&str> = l.iter().map(|(_, t)| t.as_str()).collect();
        assert_eq!(texts, ["+0.25", "+0.125", "0", "-0.125", "-0.25"]);
        assert_eq!(heading_label(std::f64::consts::FRAC_PI_4), "heading 45°");
        assert_eq!(heading_label(-std::f64::consts::PI), "heading -180°");
        assert_eq!(
            heading_label(7.0 * std::f64::consts::PI / 8.0),
            "heading 157.5°"
        );
        assert_eq!(heading_label(-1e-12), "heading 0°");
        let all = [NOT_FINITE, TITLE_B, TITLE_MARGIN_MODEL, TITLE_MARGIN_TRUE];
        for t in texts
            .iter()
            .copied()
            .chain(all)
            .chain([heading_label(1.0).as_str()])
        {
            assert!(text::drawable(t), "{t}");
        }
    }

    #[test]
    fn sets_larger_than_a_narrow_grid_do_not_spill() {
        // a narrow grid (a count of 1 gives a range of width 1): the pendulum's
        // safe box (±π/2 × ±1.5) lies just outside the plot area, in its margins
        let v = vec![0.5; 4];
        let f = || Field {
            values: &v,
            nx: 2,
            ny: 2,
            x: (-1.4, 1.4),
            y: (-1.4, 1.4),
        };
        let env = Env::new(EnvId::Pendulum);
        let panel = Panel {
            values: f(),
            b: f(),
            heading: None,
        };
        let (w, h, buf) = render(&env, &[panel], 100, 1.0, TITLE_B).unwrap();
        let m = Margins::for_axes((-1.4, 1.4), (-1.4, 1.4), 1, false);
        let top = GAP + text::height(TITLE_SCALE) + GAP;
        let red = |x: usize, y: usize| {
            let o = (y * w + x) * 3;
            buf[o] > 150 && buf[o + 1] < 90 && buf[o + 2] < 90
        };
        // the panel's cell, up to the colour bar: red only inside the plot area
        for y in 0..h {
            for x in 0..m.left + 100 + m.right {
                let inside = (m.left..m.left + 100).contains(&x)
                    && (top + m.top..top + m.top + 100).contains(&y);
                assert!(inside || !red(x, y), "red at ({x}, {y})");
            }
        }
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
            let (w, h, buf) = render(&env, &panels, 100, 12.0, "B(next) − α·B(now)").unwrap();
            assert!(w > 200 && h > 200);
            assert_eq!(buf.len(), w * h * 3);
            let at = |x: usize, y: usize| {
                [
                    buf[(y * w + x) * 3],
                    buf[(y * w + x) * 3 + 1],
                    buf[(y * w + x) * 3 + 2],
                ]
            };
            // the colour bar, right of the panels: +scale at its top, -scale at its bottom
            let m = Margins::for_axes((-1.0, 1.0), (-1.0, 1.0), 1, true);
            let top = GAP + text::height(TITLE_SCALE) + GAP + m.top;
            let t = |dy: usize| 1.0 - 2.0 * (dy as f64 + 0.5) / 100.0;
            let bar_x = (0..w)
                .rev()
                .find(|&x| at(x, top + 25) == colour(t(25) * 12.0, 12.0).0)
                .unwrap();
            assert!(bar_x > 2 * (m.left + 100));
            assert_eq!(at(bar_x, top + 75), colour(t(75) * 12.0, 12.0).0);
        }
    }
}
