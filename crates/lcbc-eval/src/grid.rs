//! The state grid of `verify`: axes, shape limits, cells in row-major order
//! (first axis slowest: `c = (i0·n1 + i1)·n2 + i2`).

use anyhow::{bail, Result};
use lcbc_sim::{Env, EnvId};
use std::f64::consts::PI;

/// Largest grid, cells.
pub const MAX_CELLS: usize = 1 << 24;
/// Most headings of a Dubins grid: each is one panel of every heatmap.
pub const MAX_HEADINGS: usize = 64;
/// A grid shape, `N0xN1[xN2]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GridSpec(pub Vec<usize>);

impl std::str::FromStr for GridSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let dims: Result<Vec<usize>, _> = s.split(['x', 'X']).map(|d| d.trim().parse()).collect();
        match dims {
            Ok(d) if (2..=3).contains(&d.len()) && d.iter().all(|&n| n >= 1) => Ok(GridSpec(d)),
            _ => Err(format!(
                "`{s}` is not a grid: expected e.g. 101x101 (pendulum) or 41x41x8 (dubins), \
                 every count >= 1"
            )),
        }
    }
}

/// The grid axes of `env` for `shape`: per axis (name, values).
pub fn axes(env: &Env, shape: &[usize]) -> Result<Vec<(&'static str, Vec<f64>)>> {
    let lin = |lo: f64, hi: f64, n: usize| -> Vec<f64> {
        if n == 1 {
            return vec![0.5 * (lo + hi)];
        }
        (0..n)
            .map(|k| {
                if k == n - 1 {
                    hi
                } else {
                    lo + (hi - lo) * k as f64 / (n - 1) as f64
                }
            })
            .collect()
    };
    let names = env.state_names();
    match (env, shape) {
        (Env::Pendulum(_), [a, b]) => {
            let th = lcbc_sim::sets::pendulum::THETA_DOT_MAX;
            Ok(vec![
                (names[0], lin(-PI, PI, *a)),
                (names[1], lin(-th, th, *b)),
            ])
        }
        (Env::Dubins(_), [_, _, k]) if *k > MAX_HEADINGS => bail!(
            "the dubins grid has at most {MAX_HEADINGS} headings (one heatmap panel each); got {}",
            fmt_grid(shape)
        ),
        (Env::Dubins(p), [a, b, k]) => {
            let h = p.arena_half;
            let heads = (0..*k)
                .map(|i| -PI + 2.0 * PI * i as f64 / *k as f64)
                .collect();
            Ok(vec![
                (names[0], lin(-h, h, *a)),
                (names[1], lin(-h, h, *b)),
                (names[2], heads),
            ])
        }
        (Env::Pendulum(_), _) => bail!(
            "the pendulum grid has two counts (θ × θ̇), e.g. --grid 101x101 or grid=(101, 101); got {}",
            fmt_grid(shape)
        ),
        (Env::Dubins(_), _) => bail!(
            "the dubins grid has three counts (x × y × headings), e.g. --grid 41x41x8 or grid=(41, 41, 8); got {}",
            fmt_grid(shape)
        ),
    }
}

/// A shape as the flag writes it: `101x101`.
pub fn fmt_grid(shape: &[usize]) -> String {
    shape
        .iter()
        .map(|n| n.to_string())
        .collect::<Vec<_>>()
        .join("x")
}

/// The default grid of an env.
pub fn default_grid(env: EnvId) -> Vec<usize> {
    match env {
        EnvId::Pendulum => vec![101, 101],
        EnvId::Dubins => vec![41, 41, 8],
    }
}

/// The number of cells of a grid of `shape`, refused (before anything is
/// allocated for it) when a count is 0, the product overflows, it exceeds
/// [`MAX_CELLS`] or the headings exceed [`MAX_HEADINGS`].
pub fn grid_cells(shape: &[usize]) -> Result<usize> {
    if shape.contains(&0) {
        bail!(
            "the grid {} has a count of 0; every count must be >= 1",
            fmt_grid(shape)
        );
    }
    let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    match n {
        Some(n) if n <= MAX_CELLS => {}
        _ => bail!(
            "the grid {} has {} cells; at most {MAX_CELLS}",
            fmt_grid(shape),
            n.map_or_else(|| "more than 2^64".to_string(), |n| n.to_string())
        ),
    }
    if let [_, _, k] = shape {
        if *k > MAX_HEADINGS {
            bail!(
                "the dubins grid has at most {MAX_HEADINGS} headings (one heatmap panel each); got {}",
                fmt_grid(shape)
            );
        }
    }
    Ok(n.unwrap_or(0))
}

/// The grid index `(i0, i1[, i2])` of `cell` in a grid of `shape`, the first
/// axis slowest (the one place this order is written down in code).
pub fn grid_index(cell: usize, shape: &[usize]) -> Vec<usize> {
    let mut rem = cell;
    let mut idx = vec![0; shape.len()];
    for (k, d) in shape.iter().enumerate().rev() {
        idx[k] = rem % (*d).max(1);
        rem /= (*d).max(1);
    }
    idx
}

/// The grid states, cell order (first axis slowest), flat `[n, dim]`.
pub fn grid_states(axes: &[(&str, Vec<f64>)]) -> Vec<f64> {
    let dims: Vec<usize> = axes.iter().map(|a| a.1.len()).collect();
    let n: usize = dims.iter().product();
    let mut out = Vec::with_capacity(n * dims.len());
    for c in 0..n {
        for (k, i) in grid_index(c, &dims).into_iter().enumerate() {
            out.push(axes[k].1[i]);
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn grid_index_is_row_major_first_axis_slowest() {
        assert_eq!(grid_index(0, &[3, 5]), vec![0, 0]);
        assert_eq!(grid_index(7, &[3, 5]), vec![1, 2]);
        assert_eq!(grid_index(2 * 20 + 3 * 4 + 1, &[3, 5, 4]), vec![2, 3, 1]);
    }

    #[test]
    fn grid_specs_parse() {
        assert_eq!("101x101".parse::<GridSpec>().unwrap().0, vec![101, 101]);
        assert_eq!("41X41x8".parse::<GridSpec>().unwrap().0, vec![41, 41, 8]);
        for bad in ["", "10", "0x5", "axb", "1x2x3x4", "-3x4"] {
            assert!(bad.parse::<GridSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn grid_covers_x_with_exact_ends_and_first_axis_slowest() {
        let env = Env::new(EnvId::Pendulum);
        let ax = axes(&env, &[3, 5]).unwrap();
        assert_eq!(ax[0].1, vec![-PI, 0.0, PI]);
        assert_eq!(ax[1].1[4], 3.5);
        let s = grid_states(&ax);
        assert_eq!(&s[..4], &[-PI, -3.5, -PI, -1.75]);
        assert_eq!(s.len(), 30);
        let env = Env::new(EnvId::Dubins);
        let ax = axes(&env, &[2, 2, 4]).unwrap();
        assert_eq!(ax[2].1, vec![-PI, -PI / 2.0, 0.0, PI / 2.0]);
        assert!(axes(&env, &[2, 2]).is_err());
        assert!(axes(&Env::new(EnvId::Pendulum), &[2, 2, 2]).is_err());
        // each heading is a heatmap panel: a huge count is refused, not allocated
        assert!(axes(&env, &[2, 2, MAX_HEADINGS]).is_ok());
        let e = axes(&env, &[1, 1, 16_000_000]).unwrap_err().to_string();
        assert!(e.contains("at most 64 headings"), "{e}");
    }
}
