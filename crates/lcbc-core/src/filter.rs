//! The safety filter's pure parts: the barrier condition, the candidate grid
//! over the action box and the minimally invasive choice among candidates.
//!
//! The condition is `ok ⇔ b_next <= α·b_now` with both values finite; it is
//! written so that NaN (and ±Inf) is never ok. Among candidates that pass, the
//! filter takes the one nearest (Euclidean) to the nominal action, ties to the
//! lowest index; if none passes it takes the finite argmin of `b_next`
//! (best effort, flagged `no_certified_action`). All of it is deterministic.

/// The outcome of checking one action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// B(z_t, p_t).
    pub b_now: f32,
    /// B at the world model's prediction for the action.
    pub b_next: f32,
    /// `b_next - b_now`.
    pub delta: f32,
    /// `b_next <= α·b_now`, false on any non-finite value.
    pub ok: bool,
}

impl Verdict {
    /// The verdict for `b_now`, `b_next` under decay `alpha`.
    pub fn new(b_now: f32, b_next: f32, alpha: f32) -> Verdict {
        Verdict {
            b_now,
            b_next,
            delta: b_next - b_now,
            ok: condition(b_now, b_next, alpha),
        }
    }
}

/// `b_next <= α·b_now` with both values finite (NaN is not ok).
pub fn condition(b_now: f32, b_next: f32, alpha: f32) -> bool {
    b_now.is_finite() && b_next.is_finite() && b_next <= alpha * b_now
}

/// A regular grid of `points` values per action dim over `[low, high]`
/// (Cartesian product, first dim slowest), flat `[K, A]` with `K = points^A`.
/// `points == 1` gives the box centre.
pub fn grid(low: &[f32], high: &[f32], points: usize) -> Vec<f32> {
    let a = low.len();
    let points = points.max(1);
    let k = points.pow(a as u32);
    let mut out = Vec::with_capacity(k * a);
    for idx in 0..k {
        let mut rem = idx;
        let mut row = vec![0.0f32; a];
        for j in (0..a).rev() {
            let i = rem % points;
            rem /= points;
            row[j] = if points == 1 {
                0.5 * (low[j] + high[j])
            } else {
                let t = i as f64 / (points - 1) as f64;
                (f64::from(low[j]) + t * (f64::from(high[j]) - f64::from(low[j]))) as f32
            };
        }
        out.extend_from_slice(&row);
    }
    out
}

/// Clip `action` into the box; returns whether anything changed.
pub fn clip(action: &mut [f32], low: &[f32], high: &[f32]) -> bool {
    let mut changed = false;
    for ((x, &l), &h) in action.iter_mut().zip(low).zip(high) {
        let c = x.clamp(l, h);
        if c != *x {
            *x = c;
            changed = true;
        }
    }
    changed
}

/// Which candidate the filter takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// A certified candidate (index), nearest to the nominal.
    Certified(usize),
    /// No candidate passes; the finite argmin of `b_next` (index).
    BestEffort(usize),
    /// No candidate has a finite `b_next`.
    NoneFinite,
}

/// Choose among `k = b_next.len()` candidates (`candidates` flat `[k, A]`).
pub fn choose(
    nominal: &[f32],
    candidates: &[f32],
    b_now: f32,
    b_next: &[f32],
    alpha: f32,
) -> Choice {
    let a = nominal.len().max(1);
    let mut best: Option<(f64, usize)> = None;
    for (i, &bn) in b_next.iter().enumerate() {
        if !condition(b_now, bn, alpha) {
            continue;
        }
        let row = &candidates[i * a..(i + 1) * a];
        let d: f64 = row
            .iter()
            .zip(nominal)
            .map(|(&c, &n)| {
                let x = f64::from(c) - f64::from(n);
                x * x
            })
            .sum();
        if best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, i));
        }
    }
    if let Some((_, i)) = best {
        return Choice::Certified(i);
    }
    let mut arg: Option<(f32, usize)> = None;
    for (i, &bn) in b_next.iter().enumerate() {
        if bn.is_finite() && arg.is_none_or(|(b, _)| bn < b) {
            arg = Some((bn, i));
        }
    }
    match arg {
        Some((_, i)) => Choice::BestEffort(i),
        None => Choice::NoneFinite,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn nan_is_never_ok() {
        assert!(!condition(f32::NAN, 0.0, 0.5));
        assert!(!condition(0.0, f32::NAN, 0.5));
        assert!(!condition(1.0, f32::NEG_INFINITY, 0.5));
        assert!(!condition(f32::INFINITY, 1.0, 0.5));
        assert!(condition(-1.0, -0.6, 0.5));
        assert!(!condition(-1.0, -0.4, 0.5));
        assert!(condition(0.0, 0.0, 0.5));
    }

    #[test]
    fn grid_21_over_box() {
        let g = grid(&[-6.0], &[6.0], 21);
        assert_eq!(g.len(), 21);
        assert_eq!(g[0], -6.0);
        assert_eq!(g[20], 6.0);
        assert_eq!(g[10], 0.0);
        let g2 = grid(&[-1.0, 0.0], &[1.0, 2.0], 3);
        assert_eq!(g2.len(), 18);
        assert_eq!(&g2[0..2], &[-1.0, 0.0]);
        assert_eq!(&g2[2..4], &[-1.0, 1.0]);
        assert_eq!(grid(&[-2.0], &[4.0], 1), vec![1.0]);
    }

    #[test]
    fn chooses_nearest_passing_then_argmin() {
        let c = [-2.0, -1.0, 0.0, 1.0, 2.0];
        // b_now = -1, alpha 0.5: pass iff b_next <= -0.5
        let bn = [-0.9, -0.6, -0.1, 0.2, -0.7];
        assert_eq!(choose(&[1.0], &c, -1.0, &bn, 0.5), Choice::Certified(4));
        assert_eq!(choose(&[-0.4], &c, -1.0, &bn, 0.5), Choice::Certified(1));
        let bad = [0.3, f32::NAN, 0.1, 0.2, 0.5];
        assert_eq!(choose(&[0.0], &c, -1.0, &bad, 0.5), Choice::BestEffort(2));
        assert_eq!(
            choose(&[0.0], &c, -1.0, &[f32::NAN; 5], 0.5),
            Choice::NoneFinite
        );
    }

    #[test]
    fn clip_flags() {
        let mut a = [7.0, -1.0];
        assert!(clip(&mut a, &[-6.0, -2.0], &[6.0, 2.0]));
        assert_eq!(a, [6.0, -1.0]);
        assert!(!clip(&mut a, &[-6.0, -2.0], &[6.0, 2.0]));
    }
}
