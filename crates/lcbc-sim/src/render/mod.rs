//! The rasteriser: anti-aliased RGB8 frames, deterministic to the bit.
//!
//! Frames are square, row-major, top row first, 3 bytes per pixel, of any size
//! in [`MIN_FRAME_SIZE`]`..=`[`MAX_FRAME_SIZE`]. Pixel `(i, j)` (column, row)
//! covers `[i, i+1) × [j, j+1)` in *pixel coordinates* (x right, y down);
//! each scene module has its own `pixel_from_world` map.
//!
//! Anti-aliasing is analytic: each primitive has a signed distance `d` (in
//! pixels) from a pixel's centre to its outline, and the pixel's coverage is
//! `clamp(0.5 - d, 0, 1)`, the exact area of a straight edge crossing a unit
//! pixel along its axes and a close approximation for edges at any other
//! angle. Only the pixels within half a pixel of a primitive are visited
//! (row spans are computed in closed form), so the cost of a frame is a
//! background fill plus the primitives' area.
//!
//! Determinism: only IEEE-754 `+ - * / sqrt` and floor are used per pixel and
//! blending is integer, so a frame is the same bytes on every machine; the
//! scene's trigonometry goes through `libm`, never the platform's math
//! library. There is no global state: [`Canvas`] borrows the caller's buffer.
//! The frame shows the state only, never the last action.

pub mod dubins;
pub mod pendulum;

use crate::error::{Result, SimError};

/// Smallest supported frame side, pixels.
pub const MIN_FRAME_SIZE: usize = 16;
/// Largest supported frame side, pixels.
pub const MAX_FRAME_SIZE: usize = 4096;

/// Bytes in one square RGB8 frame of side `size`.
pub fn frame_len(size: usize) -> usize {
    size * size * 3
}

/// Checks a frame side is supported.
pub fn check_size(size: usize) -> Result<()> {
    if (MIN_FRAME_SIZE..=MAX_FRAME_SIZE).contains(&size) {
        Ok(())
    } else {
        Err(SimError::FrameSize {
            size,
            min: MIN_FRAME_SIZE,
            max: MAX_FRAME_SIZE,
        })
    }
}

/// An 8-bit RGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub [u8; 3]);

/// A point in pixel coordinates (x right, y down).
pub type Px = [f64; 2];

/// A drawing surface over a caller-owned RGB8 buffer of `width × height`
/// pixels.
pub struct Canvas<'a> {
    buf: &'a mut [u8],
    width: usize,
    height: usize,
}

impl<'a> Canvas<'a> {
    /// Wraps `buf`, which must hold exactly `width * height * 3` bytes.
    pub fn new(buf: &'a mut [u8], width: usize, height: usize) -> Result<Self> {
        let expected = width.checked_mul(height).and_then(|n| n.checked_mul(3));
        if expected != Some(buf.len()) || width == 0 || height == 0 {
            return Err(SimError::Shape {
                what: "canvas buffer",
                expected: format!("{width}×{height}×3 bytes (width, height > 0)"),
                got: format!("{} bytes", buf.len()),
            });
        }
        Ok(Canvas { buf, width, height })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Paints every pixel `colour`.
    pub fn fill(&mut self, colour: Rgb) {
        let [r, g, b] = colour.0;
        if r == g && g == b {
            self.buf.fill(r);
            return;
        }
        let row = self.width * 3;
        let (first, rest) = self.buf.split_at_mut(row);
        for px in first.chunks_exact_mut(3) {
            px.copy_from_slice(&colour.0);
        }
        for dst in rest.chunks_exact_mut(row) {
            dst.copy_from_slice(first);
        }
    }

    /// Copies a whole frame of the same size (a pre-rendered background).
    pub fn copy_from(&mut self, other: &[u8]) -> Result<()> {
        if other.len() != self.buf.len() {
            return Err(SimError::Shape {
                what: "background",
                expected: format!("{} bytes", self.buf.len()),
                got: format!("{} bytes", other.len()),
            });
        }
        self.buf.copy_from_slice(other);
        Ok(())
    }

    /// A filled disc.
    pub fn disc(&mut self, centre: Px, radius: f64, colour: Rgb) {
        let pad = radius + 0.5;
        let span = |y: f64| disc_span(centre, pad, y);
        let sdf = |x: f64, y: f64| {
            let (dx, dy) = (x - centre[0], y - centre[1]);
            (dx * dx + dy * dy).sqrt() - radius
        };
        self.shade(centre[1] - pad, centre[1] + pad, span, sdf, colour);
    }

    /// A filled capsule: all points within `radius` of the segment `a`–`b`
    /// (a thick line with round caps).
    pub fn capsule(&mut self, a: Px, b: Px, radius: f64, colour: Rgb) {
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        if len2 <= 1e-18 || !len2.is_finite() {
            self.disc(a, radius, colour);
            return;
        }
        let inv_len2 = 1.0 / len2;
        let inv_len = len2.sqrt().recip();
        // Along the segment, t(x) = t0(y) + x·t_slope, with t ∈ [0, 1] on it;
        // across it, n(x) = n0(y) + x·n_slope, the signed distance.
        let t_slope = Slope::new(d[0] * inv_len2);
        let n_slope = Slope::new(-d[1] * inv_len);
        let pad = radius + 0.5;
        let span = |y: f64| {
            let mut acc = Span::empty();
            acc.union(disc_span(a, pad, y));
            acc.union(disc_span(b, pad, y));
            let t0 = ((y - a[1]) * d[1] - a[0] * d[0]) * inv_len2;
            let n0 = ((y - a[1]) * d[0] + a[0] * d[1]) * inv_len;
            let along = linear_interval(t0, t_slope, 0.0, 1.0);
            let across = linear_interval(n0, n_slope, -pad, pad);
            if let (Some(p), Some(q)) = (along, across) {
                acc.union(intersect(p, q));
            }
            acc.get()
        };
        let sdf = |x: f64, y: f64| {
            let (px, py) = (x - a[0], y - a[1]);
            let t = (px * d[0] + py * d[1]) * inv_len2;
            if (0.0..=1.0).contains(&t) {
                // beside the segment: the distance to its line, no square root
                return (px * d[1] - py * d[0]).abs() * inv_len - radius;
            }
            let h = t.clamp(0.0, 1.0);
            let (ex, ey) = (px - h * d[0], py - h * d[1]);
            (ex * ex + ey * ey).sqrt() - radius
        };
        let top = a[1].min(b[1]) - pad;
        let bottom = a[1].max(b[1]) + pad;
        self.shade(top, bottom, span, sdf, colour);
    }

    /// A filled convex polygon (vertices in either winding order, at most 8).
    /// Fewer than 3 vertices, more than 8, or a degenerate polygon draws
    /// nothing.
    pub fn convex(&mut self, vertices: &[Px], colour: Rgb) {
        let n = vertices.len();
        if !(3..=8).contains(&n) || vertices.iter().flatten().any(|v| !v.is_finite()) {
            return;
        }
        let area2: f64 = (0..n)
            .map(|k| {
                let (p, q) = (vertices[k], vertices[(k + 1) % n]);
                p[0] * q[1] - q[0] * p[1]
            })
            .sum();
        if area2.abs() < 1e-12 {
            return;
        }
        // outward unit normals (nx, ny) and offsets: sd = nx*x + ny*y - off
        let sign = if area2 > 0.0 { 1.0 } else { -1.0 };
        let mut edges = [[0.0f64; 3]; 8];
        let mut slopes = [Slope::new(0.0); 8];
        for k in 0..n {
            let (p, q) = (vertices[k], vertices[(k + 1) % n]);
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = (ex * ex + ey * ey).sqrt();
            if len < 1e-12 {
                return;
            }
            let (nx, ny) = (sign * ey / len, -sign * ex / len);
            edges[k] = [nx, ny, nx * p[0] + ny * p[1]];
            slopes[k] = Slope::new(nx);
        }
        let edges = &edges[..n];
        let slopes = &slopes[..n];
        let span = |y: f64| {
            let mut lo = f64::NEG_INFINITY;
            let mut hi = f64::INFINITY;
            for (e, slope) in edges.iter().zip(slopes) {
                // e0*x + e1*y - e2 <= 0.5
                let (l, h) = linear_interval(e[1] * y - e[2], *slope, f64::NEG_INFINITY, 0.5)?;
                lo = lo.max(l);
                hi = hi.min(h);
            }
            (lo <= hi).then_some((lo, hi))
        };
        let sdf = |x: f64, y: f64| {
            edges
                .iter()
                .map(|e| e[0] * x + e[1] * y - e[2])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let top = vertices.iter().map(|v| v[1]).fold(f64::INFINITY, f64::min) - 0.5;
        let bottom = vertices
            .iter()
            .map(|v| v[1])
            .fold(f64::NEG_INFINITY, f64::max)
            + 0.5;
        self.shade(top, bottom, span, sdf, colour);
    }

    /// A filled axis-aligned rectangle from corner `a` to corner `b`.
    pub fn rect(&mut self, a: Px, b: Px, colour: Rgb) {
        let (x0, x1) = (a[0].min(b[0]), a[0].max(b[0]));
        let (y0, y1) = (a[1].min(b[1]), a[1].max(b[1]));
        self.convex(&[[x0, y0], [x1, y0], [x1, y1], [x0, y1]], colour);
    }

    /// Visits the pixels whose centres lie in rows `[top, bottom]` and in
    /// each row's span, blending `colour` by the coverage from `sdf`.
    ///
    /// `span(y)` is the row's x-interval of the shape grown by half a pixel.
    /// Shapes are convex, so along a row the coverage rises to 1, stays, and
    /// falls: each row is shaded inwards from both ends until a fully covered
    /// pixel, and the run between is painted without evaluating `sdf`.
    fn shade(
        &mut self,
        top: f64,
        bottom: f64,
        span: impl Fn(f64) -> Option<(f64, f64)>,
        sdf: impl Fn(f64, f64) -> f64,
        colour: Rgb,
    ) {
        let Some((j0, j1)) = pixel_range(top, bottom, self.height) else {
            return;
        };
        let c = colour.0.map(u32::from);
        let stride = self.width * 3;
        // 16 pixels of the colour, to paint fully covered runs 48 bytes at a time
        let mut run = [0u8; 48];
        for px in run.chunks_exact_mut(3) {
            px.copy_from_slice(&colour.0);
        }
        // Blends one pixel; returns whether it is fully covered.
        let blend = |px: &mut [u8], d: f64| -> bool {
            let cov = (0.5 - d).clamp(0.0, 1.0);
            let a = (cov * 255.0 + 0.5) as u32;
            if a >= 255 {
                px.copy_from_slice(&colour.0);
                return true;
            }
            if a > 0 {
                for k in 0..3 {
                    let v = (u32::from(px[k]) * (255 - a) + c[k] * a + 127) / 255;
                    px[k] = v as u8;
                }
            }
            false
        };
        for j in j0..j1 {
            let y = j as f64 + 0.5;
            let Some((xa, xb)) = span(y) else { continue };
            let Some((i0, i1)) = pixel_range(xa, xb, self.width) else {
                continue;
            };
            let row = &mut self.buf[j * stride..(j + 1) * stride];
            let mut lo = i0;
            while lo < i1 && !blend(&mut row[lo * 3..lo * 3 + 3], sdf(lo as f64 + 0.5, y)) {
                lo += 1;
            }
            if lo == i1 {
                continue;
            }
            let mut hi = i1;
            while hi > lo + 1
                && !blend(
                    &mut row[(hi - 1) * 3..hi * 3],
                    sdf((hi - 1) as f64 + 0.5, y),
                )
            {
                hi -= 1;
            }
            let mut solid = row[lo * 3..hi * 3].chunks_exact_mut(48);
            for block in &mut solid {
                block.copy_from_slice(&run);
            }
            let rest = solid.into_remainder();
            let n = rest.len();
            rest.copy_from_slice(&run[..n]);
        }
    }
}

/// `floor` for |x| < 2^52 without a libm call (the x86-64 baseline has no
/// rounding instruction); exact, so it changes no pixel.
fn floor_fast(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Pixel indices whose centres `k + 0.5` lie in `[lo, hi]`, clipped to `0..n`.
fn pixel_range(lo: f64, hi: f64, n: usize) -> Option<(usize, usize)> {
    if !(lo.is_finite() && hi.is_finite()) || hi < lo {
        // NaN or infinite extents: draw nothing rather than loop forever.
        return None;
    }
    const FAR: f64 = 1e15;
    let first = (-floor_fast(-(lo - 0.5).clamp(-FAR, FAR))).max(0.0);
    let last = floor_fast((hi - 0.5).clamp(-FAR, FAR)).min(n as f64 - 1.0);
    if last < first {
        return None;
    }
    Some((first as usize, last as usize + 1))
}

/// The `x` interval of a disc at row `y`.
fn disc_span(c: Px, r: f64, y: f64) -> Option<(f64, f64)> {
    let dy = y - c[1];
    let h2 = r * r - dy * dy;
    if h2 < 0.0 {
        return None;
    }
    let h = h2.sqrt();
    Some((c[0] - h, c[0] + h))
}

/// A slope with its reciprocal, computed once per shape rather than per row.
#[derive(Clone, Copy)]
struct Slope {
    value: f64,
    inv: f64,
}

impl Slope {
    fn new(value: f64) -> Self {
        Slope {
            value,
            inv: value.recip(),
        }
    }
}

/// `{x : lo <= c0 + slope·x <= hi}` as an interval.
fn linear_interval(c0: f64, slope: Slope, lo: f64, hi: f64) -> Option<(f64, f64)> {
    if slope.value.abs() < 1e-15 {
        return (lo <= c0 && c0 <= hi).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let (a, b) = ((lo - c0) * slope.inv, (hi - c0) * slope.inv);
    Some(if a <= b { (a, b) } else { (b, a) })
}

fn intersect(p: (f64, f64), q: (f64, f64)) -> Option<(f64, f64)> {
    let (lo, hi) = (p.0.max(q.0), p.1.min(q.1));
    (lo <= hi).then_some((lo, hi))
}

/// The hull of several intervals (exact for convex shapes).
struct Span(Option<(f64, f64)>);

impl Span {
    fn empty() -> Self {
        Span(None)
    }
    fn union(&mut self, other: Option<(f64, f64)>) {
        if let Some((lo, hi)) = other {
            self.0 = Some(match self.0 {
                None => (lo, hi),
                Some((a, b)) => (a.min(lo), b.max(hi)),
            });
        }
    }
    fn get(&self) -> Option<(f64, f64)> {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WHITE: Rgb = Rgb([255, 255, 255]);
    const BLACK: Rgb = Rgb([0, 0, 0]);

    fn ink(buf: &[u8]) -> f64 {
        // total "blackness" in pixels
        buf.chunks_exact(3)
            .map(|p| (255 - p[0] as u32) as f64 / 255.0)
            .sum()
    }

    #[test]
    fn canvas_rejects_wrong_buffers() {
        let mut buf = vec![0u8; 10];
        assert!(Canvas::new(&mut buf, 2, 2).is_err());
        let mut empty: Vec<u8> = vec![];
        assert!(Canvas::new(&mut empty, 0, 0).is_err());
    }

    #[test]
    fn disc_area_is_close_to_pi_r2() {
        let mut buf = vec![0u8; 64 * 64 * 3];
        let mut c = Canvas::new(&mut buf, 64, 64).unwrap();
        c.fill(WHITE);
        c.disc([31.3, 30.7], 10.0, BLACK);
        let area = ink(&buf);
        assert!((area - std::f64::consts::PI * 100.0).abs() < 1.5, "{area}");
    }

    #[test]
    fn capsule_area_matches_formula_at_any_angle() {
        for k in 0..12 {
            let ang = k as f64 * 0.37;
            let mut buf = vec![0u8; 96 * 96 * 3];
            let mut c = Canvas::new(&mut buf, 96, 96).unwrap();
            c.fill(WHITE);
            let (a, b) = (
                [48.0, 48.0],
                [48.0 + 30.0 * ang.cos(), 48.0 + 30.0 * ang.sin()],
            );
            c.capsule(a, b, 3.0, BLACK);
            let expected = 30.0 * 6.0 + std::f64::consts::PI * 9.0;
            let area = ink(&buf);
            assert!(
                (area - expected).abs() < 2.0,
                "angle {ang}: {area} vs {expected}"
            );
        }
    }

    #[test]
    fn convex_area_matches_shoelace() {
        let tri: [[f64; 2]; 3] = [[10.2, 5.1], [50.7, 20.3], [22.9, 55.5]];
        let shoelace: f64 = 0.5
            * ((tri[1][0] - tri[0][0]) * (tri[2][1] - tri[0][1])
                - (tri[2][0] - tri[0][0]) * (tri[1][1] - tri[0][1]))
                .abs();
        for order in [[0, 1, 2], [2, 1, 0]] {
            let mut buf = vec![0u8; 64 * 64 * 3];
            let mut c = Canvas::new(&mut buf, 64, 64).unwrap();
            c.fill(WHITE);
            c.convex(&order.map(|k| tri[k]), BLACK);
            let area = ink(&buf);
            assert!(
                (area - shoelace).abs() < 0.02 * shoelace,
                "{area} vs {shoelace}"
            );
        }
    }

    #[test]
    fn rect_on_pixel_grid_is_exact() {
        let mut buf = vec![0u8; 16 * 16 * 3];
        let mut c = Canvas::new(&mut buf, 16, 16).unwrap();
        c.fill(WHITE);
        c.rect([2.0, 3.0], [6.0, 5.0], BLACK);
        for j in 0..16 {
            for i in 0..16 {
                let inside = (2..6).contains(&i) && (3..5).contains(&j);
                let v = buf[(j * 16 + i) * 3];
                assert_eq!(v, if inside { 0 } else { 255 }, "pixel ({i}, {j})");
            }
        }
    }

    #[test]
    fn shapes_off_canvas_or_non_finite_draw_nothing() {
        let mut buf = vec![0u8; 16 * 16 * 3];
        let mut c = Canvas::new(&mut buf, 16, 16).unwrap();
        c.fill(WHITE);
        c.disc([-50.0, -50.0], 3.0, BLACK);
        c.disc([f64::NAN, 3.0], 3.0, BLACK);
        c.capsule([f64::INFINITY, 0.0], [3.0, 3.0], 1.0, BLACK);
        c.convex(&[[0.0, 0.0], [f64::NAN, 1.0], [1.0, 1.0]], BLACK);
        c.convex(&[[0.0, 0.0], [1.0, 1.0]], BLACK);
        assert!(buf.iter().all(|&v| v == 255));
    }

    #[test]
    fn fill_colour() {
        let mut buf = vec![0u8; 17 * 16 * 3];
        let mut c = Canvas::new(&mut buf, 17, 16).unwrap();
        c.fill(Rgb([1, 2, 3]));
        assert!(buf.chunks_exact(3).all(|p| p == [1, 2, 3]));
    }

    #[test]
    fn sizes() {
        assert!(check_size(15).is_err());
        assert!(check_size(16).is_ok());
        assert!(check_size(4096).is_ok());
        assert!(check_size(4097).is_err());
        assert_eq!(frame_len(64), 64 * 64 * 3);
    }
}
