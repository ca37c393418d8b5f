//! What a policy's representations carry about the robot it runs on: linear probes of the
//! episode's randomized parameters (base CoM offset, payload, friction, motor strength, PD
//! factors, latency) from the VAE latent's mean z and from the backbone's last hidden layer.
//!
//! The actor can only adapt to a parameter it cannot observe through what its history tells
//! the encoder: if z carries a parameter, a linear read-out of z predicts it on robots the
//! read-out never saw. Robots run the policy under the simulator's own command draws at the
//! given randomization; every `sample_every_steps` an env's (z, hidden layer, parameters) is
//! one sample once its episode is `warmup_s` old (a full history). Envs of even index fit the
//! ridge regression, odd ones test it: R² on the test robots, per parameter (1: read exactly,
//! 0: no better than the parameters' mean, below 0: worse).

use crate::driver::Driver;
use crate::AnalysisError;
use candle_core::Tensor;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::PolicyWeights;
use keyest_proto::frame;
use keyest_sim::config::SimConfig;
use keyest_sim::{EnvShared, VecEnv};
use serde::{Deserialize, Serialize};

/// The parameters probed, in [`ProbeResult`]'s order.
pub const PARAMETERS: [&str; 9] = [
    "com_x_m",
    "com_y_m",
    "com_z_m",
    "payload_kg",
    "friction",
    "motor_strength",
    "kp_factor",
    "kd_factor",
    "latency_steps",
];

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeConfig {
    pub num_envs: usize,
    /// Simulated time, s.
    pub seconds: f32,
    pub sample_every_steps: usize,
    /// An episode's first seconds are left out (its history still holds the first frame).
    pub warmup_s: f32,
    /// Fraction of the randomization ranges the robots are drawn from (1: the paper's).
    pub randomization_scale: f32,
    pub seed: u64,
    /// Ridge penalty on the standardized features.
    pub ridge: f64,
}

impl Default for ProbeConfig {
    fn default() -> Self {
        Self {
            num_envs: 64,
            seconds: 30.0,
            sample_every_steps: 10,
            warmup_s: 1.0,
            randomization_scale: 1.0,
            seed: 0,
            ridge: 1e-2,
        }
    }
}

/// R² of one representation's linear read-out, per parameter.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProbeFit {
    pub representation: String,
    pub width: usize,
    /// Test R² per parameter, [`PARAMETERS`] order.
    pub r2: Vec<f64>,
    /// Mean over the samples of each feature's variance (how much the representation moves at
    /// all: a closed latent barely does).
    pub mean_feature_variance: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProbeResult {
    pub parameters: Vec<String>,
    pub train_samples: usize,
    pub test_samples: usize,
    pub fits: Vec<ProbeFit>,
    pub config: ProbeConfig,
}

/// One sample: the representations and the parameters of the env's episode.
struct Sample {
    train: bool,
    latent: Vec<f64>,
    hidden: Vec<f64>,
    target: [f64; 9],
}

/// Runs the probe.
pub fn probe(
    weights: &PolicyWeights,
    sim: &SimConfig,
    cfg: &ProbeConfig,
) -> Result<ProbeResult, AnalysisError> {
    let long_enough = cfg.seconds.is_finite() && cfg.seconds > cfg.warmup_s;
    if cfg.num_envs < 2 || cfg.sample_every_steps == 0 || !long_enough {
        return Err(AnalysisError::Invalid(
            "probe: num_envs >= 2, sample_every_steps >= 1 and seconds > warmup_s".into(),
        ));
    }
    let mut env = VecEnv::new(EnvShared::wukong4(sim.clone())?, cfg.num_envs, cfg.seed)?;
    env.set_randomization_scale(cfg.randomization_scale);
    for e in env.envs_mut() {
        e.reset()?;
    }
    let mut d = Driver::new(weights.clone(), env);
    let dt = sim.policy_dt_s();
    let steps = (cfg.seconds / dt).round() as usize;
    let warmup = (cfg.warmup_s / dt).round() as usize;
    let mut age = vec![0usize; cfg.num_envs];
    let mut samples = Vec::new();
    for k in 0..steps {
        if k % cfg.sample_every_steps == 0 {
            let (latent, hidden) = representations(&d)?;
            let (lw, hw) = (latent.len() / cfg.num_envs, hidden.len() / cfg.num_envs);
            for (e, &a) in age.iter().enumerate() {
                if a < warmup {
                    continue;
                }
                let p = d.env.envs()[e].params();
                let r = &p.robot;
                let c = r.base_com_offset_m.to_array();
                samples.push(Sample {
                    train: e % 2 == 0,
                    latent: latent[e * lw..(e + 1) * lw]
                        .iter()
                        .map(|&x| x as f64)
                        .collect(),
                    hidden: hidden[e * hw..(e + 1) * hw]
                        .iter()
                        .map(|&x| x as f64)
                        .collect(),
                    target: [
                        c[0] as f64,
                        c[1] as f64,
                        c[2] as f64,
                        r.payload_kg as f64,
                        r.friction as f64,
                        r.motor_strength as f64,
                        r.kp_factor as f64,
                        r.kd_factor as f64,
                        p.latency_steps as f64,
                    ],
                });
            }
        }
        let (_, s) = d.step(false)?;
        for (e, a) in age.iter_mut().enumerate() {
            *a = if s.terminated[e] || s.truncated[e] {
                0
            } else {
                *a + 1
            };
        }
    }
    let mut fits = Vec::new();
    if samples.first().is_some_and(|s| !s.latent.is_empty()) {
        fits.push(fit("latent_mean", &samples, |s| &s.latent, cfg.ridge)?);
    }
    fits.push(fit(
        "backbone_last_hidden",
        &samples,
        |s| &s.hidden,
        cfg.ridge,
    )?);
    Ok(ProbeResult {
        parameters: PARAMETERS.iter().map(|s| s.to_string()).collect(),
        train_samples: samples.iter().filter(|s| s.train).count(),
        test_samples: samples.iter().filter(|s| !s.train).count(),
        fits,
        config: cfg.clone(),
    })
}

/// Every env's latent mean (empty for a variant without one) and backbone last hidden layer,
/// row-major.
fn representations(d: &Driver) -> Result<(Vec<f32>, Vec<f32>), AnalysisError> {
    let m = &d.weights.model;
    let n = d.num_envs();
    let mut h = d.histories().as_slice().to_vec();
    d.weights.frame_norm.normalize_in_place(&mut h);
    let ht = Tensor::from_vec(h, (n, HISTORY_DIM), &m.device)?;
    let enc = m.encode(&ht)?;
    let latent = match &enc.latent_mean {
        Some(z) => z.flatten_all()?.to_vec1()?,
        None => Vec::new(),
    };
    let tail = m.latent_and_estimates(&enc, None)?;
    let current = ht.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
    let mut x = match &tail {
        Some(t) => Tensor::cat(&[&current, t], 1)?,
        None => current,
    };
    let hidden_layers = m.backbone.layers.len().saturating_sub(1);
    for l in &m.backbone.layers[..hidden_layers] {
        x = l.forward(&x)?.elu(1.0)?;
    }
    Ok((latent, x.flatten_all()?.to_vec1()?))
}

/// Ridge regression of every parameter on standardized features of the train samples, its R²
/// on the test samples.
fn fit(
    name: &str,
    samples: &[Sample],
    features: impl Fn(&Sample) -> &Vec<f64>,
    ridge: f64,
) -> Result<ProbeFit, AnalysisError> {
    let train: Vec<&Sample> = samples.iter().filter(|s| s.train).collect();
    let test: Vec<&Sample> = samples.iter().filter(|s| !s.train).collect();
    if train.len() < 2 || test.is_empty() {
        return Err(AnalysisError::Invalid(format!(
            "probe: {} train and {} test samples (run longer, or with more envs)",
            train.len(),
            test.len()
        )));
    }
    let w = features(train[0]).len();
    let (mean, std) = moments(train.iter().map(|s| features(s).as_slice()), w);
    let row = |s: &Sample| -> Vec<f64> {
        let mut r: Vec<f64> = features(s)
            .iter()
            .enumerate()
            .map(|(j, &v)| (v - mean[j]) / std[j])
            .collect();
        r.push(1.0);
        r
    };
    let dim = w + 1;
    let mut xtx = vec![0.0; dim * dim];
    let mut xty = vec![[0.0f64; 9]; dim];
    for s in &train {
        let r = row(s);
        for i in 0..dim {
            for j in 0..dim {
                xtx[i * dim + j] += r[i] * r[j];
            }
            for (p, y) in s.target.iter().enumerate() {
                xty[i][p] += r[i] * y;
            }
        }
    }
    for i in 0..w {
        xtx[i * dim + i] += ridge * train.len() as f64;
    }
    let l = cholesky(&xtx, dim).ok_or_else(|| {
        AnalysisError::Invalid(format!("probe: {name}'s normal equations are singular"))
    })?;
    let coef: Vec<Vec<f64>> = (0..9)
        .map(|p| solve(&l, dim, &xty.iter().map(|v| v[p]).collect::<Vec<_>>()))
        .collect();
    let mut r2 = Vec::with_capacity(9);
    let test_rows: Vec<Vec<f64>> = test.iter().map(|s| row(s)).collect();
    for (p, c) in coef.iter().enumerate() {
        let y_mean = test.iter().map(|s| s.target[p]).sum::<f64>() / test.len() as f64;
        let (mut res, mut tot) = (0.0, 0.0);
        for (s, r) in test.iter().zip(&test_rows) {
            let pred: f64 = r.iter().zip(c).map(|(a, b)| a * b).sum();
            res += (s.target[p] - pred).powi(2);
            tot += (s.target[p] - y_mean).powi(2);
        }
        r2.push(if tot > 0.0 { 1.0 - res / tot } else { 0.0 });
    }
    let raw_var = {
        let (m, _) = moments(samples.iter().map(|s| features(s).as_slice()), w);
        samples
            .iter()
            .map(|s| {
                features(s)
                    .iter()
                    .zip(&m)
                    .map(|(v, m)| (v - m).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / (samples.len() * w.max(1)) as f64
    };
    Ok(ProbeFit {
        representation: name.to_string(),
        width: w,
        r2,
        mean_feature_variance: raw_var,
    })
}

/// Per-feature mean and standard deviation (a constant feature gets 1, so it standardizes to 0).
fn moments<'a>(rows: impl Iterator<Item = &'a [f64]> + Clone, w: usize) -> (Vec<f64>, Vec<f64>) {
    let mut mean = vec![0.0; w];
    let mut n = 0.0;
    for r in rows.clone() {
        mean.iter_mut().zip(r).for_each(|(m, v)| *m += v);
        n += 1.0;
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0; w];
    for r in rows {
        var.iter_mut()
            .zip(r)
            .zip(&mean)
            .for_each(|((s, v), m)| *s += (v - m).powi(2));
    }
    let std = var
        .iter()
        .map(|s| {
            let sd = (s / n).sqrt();
            if sd > 1e-9 {
                sd
            } else {
                1.0
            }
        })
        .collect();
    (mean, std)
}

/// Lower-triangular L with L·Lᵀ = a (a symmetric positive definite, `dim × dim`).
fn cholesky(a: &[f64], dim: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; dim * dim];
    for i in 0..dim {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * dim + k] * l[j * dim + k]).sum();
            if i == j {
                let d = a[i * dim + i] - s;
                if d <= 0.0 {
                    return None;
                }
                l[i * dim + i] = d.sqrt();
            } else {
                l[i * dim + j] = (a[i * dim + j] - s) / l[j * dim + j];
            }
        }
    }
    Some(l)
}

/// x with L·Lᵀ·x = b.
fn solve(l: &[f64], dim: usize, b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; dim];
    for i in 0..dim {
        let s: f64 = (0..i).map(|k| l[i * dim + k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i * dim + i];
    }
    let mut x = vec![0.0; dim];
    for i in (0..dim).rev() {
        let s: f64 = (i + 1..dim).map(|k| l[k * dim + i] * x[k]).sum();
        x[i] = (y[i] - s) / l[i * dim + i];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_system() {
        // a = [[4, 2], [2, 3]], b = [2, 1] -> x = [0.5, 0].
        let l = cholesky(&[4.0, 2.0, 2.0, 3.0], 2).unwrap();
        let x = solve(&l, 2, &[2.0, 1.0]);
        assert!((x[0] - 0.5).abs() < 1e-12 && x[1].abs() < 1e-12, "{x:?}");
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    #[test]
    fn a_feature_that_is_a_parameter_reads_it_and_noise_does_not() {
        // Feature 0 is the payload plus a little noise; feature 1 is noise.
        let mut rng = keyest_policy::networks::SplitMix(3);
        let samples: Vec<Sample> = (0..400)
            .map(|i| {
                let payload = 12.0 * rng.next_f64() - 2.0;
                let mut target = [0.0; 9];
                target[3] = payload;
                target[0] = rng.next_f64();
                Sample {
                    train: i % 2 == 0,
                    latent: vec![payload + 0.1 * rng.next_f64(), rng.next_f64()],
                    hidden: vec![],
                    target,
                }
            })
            .collect();
        let f = fit("latent_mean", &samples, |s| &s.latent, 1e-3).unwrap();
        assert!(f.r2[3] > 0.99, "payload R² {}", f.r2[3]);
        assert!(f.r2[0] < 0.05, "noise R² {}", f.r2[0]);
    }
}
