//! Timing statistics of the loop: samples kept for the run, percentiles on demand.

use serde::Serialize;

/// p50/p99/max of a sample set, µs.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub count: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

pub fn percentiles(samples: &[f32]) -> Percentiles {
    if samples.is_empty() {
        return Percentiles::default();
    }
    let mut v = samples.to_vec();
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64;
    Percentiles {
        count: v.len(),
        p50_us: at(0.5),
        p99_us: at(0.99),
        max_us: *v.last().unwrap_or(&0.0) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn percentiles_of_a_known_set() {
        let v: Vec<f32> = (1..=101).map(|x| x as f32).collect();
        let p = percentiles(&v);
        assert_eq!(
            (p.p50_us, p.p99_us, p.max_us, p.count),
            (51.0, 100.0, 101.0, 101)
        );
        assert_eq!(percentiles(&[]).count, 0);
    }
}
