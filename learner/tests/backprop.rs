//! The hand-derived losses and gradient (`keyest_learner::backprop`) against candle's autograd
//! over the same losses, for every variant, and one whole update both ways.
use candle_core::{Device, Tensor};
use keyest_learner::backprop::{self, FlatNetworks, HostBatch};
use keyest_learner::config::ReconstructionTarget;
use keyest_learner::optimizer::{flatten, segments};
use keyest_learner::ppo::{self, gaussian_log_prob, Gradients, MiniBatch, Ppo};
use keyest_learner::storage::{next_rows_of_block, Rollout, NO_NEXT};
use keyest_learner::PpoConfig;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, NetworkConfig, Variant};
use keyest_proto::{frame, obs, privileged, NUM_JOINTS};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

fn small_config() -> NetworkConfig {
    NetworkConfig {
        encoder_hidden: vec![32, 16],
        decoder_hidden: vec![16],
        backbone_hidden: vec![32, 16],
        critic_hidden: vec![32, 16],
        latent_dim: 4,
        init_action_std: 0.7,
    }
}

/// A batch whose ratios spread over e^{±0.6} and whose values sit ±0.6 from the old ones, so
/// both branches of both clipped losses are taken.
fn batch(model: &ActorCritic, b: usize, rng: &mut Pcg64) -> HostBatch {
    let mut u = |n: usize, s: f32| (0..n).map(|_| rng.gen_range(-s..s)).collect::<Vec<f32>>();
    let histories = u(b * HISTORY_DIM, 1.5);
    let privileged_v = u(b * privileged::DIM, 1.0);
    let privileged_raw = u(b * privileged::DIM, 1.0);
    let dev = Device::Cpu;
    let h = Tensor::from_vec(histories.clone(), (b, HISTORY_DIM), &dev).unwrap();
    let mean = model.act_mean(&h).unwrap();
    let noise = Tensor::from_vec(u(b * NUM_JOINTS, 1.0), (b, NUM_JOINTS), &dev).unwrap();
    let actions = (&mean + noise).unwrap();
    let lp: Vec<f32> = gaussian_log_prob(&actions, &mean, model.log_std.as_tensor())
        .unwrap()
        .to_vec1()
        .unwrap();
    let shift = u(b, 0.6);
    let current = h.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM).unwrap();
    let p = Tensor::from_vec(privileged_v.clone(), (b, privileged::DIM), &dev).unwrap();
    let values: Vec<f32> = model.value(&current, &p).unwrap().to_vec1().unwrap();
    let vshift = u(b, 0.6);
    let latent = if model.variant.has_latent() {
        model.config.latent_dim
    } else {
        0
    };
    HostBatch {
        len: b,
        histories,
        privileged: privileged_v,
        privileged_raw,
        actions: actions.flatten_all().unwrap().to_vec1().unwrap(),
        old_log_probs: lp.iter().zip(&shift).map(|(l, s)| l + s).collect(),
        old_values: values.iter().zip(&vshift).map(|(v, s)| v + s).collect(),
        returns: u(b, 1.0),
        advantages: u(b, 1.0),
        old_means: mean.flatten_all().unwrap().to_vec1().unwrap(),
        old_log_std: vec![-0.2; NUM_JOINTS],
        latent_noise: (latent > 0).then(|| u(b * latent, 1.0)),
        reconstruction_target: None,
        mirrored_histories: None,
    }
}

fn autograd(model: &ActorCritic, cfg: &PpoConfig, hb: &HostBatch) -> (Vec<f32>, ppo::Losses) {
    let mb = MiniBatch::from_host(hb.clone(), model).unwrap();
    let l = ppo::losses(model, cfg, &mb).unwrap();
    let grads = l.total.backward().unwrap();
    let mut g = Vec::new();
    for (_, v) in model.named_parameters() {
        match grads.get(v.as_tensor()) {
            Some(t) => g.extend(t.flatten_all().unwrap().to_vec1::<f32>().unwrap()),
            None => g.extend(std::iter::repeat_n(0.0, v.as_tensor().elem_count())),
        }
    }
    (g, l)
}

/// Largest difference per parameter tensor, relative to that tensor's largest gradient.
fn worst_relative(model: &ActorCritic, a: &[f32], b: &[f32]) -> (String, f32) {
    let mut worst = (String::new(), 0.0f32);
    for s in segments(&model.named_parameters()) {
        let (x, y) = (&a[s.range()], &b[s.range()]);
        let scale = x.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        let d = x
            .iter()
            .zip(y)
            .fold(0.0f32, |m, (p, q)| m.max((p - q).abs()))
            / scale;
        if d > worst.1 {
            worst = (s.name.clone(), d);
        }
    }
    worst
}

#[test]
fn hand_derived_gradients_match_autograd() {
    let configs = [
        ("default", PpoConfig::default()),
        (
            "entropy, no value clip, detached estimates",
            PpoConfig {
                entropy_coef: 0.01,
                clip_value_loss: false,
                detach_estimates_from_policy: true,
                ..PpoConfig::default()
            },
        ),
        (
            "next-observation target",
            PpoConfig {
                reconstruction_target: ReconstructionTarget::Next,
                ..PpoConfig::default()
            },
        ),
    ];
    for v in Variant::ALL {
        for (what, cfg) in &configs {
            let model = ActorCritic::new(v, small_config(), 11, &Device::Cpu).unwrap();
            let mut rng = Pcg64::seed_from_u64(3);
            let mut hb = batch(&model, 24, &mut rng);
            if cfg.reconstruction_target == ReconstructionTarget::Next && v.has_latent() {
                // A target unlike the current frame, and a third of the rows left out.
                let target = (0..24 * obs::DIM).map(|i| (i % 5) as f32 * 0.3 - 0.6);
                let weight = (0..24).map(|r| if r % 3 == 0 { 0.0 } else { 1.0 });
                hb.reconstruction_target = Some((target.collect(), weight.collect()));
            }
            let (g_auto, l_auto) = autograd(&model, cfg, &hb);
            let params = model.named_parameters();
            let segs = segments(&params);
            let net = FlatNetworks::new(&model, &segs);
            let flat = flatten(&params).unwrap();
            let mut g_hand = vec![f32::NAN; flat.len()];
            let l_hand = backprop::loss_and_gradient(&net, &flat, cfg, &hb, &mut g_hand);
            let la = l_auto.values().unwrap();
            for (name, a, h) in [
                ("total", la.total, l_hand.total),
                ("surrogate", la.surrogate, l_hand.surrogate),
                ("value", la.value, l_hand.value),
                ("entropy", la.entropy, l_hand.entropy),
                ("approx_kl", la.approx_kl, l_hand.approx_kl),
                (
                    "vae_kl",
                    la.vae_kl.unwrap_or(0.0),
                    l_hand.vae_kl.unwrap_or(0.0),
                ),
                (
                    "reconstruction",
                    la.reconstruction.unwrap_or(0.0),
                    l_hand.reconstruction.unwrap_or(0.0),
                ),
            ] {
                assert!(
                    (a - h).abs() <= 1e-4 * a.abs().max(1.0),
                    "{v} ({what}): {name} autograd {a} by hand {h}"
                );
            }
            assert_eq!(la.estimation.len(), l_hand.estimation.len());
            for ((e, a), (_, h)) in la.estimation.iter().zip(&l_hand.estimation) {
                assert!(
                    (a - h).abs() <= 1e-4 * a.abs().max(1.0),
                    "{v}: {e:?} {a} {h}"
                );
            }
            assert!(
                g_hand.iter().all(|g| g.is_finite()),
                "{v}: every entry written"
            );
            let (name, d) = worst_relative(&model, &g_auto, &g_hand);
            assert!(
                d < 1e-3,
                "{v} ({what}): {name} differs by {d} of its largest gradient"
            );
            // Gradients reach every network that has a loss on it.
            let nonzero = |prefix: &str| {
                segs.iter()
                    .filter(|s| s.name.starts_with(prefix))
                    .any(|s| g_hand[s.range()].iter().any(|&g| g != 0.0))
            };
            for prefix in ["encoder", "backbone", "critic", "log_std"] {
                assert!(nonzero(prefix), "{v} ({what}): no gradient on {prefix}");
            }
            assert_eq!(nonzero("decoder"), v.has_latent(), "{v}");
        }
    }
}

fn rollout(model: &ActorCritic, n: usize, rng: &mut Pcg64) -> Rollout {
    let hb = batch(model, n, rng);
    Rollout {
        histories: hb.histories,
        privileged: hb.privileged,
        privileged_raw: hb.privileged_raw,
        actions: hb.actions,
        log_probs: hb.old_log_probs,
        values: hb.old_values,
        action_means: hb.old_means,
        log_std: hb.old_log_std,
        rewards: vec![0.0; n],
        dones: vec![false; n],
        returns: hb.returns,
        advantages: hb.advantages,
        next_rows: vec![NO_NEXT; n],
        importance_weights: Vec::new(),
    }
}

#[test]
fn the_next_observation_target_is_the_next_steps_newest_frame_within_an_episode() {
    let model = ActorCritic::new(Variant::Key2, small_config(), 5, &Device::Cpu).unwrap();
    let mut rng = Pcg64::seed_from_u64(9);
    // 3 steps × 4 envs, step-major; env 1's episode ends at step 0.
    let (steps, envs) = (3, 4);
    let mut r = rollout(&model, steps * envs, &mut rng);
    r.dones[1] = true;
    r.next_rows = next_rows_of_block(&r.dones, envs);
    assert_eq!(r.next_rows[0], 4);
    assert_eq!(r.next_rows[1], NO_NEXT, "the episode ended");
    assert_eq!(r.next_rows[5], 9);
    assert!(
        r.next_rows[8..].iter().all(|&j| j == NO_NEXT),
        "the rollout ended"
    );
    let cfg = PpoConfig {
        reconstruction_target: ReconstructionTarget::Next,
        ..PpoConfig::default()
    };
    let ppo = Ppo::new(model, cfg).unwrap();
    let idx = [5, 1, 0, 10];
    let adv = vec![0.0; steps * envs];
    let hb = ppo.host_batch(&r, &idx, &adv, &mut rng);
    let (target, weight) = hb.reconstruction_target.expect("asked for");
    assert_eq!(weight, vec![1.0, 0.0, 1.0, 0.0]);
    let newest = |row: usize| {
        let at = row * HISTORY_DIM + HISTORY_DIM - frame::DIM;
        r.histories[at..at + obs::DIM].to_vec()
    };
    assert_eq!(target[..obs::DIM], newest(9)[..]);
    assert_eq!(target[2 * obs::DIM..3 * obs::DIM], newest(4)[..]);
    assert!(target[obs::DIM..2 * obs::DIM].iter().all(|&x| x == 0.0));
    // The paper's target asks for nothing extra.
    let current = Ppo::new(copy_of(&ppo.model), PpoConfig::default()).unwrap();
    assert!(current
        .host_batch(&r, &idx, &adv, &mut rng)
        .reconstruction_target
        .is_none());
}

/// A model with its own copy of `m`'s parameters (a clone shares them).
fn copy_of(m: &ActorCritic) -> ActorCritic {
    let c = ActorCritic::zeroed(m.variant, m.config.clone(), &Device::Cpu).unwrap();
    for ((_, d), (_, s)) in c.named_parameters().iter().zip(&m.named_parameters()) {
        d.set(s.as_tensor()).unwrap();
    }
    c
}

#[test]
fn one_update_gives_the_same_parameters_either_way() {
    let cfg = PpoConfig {
        learning_epochs: 2,
        mini_batches: 3,
        ..PpoConfig::default()
    };
    for v in [Variant::Key2, Variant::EstNet, Variant::Implicit] {
        let model = ActorCritic::new(v, small_config(), 5, &Device::Cpu).unwrap();
        let r = rollout(&model, 48, &mut Pcg64::seed_from_u64(9));
        let run = |gradients: Gradients| {
            let mut ppo = Ppo::new(copy_of(&model), cfg.clone()).unwrap();
            ppo.gradients = gradients;
            let stats = ppo.update(&r, &mut Pcg64::seed_from_u64(1)).unwrap();
            (flatten(&ppo.model.named_parameters()).unwrap(), stats, ppo)
        };
        let (auto, s_auto, p_auto) = run(Gradients::Autograd);
        let (hand, s_hand, p_hand) = run(Gradients::ByHand);
        let before = flatten(&model.named_parameters()).unwrap();
        let moved = before
            .iter()
            .zip(&auto)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        let apart = auto
            .iter()
            .zip(&hand)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            moved > 1e-4,
            "{v}: the update moved the parameters ({moved})"
        );
        assert!(
            apart < 0.02 * moved,
            "{v}: by hand {apart} from autograd, moved {moved}"
        );
        assert!(
            (s_auto.learning_rate - s_hand.learning_rate).abs() < 1e-12,
            "{v}"
        );
        assert!(
            (s_auto.grad_norm - s_hand.grad_norm).abs() < 1e-3 * s_auto.grad_norm,
            "{v}"
        );
        assert_eq!(p_auto.optimizer.step, p_hand.optimizer.step);
    }
}

#[test]
fn a_critic_blind_to_the_robot_gets_no_gradient_from_those_inputs() {
    let model = ActorCritic::new(Variant::Key2, small_config(), 5, &Device::Cpu).unwrap();
    let params = model.named_parameters();
    let segs = segments(&params);
    let net = FlatNetworks::new(&model, &segs);
    let flat = flatten(&params).unwrap();
    let cfg = PpoConfig::default();
    let first = segs
        .iter()
        .find(|s| s.name == keyest_policy::weights::CRITIC_INPUT_LAYER)
        .expect("the critic's first layer");
    let cols = first.dims[1];
    // The first-layer gradient on the inputs beyond the paper's privileged state.
    let robot_grad = |hide: bool| {
        let mut hb = batch(&model, 24, &mut Pcg64::seed_from_u64(9));
        if hide {
            keyest_learner::ingest::hide_robot_from_critic(&mut hb.privileged);
        }
        let mut g = vec![0.0f32; flat.len()];
        backprop::loss_and_gradient(&net, &flat, &cfg, &hb, &mut g);
        let w = &g[first.range()];
        let from = cols - (privileged::DIM - privileged::DIM_PAPER);
        w.chunks_exact(cols)
            .map(|row| row[from..].iter().map(|x| x.abs()).sum::<f32>())
            .sum::<f32>()
    };
    assert_eq!(robot_grad(true), 0.0, "hidden inputs move nothing");
    assert!(robot_grad(false) > 0.0, "seen inputs get a gradient");
}

#[test]
fn the_papers_vae_beta_weights_the_summed_kl_by_beta_over_latent_and_observation_sizes() {
    use keyest_learner::config::VaeKlWeighting;
    let paper = PpoConfig::default();
    assert_eq!(paper.vae_kl_weighting, VaeKlWeighting::Paper);
    let w = paper.kl_weight(16);
    assert!((w - 50.0 / (16.0 * 42.0)).abs() < 1e-12, "{w}");
    let summed = PpoConfig {
        vae_kl_weighting: VaeKlWeighting::SumOverLatent,
        ..PpoConfig::default()
    };
    assert_eq!(summed.kl_weight(16), 50.0);
}

#[test]
fn the_mirror_loss_and_its_gradient_match_autograd_with_the_mirrored_side_held() {
    use keyest_learner::symmetry::NormalizedMirror;
    use keyest_policy::RunningNorm;
    for v in [Variant::Key2, Variant::Implicit, Variant::EstNet] {
        let model = ActorCritic::new(v, small_config(), 5, &Device::Cpu).unwrap();
        let mut rng = Pcg64::seed_from_u64(9);
        let b = 16;
        let mut hb = batch(&model, b, &mut rng);
        let mut mirrored = Vec::new();
        NormalizedMirror::new(&RunningNorm::new(frame::DIM))
            .mirror_into(&mut mirrored, &hb.histories);
        hb.mirrored_histories = Some(mirrored.clone());
        // The mirror loss alone: every other loss weighted 0, the advantages 0.
        hb.advantages.iter_mut().for_each(|a| *a = 0.0);
        let off = PpoConfig {
            value_loss_coef: 0.0,
            base_lin_vel_coef: 0.0,
            foot_heightmap_coef: 0.0,
            base_height_coef: 0.0,
            reconstruction_coef: 0.0,
            vae_beta: 0.0,
            ..PpoConfig::default()
        };
        let on = PpoConfig {
            symmetry_coef: 0.7,
            ..off.clone()
        };
        let params = model.named_parameters();
        let segs = segments(&params);
        let net = FlatNetworks::new(&model, &segs);
        let flat = flatten(&params).unwrap();
        let mut g_hand = vec![0.0; flat.len()];
        let mut g_off = vec![0.0; flat.len()];
        let l_on = backprop::loss_and_gradient(&net, &flat, &on, &hb, &mut g_hand);
        let l_off = backprop::loss_and_gradient(&net, &flat, &off, &hb, &mut g_off);
        assert!(l_off.symmetry.is_none());
        assert!(
            g_off.iter().all(|g| *g == 0.0),
            "{v}: nothing else has a gradient"
        );
        // Autograd over 0.7 · mean_rows ‖μ(h) − M μ(M h)‖², the target a constant.
        let dev = Device::Cpu;
        let hm = Tensor::from_vec(mirrored, (b, HISTORY_DIM), &dev).unwrap();
        let mut target: Vec<f32> = model
            .act_mean(&hm)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for a in target.chunks_exact_mut(NUM_JOINTS) {
            keyest_proto::mirror::mirror_joints_in_place(a);
        }
        let t = Tensor::from_vec(target, (b, NUM_JOINTS), &dev).unwrap();
        let h = Tensor::from_vec(hb.histories.clone(), (b, HISTORY_DIM), &dev).unwrap();
        let mean = model.act_mean(&h).unwrap();
        let loss = ((mean - t).unwrap().sqr().unwrap().sum_all().unwrap() / b as f64).unwrap();
        let value = f64::from(loss.to_scalar::<f32>().unwrap());
        let grads = (loss * 0.7).unwrap().backward().unwrap();
        let mut g_auto = Vec::new();
        for (_, var) in &params {
            match grads.get(var.as_tensor()) {
                Some(t) => g_auto.extend(t.flatten_all().unwrap().to_vec1::<f32>().unwrap()),
                None => g_auto.extend(std::iter::repeat_n(0.0, var.as_tensor().elem_count())),
            }
        }
        let sym = l_on.symmetry.expect("the mirror loss is on");
        assert!(
            sym > 1e-3,
            "{v}: an untrained policy is not symmetric ({sym})"
        );
        assert!(
            (sym - value).abs() <= 1e-4 * value.max(1.0),
            "{v}: {sym} against {value}"
        );
        assert!(
            (l_on.total - l_off.total - 0.7 * sym).abs() < 1e-4 * l_on.total.abs().max(1.0),
            "{v}: the total carries the weighted mirror loss"
        );
        let (name, d) = worst_relative(&model, &g_auto, &g_hand);
        assert!(d < 1e-3, "{v}: {name} off by {d} of its largest gradient");
    }
}
