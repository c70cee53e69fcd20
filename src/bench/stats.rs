//! The statistics of the benches' comparisons: the median of paired ratios and a
//! distribution-free confidence interval of that median (from the order statistics: no
//! assumption about the shape of the ratios' distribution, only that the pairs are
//! independent).

use serde::Serialize;

/// The median of `v` (NaN if empty).
pub fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// P(X ≤ k) for X ~ Binomial(n, 1/2).
fn binomial_half_cdf(n: usize, k: usize) -> f64 {
    // C(n, i) / 2^n summed in floating point, the terms built one from the last.
    let mut term = 0.5f64.powi(n as i32);
    let mut sum = 0.0;
    for i in 0..=k.min(n) {
        sum += term;
        term *= (n - i) as f64 / (i + 1) as f64;
    }
    sum.min(1.0)
}

/// The median of paired ratios with its spread.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spread {
    pub n: usize,
    pub median: f64,
    pub min: f64,
    pub max: f64,
    /// A confidence interval of the median of at least 95 % (the order statistics
    /// x(k) and x(n+1-k) of the sorted values, k as large as keeps the coverage ≥ 95 %);
    /// `None` below 6 values, where even the range covers less.
    pub ci: Option<(f64, f64)>,
    /// That interval's exact coverage (1 - 2 P(Binomial(n, 1/2) ≤ k - 1)).
    pub ci_coverage: Option<f64>,
}

impl Spread {
    /// The spread of `v` (NaN figures if empty).
    pub fn of(v: &[f64]) -> Spread {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let (ci, ci_coverage) = match (1..=n / 2)
            .take_while(|&k| 2.0 * binomial_half_cdf(n, k - 1) <= 0.05)
            .last()
        {
            Some(k) => (
                Some((s[k - 1], s[n - k])),
                Some(1.0 - 2.0 * binomial_half_cdf(n, k - 1)),
            ),
            None => (None, None),
        };
        Spread {
            n,
            median: median(&s),
            min: s.first().copied().unwrap_or(f64::NAN),
            max: s.last().copied().unwrap_or(f64::NAN),
            ci,
            ci_coverage,
        }
    }

    /// The interval's half width relative to the median (NaN without an interval): how
    /// finely the comparison can tell.
    pub fn ci_half_width(&self) -> f64 {
        self.ci
            .map_or(f64::NAN, |(lo, hi)| (hi - lo) / 2.0 / self.median)
    }

    /// "median 0.981 (95 % CI 0.962-0.995, ±1.7 %; range 0.930-1.020; 16 pairs)".
    pub fn text(&self, what: &str) -> String {
        let ci = match (self.ci, self.ci_coverage) {
            (Some((lo, hi)), Some(c)) => format!(
                "{:.1} % CI of the median {lo:.3}-{hi:.3}, ±{:.1} %",
                c * 100.0,
                self.ci_half_width() * 100.0
            ),
            _ => "no 95 % CI below 6 pairs".to_string(),
        };
        format!(
            "median {:.3} ({ci}; range {:.3}-{:.3}; {} {what})",
            self.median, self.min, self.max, self.n
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn the_binomial_cdf_matches_its_table() {
        // n = 10: 1, 10, 45, 120 of 1024.
        assert!((binomial_half_cdf(10, 0) - 1.0 / 1024.0).abs() < 1e-12);
        assert!((binomial_half_cdf(10, 1) - 11.0 / 1024.0).abs() < 1e-12);
        assert!((binomial_half_cdf(10, 3) - 176.0 / 1024.0).abs() < 1e-12);
        assert!((binomial_half_cdf(10, 10) - 1.0).abs() < 1e-12);
        assert!((binomial_half_cdf(1, 0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_confidence_interval_is_the_right_pair_of_order_statistics() {
        // Below 6 values there is none: 2 / 2^5 = 0.0625 > 0.05.
        let s = Spread::of(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!((s.ci, s.ci_coverage), (None, None));
        assert_eq!((s.median, s.min, s.max, s.n), (3.0, 1.0, 5.0, 5));
        // 6 values: the range, coverage 1 - 2/64.
        let s = Spread::of(&[6.0, 1.0, 5.0, 2.0, 4.0, 3.0]);
        assert_eq!(s.ci, Some((1.0, 6.0)));
        assert!((s.ci_coverage.unwrap() - 62.0 / 64.0).abs() < 1e-12);
        // 10 values: k = 2 (2 × 11/1024 ≤ 0.05, 2 × 56/1024 is not), x(2) and x(9).
        let v: Vec<f64> = (1..=10).rev().map(f64::from).collect();
        let s = Spread::of(&v);
        assert_eq!(s.ci, Some((2.0, 9.0)));
        assert!((s.ci_coverage.unwrap() - (1.0 - 22.0 / 1024.0)).abs() < 1e-12);
        // 20 values: k = 6 (2 P(X ≤ 5) = 0.041 ≤ 0.05, 2 P(X ≤ 6) = 0.115 is not).
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        let s = Spread::of(&v);
        assert_eq!(s.ci, Some((6.0, 15.0)));
        assert!(s.ci_coverage.unwrap() >= 0.95);
        assert!((s.ci_half_width() - 4.5 / 10.5).abs() < 1e-12);
    }

    #[test]
    fn the_text_names_the_interval_or_its_absence() {
        let s = Spread::of(&[1.0, 0.98, 0.96, 1.02, 0.99, 1.01]);
        assert_eq!(
            s.text("pairs"),
            "median 0.995 (96.9 % CI of the median 0.960-1.020, ±3.0 %; range 0.960-1.020; 6 pairs)"
        );
        assert!(Spread::of(&[1.0]).text("pairs").contains("no 95 % CI"));
    }
}
