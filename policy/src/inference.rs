//! Acting: batched for actor workers ([`Policy`], candle), single-step for the robot agent
//! ([`SingleStepActor`], plain loops on the caller's thread).
//!
//! Inputs are raw (unnormalized) 49-float frames, oldest first; the policy applies its own
//! normalizer, so a caller never needs the statistics.
//!
//! Why two paths: candle splits every matrix product over rayon's pool, which is right for a
//! batch of 32 histories and wrong for a 100 Hz loop. A batch-1 forward is a few matrix–vector
//! products bound by reading the weights; on the loop's own (real-time) thread it waits for no
//! pool that training keeps busy, allocates nothing and costs the same whatever the load.

use crate::networks::{Mlp, HISTORY_DIM};
use crate::weights::PolicyWeights;
use candle_core::{Device, Result, Tensor};
use keyest_proto::{frame, NUM_JOINTS};

/// A policy ready to act.
#[derive(Debug, Clone)]
pub struct Policy {
    pub weights: PolicyWeights,
    pub device: Device,
}

impl Policy {
    pub fn new(weights: PolicyWeights) -> Self {
        let device = weights.model.device.clone();
        Self { weights, device }
    }

    /// Normalized history tensor `[B, 2450]` from raw flat histories.
    pub fn history_tensor(&self, histories: &[f32]) -> Result<Tensor> {
        let mut v = histories.to_vec();
        self.weights.frame_norm.normalize_in_place(&mut v);
        Tensor::from_vec(
            v,
            (histories.len() / HISTORY_DIM, HISTORY_DIM),
            &self.device,
        )
    }

    /// Mean actions for `B` raw histories (`B × 2450`), flat `B × 12`.
    pub fn act_mean_batch(&self, histories: &[f32]) -> Result<Vec<f32>> {
        let h = self.history_tensor(histories)?;
        self.weights.model.act_mean(&h)?.flatten_all()?.to_vec1()
    }

    /// Sampled actions: mean + std × `noise` (`B × 12` standard normal draws from the caller's
    /// seeded generator).
    pub fn act_sampled_batch(&self, histories: &[f32], noise: &[f32]) -> Result<Vec<f32>> {
        let mean = self.act_mean_batch(histories)?;
        let std: Vec<f32> = self.weights.model.log_std.as_tensor().exp()?.to_vec1()?;
        Ok(mean
            .iter()
            .zip(noise)
            .enumerate()
            .map(|(i, (m, n))| m + std[i % NUM_JOINTS] * n)
            .collect())
    }
}

/// One dense layer as host vectors: `out = W x + b`, `W` row-major `[out, in]` (candle's
/// layout of [`crate::networks::Linear`]).
#[derive(Debug, Clone)]
struct HostLinear {
    weight: Vec<f32>,
    bias: Vec<f32>,
    inp: usize,
}

impl HostLinear {
    fn out_dim(&self) -> usize {
        self.bias.len()
    }

    /// `out = W x + b`, then ELU(α = 1) unless `last`.
    fn forward(&self, x: &[f32], out: &mut Vec<f32>, last: bool) {
        out.clear();
        out.extend(
            self.weight
                .chunks_exact(self.inp)
                .zip(&self.bias)
                .map(|(row, b)| {
                    let y = dot(row, x) + b;
                    if last || y > 0.0 {
                        y
                    } else {
                        y.exp_m1()
                    }
                }),
        );
    }
}

/// Dot product with eight partial sums: f32 additions are not reassociated by the compiler,
/// so a single accumulator would not vectorize.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0f32; 8];
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

fn host_mlp(m: &Mlp) -> Result<Vec<HostLinear>> {
    m.layers
        .iter()
        .map(|l| {
            let w = l.weight.as_tensor();
            Ok(HostLinear {
                inp: w.dims()[1],
                weight: w.flatten_all()?.to_vec1()?,
                bias: l.bias.as_tensor().to_vec1()?,
            })
        })
        .collect()
}

/// The actor (encoder → mean latent and estimates → backbone) for one history at a time, on
/// the calling thread. Built off the control thread from a [`PolicyWeights`]; acting only reads
/// its own vectors and reuses its scratch buffers.
#[derive(Debug, Clone)]
pub struct SingleStepActor {
    pub policy_version: u64,
    frame_mean: Vec<f32>,
    frame_inv_std: Vec<f32>,
    clip: f32,
    encoder: Vec<HostLinear>,
    backbone: Vec<HostLinear>,
    estimate_dim: usize,
    latent_dim: usize,
    /// Where the base velocity sits in the estimates, and its field's scale (variants that
    /// estimate it).
    base_lin_vel: Option<(usize, f32)>,
    /// The last `act`'s explicit estimates (the privileged layout's scaled units).
    estimates: Vec<f32>,
    input: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl SingleStepActor {
    pub fn new(w: &PolicyWeights) -> Result<Self> {
        let n = &w.frame_norm;
        let model = &w.model;
        let estimate_dim = model.variant.estimate_dim();
        let latent_dim = if model.variant.has_latent() {
            model.config.latent_dim
        } else {
            0
        };
        Ok(Self {
            policy_version: w.policy_version,
            frame_mean: n.mean.iter().map(|&m| m as f32).collect(),
            frame_inv_std: n.inv_std(),
            clip: n.clip,
            encoder: host_mlp(&model.encoder)?,
            backbone: host_mlp(&model.backbone)?,
            estimate_dim,
            latent_dim,
            base_lin_vel: base_lin_vel_offset(model.variant),
            estimates: Vec::with_capacity(estimate_dim),
            input: Vec::with_capacity(HISTORY_DIM),
            a: Vec::new(),
            b: Vec::new(),
        })
    }

    /// The deterministic action for one raw history (`2450` floats, oldest frame first).
    pub fn act(&mut self, history: &[f32]) -> Result<[f32; NUM_JOINTS]> {
        if history.len() != HISTORY_DIM {
            candle_core::bail!(
                "history has {} floats, the actor takes {HISTORY_DIM}",
                history.len()
            );
        }
        self.input.clear();
        self.input
            .extend(history.chunks_exact(frame::DIM).flat_map(|f| {
                f.iter()
                    .zip(&self.frame_mean)
                    .zip(&self.frame_inv_std)
                    .map(|((x, m), s)| ((x - m) * s).clamp(-self.clip, self.clip))
            }));
        run_layers(&self.encoder, &self.input, &mut self.a, &mut self.b);
        // Encoder output: [estimates | latent mean | latent log-variance]; the backbone takes
        // [current frame | latent mean | estimates].
        let enc = std::mem::take(&mut self.a);
        let (est, lat) = (self.estimate_dim, self.latent_dim);
        self.input.drain(..HISTORY_DIM - frame::DIM);
        self.input.extend_from_slice(&enc[est..est + lat]);
        self.input.extend_from_slice(&enc[..est]);
        self.estimates.clear();
        self.estimates.extend_from_slice(&enc[..est]);
        self.a = enc;
        run_layers(&self.backbone, &self.input, &mut self.a, &mut self.b);
        let mut out = [0.0; NUM_JOINTS];
        out.copy_from_slice(&self.a[..NUM_JOINTS]);
        Ok(out)
    }
}

impl SingleStepActor {
    /// The base linear velocity the last `act` estimated, m/s in the base frame; `None` for a
    /// variant without that estimate or before the first `act`.
    pub fn base_lin_vel_estimate_m_s(&self) -> Option<[f32; 3]> {
        let (offset, scale) = self.base_lin_vel?;
        let v = self.estimates.get(offset..offset + 3)?;
        Some([v[0] / scale, v[1] / scale, v[2] / scale])
    }
}

/// Offset of the base velocity among a variant's estimates, and its field's scale.
fn base_lin_vel_offset(variant: crate::Variant) -> Option<(usize, f32)> {
    let mut offset = 0;
    for e in variant.estimates() {
        if *e == crate::Estimate::BaseLinVel {
            return Some((offset, e.field().scale));
        }
        offset += e.dim();
    }
    None
}

/// Runs `layers` on `x`; the result ends in `a` (`b` is scratch).
fn run_layers(layers: &[HostLinear], x: &[f32], a: &mut Vec<f32>, b: &mut Vec<f32>) {
    let n = layers.len();
    for (i, l) in layers.iter().enumerate() {
        debug_assert!(i > 0 || l.inp == x.len());
        let input: &[f32] = if i == 0 { x } else { a };
        l.forward(input, b, i + 1 == n);
        std::mem::swap(a, b);
        debug_assert_eq!(a.len(), l.out_dim());
    }
}
