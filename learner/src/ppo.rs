//! PPO with the key-estimation losses (the paper's section II-A): one file, one algorithm.
//!
//! loss = clipped surrogate + c_v · clipped value loss − c_e · entropy
//!      + Σ c_k · MSE(ê_k, truth_k)            (explicit estimates, privileged truths)
//!      + c_rec · MSE(η(z, ê), o_t)             (decoder reconstruction of the proprioception;
//!                                             o_{t+1} with `reconstruction_target = "next"`)
//!      + β · KL(N(μ_z, σ_z) ‖ N(0, I))         (VAE latent)
//!
//! The policy acts on the latent mean (so the behaviour and the updated policy share one
//! action distribution); the decoder sees a reparameterized sample. The learning rate adapts
//! on the KL between the rows' reference policy and the current one (×/÷ 1.5 outside [½, 2]×
//! the target): the behaviour in `keyest train`, the version the update starts from for the
//! cluster's chunks, whose advantages carry the behaviour as an importance weight (`ingest`),
//! and gradients are clipped by their global norm. Three switches, all off by default (the
//! paper), depart from that for the CPU budget (docs/learning.md): a fixed critic rate, an
//! encoder rate scaled from the actor's, and a fixed actor rate.

use crate::backprop::{self, FlatNetworks, HostBatch, LossValues};
use crate::config::{PpoConfig, ReconstructionTarget};
use crate::optimizer::{self, Adam};
use crate::storage::{Rollout, NO_NEXT};
use crate::symmetry::NormalizedMirror;
use candle_core::Var;
use candle_core::{Device, Result, Tensor, D};
use keyest_policy::networks::{CRITIC_PREFIX, DECODER_PREFIX, ENCODER_PREFIX, HISTORY_DIM};
use keyest_policy::{ActorCritic, Estimate, RunningNorm, Variant};
use keyest_proto::{frame, obs, privileged, NUM_JOINTS};
use rand::seq::SliceRandom;
use rand::Rng;
use rand_pcg::Pcg64;

const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// A mini-batch as tensors.
#[derive(Debug)]
pub struct MiniBatch {
    pub histories: Tensor,
    pub privileged: Tensor,
    pub privileged_raw: Tensor,
    pub actions: Tensor,
    pub old_log_probs: Tensor,
    pub old_values: Tensor,
    pub returns: Tensor,
    pub advantages: Tensor,
    pub old_means: Tensor,
    pub old_log_std: Tensor,
    /// Standard normal draws for the decoder's latent sample, `[B, latent]`.
    pub latent_noise: Option<Tensor>,
    /// The decoder's target `[B, 42]` and row weights `[B, 1]`, when not the current frame.
    pub reconstruction_target: Option<(Tensor, Tensor)>,
}

impl MiniBatch {
    /// The tensors of a host mini-batch, on the model's device.
    pub fn from_host(h: HostBatch, model: &ActorCritic) -> Result<Self> {
        let dev = &model.device;
        let b = h.len;
        let t2 = |v: Vec<f32>, w: usize| Tensor::from_vec(v, (b, w), dev);
        let t1 = |v: Vec<f32>| Tensor::from_vec(v, b, dev);
        let latent = h.latent_noise.as_ref().map_or(0, |n| n.len() / b.max(1));
        Ok(Self {
            histories: t2(h.histories, HISTORY_DIM)?,
            privileged: t2(h.privileged, privileged::DIM)?,
            privileged_raw: t2(h.privileged_raw, privileged::DIM)?,
            actions: t2(h.actions, NUM_JOINTS)?,
            old_log_probs: t1(h.old_log_probs)?,
            old_values: t1(h.old_values)?,
            returns: t1(h.returns)?,
            advantages: t1(h.advantages)?,
            old_means: t2(h.old_means, NUM_JOINTS)?,
            old_log_std: Tensor::from_vec(h.old_log_std, NUM_JOINTS, dev)?,
            latent_noise: h.latent_noise.map(|n| t2(n, latent)).transpose()?,
            reconstruction_target: h
                .reconstruction_target
                .map(|(t, w)| Ok::<_, candle_core::Error>((t2(t, obs::DIM)?, t2(w, 1)?)))
                .transpose()?,
        })
    }
}

/// Every loss term of one mini-batch (scalars), and the total to differentiate.
#[derive(Debug)]
pub struct Losses {
    pub total: Tensor,
    pub surrogate: Tensor,
    pub value: Tensor,
    pub entropy: Tensor,
    pub estimation: Vec<(Estimate, Tensor)>,
    pub reconstruction: Option<Tensor>,
    pub vae_kl: Option<Tensor>,
    /// KL(behaviour ‖ current), mean over the batch.
    pub approx_kl: Tensor,
}

/// log N(a; μ, σ) summed over the action dimensions, `[B]`.
pub fn gaussian_log_prob(actions: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let z = actions
        .broadcast_sub(mean)?
        .broadcast_div(&log_std.exp()?)?;
    let per_dim = (z.sqr()? * -0.5)?.broadcast_sub(log_std)?;
    per_dim.sum(D::Minus1)? - 0.5 * LN_2PI * NUM_JOINTS as f64
}

/// Entropy of the diagonal Gaussian, a scalar.
pub fn gaussian_entropy(log_std: &Tensor) -> Result<Tensor> {
    log_std.sum_all()? + 0.5 * (1.0 + LN_2PI) * NUM_JOINTS as f64
}

/// KL(N(μ₀, σ₀) ‖ N(μ₁, σ₁)) summed over dimensions, mean over the batch.
pub fn diag_gaussian_kl(
    mu0: &Tensor,
    log_std0: &Tensor,
    mu1: &Tensor,
    log_std1: &Tensor,
) -> Result<Tensor> {
    let var0 = (log_std0 * 2.0)?.exp()?;
    let var1 = (log_std1 * 2.0)?.exp()?;
    let diff2 = mu0.broadcast_sub(mu1)?.sqr()?;
    let term = diff2.broadcast_add(&var0)?.broadcast_div(&(var1 * 2.0)?)?;
    let per = term.broadcast_add(&log_std1.broadcast_sub(log_std0)?)?;
    (per.sum(D::Minus1)? - 0.5 * NUM_JOINTS as f64)?.mean_all()
}

/// KL(N(μ, e^{logvar}) ‖ N(0, I)) summed over the latent, mean over the batch.
pub fn vae_kl(mean: &Tensor, log_var: &Tensor) -> Result<Tensor> {
    let inner = ((log_var + 1.0)? - mean.sqr()?)?.sub(&log_var.exp()?)?;
    (inner.sum(D::Minus1)? * -0.5)?.mean_all()
}

/// Each explicit estimate's mean squared error against its privileged truth (both in the
/// privileged layout's scaled units), with its loss coefficient, in the variant's order.
fn estimation_losses(
    model: &ActorCritic,
    cfg: &PpoConfig,
    est: &Tensor,
    privileged_raw: &Tensor,
) -> Result<Vec<(Estimate, Tensor, f64)>> {
    let mut out = Vec::new();
    let mut offset = 0;
    for &e in model.variant.estimates() {
        let f = e.field();
        let pred = est.narrow(1, offset, f.len)?;
        let truth = privileged_raw.narrow(1, f.offset, f.len)?;
        let mse = (pred - truth)?.sqr()?.mean_all()?;
        let coef = match e {
            Estimate::BaseLinVel => cfg.base_lin_vel_coef,
            Estimate::FootHeightmap => cfg.foot_heightmap_coef,
            Estimate::BaseHeight => cfg.base_height_coef,
        };
        out.push((e, mse, coef));
        offset += f.len;
    }
    Ok(out)
}

/// All losses of one mini-batch for `model`.
pub fn losses(model: &ActorCritic, cfg: &PpoConfig, mb: &MiniBatch) -> Result<Losses> {
    let eps = cfg.clip_param;
    let enc = model.encode(&mb.histories)?;
    let mut policy_tail = model.latent_and_estimates(&enc, None)?;
    if cfg.detach_estimates_from_policy {
        policy_tail = policy_tail.map(|t| t.detach());
    }
    let current = mb
        .histories
        .narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
    let mean = model.action_mean(&current, policy_tail.as_ref())?;
    let log_std = model.log_std.as_tensor();
    let log_prob = gaussian_log_prob(&mb.actions, &mean, log_std)?;
    let ratio = (log_prob - &mb.old_log_probs)?.exp()?;
    let surr = (ratio.neg()? * &mb.advantages)?;
    let surr_clipped = (ratio.clamp(1.0 - eps, 1.0 + eps)?.neg()? * &mb.advantages)?;
    let surrogate = surr.maximum(&surr_clipped)?.mean_all()?;
    let value = model.value(&current, &mb.privileged)?;
    let unclipped = (&value - &mb.returns)?.sqr()?;
    let value_loss = if cfg.clip_value_loss {
        let v_clipped = (&mb.old_values + (&value - &mb.old_values)?.clamp(-eps, eps)?)?;
        unclipped
            .maximum(&(v_clipped - &mb.returns)?.sqr()?)?
            .mean_all()?
    } else {
        unclipped.mean_all()?
    };
    let entropy = gaussian_entropy(log_std)?;
    let mut total =
        ((&surrogate + (&value_loss * cfg.value_loss_coef)?)? - (&entropy * cfg.entropy_coef)?)?;

    let mut estimation = Vec::new();
    if let Some(est) = &enc.estimates {
        for (e, mse, coef) in estimation_losses(model, cfg, est, &mb.privileged_raw)? {
            total = (total + (&mse * coef)?)?;
            estimation.push((e, mse));
        }
    }
    let (mut reconstruction, mut kl) = (None, None);
    if let (Some(mu), Some(lv), Some(noise)) =
        (&enc.latent_mean, &enc.latent_log_var, &mb.latent_noise)
    {
        let z = (mu + ((lv * 0.5)?.exp()? * noise)?)?;
        let tail = match &enc.estimates {
            Some(e) => Tensor::cat(&[&z, e], 1)?,
            None => z,
        };
        if let Some(rec) = model.reconstruct(Some(&tail))? {
            let r = match &mb.reconstruction_target {
                None => (rec - current.narrow(1, 0, obs::DIM)?)?.sqr()?.mean_all()?,
                Some((target, weight)) => {
                    let n = (weight.sum_all()?.to_scalar::<f32>()? * obs::DIM as f32).max(1.0);
                    ((rec - target)?.broadcast_mul(weight)?.sqr()?.sum_all()? / n as f64)?
                }
            };
            total = (total + (&r * cfg.reconstruction_coef)?)?;
            reconstruction = Some(r);
        }
        let k = vae_kl(mu, lv)?;
        total = (total + (&k * cfg.kl_weight(model.config.latent_dim))?)?;
        kl = Some(k);
    }
    let approx_kl = diag_gaussian_kl(
        &mb.old_means,
        &mb.old_log_std,
        &mean.detach(),
        &log_std.detach(),
    )?;
    Ok(Losses {
        total,
        surrogate,
        value: value_loss,
        entropy,
        estimation,
        reconstruction,
        vae_kl: kl,
        approx_kl,
    })
}

impl Losses {
    /// The terms as numbers.
    pub fn values(&self) -> Result<LossValues> {
        let f = |t: &Tensor| -> Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        Ok(LossValues {
            total: f(&self.total)?,
            surrogate: f(&self.surrogate)?,
            value: f(&self.value)?,
            entropy: f(&self.entropy)?,
            estimation: self
                .estimation
                .iter()
                .map(|(e, t)| Ok((*e, f(t)?)))
                .collect::<Result<_>>()?,
            reconstruction: self.reconstruction.as_ref().map(f).transpose()?,
            vae_kl: self.vae_kl.as_ref().map(f).transpose()?,
            approx_kl: f(&self.approx_kl)?,
            symmetry: None,
        })
    }
}

/// Means of the update's losses and diagnostics.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct UpdateStats {
    pub surrogate: f64,
    pub value: f64,
    pub entropy: f64,
    /// MSE of each estimate in network (scaled) units, by name.
    pub estimation_mse: Vec<(String, f64)>,
    pub reconstruction: f64,
    pub vae_kl: f64,
    pub approx_kl: f64,
    /// The actor's rate after the update's last mini-batch.
    pub learning_rate: f64,
    /// The actor's rate averaged over the update's mini-batches: the KL schedule moves it
    /// ×/÷ 1.5 per mini-batch, so within one update it can climb from the floor by 1.5¹⁵.
    #[serde(default)]
    pub mean_learning_rate: f64,
    pub grad_norm: f64,
    pub action_std: f64,
    /// The mirror loss ‖μ(h) − M μ(M h)‖² (0 when `symmetry_coef` is 0).
    #[serde(default)]
    pub symmetry: f64,
}

/// The rows `idx` (each `width` wide) of `src` into `out`, replacing what it held and keeping
/// its allocation.
fn gather_into(out: &mut Vec<f32>, src: &[f32], width: usize, idx: &[usize]) {
    out.clear();
    out.reserve(idx.len() * width);
    for &i in idx {
        out.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
}

/// The next step's proprioception (normalized, from the newest frame of the next row's
/// history) of each row `idx`, into `target` (`B × 42`), and 1 in `weight` where there is one
/// (0 and zeros where the episode or the rollout ended).
fn next_observations_into(
    target: &mut Vec<f32>,
    weight: &mut Vec<f32>,
    r: &Rollout,
    idx: &[usize],
) {
    let newest = HISTORY_DIM - frame::DIM;
    target.clear();
    weight.clear();
    for &i in idx {
        match r.next_rows.get(i).copied().filter(|&j| j != NO_NEXT) {
            Some(j) => {
                let at = j as usize * HISTORY_DIM + newest;
                target.extend_from_slice(&r.histories[at..at + obs::DIM]);
                weight.push(1.0);
            }
            None => {
                target.extend(std::iter::repeat_n(0.0, obs::DIM));
                weight.push(0.0);
            }
        }
    }
}

/// The learner's state between updates.
pub struct Ppo {
    pub model: ActorCritic,
    pub optimizer: Adam,
    pub learning_rate: f64,
    pub cfg: PpoConfig,
    /// How the update differentiates its losses (by hand on the CPU unless told otherwise).
    pub gradients: Gradients,
    /// The mini-batch buffers, kept from one update to the next.
    host_scratch: HostBatch,
    /// The mirror map in the frame normalizer's units, for the mirror loss
    /// (`symmetry_coef`); set from the normalizer before each update.
    frame_mirror: Option<NormalizedMirror>,
}

/// How an update gets its gradients: the same losses, two ways.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gradients {
    /// [`backprop::loss_and_gradient`]: derived by hand, on the CPU (other devices fall back
    /// to autograd).
    ByHand,
    /// candle's autograd over [`losses`]: the reference, and the path for accelerators.
    Autograd,
}

impl Ppo {
    pub fn new(model: ActorCritic, cfg: PpoConfig) -> Result<Self> {
        let optimizer = Adam::new(model.named_parameters(), cfg.adam_betas, cfg.adam_eps)?;
        Ok(Self {
            learning_rate: cfg.learning_rate,
            model,
            optimizer,
            cfg,
            gradients: Gradients::ByHand,
            host_scratch: HostBatch::default(),
            frame_mirror: None,
        })
    }

    /// The rows `idx` of a rollout in host memory, with advantages `adv` (and the decoder's
    /// latent draws from `rng`).
    pub fn host_batch(
        &self,
        r: &Rollout,
        idx: &[usize],
        adv: &[f32],
        rng: &mut Pcg64,
    ) -> HostBatch {
        let mut out = HostBatch::default();
        self.fill_host_batch(&mut out, r, idx, adv, rng);
        out
    }

    /// Gives the mirror loss the frame normalizer the rollout's histories were normalized by
    /// (a no-op while `symmetry_coef` is 0).
    pub fn set_frame_norm(&mut self, norm: &RunningNorm) {
        self.frame_mirror = (self.cfg.symmetry_coef > 0.0).then(|| NormalizedMirror::new(norm));
    }

    /// [`Ppo::host_batch`] into `out`, reusing its buffers: at the paper's batch sizes a
    /// mini-batch's histories alone are 240 MB, and allocating them afresh for every
    /// mini-batch spent a quarter of the update's CPU time in the kernel's page faults. With
    /// the mirror loss on, the histories' mirror images too.
    pub fn fill_host_batch(
        &self,
        out: &mut HostBatch,
        r: &Rollout,
        idx: &[usize],
        adv: &[f32],
        rng: &mut Pcg64,
    ) {
        let b = idx.len();
        let latent = if self.model.variant.has_latent() {
            self.model.config.latent_dim
        } else {
            0
        };
        out.len = b;
        gather_into(&mut out.histories, &r.histories, HISTORY_DIM, idx);
        gather_into(&mut out.privileged, &r.privileged, privileged::DIM, idx);
        gather_into(
            &mut out.privileged_raw,
            &r.privileged_raw,
            privileged::DIM,
            idx,
        );
        gather_into(&mut out.actions, &r.actions, NUM_JOINTS, idx);
        gather_into(&mut out.old_log_probs, &r.log_probs, 1, idx);
        gather_into(&mut out.old_values, &r.values, 1, idx);
        gather_into(&mut out.returns, &r.returns, 1, idx);
        gather_into(&mut out.advantages, adv, 1, idx);
        gather_into(&mut out.old_means, &r.action_means, NUM_JOINTS, idx);
        out.old_log_std.clone_from(&r.log_std);
        out.reconstruction_target = (latent > 0
            && self.cfg.reconstruction_target == ReconstructionTarget::Next)
            .then(|| {
                let (mut target, mut weight) = out.reconstruction_target.take().unwrap_or_default();
                next_observations_into(&mut target, &mut weight, r, idx);
                (target, weight)
            });
        out.mirrored_histories = self.frame_mirror.as_ref().map(|m| {
            let mut h = out.mirrored_histories.take().unwrap_or_default();
            m.mirror_into(&mut h, &out.histories);
            h
        });
        out.latent_noise = (latent > 0).then(|| {
            let mut z = out.latent_noise.take().unwrap_or_default();
            z.clear();
            z.extend((0..b * latent).map(|_| standard_normal(rng)));
            z
        });
    }

    /// The rows `idx` of a rollout as a mini-batch of tensors, with advantages `adv`.
    pub fn minibatch(
        &self,
        r: &Rollout,
        idx: &[usize],
        adv: &[f32],
        rng: &mut Pcg64,
    ) -> Result<MiniBatch> {
        MiniBatch::from_host(self.host_batch(r, idx, adv, rng), &self.model)
    }

    /// Epochs × mini-batches of updates over one rollout.
    /// One PPO update: `learning_epochs` passes over shuffled mini-batches, each a loss and
    /// its gradient (by hand on the CPU, else candle's autograd), the KL-adaptive learning
    /// rate, the gradient clipped by norm, and one Adam step over the flat parameters.
    pub fn update(&mut self, r: &Rollout, rng: &mut Pcg64) -> Result<UpdateStats> {
        let n = r.len();
        let mut adv = normalized_advantages(&r.advantages);
        if !r.importance_weights.is_empty() {
            // Decoupled PPO: each advantage weighted by π_prox / π_behaviour (ingest).
            adv.iter_mut()
                .zip(&r.importance_weights)
                .for_each(|(a, w)| *a *= w);
        }
        let mb_size = n / self.cfg.mini_batches;
        let mut sums = StatSums::new(self.model.variant);
        let params = self.model.named_parameters();
        let by_hand = self.gradients == Gradients::ByHand && self.model.device.is_cpu();
        if self.cfg.symmetry_coef > 0.0 && (!by_hand || self.frame_mirror.is_none()) {
            candle_core::bail!(
                "ppo.symmetry_coef {} needs the gradients by hand on the CPU and the frame \
                 normalizer (Ppo::set_frame_norm) before the update",
                self.cfg.symmetry_coef
            );
        }
        let net = FlatNetworks::new(&self.model, &self.optimizer.segments);
        let mut flat = optimizer::flatten(&params)?;
        let mut grad = vec![0.0f32; flat.len()];
        let mut host = std::mem::take(&mut self.host_scratch);
        for _ in 0..self.cfg.learning_epochs {
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(rng);
            for chunk in order.chunks(mb_size).take(self.cfg.mini_batches) {
                self.fill_host_batch(&mut host, r, chunk, &adv, rng);
                let l = if by_hand {
                    backprop::loss_and_gradient(&net, &flat, &self.cfg, &host, &mut grad)
                } else {
                    self.autograd_loss_and_gradient(std::mem::take(&mut host), &params, &mut grad)?
                };
                self.learning_rate =
                    adapt_learning_rate(self.learning_rate, l.approx_kl, &self.cfg);
                let norm = backprop::sum_of_squares(&grad).sqrt();
                let scale = if norm > self.cfg.max_grad_norm {
                    self.cfg.max_grad_norm / (norm + 1e-6)
                } else {
                    1.0
                };
                let (cfg, actor_lr) = (&self.cfg, self.learning_rate);
                self.optimizer.step_flat(&mut flat, &grad, scale, |name| {
                    learning_rate_of(name, actor_lr, cfg)
                });
                if !by_hand {
                    optimizer::unflatten_into(&params, &flat)?;
                }
                sums.add(&l, norm, self.learning_rate);
            }
        }
        if by_hand {
            optimizer::unflatten_into(&params, &flat)?;
        }
        self.host_scratch = host;
        let action_std = self
            .model
            .log_std
            .as_tensor()
            .exp()?
            .mean_all()?
            .to_scalar::<f32>()? as f64;
        Ok(sums.mean(self.learning_rate, action_std))
    }

    /// The losses of one mini-batch and their gradient into `grad` (flat, in the order of
    /// `params`; zero for a parameter the losses do not reach), by candle's autograd.
    fn autograd_loss_and_gradient(
        &self,
        host: HostBatch,
        params: &[(String, Var)],
        grad: &mut Vec<f32>,
    ) -> Result<LossValues> {
        let mb = MiniBatch::from_host(host, &self.model)?;
        let l = losses(&self.model, &self.cfg, &mb)?;
        let grads = l.total.backward()?;
        grad.clear();
        for (_, v) in params {
            match grads.get(v.as_tensor()) {
                Some(t) => grad.extend(t.flatten_all()?.to_vec1::<f32>()?),
                None => grad.extend(std::iter::repeat_n(0.0, v.as_tensor().elem_count())),
            }
        }
        l.values()
    }
}

/// Advantages normalized over the whole batch (rsl_rl), in f64 for the sums.
fn normalized_advantages(advantages: &[f32]) -> Vec<f32> {
    let n = advantages.len().max(1) as f64;
    let mean = advantages.iter().map(|&a| a as f64).sum::<f64>() / n;
    let var = advantages
        .iter()
        .map(|&a| (a as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    advantages
        .iter()
        .map(|&a| ((a as f64 - mean) / (var.sqrt() + 1e-8)) as f32)
        .collect()
}

/// Sums of an update's per-mini-batch figures, for their means.
struct StatSums {
    stats: UpdateStats,
    estimation: Vec<(String, f64)>,
    learning_rate: f64,
    count: f64,
}

impl StatSums {
    fn new(variant: Variant) -> Self {
        Self {
            stats: UpdateStats::default(),
            estimation: variant
                .estimates()
                .iter()
                .map(|e| (e.name().to_string(), 0.0))
                .collect(),
            learning_rate: 0.0,
            count: 0.0,
        }
    }

    fn add(&mut self, l: &LossValues, grad_norm: f64, learning_rate: f64) {
        let s = &mut self.stats;
        s.surrogate += l.surrogate;
        s.value += l.value;
        s.entropy += l.entropy;
        s.approx_kl += l.approx_kl;
        s.grad_norm += grad_norm;
        s.reconstruction += l.reconstruction.unwrap_or(0.0);
        s.vae_kl += l.vae_kl.unwrap_or(0.0);
        s.symmetry += l.symmetry.unwrap_or(0.0);
        for (k, (_, v)) in l.estimation.iter().enumerate() {
            self.estimation[k].1 += v;
        }
        self.learning_rate += learning_rate;
        self.count += 1.0;
    }

    fn mean(self, learning_rate: f64, action_std: f64) -> UpdateStats {
        let count = self.count;
        let mut s = self.stats;
        for v in [
            &mut s.surrogate,
            &mut s.value,
            &mut s.entropy,
            &mut s.approx_kl,
            &mut s.grad_norm,
            &mut s.reconstruction,
            &mut s.vae_kl,
            &mut s.symmetry,
        ] {
            *v /= count;
        }
        s.estimation_mse = self
            .estimation
            .into_iter()
            .map(|(n, v)| (n, v / count))
            .collect();
        s.learning_rate = learning_rate;
        s.mean_learning_rate = self.learning_rate / count;
        s.action_std = action_std;
        s
    }
}

/// The KL schedule (rsl_rl's "adaptive"): ÷ 1.5 above twice the target KL, × 1.5 below half
/// of it, within the configured bounds; unchanged when the schedule is off.
pub fn adapt_learning_rate(lr: f64, kl: f64, cfg: &PpoConfig) -> f64 {
    if !cfg.adaptive_learning_rate {
        lr
    } else if kl > 2.0 * cfg.desired_kl {
        (lr / 1.5).max(cfg.learning_rate_min)
    } else if kl < 0.5 * cfg.desired_kl && kl > 0.0 {
        (lr * 1.5).min(cfg.learning_rate_max)
    } else {
        lr
    }
}

/// The learning rate of parameter `name` when the actor's is `actor_lr`.
pub fn learning_rate_of(name: &str, actor_lr: f64, cfg: &PpoConfig) -> f64 {
    if name.starts_with(CRITIC_PREFIX) {
        cfg.critic_learning_rate.unwrap_or(actor_lr)
    } else if name.starts_with(ENCODER_PREFIX) || name.starts_with(DECODER_PREFIX) {
        actor_lr * cfg.encoder_learning_rate_scale
    } else {
        actor_lr
    }
}

/// A standard normal draw (Box–Muller) from the run's generator.
pub fn standard_normal(rng: &mut Pcg64) -> f32 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// The candle device for `d` (CUDA needs a build with the `cuda` feature; without it candle
/// says so).
pub fn device(d: crate::config::ComputeDevice) -> Result<Device> {
    match d {
        crate::config::ComputeDevice::Cuda => Device::new_cuda(0),
        crate::config::ComputeDevice::Cpu => Ok(Device::Cpu),
    }
}
