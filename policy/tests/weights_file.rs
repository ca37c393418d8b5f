//! The weights file round-trips bit-exactly and refuses what it cannot trust.
use candle_core::Device;
use keyest_policy::weights::WeightsError;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};

fn weights(variant: Variant) -> PolicyWeights {
    let model = ActorCritic::new(variant, NetworkConfig::cpu(), 3, &Device::Cpu).unwrap();
    let mut frame_norm = RunningNorm::new(frame::DIM);
    frame_norm.update(
        &(0..frame::DIM * 4)
            .map(|i| i as f32 * 0.01)
            .collect::<Vec<_>>(),
    );
    PolicyWeights {
        model,
        frame_norm,
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 42,
    }
}

fn params(w: &PolicyWeights) -> Vec<(String, Vec<f32>)> {
    w.model
        .named_parameters()
        .into_iter()
        .map(|(n, v)| {
            (
                n,
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
            )
        })
        .collect()
}

#[test]
fn every_variant_round_trips_bit_exactly() {
    for v in Variant::ALL {
        let w = weights(v);
        let bytes = w.to_bytes().unwrap();
        let back =
            PolicyWeights::from_bytes(&bytes, &Device::Cpu, Some((v, &NetworkConfig::cpu())))
                .unwrap();
        assert_eq!(params(&w), params(&back), "{v}");
        assert_eq!(back.frame_norm, w.frame_norm);
        assert_eq!(back.policy_version, 42);
        let again =
            PolicyWeights::from_bytes(&back.to_bytes().unwrap(), &Device::Cpu, None).unwrap();
        assert_eq!(params(&again), params(&w), "a second round trip too");
    }
}

#[test]
fn corrupted_truncated_and_mismatched_files_are_refused() {
    let w = weights(Variant::Key2);
    let bytes = w.to_bytes().unwrap();
    let e = PolicyWeights::from_bytes(&bytes[..bytes.len() / 2], &Device::Cpu, None).unwrap_err();
    assert!(matches!(e, WeightsError::Safetensors(_)), "{e}");
    let e = PolicyWeights::from_bytes(b"not a file", &Device::Cpu, None).unwrap_err();
    assert!(matches!(e, WeightsError::Safetensors(_)), "{e}");
    let e = PolicyWeights::from_bytes(
        &bytes,
        &Device::Cpu,
        Some((Variant::Key1, &NetworkConfig::cpu())),
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("Key2") && e.to_string().contains("Key1"),
        "{e}"
    );
    let e = PolicyWeights::from_bytes(
        &bytes,
        &Device::Cpu,
        Some((Variant::Key2, &NetworkConfig::paper())),
    )
    .unwrap_err();
    assert!(matches!(e, WeightsError::NetworkMismatch { .. }), "{e}");
    // A NaN inside a tensor: flip the last parameter bytes of the payload to NaN.
    let bad = w.clone();
    let t = bad
        .model
        .log_std
        .as_tensor()
        .ones_like()
        .unwrap()
        .affine(0.0, f64::NAN)
        .unwrap();
    bad.model.log_std.set(&t).unwrap();
    let e = PolicyWeights::from_bytes(&bad.to_bytes().unwrap(), &Device::Cpu, None).unwrap_err();
    assert!(
        e.to_string().contains("log_std") && e.to_string().contains("NaN"),
        "{e}"
    );
    // An unknown format version.
    let pat = b"\"format_version\":\"1\"";
    let at = bytes
        .windows(pat.len())
        .position(|w| w == pat)
        .expect("version in header");
    let mut v9 = bytes.clone();
    v9[at + pat.len() - 2] = b'9';
    let e = PolicyWeights::from_bytes(&v9, &Device::Cpu, None).unwrap_err();
    assert!(matches!(e, WeightsError::Version { .. }), "{e}");
}

#[test]
fn saving_is_atomic_and_loading_a_missing_file_names_it() {
    let dir = std::env::temp_dir().join(format!("keyest-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("policy.safetensors");
    let w = weights(Variant::FullEst);
    w.save(&path).unwrap();
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary file left: {names:?}");
    let back = PolicyWeights::load(&path, &Device::Cpu, None).unwrap();
    assert_eq!(params(&back), params(&w));
    let e = PolicyWeights::load(&dir.join("absent.safetensors"), &Device::Cpu, None).unwrap_err();
    assert!(e.to_string().contains("absent.safetensors"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
