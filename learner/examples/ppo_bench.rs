//! The `ppo_bench` example (`cargo run --release -p keyest-learner --example ppo_bench -- cpu|paper`): PPO update throughput (samples per second through forward, backward and the
//! optimizer step) for the CPU and paper presets, on a synthetic rollout, with the gradients
//! derived by hand and by candle's autograd, in the same run. Prints JSON lines;
//! `bench/ppo_bench.sh` runs JAX on the same networks beside it. `--mirror` also times the
//! by-hand update with the mirror loss on (`ppo.symmetry_coef`), beside the one without.

use anyhow::Result;
use keyest_learner::ppo::{Gradients, Ppo};
use keyest_learner::storage::Rollout;
use keyest_learner::{Preset, TrainConfig};
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, Variant};
use keyest_proto::{privileged, NUM_JOINTS};
use rand::{Rng, SeedableRng};
use std::time::Instant;

fn main() -> Result<()> {
    let cuda = std::env::args().any(|a| a == "--cuda");
    // `ppo_bench cpu` or `ppo_bench paper` runs one preset; both by default. `--by-hand` or
    // `--autograd` runs one way of differentiating; both by default.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let only: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let ways: Vec<Gradients> = [
        ("--by-hand", Gradients::ByHand),
        ("--autograd", Gradients::Autograd),
    ]
    .into_iter()
    .filter(|(flag, _)| args.iter().any(|a| a == flag))
    .map(|(_, g)| g)
    .collect();
    let device = keyest_learner::ppo::device(if cuda {
        keyest_learner::config::ComputeDevice::Cuda
    } else {
        keyest_learner::config::ComputeDevice::Cpu
    })?;
    let both = if ways.is_empty() {
        vec![Gradients::ByHand, Gradients::Autograd]
    } else {
        ways
    };
    let mirror_coefs: &[f64] = if args.iter().any(|a| a == "--mirror") {
        &[0.0, 0.02]
    } else {
        &[0.0]
    };
    let cases = [
        ("cpu", Preset::Cpu, 768usize),
        ("paper", Preset::Paper, 4096),
    ];
    for ((name, preset, batch), gradients) in cases
        .into_iter()
        .flat_map(|c| both.iter().map(move |&g| (c, g)))
    {
        if !only.is_empty() && !only.iter().any(|o| o.as_str() == name) {
            continue;
        }
        let cfg = TrainConfig::preset(preset, Variant::Key2);
        let mut ppo_cfg = cfg.ppo.clone();
        ppo_cfg.learning_epochs = 1;
        ppo_cfg.mini_batches = 3;
        let n = batch * ppo_cfg.mini_batches;
        let mut rng = rand_pcg::Pcg64::seed_from_u64(0);
        let mut v =
            |len: usize, s: f32| (0..len).map(|_| rng.gen_range(-s..s)).collect::<Vec<f32>>();
        let rollout = Rollout {
            histories: v(n * HISTORY_DIM, 1.0),
            privileged: v(n * privileged::DIM, 1.0),
            privileged_raw: v(n * privileged::DIM, 1.0),
            actions: v(n * NUM_JOINTS, 1.0),
            log_probs: v(n, 1.0),
            values: v(n, 1.0),
            action_means: v(n * NUM_JOINTS, 1.0),
            log_std: vec![0.0; NUM_JOINTS],
            rewards: v(n, 1.0),
            dones: vec![false; n],
            returns: v(n, 1.0),
            advantages: v(n, 1.0),
            next_rows: Vec::new(),
            importance_weights: Vec::new(),
        };
        for &symmetry_coef in mirror_coefs {
            if symmetry_coef > 0.0 && (gradients != Gradients::ByHand || cuda) {
                continue;
            }
            let model = ActorCritic::new(Variant::Key2, cfg.network.clone(), 0, &device)?;
            let params = model.num_parameters();
            let mut ppo = Ppo::new(
                model,
                keyest_learner::PpoConfig {
                    symmetry_coef,
                    ..ppo_cfg.clone()
                },
            )?;
            ppo.gradients = gradients;
            ppo.set_frame_norm(&keyest_policy::RunningNorm::new(keyest_proto::frame::DIM));
            // Warm-up pass, then the timed ones (best of `repeats`).
            ppo.update(&rollout, &mut rng.clone())?;
            let repeats = if name == "cpu" { 5 } else { 1 };
            let mut secs = f64::INFINITY;
            for _ in 0..repeats {
                let t0 = Instant::now();
                ppo.update(&rollout, &mut rng.clone())?;
                secs = secs.min(t0.elapsed().as_secs_f64());
            }
            println!(
            "{{\"engine\":\"{}\",\"preset\":\"{name}\",\"device\":\"{}\",\"parameters\":{params},\"batch\":{batch},\"steps\":3,\"mirror_loss\":{},\"seconds_per_step\":{:.4},\"samples_per_s\":{:.0}}}",
            match (gradients, cuda) {
                (_, true) | (Gradients::Autograd, _) => "keyest-autograd",
                (Gradients::ByHand, false) => "keyest-by-hand",
            },
            if cuda { "cuda" } else { "cpu" },
            symmetry_coef > 0.0,
            secs / 3.0,
            n as f64 / secs
        );
        }
    }
    Ok(())
}
