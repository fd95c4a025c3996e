//! Small descriptive statistics.

use crate::Spread;

pub(crate) fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

pub(crate) fn std_pop(v: &[f64], m: f64) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    }
}

/// Percentile `p` (0..=100) of ascending-sorted values by linear interpolation
/// between order statistics (Hyndman-Fan type 7, numpy's default). 0 when empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        1 => sorted[0],
        n => {
            let h = (n - 1) as f64 * (p / 100.0).clamp(0.0, 1.0);
            let lo = h.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
        }
    }
}

pub(crate) fn spread(values: &[f64]) -> Spread {
    let mut s = values.to_vec();
    s.sort_by(f64::total_cmp);
    let m = mean(&s);
    let n = s.len();
    let std = if n > 1 {
        (s.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Spread {
        std,
        min: s.first().copied().unwrap_or(0.0),
        max: s.last().copied().unwrap_or(0.0),
        p05: percentile(&s, 5.0),
        p25: percentile(&s, 25.0),
        p50: percentile(&s, 50.0),
        p75: percentile(&s, 75.0),
        p95: percentile(&s, 95.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_match_numpy_type7() {
        let s = [1.0, 2.0, 3.0, 4.0, 10.0];
        assert_eq!(percentile(&s, 50.0), 3.0);
        assert!((percentile(&s, 25.0) - 2.0).abs() < 1e-12);
        assert!((percentile(&s, 95.0) - 8.8).abs() < 1e-12);
        let sp = spread(&[3.0, 1.0, 2.0]);
        assert_eq!((sp.min, sp.max, sp.p50), (1.0, 3.0, 2.0));
        assert!((sp.std - 1.0).abs() < 1e-12);
    }
}
