//! A delta file (int8 differences from a parent, `tools/delta_policy.py`'s format) loads as
//! the child within one step of each row, and is refused, by name, without its parent, with
//! the wrong parent, as a delta of a delta, or received as bytes.
use candle_core::Device;
use keyest_policy::delta::{PARENT_KEY, PARENT_SHA256_KEY, SCALE_SUFFIX};
use keyest_policy::weights::WeightsError;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};
use safetensors::tensor::TensorView;
use safetensors::Dtype;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::Path;

fn weights(seed: u64) -> PolicyWeights {
    let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), seed, &Device::Cpu).unwrap();
    let mut frame_norm = RunningNorm::new(frame::DIM);
    frame_norm.update(
        &(0..frame::DIM * 3)
            .map(|i| i as f32 * 0.02)
            .collect::<Vec<_>>(),
    );
    PolicyWeights {
        model,
        frame_norm,
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 7,
        control: None,
    }
}

fn params(w: &PolicyWeights) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    w.model
        .named_parameters()
        .into_iter()
        .map(|(n, v)| {
            let t = v.as_tensor();
            (
                n,
                t.dims().to_vec(),
                t.flatten_all().unwrap().to_vec1().unwrap(),
            )
        })
        .collect()
}

/// The child moved by a small, row-varying amount from the parent.
fn child_of(parent: &PolicyWeights) -> PolicyWeights {
    let mut child = parent.clone();
    child.model = ActorCritic::zeroed(Variant::Key2, NetworkConfig::cpu(), &Device::Cpu).unwrap();
    for ((_, dims, p), (_, var)) in params(parent).iter().zip(child.model.named_parameters()) {
        let moved: Vec<f32> = p
            .iter()
            .enumerate()
            .map(|(i, x)| x + 0.01 * ((i * 37 % 101) as f32 / 101.0 - 0.5))
            .collect();
        var.set(&candle_core::Tensor::from_vec(moved, dims.as_slice(), &Device::Cpu).unwrap())
            .unwrap();
    }
    child.policy_version = 9;
    child
}

/// The delta file of `child` against the parent file `parent_rel` (relative to `root`), with
/// the parent's bytes `parent_bytes`: per-row int8 steps, as tools/delta_policy.py writes it.
fn delta_bytes(
    child: &PolicyWeights,
    parent: &PolicyWeights,
    parent_rel: &str,
    sha: &str,
) -> Vec<u8> {
    let whole = child.to_bytes().unwrap();
    let st = safetensors::SafeTensors::deserialize(&whole).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&whole).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    meta.insert(PARENT_KEY.into(), parent_rel.into());
    meta.insert(PARENT_SHA256_KEY.into(), sha.into());
    let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for ((name, dims, c), (_, _, p)) in params(child).into_iter().zip(params(parent)) {
        let cols = if dims.len() == 2 { dims[1] } else { c.len() };
        let mut q = Vec::with_capacity(c.len());
        let mut scales = Vec::new();
        for (cr, pr) in c.chunks(cols.max(1)).zip(p.chunks(cols.max(1))) {
            let peak = cr
                .iter()
                .zip(pr)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            let s = if peak > 0.0 { peak / 127.0 } else { 1.0 };
            q.extend(
                cr.iter()
                    .zip(pr)
                    .map(|(a, b)| ((a - b) / s).round() as i8 as u8),
            );
            scales.push(s);
        }
        let scale_bytes = scales.iter().flat_map(|s| s.to_le_bytes()).collect();
        owned.push((
            format!("{name}{SCALE_SUFFIX}"),
            Dtype::F32,
            vec![scales.len()],
            scale_bytes,
        ));
        owned.push((name, Dtype::I8, dims, q));
    }
    for name in st.names() {
        if name.starts_with("normalizer.") {
            let v = st.tensor(name).unwrap();
            owned.push((
                name.to_string(),
                v.dtype(),
                v.shape().to_vec(),
                v.data().to_vec(),
            ));
        }
    }
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

fn sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A repository-like tree: root/models/parent/policy.safetensors and the delta at
/// root/runs/line/checkpoints/iter-1/policy.safetensors (found by walking up).
fn tree(root: &Path) -> (PolicyWeights, PolicyWeights, std::path::PathBuf) {
    let parent = weights(3);
    let child = child_of(&parent);
    let parent_rel = "models/parent/policy.safetensors";
    std::fs::create_dir_all(root.join("models/parent")).unwrap();
    parent.save(&root.join(parent_rel)).unwrap();
    let sha = sha256(&std::fs::read(root.join(parent_rel)).unwrap());
    let delta_dir = root.join("runs/line/checkpoints/iter-1");
    std::fs::create_dir_all(&delta_dir).unwrap();
    let delta = delta_dir.join("policy.safetensors");
    std::fs::write(&delta, delta_bytes(&child, &parent, parent_rel, &sha)).unwrap();
    (parent, child, delta)
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("keyest-delta-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_delta_loads_as_its_child_within_one_step_of_each_row() {
    let root = scratch("loads");
    let (parent, child, delta) = tree(&root);
    let back = PolicyWeights::load(
        &delta,
        &Device::Cpu,
        Some((Variant::Key2, &NetworkConfig::cpu())),
    )
    .unwrap();
    assert_eq!(
        back.policy_version, 9,
        "the child's metadata, not the parent's"
    );
    assert_eq!(back.frame_norm, child.frame_norm);
    let mut worst = 0.0f32;
    for (((name, dims, b), (_, _, c)), (_, _, p)) in params(&back)
        .iter()
        .zip(params(&child))
        .zip(params(&parent))
    {
        let cols = if dims.len() == 2 { dims[1] } else { c.len() };
        for ((br, cr), pr) in b.chunks(cols).zip(c.chunks(cols)).zip(p.chunks(cols)) {
            let step = cr
                .iter()
                .zip(pr)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max)
                / 127.0;
            for (x, y) in br.iter().zip(cr) {
                let err = (x - y).abs();
                assert!(err <= 0.5 * step + 1e-6, "{name}: {x} vs {y}, step {step}");
                worst = worst.max(err);
            }
        }
        // The delta moved every tensor: rebuilt on the parent, not a copy of it.
        assert_ne!(b, &p, "{name}");
    }
    assert!(worst > 0.0 && worst < 1e-4, "{worst}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_delta_without_its_true_parent_is_refused_by_name() {
    let root = scratch("refused");
    let (parent, child, delta) = tree(&root);
    let bytes = std::fs::read(&delta).unwrap();
    // Received as bytes (a weights message): no file to find the parent from.
    let e = PolicyWeights::from_bytes(&bytes, &Device::Cpu, None).unwrap_err();
    assert!(matches!(e, WeightsError::Delta(_)), "{e}");
    assert!(
        e.to_string().contains("models/parent/policy.safetensors"),
        "{e}"
    );
    // The parent changed since the delta was made.
    let mut other = parent.clone();
    other.policy_version = 8;
    other
        .save(&root.join("models/parent/policy.safetensors"))
        .unwrap();
    let e = PolicyWeights::load(&delta, &Device::Cpu, None).unwrap_err();
    assert!(e.to_string().contains("sha256"), "{e}");
    // The parent gone (and not under the working directory either).
    std::fs::remove_file(root.join("models/parent/policy.safetensors")).unwrap();
    let e = PolicyWeights::load(&delta, &Device::Cpu, None).unwrap_err();
    assert!(
        e.to_string().contains("not in its folder or any above it"),
        "{e}"
    );
    // A delta of a delta.
    let rel = "runs/line/checkpoints/iter-1/policy.safetensors";
    let second = root.join("second.safetensors");
    std::fs::write(&second, delta_bytes(&child, &child, rel, &sha256(&bytes))).unwrap();
    let e = PolicyWeights::load(&second, &Device::Cpu, None).unwrap_err();
    assert!(e.to_string().contains("is itself a delta"), "{e}");
    // An absolute parent path, and a sha256 that is not one.
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    for (key, value, says) in [
        (PARENT_KEY, "/etc/passwd", "relative to the repository root"),
        (PARENT_SHA256_KEY, "xyz", "not a sha256"),
    ] {
        let mut m: HashMap<String, String> = meta.clone();
        m.insert(key.into(), value.into());
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let views: Vec<(String, TensorView)> = st.tensors().into_iter().collect();
        let bad = root.join("bad.safetensors");
        std::fs::write(&bad, safetensors::serialize(views, Some(m)).unwrap()).unwrap();
        let e = PolicyWeights::load(&bad, &Device::Cpu, None).unwrap_err();
        assert!(e.to_string().contains(says), "{key}: {e}");
    }
    let _ = std::fs::remove_dir_all(&root);
}
