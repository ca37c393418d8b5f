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
        control: None,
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

/// `bytes` with one metadata entry replaced (what a client written from the format alone could
/// send).
fn with_meta(bytes: &[u8], key: &str, value: &str) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    meta.insert(key.to_string(), value.to_string());
    safetensors::serialize(st.tensors(), Some(meta)).unwrap()
}

/// A file that passes the hash can still carry metadata that would panic or exhaust memory:
/// each is refused with the field named, before anything is allocated.
#[test]
fn metadata_that_would_crash_a_process_is_refused_by_name() {
    let bytes = weights(Variant::Key2).to_bytes().unwrap();
    for clip in ["NaN", "-1", "0", "inf"] {
        let e = PolicyWeights::from_bytes(
            &with_meta(&bytes, "normalizer_clip", clip),
            &Device::Cpu,
            None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("normalizer_clip"), "{clip}: {e}");
    }
    // Layers of a billion units, announced in a file of a few MB.
    let mut huge = NetworkConfig::cpu();
    huge.backbone_hidden = vec![1 << 30, 1 << 30];
    let e = PolicyWeights::from_bytes(
        &with_meta(&bytes, "network", &serde_json::to_string(&huge).unwrap()),
        &Device::Cpu,
        None,
    )
    .unwrap_err();
    assert!(e.to_string().contains("backbone_hidden"), "{e}");
    // Within the bounds but more parameters than the file has bytes for.
    let mut big = NetworkConfig::cpu();
    big.encoder_hidden = vec![8192, 8192];
    let e = PolicyWeights::from_bytes(
        &with_meta(&bytes, "network", &serde_json::to_string(&big).unwrap()),
        &Device::Cpu,
        None,
    )
    .unwrap_err();
    assert!(e.to_string().contains("announces"), "{e}");
    // A negative variance would become the square root of a negative number.
    let mut w = weights(Variant::Key2);
    w.frame_norm.var[3] = -1.0;
    let e = PolicyWeights::from_bytes(&w.to_bytes().unwrap(), &Device::Cpu, None).unwrap_err();
    assert!(
        e.to_string().contains("normalizer.frame.var") && e.to_string().contains("negative"),
        "{e}"
    );
}

#[test]
fn a_file_of_the_papers_privileged_layout_is_widened_with_its_critic_unchanged() {
    // A real file of the 103-float layout: the model trained before the critic saw the robot.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/key2-flat-2ms/checkpoint/iter-012657/policy.safetensors"
    );
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let load = |name: &str| -> candle_core::Tensor {
        candle_core::safetensors::Load::load(&st.tensor(name).unwrap(), &Device::Cpu).unwrap()
    };
    let old_width = keyest_policy::networks::CURRENT_DIM + privileged::DIM_PAPER;
    let raw = load(keyest_policy::weights::CRITIC_INPUT_LAYER);
    assert_eq!(raw.dims()[1], old_width, "the file is of the old layout");
    let w = PolicyWeights::from_bytes(&bytes, &Device::Cpu, None).unwrap();
    let layer = w
        .model
        .named_parameters()
        .into_iter()
        .find(|(n, _)| n == keyest_policy::weights::CRITIC_INPUT_LAYER)
        .unwrap()
        .1;
    let widened = layer.as_tensor();
    let new_width = keyest_policy::networks::CURRENT_DIM + privileged::DIM;
    assert_eq!(widened.dims(), &[raw.dims()[0], new_width]);
    let kept = widened.narrow(1, 0, old_width).unwrap();
    assert_eq!(
        kept.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        raw.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    );
    let added = widened.narrow(1, old_width, new_width - old_width).unwrap();
    let added = added
        .abs()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(added, 0.0, "the new inputs start at zero weight");
    let mean = load("normalizer.privileged.mean")
        .to_dtype(candle_core::DType::F64)
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    assert_eq!(w.privileged_norm.mean.len(), privileged::DIM);
    assert_eq!(&w.privileged_norm.mean[..privileged::DIM_PAPER], &mean[..]);
    // So the critic's value does not depend on what the new inputs hold.
    let current =
        candle_core::Tensor::ones((2, frame::DIM), candle_core::DType::F32, &Device::Cpu).unwrap();
    let mut p = vec![0.3f32; 2 * privileged::DIM];
    let v0 = w
        .model
        .value(&current, &tensor(&p))
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    for row in 0..2 {
        for x in &mut p[row * privileged::DIM + privileged::DIM_PAPER..(row + 1) * privileged::DIM]
        {
            *x = -2.0;
        }
    }
    let v1 = w
        .model
        .value(&current, &tensor(&p))
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(v0, v1);
}

fn tensor(p: &[f32]) -> candle_core::Tensor {
    candle_core::Tensor::from_vec(
        p.to_vec(),
        (p.len() / privileged::DIM, privileged::DIM),
        &Device::Cpu,
    )
    .unwrap()
}

/// `bytes` with every f32 tensor rounded to f16, as `tools/half_policy.py` writes a kept copy.
fn halved(bytes: &[u8]) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let tensors: Vec<(String, candle_core::Tensor)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let t = candle_core::safetensors::Load::load(&v, &Device::Cpu).unwrap();
            let t = if t.dtype() == candle_core::DType::F32 {
                t.to_dtype(candle_core::DType::F16).unwrap()
            } else {
                t
            };
            (n, t)
        })
        .collect();
    safetensors::serialize(
        tensors.iter().map(|(n, t)| (n.as_str(), t)),
        header.metadata().clone(),
    )
    .unwrap()
}

#[test]
fn a_16_bit_copy_loads_within_its_rounding_and_a_16_bit_nan_is_refused() {
    let w = weights(Variant::Key2);
    let bytes = w.to_bytes().unwrap();
    let half = halved(&bytes);
    assert!(
        half.len() < bytes.len() * 6 / 10,
        "{} of {}",
        half.len(),
        bytes.len()
    );
    let back = PolicyWeights::from_bytes(
        &half,
        &Device::Cpu,
        Some((Variant::Key2, &NetworkConfig::cpu())),
    )
    .unwrap();
    let mut changed = 0usize;
    for ((name, a), (_, b)) in params(&w).iter().zip(params(&back)) {
        for (x, y) in a.iter().zip(&b) {
            // f16 keeps 11 significant bits; below 6.1e-5 it is subnormal, spaced 6e-8.
            assert!(
                (x - y).abs() <= x.abs() / 2048.0 + 6e-8,
                "{name}: {x} -> {y}"
            );
            changed += usize::from(x != y);
        }
    }
    assert!(changed > 0, "the copy is rounded, not the f32 file again");
    assert_eq!(
        back.frame_norm, w.frame_norm,
        "the f64 statistics are kept exactly"
    );
    // The same file with one element of log_std made a 16-bit NaN.
    let st = safetensors::SafeTensors::deserialize(&half).unwrap();
    let view = st.tensor("log_std").unwrap();
    let at = view.data().as_ptr() as usize - half.as_ptr() as usize;
    let mut bad = half.clone();
    bad[at..at + 2].copy_from_slice(&0x7E00u16.to_le_bytes());
    let e = PolicyWeights::from_bytes(&bad, &Device::Cpu, None).unwrap_err();
    assert!(
        e.to_string().contains("log_std") && e.to_string().contains("NaN"),
        "{e}"
    );
}
