//! Small, dependency-free statistics for the verify report: the regularised
//! incomplete beta function (Lentz's continued fraction, as in Numerical
//! Recipes §6.4), the binomial CDF built on it, the one-sided Clopper–Pearson
//! upper confidence bound found by bisection on that CDF, and order
//! statistics (nearest-rank percentiles).
//!
//! Everything is deterministic (no randomness, fixed iteration counts), so a
//! report computed twice from the same counts carries the same bits.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; ~1e-15 relative).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Γ(x) Γ(1-x) = π / sin(πx)
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const MAX_IT: usize = 10_000;
    const EPS: f64 = 1e-16;
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=MAX_IT {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < EPS {
            break;
        }
    }
    h
}

/// The regularised incomplete beta `I_x(a, b)` for `a, b > 0`, `x ∈ [0, 1]`.
pub fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// `P(X <= k)` for `X ~ Binomial(n, p)`: `I_{1-p}(n - k, k + 1)`.
pub fn binom_cdf(k: u64, n: u64, p: f64) -> f64 {
    if k >= n {
        return 1.0;
    }
    inc_beta((n - k) as f64, k as f64 + 1.0, 1.0 - p)
}

/// One-sided Clopper–Pearson upper bound at confidence `1 - delta` for `k`
/// events in `n` trials: the `p` with `P(X <= k; n, p) = delta`, found by
/// bisection (the CDF falls monotonically in `p`). `1` when `k >= n`
/// (including `n = 0`, where nothing is known).
pub fn clopper_pearson_upper(k: u64, n: u64, delta: f64) -> f64 {
    if k >= n {
        return 1.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if binom_cdf(k, n, mid) > delta {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// Nearest-rank percentile `q ∈ [0, 1]` of `sorted` (ascending, non-empty).
pub fn percentile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let n = sorted.len();
    let rank = (q * n as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, n) - 1])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn binom_cdf_direct(k: u64, n: u64, p: f64) -> f64 {
        // sum_{i<=k} C(n,i) p^i (1-p)^(n-i), in logs
        (0..=k)
            .map(|i| {
                let (i, nf) = (i as f64, n as f64);
                (ln_gamma(nf + 1.0) - ln_gamma(i + 1.0) - ln_gamma(nf - i + 1.0)
                    + i * p.ln()
                    + (nf - i) * (1.0 - p).ln())
                .exp()
            })
            .sum()
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        let mut f = 1.0f64;
        for n in 1..30u32 {
            f *= n as f64;
            let got = ln_gamma(n as f64 + 1.0);
            assert!((got - f.ln()).abs() < 1e-12 * f.ln().max(1.0), "{n}");
        }
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
    }

    #[test]
    fn incomplete_beta_known_values() {
        // I_x(1, 1) = x; I_x(a, 1) = x^a; I_x(1, b) = 1 - (1-x)^b
        for &x in &[0.01, 0.3, 0.5, 0.77, 0.999] {
            assert!((inc_beta(1.0, 1.0, x) - x).abs() < 1e-14);
            assert!((inc_beta(3.0, 1.0, x) - x.powi(3)).abs() < 1e-14);
            assert!((inc_beta(1.0, 5.0, x) - (1.0 - (1.0 - x).powi(5))).abs() < 1e-13);
            // symmetry I_x(a,b) = 1 - I_{1-x}(b,a)
            let s = inc_beta(2.5, 7.0, x) + inc_beta(7.0, 2.5, 1.0 - x);
            assert!((s - 1.0).abs() < 1e-13);
        }
        assert_eq!(inc_beta(2.0, 2.0, 0.0), 0.0);
        assert_eq!(inc_beta(2.0, 2.0, 1.0), 1.0);
    }

    #[test]
    fn binomial_cdf_matches_direct_sum() {
        for &(k, n, p) in &[(0, 10, 0.1), (3, 10, 0.3), (7, 20, 0.5), (50, 1000, 0.04)] {
            let a = binom_cdf(k, n, p);
            let b = binom_cdf_direct(k, n, p);
            assert!((a - b).abs() < 1e-12, "{k} {n} {p}: {a} vs {b}");
        }
    }

    #[test]
    fn zero_of_n_is_the_closed_form() {
        for &n in &[1u64, 2, 10, 100, 10_201, 1_000_000] {
            let want = 1.0 - 0.05f64.powf(1.0 / n as f64);
            let got = clopper_pearson_upper(0, n, 0.05);
            assert!(
                (got - want).abs() < 1e-12 * want.max(1e-3),
                "{n}: {got} vs {want}"
            );
        }
        // the "rule of three": about 3/n for large n
        assert!((clopper_pearson_upper(0, 10_000, 0.05) * 10_000.0 - 2.9957).abs() < 1e-3);
    }

    #[test]
    fn upper_bound_solves_the_cdf_and_is_monotone() {
        // 1 of 10 at 95 % one-sided: 0.3941633 (the 0.95 quantile of Beta(2, 9))
        let u = clopper_pearson_upper(1, 10, 0.05);
        assert!((u - 0.394_163_3).abs() < 1e-6, "{u}");
        for &(k, n) in &[(1u64, 10u64), (5, 100), (37, 10_201), (999, 1000)] {
            let u = clopper_pearson_upper(k, n, 0.05);
            assert!((binom_cdf_direct(k, n, u) - 0.05).abs() < 1e-9, "{k}/{n}");
            assert!(u > k as f64 / n as f64);
            assert!(clopper_pearson_upper(k + 1, n, 0.05) >= u);
        }
        assert_eq!(clopper_pearson_upper(0, 0, 0.05), 1.0);
        assert_eq!(clopper_pearson_upper(4, 4, 0.05), 1.0);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile_sorted(&v, 0.95), Some(95.0));
        assert_eq!(percentile_sorted(&v, 1.0), Some(100.0));
        assert_eq!(percentile_sorted(&v, 0.0), Some(1.0));
        assert_eq!(percentile_sorted(&[], 0.5), None);
    }
}
