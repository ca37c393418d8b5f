//! Acting from a loaded weights file: batched, single-step and sampled agree.
use candle_core::Device;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{
    ActorCritic, NetworkConfig, Policy, PolicyWeights, RunningNorm, SingleStepActor, Variant,
};
use keyest_proto::{frame, privileged, NUM_JOINTS};

#[test]
fn batched_single_step_and_sampled_actions_agree() {
    let model = ActorCritic::new(Variant::Key1, NetworkConfig::cpu(), 11, &Device::Cpu).unwrap();
    let mut frame_norm = RunningNorm::new(frame::DIM);
    frame_norm.update(
        &(0..frame::DIM * 10)
            .map(|i| (i % 13) as f32 * 0.1)
            .collect::<Vec<_>>(),
    );
    let w = PolicyWeights {
        model,
        frame_norm,
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 3,
        control: None,
    };
    let policy =
        Policy::new(PolicyWeights::from_bytes(&w.to_bytes().unwrap(), &Device::Cpu, None).unwrap());
    let histories: Vec<f32> = (0..3 * HISTORY_DIM)
        .map(|i| ((i * 7) % 29) as f32 * 0.05 - 0.7)
        .collect();
    let batch = policy.act_mean_batch(&histories).unwrap();
    assert_eq!(batch.len(), 3 * NUM_JOINTS);
    assert!(batch.iter().all(|a| a.is_finite()));
    let mut single = SingleStepActor::new(&policy.weights).unwrap();
    assert_eq!(single.policy_version, 3);
    for e in 0..3 {
        let one = single
            .act(&histories[e * HISTORY_DIM..(e + 1) * HISTORY_DIM])
            .unwrap();
        for k in 0..NUM_JOINTS {
            assert!((one[k] - batch[e * NUM_JOINTS + k]).abs() < 1e-5);
        }
    }
    assert!(single.act(&histories[..HISTORY_DIM - 1]).is_err());
    // Zero noise gives the mean; unit noise adds exactly one standard deviation.
    let zero = policy
        .act_sampled_batch(&histories, &[0.0; 3 * NUM_JOINTS])
        .unwrap();
    assert_eq!(zero, batch);
    let unit = policy
        .act_sampled_batch(&histories, &[1.0; 3 * NUM_JOINTS])
        .unwrap();
    let std = NetworkConfig::cpu().init_action_std;
    for i in 0..3 * NUM_JOINTS {
        assert!((unit[i] - batch[i] - std).abs() < 1e-5);
    }
    // The normalizer is applied: the same raw history with other statistics acts differently.
    let mut other = policy.weights.clone();
    other.frame_norm = RunningNorm::new(frame::DIM);
    let raw = Policy::new(other).act_mean_batch(&histories).unwrap();
    assert_ne!(raw, batch);
}

/// The single-step actor on the caller's thread gives candle's batched actions for every
/// variant (each has its own encoder output layout) and for the paper-size networks.
#[test]
fn single_step_actor_matches_the_batched_policy_for_every_variant() {
    let histories: Vec<f32> = (0..2 * HISTORY_DIM)
        .map(|i| ((i * 11) % 31) as f32 * 0.04 - 0.6)
        .collect();
    let mut frame_norm = RunningNorm::new(frame::DIM);
    frame_norm.update(&histories[..frame::DIM * 20]);
    let cases = Variant::ALL
        .iter()
        .map(|&v| (v, NetworkConfig::cpu()))
        .chain([(Variant::FullEst, NetworkConfig::paper())]);
    for (variant, config) in cases {
        let w = PolicyWeights {
            model: ActorCritic::new(variant, config, 5, &Device::Cpu).unwrap(),
            frame_norm: frame_norm.clone(),
            privileged_norm: RunningNorm::new(privileged::DIM),
            policy_version: 1,
            control: None,
        };
        let batch = Policy::new(w.clone()).act_mean_batch(&histories).unwrap();
        let mut single = SingleStepActor::new(&w).unwrap();
        for e in 0..2 {
            let one = single
                .act(&histories[e * HISTORY_DIM..(e + 1) * HISTORY_DIM])
                .unwrap();
            for k in 0..NUM_JOINTS {
                let (a, b) = (one[k], batch[e * NUM_JOINTS + k]);
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "{variant} env {e} joint {k}: {a} vs {b}"
                );
            }
        }
    }
}
