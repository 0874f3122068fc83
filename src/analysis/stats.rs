//! Capsule averages and steady values, `docs/design.md` §5 "Averages" and issue 4's `summary.json`:
//!
//! - ⟨A⟩ over N capsules with error bar err = std/√N, std the sample standard deviation
//!   (N − 1 in the denominator), as in Guglietta et al. (2023). For N = 1 the error is 0 by
//!   convention (a single capsule has no spread to estimate).
//! - The steady value of a time series is its mean over the last fifth of the run: the samples
//!   with t ≥ t_last − (t_last − t_first)/5, which with uniform output is the last fifth of the
//!   samples.

use serde::{Deserialize, Serialize};

/// Fraction of the run, at its end, over which [`steady_value`] averages.
pub const STEADY_FRACTION: f64 = 0.2;

/// A mean with its error bar; serialises as `{"mean": …, "err": …}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Average {
    pub mean: f64,
    /// std/√N with the sample std (N − 1); 0 for N = 1.
    pub err: f64,
    /// Number of values averaged (not serialised).
    #[serde(skip)]
    pub n: usize,
}

/// Why a statistic could not be formed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("no values to average")]
    Empty,
    #[error("times and values differ in length ({times} times, {values} values)")]
    LengthMismatch { times: usize, values: usize },
    #[error("value {index} is not finite ({value})")]
    NonFinite { index: usize, value: f64 },
}

/// ⟨A⟩ over capsules with err = std/√N (sample std, N − 1; err = 0 for N = 1).
pub fn capsule_average(values: &[f64]) -> Result<Average, StatsError> {
    if values.is_empty() {
        return Err(StatsError::Empty);
    }
    check_finite(values)?;
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let err = if n == 1 {
        0.0
    } else {
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt()
    };
    Ok(Average { mean, err, n })
}

/// Mean of `values` over the last fifth of the time span of `times` (see the module doc).
/// Times may be in any order.
pub fn steady_value(times: &[f64], values: &[f64]) -> Result<f64, StatsError> {
    let window = late_window(times, values, STEADY_FRACTION)?;
    // Non-empty: the sample at t_last always qualifies.
    Ok(window.iter().map(|w| w.1).sum::<f64>() / window.len() as f64)
}

/// The samples (t, value), in the given order, with t ≥ t_last − fraction·(t_last − t_first),
/// after checking lengths and finiteness.
fn late_window(
    times: &[f64],
    values: &[f64],
    fraction: f64,
) -> Result<Vec<(f64, f64)>, StatsError> {
    if times.len() != values.len() {
        return Err(StatsError::LengthMismatch {
            times: times.len(),
            values: values.len(),
        });
    }
    if times.is_empty() {
        return Err(StatsError::Empty);
    }
    check_finite(times)?;
    check_finite(values)?;
    let t_first = times.iter().copied().fold(f64::INFINITY, f64::min);
    let t_last = times.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let t_start = t_last - fraction * (t_last - t_first);
    Ok(times
        .iter()
        .zip(values)
        .filter(|(&t, _)| t >= t_start)
        .map(|(&t, &v)| (t, v))
        .collect())
}

/// Number of consecutive blocks whose means give the error bar of [`steady_average`].
pub const STEADY_BLOCKS: usize = 5;

/// Mean of `values` over the samples with t ≥ t_last − fraction·(t_last − t_first), with the
/// error of that time mean from block averaging (Flyvbjerg & Petersen 1989): the window is cut
/// into [`STEADY_BLOCKS`] consecutive blocks of equal sample count and err = std/√B of the block
/// means, which is honest for correlated samples as long as a block outlasts the correlation
/// time. Fewer samples than blocks: err = 0 (no estimate). Times may be in any order.
pub fn steady_average(times: &[f64], values: &[f64], fraction: f64) -> Result<Average, StatsError> {
    let mut window = late_window(times, values, fraction)?;
    window.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = window.len();
    let mean = window.iter().map(|w| w.1).sum::<f64>() / n as f64;
    if n < STEADY_BLOCKS {
        return Ok(Average { mean, err: 0.0, n });
    }
    let blocks: Vec<f64> = (0..STEADY_BLOCKS)
        .map(|b| {
            let part = &window[b * n / STEADY_BLOCKS..(b + 1) * n / STEADY_BLOCKS];
            part.iter().map(|w| w.1).sum::<f64>() / part.len() as f64
        })
        .collect();
    let err = capsule_average(&blocks)?.err;
    Ok(Average { mean, err, n })
}

fn check_finite(values: &[f64]) -> Result<(), StatsError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(StatsError::NonFinite {
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn average_of_known_values() {
        // mean 5, sample variance ((−3)²+(−1)²+1²+3²)/3 = 20/3, err = √(20/3/4).
        let a = capsule_average(&[2.0, 4.0, 6.0, 8.0]).unwrap();
        assert_eq!(a.n, 4);
        assert!((a.mean - 5.0).abs() < 1e-15);
        assert!((a.err - (20.0_f64 / 12.0).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn single_capsule_has_zero_error() {
        let a = capsule_average(&[0.3]).unwrap();
        assert_eq!((a.mean, a.err, a.n), (0.3, 0.0, 1));
    }

    #[test]
    fn identical_values_have_zero_error() {
        let a = capsule_average(&[0.1; 7]).unwrap();
        assert!((a.mean - 0.1).abs() < 1e-16);
        assert!(a.err.abs() < 1e-16);
    }

    #[test]
    fn average_rejects_empty_and_non_finite() {
        assert_eq!(capsule_average(&[]), Err(StatsError::Empty));
        assert!(matches!(
            capsule_average(&[1.0, f64::NAN]),
            Err(StatsError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn average_serialises_as_mean_and_err() {
        let a = capsule_average(&[1.0, 3.0]).unwrap();
        let json = serde_json::to_value(a).unwrap();
        assert_eq!(json, serde_json::json!({"mean": 2.0, "err": 1.0}));
    }

    #[test]
    fn steady_value_is_mean_of_last_fifth() {
        // t = 0..=10, window t ≥ 8: values 8, 9, 10 → 9. A ramp makes any other window differ.
        let t: Vec<f64> = (0..=10).map(f64::from).collect();
        let v = t.clone();
        assert!((steady_value(&t, &v).unwrap() - 9.0).abs() < 1e-15);
        // Order does not matter.
        let (mut tr, mut vr) = (t.clone(), v.clone());
        tr.reverse();
        vr.reverse();
        assert!((steady_value(&tr, &vr).unwrap() - 9.0).abs() < 1e-15);
        // 100 uniform samples: exactly the last 20 (t from 80 to 99 in a span of 99 → t ≥ 79.2).
        let t: Vec<f64> = (0..100).map(f64::from).collect();
        let expect = (80..100).map(f64::from).sum::<f64>() / 20.0;
        assert!((steady_value(&t, &t).unwrap() - expect).abs() < 1e-12);
    }

    #[test]
    fn steady_value_of_one_sample_and_errors() {
        assert_eq!(steady_value(&[3.0], &[0.25]), Ok(0.25));
        assert_eq!(steady_value(&[], &[]), Err(StatsError::Empty));
        assert_eq!(
            steady_value(&[1.0, 2.0], &[1.0]),
            Err(StatsError::LengthMismatch {
                times: 2,
                values: 1
            })
        );
        assert!(matches!(
            steady_value(&[1.0, f64::INFINITY], &[1.0, 2.0]),
            Err(StatsError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn steady_average_has_block_errors() {
        // A constant has no error; the window is the last half.
        let t: Vec<f64> = (0..=100).map(f64::from).collect();
        let a = steady_average(&t, &[2.0; 101], 0.5).unwrap();
        assert_eq!((a.mean, a.err, a.n), (2.0, 0.0, 51));
        // Alternating ±1 around 3 on 50 samples: every block of 20 averages to 3 → err 0.
        let v: Vec<f64> = (0..=100)
            .map(|i| 3.0 + if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let a = steady_average(&t[..100], &v[..100], 1.0).unwrap();
        assert!((a.mean - 3.0).abs() < 1e-15 && a.err < 1e-15, "{a:?}");
        // A ramp over the window: block means 1, 3, 5, 7, 9 (blocks of 2 samples of 0..10).
        let t: Vec<f64> = (0..10).map(f64::from).collect();
        let a = steady_average(&t, &t, 1.0).unwrap();
        let expect = capsule_average(&[0.5, 2.5, 4.5, 6.5, 8.5]).unwrap().err;
        assert!(
            (a.mean - 4.5).abs() < 1e-15 && (a.err - expect).abs() < 1e-15,
            "{a:?}"
        );
        assert_eq!(steady_average(&[1.0], &[4.0], 0.2).unwrap().err, 0.0);
    }
}
