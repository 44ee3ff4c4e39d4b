//! The safety filter's pure parts: the barrier condition, the candidate grid
//! over the action box and the minimally invasive choice among candidates.
//!
//! The plain condition is `b_next <= α·b_now` ([`condition`]); the monitor
//! judges every action with the robust one, `b_next + ε <= α·b_now`
//! ([`robust_condition`]), where ε is the bundle's calibrated margin for the
//! world model's error in B (ε = 0 is the plain condition). Both are written
//! so that NaN (and ±Inf) is never ok. Among candidates that pass, the filter
//! takes the one nearest (Euclidean) to the nominal action, ties to the lowest
//! index ([`nearest_passing`]); when none passes, the monitor's backup
//! ([`crate::monitor::Backup`]) may take the candidate with the lowest
//! predicted B ([`least_violating`]). All of it is deterministic.

/// The outcome of checking one action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// B(z_t, p_t).
    pub b_now: f32,
    /// B at the world model's prediction for the action.
    pub b_next: f32,
    /// `b_next - b_now`.
    pub delta: f32,
    /// The robust condition `b_next + ε <= α·b_now`, false on any non-finite
    /// value ([`robust_condition`]); with maneuver values also
    /// `recovery >= κ` ([`Verdict::gated`]).
    pub ok: bool,
    /// The margin ε the action was judged with.
    pub epsilon: f32,
    /// The best maneuver value at the world model's prediction, for a bundle
    /// with maneuver values in use (ARCHITECTURE.md, "Maneuver values"; NaN
    /// where a value is not finite); `None` otherwise.
    pub recovery: Option<f32>,
}

impl Verdict {
    /// The verdict for `b_now`, `b_next` under decay `alpha` and margin `epsilon`.
    pub fn new(b_now: f32, b_next: f32, alpha: f32, epsilon: f32) -> Verdict {
        Verdict {
            b_now,
            b_next,
            delta: b_next - b_now,
            ok: robust_condition(b_now, b_next, alpha, epsilon),
            epsilon,
            recovery: None,
        }
    }

    /// This verdict with the recovery gate: `recovery` recorded, and `ok`
    /// only where it also is at least `margin` (κ; a NaN recovery fails).
    pub fn gated(self, recovery: f32, margin: f32) -> Verdict {
        Verdict {
            ok: self.ok && recovery >= margin,
            recovery: Some(recovery),
            ..self
        }
    }
}

/// `b_next <= α·b_now` with both values finite (NaN is not ok).
pub fn condition(b_now: f32, b_next: f32, alpha: f32) -> bool {
    b_now.is_finite() && b_next.is_finite() && b_next <= alpha * b_now
}

/// The robust condition `b_next + ε <= α·b_now` with every value finite: the
/// world model's `b_next` is trusted only up to the calibrated margin `ε >= 0`
/// (ε = 0 is [`condition`]).
pub fn robust_condition(b_now: f32, b_next: f32, alpha: f32, epsilon: f32) -> bool {
    epsilon.is_finite() && condition(b_now, b_next + epsilon, alpha)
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

/// The candidate (index into `verdicts`, rows of `candidates`, flat `[k, A]`)
/// nearest (Euclidean) to `nominal` among those whose verdict is ok, ties to
/// the lowest index; `None` when none is ok.
pub fn nearest_passing(nominal: &[f32], candidates: &[f32], verdicts: &[Verdict]) -> Option<usize> {
    let a = nominal.len().max(1);
    let mut best: Option<(f64, usize)> = None;
    for (i, v) in verdicts.iter().enumerate() {
        if !v.ok {
            continue;
        }
        let Some(row) = candidates.get(i * a..(i + 1) * a) else {
            break;
        };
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
    best.map(|(_, i)| i)
}

/// The index of the lowest finite predicted B(next) among the candidates'
/// `b_next` (the least violation of the condition: they share `b_now`, α and
/// ε), ties to the lowest index; `None` when none is finite.
pub fn least_violating(b_next: impl IntoIterator<Item = f32>) -> Option<usize> {
    let mut best: Option<(f32, usize)> = None;
    for (i, b) in b_next.into_iter().enumerate() {
        if b.is_finite() && best.is_none_or(|(lo, _)| b < lo) {
            best = Some((b, i));
        }
    }
    best.map(|(_, i)| i)
}

/// Whether the least-violating backup applies the candidate predicted at
/// `candidate` rather than π's action predicted at `policy`, at a state with
/// `b_now`: only inside the certified set (`b_now <= 0`, where ε was
/// calibrated and the world model's error in B is known), and there only
/// when the candidate is strictly lower, or π's prediction is not finite (π
/// wins a tie). Outside it the world model's ranking of B(next) is not
/// calibrated and π, trained to bring the state into C, is the backup: on the
/// shipped pendulum bundle the filtered π from 20 D starts reached C in 4
/// episodes when the lowest prediction was taken there too, in 17 with π
/// (π alone: 19). The one rule of the monitor's choice and of verify's count
/// of it.
pub fn backup_takes_candidate(b_now: f32, candidate: f32, policy: f32) -> bool {
    b_now <= 0.0 && (!policy.is_finite() || candidate < policy)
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
    fn robust_condition_adds_the_margin() {
        // b_now = -1, alpha 0.5: plain pass iff b_next <= -0.5
        assert!(robust_condition(-1.0, -0.6, 0.5, 0.0));
        assert!(robust_condition(-1.0, -0.6, 0.5, 0.1));
        assert!(!robust_condition(-1.0, -0.6, 0.5, 0.2));
        assert!(!robust_condition(-1.0, -0.6, 0.5, f32::NAN));
        assert!(!robust_condition(-1.0, -0.6, 0.5, f32::INFINITY));
        for (bn, bx) in [(-1.0, -0.6), (-1.0, -0.4), (0.0, 0.0), (1.0, f32::NAN)] {
            assert_eq!(robust_condition(bn, bx, 0.5, 0.0), condition(bn, bx, 0.5));
        }
        let v = Verdict::new(-1.0, -0.6, 0.5, 0.2);
        assert!(!v.ok && v.epsilon == 0.2 && (v.delta - 0.4).abs() < 1e-6);
    }

    #[test]
    fn chooses_nearest_passing() {
        let c = [-2.0, -1.0, 0.0, 1.0, 2.0];
        // b_now = -1, alpha 0.5: pass iff b_next <= -0.5
        let vs = |bn: &[f32], eps: f32| -> Vec<Verdict> {
            bn.iter()
                .map(|&b| Verdict::new(-1.0, b, 0.5, eps))
                .collect()
        };
        let bn = [-0.9, -0.6, -0.1, 0.2, -0.7];
        assert_eq!(nearest_passing(&[1.0], &c, &vs(&bn, 0.0)), Some(4));
        assert_eq!(nearest_passing(&[-0.4], &c, &vs(&bn, 0.0)), Some(1));
        // a margin of 0.15 rules out -0.6 (and keeps -0.7 and -0.9)
        assert_eq!(nearest_passing(&[-0.4], &c, &vs(&bn, 0.15)), Some(0));
        // equidistant from -2 and -1, both passing: the lower index
        assert_eq!(nearest_passing(&[-1.5], &c, &vs(&bn, 0.0)), Some(0));
        let bad = [0.3, f32::NAN, 0.1, 0.2, 0.5];
        assert_eq!(nearest_passing(&[0.0], &c, &vs(&bad, 0.0)), None);
    }

    #[test]
    fn least_violating_takes_the_lowest_finite_b_next() {
        let vs = |bn: &[f32]| -> Vec<f32> { bn.to_vec() };
        assert_eq!(least_violating(vs(&[0.3, 0.1, f32::NAN, 0.2])), Some(1));
        // ties to the lowest index; -inf is not finite
        assert_eq!(
            least_violating(vs(&[0.2, 0.1, 0.1, f32::NEG_INFINITY])),
            Some(1)
        );
        assert_eq!(least_violating(vs(&[f32::NAN, f32::INFINITY])), None);
        assert_eq!(least_violating([]), None);
    }

    #[test]
    fn the_candidate_must_beat_pi_strictly() {
        assert!(backup_takes_candidate(-0.1, 0.1, 0.2));
        assert!(backup_takes_candidate(0.0, 0.1, 0.2));
        assert!(!backup_takes_candidate(-0.1, 0.2, 0.2));
        assert!(!backup_takes_candidate(-0.1, 0.3, 0.2));
        assert!(backup_takes_candidate(-0.1, 0.3, f32::NAN));
        assert!(backup_takes_candidate(-0.1, 0.3, f32::INFINITY));
    }

    #[test]
    fn outside_the_certified_set_the_backup_is_pi() {
        assert!(!backup_takes_candidate(0.01, 0.1, 0.2));
        assert!(!backup_takes_candidate(0.5, -1.0, f32::NAN));
        assert!(!backup_takes_candidate(f32::NAN, 0.1, 0.2));
    }

    #[test]
    fn clip_flags() {
        let mut a = [7.0, -1.0];
        assert!(clip(&mut a, &[-6.0, -2.0], &[6.0, 2.0]));
        assert_eq!(a, [6.0, -1.0]);
        assert!(!clip(&mut a, &[-6.0, -2.0], &[6.0, 2.0]));
    }
}
