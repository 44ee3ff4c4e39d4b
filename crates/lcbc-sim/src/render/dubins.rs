//! The Dubins scene: the whole arena, the obstacle disc at the origin, the
//! goal disc, and the car as a triangle pointing along its heading. The
//! static layer (arena, obstacle, goal) is drawn once per scene and copied
//! into each frame.

use super::{check_size, frame_len, Canvas, Px, Rgb};
use crate::dynamics::dubins::DubinsParams;
use crate::error::{Result, SimError};

/// Arena colour.
pub const BACKGROUND: Rgb = Rgb([240, 240, 240]);
/// Obstacle colour.
pub const OBSTACLE: Rgb = Rgb([200, 60, 60]);
/// Goal colour.
pub const GOAL: Rgb = Rgb([60, 170, 60]);
/// Car colour.
pub const CAR: Rgb = Rgb([40, 80, 200]);
/// Distance from the car's centre to its nose, m.
pub const CAR_HALF_LENGTH: f64 = 0.12;
/// Half the width of the car's rear edge, m.
pub const CAR_HALF_WIDTH: f64 = 0.08;

/// Renders Dubins frames of one size.
#[derive(Clone, Debug)]
pub struct DubinsScene {
    arena_half: f64,
    size: usize,
    background: Vec<u8>,
}

impl DubinsScene {
    /// A scene for frames of side `size` pixels.
    pub fn new(params: &DubinsParams, size: usize) -> Result<Self> {
        params.validate()?;
        check_size(size)?;
        let mut scene = DubinsScene {
            arena_half: params.arena_half,
            size,
            background: vec![0u8; frame_len(size)],
        };
        let scale = scene.scale();
        let obstacle = scene.pixel_from_world([0.0, 0.0]);
        let goal = scene.pixel_from_world(params.goal);
        let mut bg = std::mem::take(&mut scene.background);
        let mut canvas = Canvas::new(&mut bg, size, size)?;
        canvas.fill(BACKGROUND);
        canvas.disc(obstacle, params.obstacle_radius * scale, OBSTACLE);
        canvas.disc(goal, params.goal_radius * scale, GOAL);
        scene.background = bg;
        Ok(scene)
    }

    fn scale(&self) -> f64 {
        self.size as f64 / (2.0 * self.arena_half)
    }

    /// Frame side in pixels.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Maps world metres (y up) to pixel coordinates: the arena fills the frame.
    pub fn pixel_from_world(&self, world: [f64; 2]) -> Px {
        let s = self.scale();
        [
            (world[0] + self.arena_half) * s,
            (self.arena_half - world[1]) * s,
        ]
    }

    /// Draws `state = [x, y, θ]` into `out` (`size·size·3` bytes).
    pub fn render_into(&self, state: &[f64; 3], out: &mut [u8]) -> Result<()> {
        self.check_buffer(out)?;
        out.copy_from_slice(&self.background);
        self.draw_foreground(state, out)
    }

    /// `n` frames holding only the static layer (arena, obstacle, goal).
    pub fn background_frames(&self, n: usize) -> Vec<u8> {
        self.background.repeat(n)
    }

    /// Draws the car of `state` over a frame that already holds the static
    /// layer (see [`Self::background_frames`]).
    pub fn draw_foreground(&self, state: &[f64; 3], out: &mut [u8]) -> Result<()> {
        self.check_buffer(out)?;
        let [x, y, theta] = *state;
        let (s, c) = (libm::sin(theta), libm::cos(theta));
        let nose = [x + CAR_HALF_LENGTH * c, y + CAR_HALF_LENGTH * s];
        let back = [x - CAR_HALF_LENGTH * c, y - CAR_HALF_LENGTH * s];
        let left = [back[0] - CAR_HALF_WIDTH * s, back[1] + CAR_HALF_WIDTH * c];
        let right = [back[0] + CAR_HALF_WIDTH * s, back[1] - CAR_HALF_WIDTH * c];
        let car = [nose, left, right].map(|p| self.pixel_from_world(p));
        Canvas::new(out, self.size, self.size)?.convex(&car, CAR);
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
    pub fn render(&self, state: &[f64; 3]) -> Result<Vec<u8>> {
        let mut out = self.background_frames(1);
        self.draw_foreground(state, &mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(f: &[u8], size: usize, i: usize, j: usize) -> [u8; 3] {
        let k = (j * size + i) * 3;
        [f[k], f[k + 1], f[k + 2]]
    }

    #[test]
    fn scene_layout() {
        let scene = DubinsScene::new(&DubinsParams::default(), 64).unwrap();
        let f = scene.render(&[-1.0, -1.0, 0.0]).unwrap();
        assert_eq!(at(&f, 64, 32, 32), OBSTACLE.0); // centre
        let g = scene.pixel_from_world([1.2, 1.2]);
        assert_eq!(at(&f, 64, g[0] as usize, g[1] as usize), GOAL.0);
        let car = scene.pixel_from_world([-1.0, -1.0]);
        assert_eq!(at(&f, 64, car[0] as usize, car[1] as usize), CAR.0);
        assert_eq!(at(&f, 64, 2, 2), BACKGROUND.0);
    }

    #[test]
    fn heading_is_visible() {
        let scene = DubinsScene::new(&DubinsParams::default(), 64).unwrap();
        let a = scene.render(&[-1.0, 1.0, 0.0]).unwrap();
        let b = scene.render(&[-1.0, 1.0, 1.0]).unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn car_outside_the_arena_leaves_the_background() {
        let scene = DubinsScene::new(&DubinsParams::default(), 32).unwrap();
        let f = scene.render(&[5.0, 5.0, 0.0]).unwrap();
        assert_eq!(f, scene.background);
    }
}
