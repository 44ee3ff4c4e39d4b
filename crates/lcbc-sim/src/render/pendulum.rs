//! The pendulum scene: a white background, the rod from the pivot at the
//! frame's centre to its tip, and the axle. The world window is `±2.2 l` in
//! both axes, so the rod keeps the same size in pixels whatever `l` is.

use super::{check_size, frame_len, Canvas, Px, Rgb};
use crate::dynamics::pendulum::PendulumParams;
use crate::error::{Result, SimError};

/// Background colour.
pub const BACKGROUND: Rgb = Rgb([255, 255, 255]);
/// Rod colour.
pub const ROD: Rgb = Rgb([204, 77, 77]);
/// Axle colour.
pub const AXLE: Rgb = Rgb([0, 0, 0]);
/// Half the world window, in rod lengths.
pub const WINDOW_HALF: f64 = 2.2;
/// Rod half-width, in rod lengths.
pub const ROD_HALF_WIDTH: f64 = 0.1;
/// Axle radius, in rod lengths.
pub const AXLE_RADIUS: f64 = 0.05;

/// Renders pendulum frames of one size.
#[derive(Clone, Debug)]
pub struct PendulumScene {
    length: f64,
    size: usize,
}

impl PendulumScene {
    /// A scene for frames of side `size` pixels.
    pub fn new(params: &PendulumParams, size: usize) -> Result<Self> {
        params.validate()?;
        check_size(size)?;
        Ok(PendulumScene {
            length: params.length,
            size,
        })
    }

    /// Frame side in pixels.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Maps world metres (pivot at the origin, y up) to pixel coordinates.
    pub fn pixel_from_world(&self, world: [f64; 2]) -> Px {
        let half = self.size as f64 / 2.0;
        let scale = half / (WINDOW_HALF * self.length);
        [half + world[0] * scale, half - world[1] * scale]
    }

    /// Draws `state = [θ, θ̇]` into `out` (`size·size·3` bytes). Only θ is
    /// visible; θ̇ is what proprioception is for.
    pub fn render_into(&self, state: &[f64; 2], out: &mut [u8]) -> Result<()> {
        self.check_buffer(out)?;
        Canvas::new(out, self.size, self.size)?.fill(BACKGROUND);
        self.draw_foreground(state, out)
    }

    /// `n` frames holding only the background, allocated and filled in one pass.
    pub fn background_frames(&self, n: usize) -> Vec<u8> {
        // BACKGROUND is a uniform grey level, so one byte value fills it.
        vec![BACKGROUND.0[0]; n * frame_len(self.size)]
    }

    /// Draws the rod and the axle of `state` over a frame that already holds
    /// the background (see [`Self::background_frames`]).
    pub fn draw_foreground(&self, state: &[f64; 2], out: &mut [u8]) -> Result<()> {
        self.check_buffer(out)?;
        let theta = state[0];
        let l = self.length;
        let scale = self.size as f64 / (2.0 * WINDOW_HALF * l);
        let pivot = self.pixel_from_world([0.0, 0.0]);
        let tip = self.pixel_from_world([l * libm::sin(theta), l * libm::cos(theta)]);
        let mut canvas = Canvas::new(out, self.size, self.size)?;
        canvas.capsule(pivot, tip, ROD_HALF_WIDTH * l * scale, ROD);
        canvas.disc(pivot, AXLE_RADIUS * l * scale, AXLE);
        Ok(())
    }

    fn check_buffer(&self, out: &[u8]) -> Result<()> {
        if out.len() != frame_len(self.size) {
            return Err(SimError::Shape {
                what: "frame buffer",
                expected: format!("{} bytes ({0}×{0}×3)", self.size),
                got: format!("{} bytes", out.len()),
            });
        }
        Ok(())
    }

    /// Draws `state` into a new buffer.
    pub fn render(&self, state: &[f64; 2]) -> Result<Vec<u8>> {
        let mut out = self.background_frames(1);
        self.draw_foreground(state, &mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_rod_is_above_the_pivot() {
        let scene = PendulumScene::new(&PendulumParams::default(), 64).unwrap();
        let f = scene.render(&[0.0, 0.0]).unwrap();
        let at = |i: usize, j: usize| &f[(j * 64 + i) * 3..(j * 64 + i) * 3 + 3];
        assert_eq!(at(32, 20), ROD.0.as_slice()); // above centre: rod
        assert_eq!(at(32, 44), BACKGROUND.0.as_slice()); // below: background
        assert_eq!(at(5, 5), BACKGROUND.0.as_slice());
    }

    #[test]
    fn positive_theta_leans_right() {
        let scene = PendulumScene::new(&PendulumParams::default(), 64).unwrap();
        let f = scene.render(&[std::f64::consts::FRAC_PI_2, 0.0]).unwrap();
        let at = |i: usize, j: usize| &f[(j * 64 + i) * 3..(j * 64 + i) * 3 + 3];
        assert_eq!(at(44, 32), ROD.0.as_slice());
        assert_eq!(at(20, 32), BACKGROUND.0.as_slice());
    }

    #[test]
    fn rejects_bad_sizes_and_buffers() {
        let p = PendulumParams::default();
        assert!(PendulumScene::new(&p, 8).is_err());
        let scene = PendulumScene::new(&p, 16).unwrap();
        let mut short = vec![0u8; 10];
        assert!(scene.render_into(&[0.0, 0.0], &mut short).is_err());
    }

    #[test]
    fn velocity_is_invisible() {
        let scene = PendulumScene::new(&PendulumParams::default(), 32).unwrap();
        assert_eq!(
            scene.render(&[0.3, 0.0]).unwrap(),
            scene.render(&[0.3, 2.5]).unwrap()
        );
    }
}
