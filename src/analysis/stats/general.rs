//! General statistics, nothing of the experiment in them: mean, sample sd, median, the
//! trailing moving average, Student's t quantiles and p-values, the t interval of a
//! mean, and the paired t and Wilcoxon signed-rank tests.

use super::CONFIDENCE;
use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

/// Arithmetic mean (NaN for no values).
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Sample standard deviation, divisor n − 1 (NaN for fewer than two values).
pub fn sample_sd(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return f64::NAN;
    }
    let m = mean(xs);
    let ss: f64 = xs.iter().map(|x| (x - m) * (x - m)).sum();
    (ss / (xs.len() - 1) as f64).sqrt()
}

/// Median; the mean of the two middle values for an even count (NaN for none).
pub fn median(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Trailing moving average: element i is the mean of `xs[i+1-w..=i]`, with the window
/// cut at the start (trial t averages trials max(1, t−w+1)..t).
pub fn trailing_mean(xs: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    (0..xs.len())
        .map(|i| {
            let n = (i + 1).min(window);
            xs[i + 1 - n..=i].iter().sum::<f64>() / n as f64
        })
        .collect()
}

/// The p-quantile of Student's t distribution with `df` degrees of freedom.
pub fn t_quantile(p: f64, df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df)
        .map(|d| d.inverse_cdf(p))
        .unwrap_or(f64::NAN)
}

/// Two-sided p-value of a t statistic with `df` degrees of freedom.
pub fn t_two_sided_p(t: f64, df: f64) -> f64 {
    if t.is_infinite() {
        return 0.0;
    }
    StudentsT::new(0.0, 1.0, df)
        .map(|d| (2.0 * d.sf(t.abs())).min(1.0))
        .unwrap_or(f64::NAN)
}

fn standard_normal_sf(z: f64) -> f64 {
    Normal::new(0.0, 1.0).expect("valid normal").sf(z)
}

/// A mean with its two-sided 95 % t interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanInterval {
    pub n: usize,
    pub mean: f64,
    pub low: f64,
    pub high: f64,
}

/// Mean ± t(0.975, n−1) · sd/√n. With fewer than two values the interval is the mean.
pub fn mean_interval(xs: &[f64]) -> MeanInterval {
    let n = xs.len();
    let m = mean(xs);
    if n < 2 {
        return MeanInterval {
            n,
            mean: m,
            low: m,
            high: m,
        };
    }
    let half =
        t_quantile(0.5 + CONFIDENCE / 2.0, (n - 1) as f64) * sample_sd(xs) / (n as f64).sqrt();
    MeanInterval {
        n,
        mean: m,
        low: m - half,
        high: m + half,
    }
}

/// A paired comparison: the mean of the per-pair differences, its 95 % t interval, the
/// paired t test and the Wilcoxon signed-rank test (both two-sided).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairedTest {
    /// Pairs compared.
    pub n: usize,
    pub mean: f64,
    pub low: f64,
    pub high: f64,
    pub t: f64,
    pub df: f64,
    pub p: f64,
    pub p_wilcoxon: f64,
}

/// Paired t test and Wilcoxon signed-rank test on differences `d` (None below 2 pairs).
/// If every difference is the same, the interval is that value and p is 1 when it is 0
/// and 0 otherwise.
pub fn paired_test(d: &[f64]) -> Option<PairedTest> {
    let n = d.len();
    if n < 2 {
        return None;
    }
    let m = mean(d);
    let se = sample_sd(d) / (n as f64).sqrt();
    let df = (n - 1) as f64;
    let (t, p, half) = if se == 0.0 {
        if m == 0.0 {
            (0.0, 1.0, 0.0)
        } else {
            (f64::INFINITY.copysign(m), 0.0, 0.0)
        }
    } else {
        let t = m / se;
        (
            t,
            t_two_sided_p(t, df),
            t_quantile(0.5 + CONFIDENCE / 2.0, df) * se,
        )
    };
    Some(PairedTest {
        n,
        mean: m,
        low: m - half,
        high: m + half,
        t,
        df,
        p,
        p_wilcoxon: wilcoxon_signed_rank_p(d),
    })
}

/// Two-sided p of the Wilcoxon signed-rank test of `d` against 0: zero differences are
/// dropped, tied |d| get their average rank, and the statistic W+ is compared with its
/// normal approximation (tie-corrected variance, continuity correction 0.5). 1 when no
/// difference is non-zero.
pub fn wilcoxon_signed_rank_p(d: &[f64]) -> f64 {
    let mut nz: Vec<f64> = d.iter().copied().filter(|&x| x != 0.0).collect();
    let n = nz.len();
    if n == 0 {
        return 1.0;
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let mut w_plus = 0.0;
    let mut ties = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nz[j + 1].abs() == nz[i].abs() {
            j += 1;
        }
        // Ranks i+1..=j+1 share their average.
        let rank = (i + j + 2) as f64 / 2.0;
        let t = (j - i + 1) as f64;
        ties += t * t * t - t;
        w_plus += rank * nz[i..=j].iter().filter(|&&x| x > 0.0).count() as f64;
        i = j + 1;
    }
    let nf = n as f64;
    let mu = nf * (nf + 1.0) / 4.0;
    let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - ties / 48.0;
    if var <= 0.0 {
        return 1.0;
    }
    let z = ((w_plus - mu).abs() - 0.5).max(0.0) / var.sqrt();
    (2.0 * standard_normal_sf(z)).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::stats::close;

    #[test]
    fn trailing_mean_of_six_cuts_the_window_at_the_start() {
        let xs: Vec<f64> = (1..=8).map(f64::from).collect();
        assert_eq!(
            trailing_mean(&xs, 6),
            vec![1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.5, 5.5]
        );
    }

    #[test]
    fn median_of_even_count_averages_the_middle_two() {
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn t_quantiles_match_the_table() {
        // Tables of Student's t: t(0.975, 1) = 12.706, t(0.975, 3) = 3.182, t(0.975, 9) = 2.262.
        assert!(close(t_quantile(0.975, 1.0), 12.706_205, 1e-5));
        assert!(close(t_quantile(0.975, 3.0), 3.182_446, 1e-5));
        assert!(close(t_quantile(0.975, 9.0), 2.262_157, 1e-5));
    }

    #[test]
    fn mean_interval_of_one_to_four_by_hand() {
        // sd = √(5/3) = 1.290994, se = 0.645497, half width = 3.182446 · se = 2.054260.
        let ci = mean_interval(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(ci.mean, 2.5);
        assert!(close(ci.low, 0.445_740, 1e-5), "{ci:?}");
        assert!(close(ci.high, 4.554_260, 1e-5), "{ci:?}");
        let one = mean_interval(&[7.0]);
        assert_eq!((one.low, one.high), (7.0, 7.0));
    }

    #[test]
    fn paired_t_of_one_to_four_by_hand() {
        // t = 2.5 / 0.645497 = √15 = 3.872983; with 3 df the t CDF has the closed form
        // F(t) = 1/2 + (x/(1+x²) + atan x)/π, x = t/√3 = √5: F = 0.984766, p = 0.030468.
        let d = paired_test(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!(close(d.t, 15f64.sqrt(), 1e-9));
        assert_eq!(d.df, 3.0);
        let x = 5f64.sqrt();
        let p = 2.0 * (0.5 - (x / (1.0 + x * x) + x.atan()) / std::f64::consts::PI);
        assert!(close(p, 0.030_468, 1e-5));
        assert!(close(d.p, p, 1e-9), "{d:?}");
        assert!(close(d.low, 0.445_740, 1e-5));
    }

    #[test]
    fn paired_test_of_identical_runs_gives_p_one_and_a_point_interval() {
        let d = paired_test(&[0.0, 0.0, 0.0]).unwrap();
        assert_eq!(
            (d.mean, d.low, d.high, d.p, d.p_wilcoxon),
            (0.0, 0.0, 0.0, 1.0, 1.0)
        );
        let d = paired_test(&[-2.0, -2.0]).unwrap();
        assert_eq!((d.low, d.high, d.p), (-2.0, -2.0, 0.0));
        assert!(paired_test(&[1.0]).is_none());
    }

    #[test]
    fn wilcoxon_without_ties_by_hand() {
        // n = 4, W+ = 10, mean 5, variance 4·5·9/24 = 7.5, z = (5 − 0.5)/√7.5 = 1.643168,
        // p = 2(1 − Φ(z)) = 0.100348.
        assert!(close(
            wilcoxon_signed_rank_p(&[1.0, 2.0, 3.0, 4.0]),
            0.100_348,
            1e-5
        ));
    }

    #[test]
    fn wilcoxon_with_ties_and_zeros_by_hand() {
        // The 0 is dropped; |d| = 1, 1, 2, 2 get ranks 1.5, 1.5, 3.5, 3.5; W+ = 8.5;
        // variance 7.5 − (6 + 6)/48 = 7.25; z = (3.5 − 0.5)/√7.25 = 1.114172;
        // p = 2(1 − Φ(z)) = 0.265205.
        let p = wilcoxon_signed_rank_p(&[1.0, -1.0, 2.0, 2.0, 0.0]);
        assert!(close(p, 0.265_205, 1e-5), "{p}");
    }
}
