//! Running observation normalization (mean and variance over everything seen so far).
//!
//! Statistics are kept in f64 and merged with the parallel-variance formula (Chan et al.), so
//! a batch update equals feeding the samples one by one. Normalized values are clipped at
//! ±`clip` so a wild observation cannot saturate the first layer.

use candle_core::{Device, Result, Tensor};

/// Per-feature running mean and variance.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningNorm {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
    pub clip: f32,
}

/// Clip of normalized values.
pub const DEFAULT_CLIP: f32 = 5.0;
/// Variance floor, so constant features map to 0 rather than to infinity.
const VAR_EPS: f64 = 1e-8;

impl RunningNorm {
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 0.0,
            clip: DEFAULT_CLIP,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds a batch of `rows` (flat, `n × dim`).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        let n = rows.len() / d;
        if n == 0 {
            return;
        }
        let mut bmean = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for (m, &x) in bmean.iter_mut().zip(r) {
                *m += x as f64;
            }
        }
        bmean.iter_mut().for_each(|m| *m /= n as f64);
        let mut bvar = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for ((v, &x), m) in bvar.iter_mut().zip(r).zip(&bmean) {
                *v += (x as f64 - m).powi(2);
            }
        }
        bvar.iter_mut().for_each(|v| *v /= n as f64);
        let (na, nb) = (self.count, n as f64);
        let total = na + nb;
        for k in 0..d {
            let delta = bmean[k] - self.mean[k];
            let m2 = if na > 0.0 { self.var[k] * na } else { 0.0 }
                + bvar[k] * nb
                + delta * delta * na * nb / total;
            self.mean[k] += delta * nb / total;
            self.var[k] = m2 / total;
        }
        self.count = total;
    }

    /// `1 / sqrt(var + ε)` per feature, as normalization multiplies by it.
    pub fn inv_std(&self) -> Vec<f32> {
        self.var
            .iter()
            .map(|v| (1.0 / (v + VAR_EPS).sqrt()) as f32)
            .collect()
    }

    /// Normalizes `rows` (flat, `n × dim`) in place.
    pub fn normalize_in_place(&self, rows: &mut [f32]) {
        let d = self.dim();
        let inv = self.inv_std();
        let mean: Vec<f32> = self.mean.iter().map(|&m| m as f32).collect();
        for r in rows.chunks_exact_mut(d) {
            for k in 0..d {
                r[k] = ((r[k] - mean[k]) * inv[k]).clamp(-self.clip, self.clip);
            }
        }
    }

    /// Normalizes `rows` and returns them as a `[n, dim]` tensor.
    pub fn normalize_tensor(&self, rows: &[f32], device: &Device) -> Result<Tensor> {
        let mut v = rows.to_vec();
        self.normalize_in_place(&mut v);
        Tensor::from_vec(v, (rows.len() / self.dim(), self.dim()), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_updates_match_the_statistics_of_all_samples() {
        let data: Vec<f32> = (0..300)
            .map(|i| ((i * 37) % 101) as f32 * 0.1 - 3.0)
            .collect();
        let mut n = RunningNorm::new(3);
        for chunk in data.chunks(3 * 7) {
            n.update(chunk);
        }
        for k in 0..3 {
            let col: Vec<f64> = data.iter().skip(k).step_by(3).map(|&x| x as f64).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / col.len() as f64;
            assert!((n.mean[k] - mean).abs() < 1e-9, "mean {k}");
            assert!((n.var[k] - var).abs() < 1e-9, "var {k}");
        }
        assert_eq!(n.count, 100.0);
        let mut x = vec![
            n.mean[0] as f32,
            1e9,
            n.mean[2] as f32 + n.var[2].sqrt() as f32,
        ];
        n.normalize_in_place(&mut x);
        assert!(x[0].abs() < 1e-5);
        assert_eq!(x[1], DEFAULT_CLIP);
        assert!((x[2] - 1.0).abs() < 1e-4);
    }
}
