//! GAE, the PPO losses and their gradients, the KL terms: against values computed here.
use candle_core::{Device, Tensor, Var};
use keyest_learner::ppo::{self, diag_gaussian_kl, gaussian_entropy, gaussian_log_prob, vae_kl};
use keyest_learner::storage::gae;
use keyest_learner::PpoConfig;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, NetworkConfig, Variant};
use keyest_proto::{privileged, NUM_JOINTS};

#[test]
fn gae_matches_a_hand_computed_case_with_a_failure_and_a_time_out() {
    // One env, 4 steps; step 1 fails (done, no bootstrap); step 3 timed out, so its reward
    // already carries r + γ·V(s₃) = 1 + 0.9·0.5 = 1.45.
    let (g, l) = (0.9f32, 0.8f32);
    let rewards = [1.0, 2.0, 0.5, 1.45];
    let values = [0.3, 0.4, 0.2, 0.5];
    let dones = [false, true, false, true];
    let last = [7.0]; // must not leak into step 3 (done)
    let (adv, ret) = gae(&rewards, &values, &dones, &last, 1, g, l);
    let d3 = 1.45 - 0.5;
    let d2 = 0.5 + g * 0.5 - 0.2;
    let d1 = 2.0 - 0.4;
    let d0 = 1.0 + g * 0.4 - 0.3;
    let a3 = d3;
    let a2 = d2 + g * l * a3;
    let a1 = d1;
    let a0 = d0 + g * l * a1;
    for (got, want) in adv.iter().zip([a0, a1, a2, a3]) {
        assert!((got - want).abs() < 1e-6, "{adv:?}");
    }
    for i in 0..4 {
        assert!((ret[i] - (adv[i] + values[i])).abs() < 1e-6);
    }
    // Two envs interleaved time-major: env 1 never ends and bootstraps from last value.
    let (adv2, _) = gae(
        &[0.0, 1.0, 0.0, 1.0],
        &[0.0, 0.0, 0.0, 0.0],
        &[false, false, false, false],
        &[0.0, 2.0],
        2,
        1.0,
        1.0,
    );
    assert_eq!(adv2[3], 1.0 + 2.0);
    assert_eq!(adv2[1], 1.0 + 1.0 + 2.0);
}

#[test]
fn gaussian_terms_match_their_closed_forms() {
    let dev = Device::Cpu;
    let mean = Tensor::new(&[[0.5f32; NUM_JOINTS]], &dev).unwrap();
    let log_std = Tensor::new(&[-0.3f32; NUM_JOINTS], &dev).unwrap();
    let a = Tensor::new(&[[1.0f32; NUM_JOINTS]], &dev).unwrap();
    let lp = gaussian_log_prob(&a, &mean, &log_std)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()[0] as f64;
    let s = (-0.3f64).exp();
    let want = NUM_JOINTS as f64
        * (-0.5 * (0.5 / s).powi(2) - (-0.3) - 0.5 * (2.0 * std::f64::consts::PI).ln());
    assert!((lp - want).abs() < 1e-4, "{lp} vs {want}");
    let h = gaussian_entropy(&log_std)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap() as f64;
    let want_h =
        NUM_JOINTS as f64 * (0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln() - 0.3);
    assert!((h - want_h).abs() < 1e-4);
    // KL between N(0.5, e^-0.3) and N(0, 1), per dimension: ln(1/σ₀) + (σ₀² + 0.25)/2 − 1/2.
    let zero = Tensor::zeros((1, NUM_JOINTS), candle_core::DType::F32, &dev).unwrap();
    let zls = Tensor::zeros(NUM_JOINTS, candle_core::DType::F32, &dev).unwrap();
    let kl = diag_gaussian_kl(&mean, &log_std, &zero, &zls)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap() as f64;
    let want_kl = NUM_JOINTS as f64 * (0.3 + (s * s + 0.25) / 2.0 - 0.5);
    assert!((kl - want_kl).abs() < 1e-4, "{kl} vs {want_kl}");
    // VAE KL: −½ Σ (1 + logvar − μ² − e^logvar), mean over the batch.
    let mu = Tensor::new(&[[0.2f32, -1.0], [0.0, 0.0]], &dev).unwrap();
    let lv = Tensor::new(&[[0.1f32, -0.4], [0.0, 0.0]], &dev).unwrap();
    let k = vae_kl(&mu, &lv).unwrap().to_scalar::<f32>().unwrap() as f64;
    let row0: f64 = [(0.2f64, 0.1f64), (-1.0, -0.4)]
        .iter()
        .map(|(m, l)| -0.5 * (1.0 + l - m * m - l.exp()))
        .sum();
    assert!((k - row0 / 2.0).abs() < 1e-6, "{k} vs {}", row0 / 2.0);
}

fn tiny_batch(model: &ActorCritic, adv: [f32; 2], ratio_shift: f32) -> ppo::MiniBatch {
    let dev = Device::Cpu;
    let b = 2;
    let histories = Tensor::from_vec(
        (0..b * HISTORY_DIM)
            .map(|i| ((i % 97) as f32 - 48.0) * 0.01)
            .collect(),
        (b, HISTORY_DIM),
        &dev,
    )
    .unwrap();
    let mean = model.act_mean(&histories).unwrap();
    let actions = (&mean + 0.3).unwrap().detach();
    let log_std = model.log_std.as_tensor().clone();
    // Behaviour log-probs shifted so the ratio is e^{±shift}: one sample clipped, one not.
    let lp = gaussian_log_prob(&actions, &mean, &log_std).unwrap();
    let old_lp = (lp - Tensor::new(&[ratio_shift, -0.01], &dev).unwrap())
        .unwrap()
        .detach();
    ppo::MiniBatch {
        histories,
        privileged: Tensor::zeros((b, privileged::DIM), candle_core::DType::F32, &dev).unwrap(),
        privileged_raw: Tensor::zeros((b, privileged::DIM), candle_core::DType::F32, &dev).unwrap(),
        actions,
        old_log_probs: old_lp,
        old_values: Tensor::new(&[0.0f32, 0.0], &dev).unwrap(),
        returns: Tensor::new(&[1.0f32, -1.0], &dev).unwrap(),
        advantages: Tensor::new(&adv, &dev).unwrap(),
        old_means: mean.detach(),
        old_log_std: log_std.detach(),
        latent_noise: None,
        reconstruction_target: None,
    }
}

#[test]
fn clipped_surrogate_and_its_gradient_match_a_hand_computation() {
    let model = ActorCritic::new(Variant::EstNet, NetworkConfig::cpu(), 5, &Device::Cpu).unwrap();
    let cfg = PpoConfig {
        clip_param: 0.2,
        ..PpoConfig::default()
    };
    // Sample 0: ratio e^0.5 ≈ 1.65 with A = +1 → clipped at 1.2 (no gradient through it).
    // Sample 1: ratio e^−0.01 with A = −2 → unclipped: −A·ratio.
    let mb = tiny_batch(&model, [1.0, -2.0], 0.5);
    let l = ppo::losses(&model, &cfg, &mb).unwrap();
    let surr = l.surrogate.to_scalar::<f32>().unwrap() as f64;
    let r1 = (-0.01f64).exp();
    let want = (-(1.0 * 1.2f64) + (2.0 * r1)) / 2.0;
    assert!((surr - want).abs() < 1e-4, "{surr} vs {want}");
    // d surr / d log_std: only sample 1 contributes: ½·(−A₁)·r₁·d log π₁/d log σ, and
    // d log π/d log σ_k = z_k² − 1 with z = 0.3/σ for every dimension.
    let grads = l.surrogate.backward().unwrap();
    let g = grads
        .get(model.log_std.as_tensor())
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let sigma = model
        .log_std
        .as_tensor()
        .exp()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    for k in 0..NUM_JOINTS {
        let z2 = (0.3 / sigma[k] as f64).powi(2);
        let want_g = 0.5 * 2.0 * r1 * (z2 - 1.0);
        assert!(
            (g[k] as f64 - want_g).abs() < 1e-3,
            "dim {k}: {} vs {want_g}",
            g[k]
        );
    }
    // The value loss is the clipped one: old values 0, clip 0.2.
    let v = model
        .value(
            &mb.histories.narrow(1, HISTORY_DIM - 49, 49).unwrap(),
            &mb.privileged,
        )
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let ret = [1.0f64, -1.0];
    let want_v: f64 = (0..2)
        .map(|i| {
            let vi = v[i] as f64;
            let vc = vi.clamp(-0.2, 0.2);
            ((vi - ret[i]).powi(2)).max((vc - ret[i]).powi(2))
        })
        .sum::<f64>()
        / 2.0;
    assert!((l.value.to_scalar::<f32>().unwrap() as f64 - want_v).abs() < 1e-5);
    // Behaviour values 1 above the current ones: the clip binds, and without it the loss is
    // the plain mean squared error.
    let mut mb = mb;
    mb.old_values = Tensor::new(&[v[0] + 1.0, v[1] + 1.0], &Device::Cpu).unwrap();
    let clipped: f64 = (0..2)
        .map(|i| {
            let vi = v[i] as f64;
            let vc = vi + 1.0 - 0.2;
            ((vi - ret[i]).powi(2)).max((vc - ret[i]).powi(2))
        })
        .sum::<f64>()
        / 2.0;
    let plain: f64 = (0..2).map(|i| (v[i] as f64 - ret[i]).powi(2)).sum::<f64>() / 2.0;
    assert!(
        (clipped - plain).abs() > 0.1,
        "the case must tell them apart"
    );
    let l = ppo::losses(&model, &cfg, &mb).unwrap();
    assert!((l.value.to_scalar::<f32>().unwrap() as f64 - clipped).abs() < 1e-4);
    let no_clip = PpoConfig {
        clip_value_loss: false,
        ..cfg
    };
    let l = ppo::losses(&model, &no_clip, &mb).unwrap();
    assert!((l.value.to_scalar::<f32>().unwrap() as f64 - plain).abs() < 1e-4);
}

#[test]
fn estimation_losses_have_the_papers_weights() {
    // Key2 with zero coefficients except one at a time: the total moves by coef × MSE.
    let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 6, &Device::Cpu).unwrap();
    let mut mb = tiny_batch(&model, [0.0, 0.0], 0.0);
    mb.latent_noise = Some(Tensor::zeros((2, 16), candle_core::DType::F32, &Device::Cpu).unwrap());
    let base = PpoConfig {
        value_loss_coef: 0.0,
        base_lin_vel_coef: 0.0,
        foot_heightmap_coef: 0.0,
        reconstruction_coef: 0.0,
        vae_beta: 0.0,
        ..PpoConfig::default()
    };
    let total = |cfg: &PpoConfig| {
        ppo::losses(&model, cfg, &mb)
            .unwrap()
            .total
            .to_scalar::<f32>()
            .unwrap() as f64
    };
    let t0 = total(&base);
    let l = ppo::losses(&model, &base, &mb).unwrap();
    let mse: Vec<f64> = l
        .estimation
        .iter()
        .map(|(_, t)| t.to_scalar::<f32>().unwrap() as f64)
        .collect();
    assert_eq!(l.estimation.len(), 2);
    let t_vel = total(&PpoConfig {
        base_lin_vel_coef: 1.0,
        ..base.clone()
    });
    assert!((t_vel - t0 - mse[0]).abs() < 1e-4);
    let t_hm = total(&PpoConfig {
        foot_heightmap_coef: 0.5,
        ..base.clone()
    });
    assert!((t_hm - t0 - 0.5 * mse[1]).abs() < 1e-4);
    let defaults = PpoConfig::default();
    assert_eq!(
        (
            defaults.base_lin_vel_coef,
            defaults.foot_heightmap_coef,
            defaults.base_height_coef
        ),
        (1.0, 0.5, 2.0)
    );
    assert_eq!(
        (defaults.reconstruction_coef, defaults.vae_beta),
        (2.0, 50.0)
    );
    let _ = Var::new(&[0f32], &Device::Cpu);
}

#[test]
fn the_kl_schedule_moves_by_half_again_outside_its_band_and_stays_when_off() {
    let cfg = PpoConfig::default();
    let lr = 1e-3;
    assert!((ppo::adapt_learning_rate(lr, 0.03, &cfg) - lr / 1.5).abs() < 1e-15);
    assert!((ppo::adapt_learning_rate(lr, 0.001, &cfg) - lr * 1.5).abs() < 1e-15);
    assert_eq!(ppo::adapt_learning_rate(lr, 0.01, &cfg), lr);
    // Bounded by the configured floor and ceiling.
    assert_eq!(ppo::adapt_learning_rate(1e-5, 1.0, &cfg), 1e-5);
    assert_eq!(ppo::adapt_learning_rate(1e-2, 1e-6, &cfg), 1e-2);
    let fixed = PpoConfig {
        adaptive_learning_rate: false,
        ..PpoConfig::default()
    };
    assert_eq!(ppo::adapt_learning_rate(lr, 1.0, &fixed), lr);
    assert_eq!(ppo::adapt_learning_rate(lr, 1e-6, &fixed), lr);
}

#[test]
fn each_network_steps_at_its_own_learning_rate() {
    // Adam's first step moves every parameter with a nonzero gradient by its rate (|m̂/√v̂| = 1),
    // so the largest change per network reads the rate it was given.
    let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 3, &Device::Cpu).unwrap();
    let cfg = PpoConfig {
        critic_learning_rate: Some(1e-2),
        encoder_learning_rate_scale: 0.1,
        ..PpoConfig::default()
    };
    let actor_lr = 1e-4;
    let mut mb = tiny_batch(&model, [1.0, -1.0], 0.0);
    mb.latent_noise = Some(Tensor::zeros((2, 16), candle_core::DType::F32, &Device::Cpu).unwrap());
    let l = ppo::losses(&model, &cfg, &mb).unwrap();
    let grads = l.total.backward().unwrap();
    let params = model.named_parameters();
    let g: Vec<Tensor> = params
        .iter()
        .map(|(_, v)| match grads.get(v.as_tensor()) {
            Some(t) => t.clone(),
            None => v.as_tensor().zeros_like().unwrap(),
        })
        .collect();
    let before: Vec<Tensor> = params
        .iter()
        .map(|(_, v)| v.as_tensor().copy().unwrap())
        .collect();
    let mut adam =
        keyest_learner::optimizer::Adam::new(params.clone(), [0.9, 0.999], 1e-8).unwrap();
    adam.step_per_parameter(&g, |n| ppo::learning_rate_of(n, actor_lr, &cfg))
        .unwrap();
    let max_change = |prefix: &str| {
        params
            .iter()
            .zip(&before)
            .filter(|((n, _), _)| n.starts_with(prefix))
            .map(|((_, v), b)| {
                (v.as_tensor() - b)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .max(0)
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap() as f64
            })
            .fold(0.0, f64::max)
    };
    for (prefix, lr) in [
        ("critic", 1e-2),
        ("encoder", actor_lr * 0.1),
        ("decoder", actor_lr * 0.1),
        ("backbone", actor_lr),
    ] {
        let m = max_change(prefix);
        assert!(
            m > 0.9 * lr && m < 1.01 * lr,
            "{prefix}: moved {m}, rate {lr}"
        );
    }
    // Without the options every network takes the actor's rate.
    let plain = PpoConfig::default();
    for n in [
        "critic.0.weight",
        "encoder.1.bias",
        "decoder.0.weight",
        "log_std",
    ] {
        assert_eq!(ppo::learning_rate_of(n, actor_lr, &plain), actor_lr, "{n}");
    }
}

#[test]
fn detaching_the_estimates_stops_the_policy_gradient_at_the_encoder() {
    let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 4, &Device::Cpu).unwrap();
    let mut mb = tiny_batch(&model, [1.0, -1.0], 0.0);
    mb.latent_noise = Some(Tensor::zeros((2, 16), candle_core::DType::F32, &Device::Cpu).unwrap());
    // The surrogate alone: every other loss off.
    let surrogate_only = PpoConfig {
        value_loss_coef: 0.0,
        base_lin_vel_coef: 0.0,
        foot_heightmap_coef: 0.0,
        base_height_coef: 0.0,
        reconstruction_coef: 0.0,
        vae_beta: 0.0,
        ..PpoConfig::default()
    };
    let grad_norm = |cfg: &PpoConfig, name: &str| {
        let l = ppo::losses(&model, cfg, &mb).unwrap();
        let grads = l.total.backward().unwrap();
        let (_, v) = model
            .named_parameters()
            .into_iter()
            .find(|(n, _)| n == name)
            .unwrap();
        grads
            .get(v.as_tensor())
            .map(|g| {
                g.sqr()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            })
            .unwrap_or(0.0)
    };
    assert!(grad_norm(&surrogate_only, "encoder.0.weight") > 0.0);
    let detached = PpoConfig {
        detach_estimates_from_policy: true,
        ..surrogate_only.clone()
    };
    assert_eq!(grad_norm(&detached, "encoder.0.weight"), 0.0);
    assert!(grad_norm(&detached, "backbone.0.weight") > 0.0);
    // The estimation loss still reaches the encoder when detached.
    let with_estimation = PpoConfig {
        base_lin_vel_coef: 1.0,
        ..detached
    };
    assert!(grad_norm(&with_estimation, "encoder.0.weight") > 0.0);
}
