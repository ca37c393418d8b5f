//! The losses of [`crate::ppo`] and their gradient, derived by hand, on the CPU.
//!
//! The same networks, losses and numbers as candle's autograd over [`crate::ppo::losses`]
//! (the test `hand_derived_gradients_match_autograd` holds the two within float tolerance),
//! without a graph: each layer's forward keeps its activated output, the backward runs the
//! three matrix products of a dense layer on gemm and every element-wise step (bias, ELU and
//! its derivative, the Gaussian log-probability, the clipped surrogate and value losses, the
//! estimation, reconstruction and KL terms) as one loop. candle spends most of a CPU update
//! outside its matrix products: one pass and one allocation per op, a zeroed accumulator per
//! node, a thread pool woken for every small op.
//!
//! ELU's derivative is read off its output: `h > 0 ⇔ x > 0`, and `elu'(x) = h + 1` below zero.

mod dense;

use crate::config::PpoConfig;
use dense::concat_rows;
pub use dense::{sum_of_squares, FlatNetworks};
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::Estimate;
use keyest_proto::{frame, obs, privileged, NUM_JOINTS};

const LN_2PI: f32 = 1.837_877_1;

/// A mini-batch in host memory, row-major.
#[derive(Debug, Clone, Default)]
pub struct HostBatch {
    pub len: usize,
    /// `B × 2450`, normalized.
    pub histories: Vec<f32>,
    /// `B × 154`, normalized (the critic's input).
    pub privileged: Vec<f32>,
    /// `B × 154`, raw (the estimates' truths).
    pub privileged_raw: Vec<f32>,
    pub actions: Vec<f32>,
    pub old_log_probs: Vec<f32>,
    pub old_values: Vec<f32>,
    pub returns: Vec<f32>,
    pub advantages: Vec<f32>,
    pub old_means: Vec<f32>,
    pub old_log_std: Vec<f32>,
    /// `B × latent` standard normal draws for the decoder's sample (variants with a latent).
    pub latent_noise: Option<Vec<f32>>,
    /// The decoder's target when it is not the current frame's proprioception: `B × 42`
    /// normalized, and `B` weights (1 in the loss, 0 left out).
    pub reconstruction_target: Option<(Vec<f32>, Vec<f32>)>,
    /// `B × 2450`, normalized: the mirror images of `histories`, for the mirror loss.
    pub mirrored_histories: Option<Vec<f32>>,
}

/// The loss terms of one mini-batch, as numbers.
#[derive(Debug, Clone, Default)]
pub struct LossValues {
    pub total: f64,
    pub surrogate: f64,
    pub value: f64,
    pub entropy: f64,
    pub estimation: Vec<(Estimate, f64)>,
    pub reconstruction: Option<f64>,
    pub vae_kl: Option<f64>,
    pub approx_kl: f64,
    /// The mirror loss, where the batch has mirrored histories and `symmetry_coef` > 0.
    pub symmetry: Option<f64>,
}

/// The encoder's output split by meaning: `[ê | μ_z | log σ²_z]` per row.
struct Encoded<'a> {
    out: &'a [f32],
    width: usize,
    estimate_dim: usize,
    latent_dim: usize,
}

impl Encoded<'_> {
    fn estimate(&self, r: usize) -> &[f32] {
        &self.out[r * self.width..r * self.width + self.estimate_dim]
    }
    fn latent_mean(&self, r: usize) -> &[f32] {
        let o = r * self.width + self.estimate_dim;
        &self.out[o..o + self.latent_dim]
    }
    fn latent_log_var(&self, r: usize) -> &[f32] {
        let o = r * self.width + self.estimate_dim + self.latent_dim;
        &self.out[o..o + self.latent_dim]
    }
}

/// The mini-batch's losses, with their gradient by every parameter written into `grad`
/// (zeroed here first; flat, in [`ActorCritic::named_parameters`] order). The steps follow
/// the data: encoder, policy (backbone and surrogate), value (critic), estimates, latent
/// (decoder and KL), back through the encoder.
pub fn loss_and_gradient(
    net: &FlatNetworks,
    p: &[f32],
    cfg: &PpoConfig,
    mb: &HostBatch,
    grad: &mut [f32],
) -> LossValues {
    grad.iter_mut().for_each(|g| *g = 0.0);
    let b = mb.len;
    let cur_off = HISTORY_DIM - frame::DIM;
    let current = concat_rows(&[(&mb.histories[cur_off..], HISTORY_DIM, frame::DIM)], b);

    let enc_acts = net.encoder.forward(p, &mb.histories, b);
    let enc = Encoded {
        out: enc_acts.last().expect("the encoder has layers"),
        width: net.encoder.out_dim(),
        estimate_dim: net.estimate_dim,
        latent_dim: net.latent_dim,
    };
    // The loss's gradient at the encoder's output, gathered from every head.
    let mut d_enc = vec![0.0f32; b * enc.width];

    let mirror_target = match &mb.mirrored_histories {
        Some(h) if cfg.symmetry_coef > 0.0 => Some(mirrored_action_means(net, p, h, b)),
        _ => None,
    };
    let x = StepInputs {
        net,
        p,
        cfg,
        mb,
        current: &current,
        enc,
        mirror_target: mirror_target.as_deref(),
    };
    let (surrogate, entropy, mean, symmetry) = policy_step(&x, grad, &mut d_enc);
    let value = value_step(&x, grad);
    let estimation = estimation_step(&x, &mut d_enc);
    let (reconstruction, vae_kl) = latent_step(&x, grad, &mut d_enc);
    net.encoder
        .backward(p, grad, (&mb.histories, &enc_acts), d_enc, false);

    let mut total = surrogate + cfg.value_loss_coef * value - cfg.entropy_coef * entropy;
    for &(e, mse) in &estimation {
        total += estimate_coef(cfg, e) * mse;
    }
    total += cfg.reconstruction_coef * reconstruction.unwrap_or(0.0);
    total += cfg.kl_weight(net.latent_dim) * vae_kl.unwrap_or(0.0);
    total += cfg.symmetry_coef * symmetry.unwrap_or(0.0);
    LossValues {
        total,
        surrogate,
        value,
        entropy,
        estimation,
        reconstruction,
        vae_kl,
        approx_kl: behaviour_kl(mb, &mean, &p[net.log_std..net.log_std + NUM_JOINTS]),
        symmetry,
    }
}

/// The mirror image of the policy's action means on the mirrored histories (`B × 12`), the
/// mirror loss's target: encoder and backbone forward only, since its gradient is stopped.
fn mirrored_action_means(net: &FlatNetworks, p: &[f32], histories: &[f32], b: usize) -> Vec<f32> {
    let enc_acts = net.encoder.forward(p, histories, b);
    let enc = enc_acts.last().expect("the encoder has layers");
    let width = net.encoder.out_dim();
    let (est_dim, lat) = (net.estimate_dim, net.latent_dim);
    let cur_off = HISTORY_DIM - frame::DIM;
    let bb_in = concat_rows(
        &[
            (&histories[cur_off..], HISTORY_DIM, frame::DIM),
            (&enc[est_dim..], width, lat),
            (enc, width, est_dim),
        ],
        b,
    );
    let mut mean = net
        .backbone
        .forward(p, &bb_in, b)
        .pop()
        .expect("the backbone has layers");
    for a in mean.chunks_exact_mut(NUM_JOINTS) {
        keyest_proto::mirror::mirror_joints_in_place(a);
    }
    mean
}

/// What every step of one mini-batch reads: the networks over the flat parameters, the
/// config, the batch, its current frames and the encoder's output.
struct StepInputs<'a> {
    net: &'a FlatNetworks,
    p: &'a [f32],
    cfg: &'a PpoConfig,
    mb: &'a HostBatch,
    current: &'a [f32],
    enc: Encoded<'a>,
    /// The mirror loss's target (`B × 12`), when it is on.
    mirror_target: Option<&'a [f32]>,
}

fn estimate_coef(cfg: &PpoConfig, e: Estimate) -> f64 {
    match e {
        Estimate::BaseLinVel => cfg.base_lin_vel_coef,
        Estimate::FootHeightmap => cfg.foot_heightmap_coef,
        Estimate::BaseHeight => cfg.base_height_coef,
    }
}

/// Backbone on (o_t, command, μ_z, ê), the clipped surrogate over the Gaussian
/// log-probability, the entropy and the mirror loss; back through the backbone into `d_enc`
/// unless the policy's gradient stops at the estimates. Returns (surrogate, entropy, action
/// means, mirror loss).
fn policy_step(
    x: &StepInputs,
    grad: &mut [f32],
    d_enc: &mut [f32],
) -> (f64, f64, Vec<f32>, Option<f64>) {
    let (net, p, cfg, mb, current, enc) = (x.net, x.p, x.cfg, x.mb, x.current, &x.enc);
    let b = mb.len;
    let (bf, eps) = (b as f32, cfg.clip_param as f32);
    let (est_dim, lat) = (enc.estimate_dim, enc.latent_dim);
    let bb_in = concat_rows(
        &[
            (current, frame::DIM, frame::DIM),
            (&enc.out[est_dim..], enc.width, lat),
            (enc.out, enc.width, est_dim),
        ],
        b,
    );
    let mut bb_acts = net.backbone.forward(p, &bb_in, b);
    let log_std = &p[net.log_std..net.log_std + NUM_JOINTS];
    let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
    let mut d_mean = vec![0.0f32; b * NUM_JOINTS];
    let mut d_log_std = [0.0f32; NUM_JOINTS];
    let mut surrogate = 0.0f64;
    {
        let mean = bb_acts.last().expect("the backbone has layers");
        for r in 0..b {
            let row = r * NUM_JOINTS..(r + 1) * NUM_JOINTS;
            let (a, m) = (&mb.actions[row.clone()], &mean[row.clone()]);
            let mut lp = -0.5 * LN_2PI * NUM_JOINTS as f32;
            for j in 0..NUM_JOINTS {
                let z = (a[j] - m[j]) / std[j];
                lp += -0.5 * z * z - log_std[j];
            }
            let ratio = (lp - mb.old_log_probs[r]).exp();
            let adv = mb.advantages[r];
            let surr = -ratio * adv;
            let surr_clipped = -ratio.clamp(1.0 - eps, 1.0 + eps) * adv;
            surrogate += surr.max(surr_clipped) as f64;
            // The unclipped branch carries the gradient where it is the larger (inside the
            // clip range the two are equal); the clipped branch's is zero outside the range.
            if surr >= surr_clipped {
                let d_lp = -adv * ratio / bf;
                for j in 0..NUM_JOINTS {
                    let z = (a[j] - m[j]) / std[j];
                    d_mean[r * NUM_JOINTS + j] = d_lp * z / std[j];
                    d_log_std[j] += d_lp * (z * z - 1.0);
                }
            }
        }
    }
    surrogate /= b as f64;
    // The mirror loss: mean over rows of ‖μ − target‖², its gradient on μ only.
    let symmetry = x.mirror_target.map(|target| {
        let mean = bb_acts.last().expect("the backbone has layers");
        let c = cfg.symmetry_coef as f32;
        let mut sum = 0.0f64;
        for ((d, &m), &t) in d_mean.iter_mut().zip(mean).zip(target) {
            let diff = m - t;
            sum += f64::from(diff * diff);
            *d += 2.0 * c * diff / bf;
        }
        sum / b as f64
    });
    let entropy = log_std.iter().map(|&l| l as f64).sum::<f64>()
        + 0.5 * (1.0 + LN_2PI as f64) * NUM_JOINTS as f64;
    let ent_coef = cfg.entropy_coef as f32;
    for (d, g) in d_log_std
        .iter()
        .zip(&mut grad[net.log_std..net.log_std + NUM_JOINTS])
    {
        *g = d - ent_coef;
    }
    let into_encoder = !cfg.detach_estimates_from_policy && lat + est_dim > 0;
    let d_in = net
        .backbone
        .backward(p, grad, (&bb_in, &bb_acts), d_mean, into_encoder);
    if let Some(d_in) = d_in {
        let w = frame::DIM + lat + est_dim;
        for (row, de) in d_in.chunks_exact(w).zip(d_enc.chunks_exact_mut(enc.width)) {
            for k in 0..lat {
                de[est_dim + k] += row[frame::DIM + k];
            }
            for k in 0..est_dim {
                de[k] += row[frame::DIM + lat + k];
            }
        }
    }
    let mean = bb_acts.pop().expect("the backbone has layers");
    (surrogate, entropy, mean, symmetry)
}

/// Critic on (o_t, command, privileged) and the (clipped) value loss, back through the critic.
fn value_step(x: &StepInputs, grad: &mut [f32]) -> f64 {
    let (net, p, cfg, mb, current) = (x.net, x.p, x.cfg, x.mb, x.current);
    let b = mb.len;
    let (bf, eps) = (b as f32, cfg.clip_param as f32);
    let cr_in = concat_rows(
        &[
            (current, frame::DIM, frame::DIM),
            (&mb.privileged, privileged::DIM, privileged::DIM),
        ],
        b,
    );
    let cr_acts = net.critic.forward(p, &cr_in, b);
    let values = cr_acts.last().expect("the critic has layers");
    let mut d_value = vec![0.0f32; b];
    let mut loss_sum = 0.0f64;
    let cv = cfg.value_loss_coef as f32;
    for r in 0..b {
        let (v, ret, old) = (values[r], mb.returns[r], mb.old_values[r]);
        let unclipped = (v - ret) * (v - ret);
        let (loss, d) = if cfg.clip_value_loss {
            let delta = v - old;
            let v_clipped = old + delta.clamp(-eps, eps);
            let clipped = (v_clipped - ret) * (v_clipped - ret);
            if unclipped >= clipped {
                (unclipped, 2.0 * (v - ret))
            } else if delta.abs() < eps {
                (clipped, 2.0 * (v_clipped - ret))
            } else {
                (clipped, 0.0)
            }
        } else {
            (unclipped, 2.0 * (v - ret))
        };
        loss_sum += loss as f64;
        d_value[r] = cv * d / bf;
    }
    net.critic
        .backward(p, grad, (&cr_in, &cr_acts), d_value, false);
    loss_sum / b as f64
}

/// Each explicit estimate's MSE against its privileged truth, into `d_enc`.
fn estimation_step(x: &StepInputs, d_enc: &mut [f32]) -> Vec<(Estimate, f64)> {
    let (net, cfg, mb, enc) = (x.net, x.cfg, x.mb, &x.enc);
    let b = mb.len;
    let mut out = Vec::new();
    let mut offset = 0;
    for &e in &net.estimates {
        let f = e.field();
        let coef = estimate_coef(cfg, e) as f32;
        let n = (b * f.len) as f32;
        let mut mse = 0.0f64;
        for r in 0..b {
            let est = &enc.estimate(r)[offset..offset + f.len];
            let truth = &mb.privileged_raw[r * privileged::DIM + f.offset..][..f.len];
            let de = &mut d_enc[r * enc.width + offset..][..f.len];
            for k in 0..f.len {
                let diff = est[k] - truth[k];
                mse += (diff * diff) as f64;
                de[k] += coef * 2.0 * diff / n;
            }
        }
        out.push((e, mse / n as f64));
        offset += f.len;
    }
    out
}

/// The decoder's reconstruction of o_t from a reparameterized latent sample and ê, and the
/// VAE's KL, into `d_enc`. Returns (reconstruction MSE, KL); both None without a latent.
fn latent_step(x: &StepInputs, grad: &mut [f32], d_enc: &mut [f32]) -> (Option<f64>, Option<f64>) {
    let (net, p, cfg, mb, current, enc) = (x.net, x.p, x.cfg, x.mb, x.current, &x.enc);
    let (Some(dec), Some(noise)) = (&net.decoder, &mb.latent_noise) else {
        return (None, None);
    };
    let b = mb.len;
    let bf = b as f32;
    let (est_dim, lat) = (enc.estimate_dim, enc.latent_dim);
    let mut z = vec![0.0f32; b * lat];
    for r in 0..b {
        let (mu, lv) = (enc.latent_mean(r), enc.latent_log_var(r));
        for k in 0..lat {
            z[r * lat + k] = mu[k] + (0.5 * lv[k]).exp() * noise[r * lat + k];
        }
    }
    let dec_in = concat_rows(&[(&z, lat, lat), (enc.out, enc.width, est_dim)], b);
    let dec_acts = dec.forward(p, &dec_in, b);
    let rec = dec_acts.last().expect("the decoder has layers");
    let c = cfg.reconstruction_coef as f32;
    let mut rec_sum = 0.0f64;
    let mut d_rec = vec![0.0f32; b * obs::DIM];
    // The target row and its weight: the current frame's proprioception, or the one asked for.
    let target = |r: usize| match &mb.reconstruction_target {
        None => (&current[r * frame::DIM..r * frame::DIM + obs::DIM], 1.0),
        Some((t, w)) => (&t[r * obs::DIM..(r + 1) * obs::DIM], w[r]),
    };
    let n = match &mb.reconstruction_target {
        None => (b * obs::DIM) as f32,
        Some((_, w)) => (w.iter().sum::<f32>() * obs::DIM as f32).max(1.0),
    };
    for r in 0..b {
        let (t, w) = target(r);
        let row = r * obs::DIM..(r + 1) * obs::DIM;
        for ((d, &y), &x) in d_rec[row.clone()].iter_mut().zip(&rec[row]).zip(t) {
            let diff = (y - x) * w;
            rec_sum += (diff * diff) as f64;
            *d = c * 2.0 * diff / n;
        }
    }
    let d_dec_in = dec
        .backward(p, grad, (&dec_in, &dec_acts), d_rec, true)
        .expect("asked for");
    let w = lat + est_dim;
    let beta = cfg.kl_weight(lat) as f32;
    let mut kl_sum = 0.0f64;
    for r in 0..b {
        let (mu, lv) = (enc.latent_mean(r), enc.latent_log_var(r));
        let row = &d_dec_in[r * w..(r + 1) * w];
        let de = &mut d_enc[r * enc.width..(r + 1) * enc.width];
        for k in 0..lat {
            let sd = (0.5 * lv[k]).exp();
            let dz = row[k];
            // z = μ + σ·ε; KL = −½ Σ (1 + log σ² − μ² − σ²), mean over the batch.
            de[est_dim + k] += dz + beta * mu[k] / bf;
            de[est_dim + lat + k] +=
                dz * noise[r * lat + k] * 0.5 * sd - beta * 0.5 * (1.0 - lv[k].exp()) / bf;
            kl_sum += (-0.5 * (1.0 + lv[k] - mu[k] * mu[k] - lv[k].exp())) as f64;
        }
        for k in 0..est_dim {
            de[k] += row[lat + k];
        }
    }
    (Some(rec_sum / n as f64), Some(kl_sum / b as f64))
}

/// KL(behaviour ‖ current) of the action distributions, mean over the batch (for the
/// learning-rate schedule; no gradient).
fn behaviour_kl(mb: &HostBatch, mean: &[f32], log_std: &[f32]) -> f64 {
    let mut sum = 0.0f64;
    for r in 0..mb.len {
        let mut s = -0.5 * NUM_JOINTS as f32;
        for j in 0..NUM_JOINTS {
            let (ls0, ls1) = (mb.old_log_std[j], log_std[j]);
            let diff = mb.old_means[r * NUM_JOINTS + j] - mean[r * NUM_JOINTS + j];
            s += (diff * diff + (2.0 * ls0).exp()) / (2.0 * (2.0 * ls1).exp()) + ls1 - ls0;
        }
        sum += s as f64;
    }
    sum / mb.len as f64
}
