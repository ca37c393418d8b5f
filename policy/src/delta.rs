//! A weights file kept as its difference from a parent file (`tools/delta_policy.py`).
//!
//! A line trained on from a kept model moves its weights by a few percent of themselves, and
//! git stores a whole f32 policy at ~3 MB whatever changed (the weights' bytes barely
//! compress). A delta file holds each parameter as int8 steps of a per-row scale
//! (`NAME.delta_scale`, f32: one per output row of a matrix, one for a vector), the
//! normalizers whole, and the parent's path (relative to the repository root) and sha256 in
//! its metadata: about 0.6 MB in git. Reading one needs its file path, so the parent can be
//! found; a delta received as bytes, or a delta of a delta, is refused.

use crate::weights::{load_tensor, WeightsError};
use candle_core::{DType, Device, Tensor};
use keyest_proto::sign::hex;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Metadata key of the parent's path, relative to the repository root.
pub const PARENT_KEY: &str = "delta_parent";
/// Metadata key of the parent file's sha256 (hex).
pub const PARENT_SHA256_KEY: &str = "delta_parent_sha256";
/// Suffix of a parameter's per-row scale tensor.
pub const SCALE_SUFFIX: &str = ".delta_scale";

/// What a delta file's metadata says of its parent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeltaParent {
    pub path: String,
    pub sha256: String,
}

impl DeltaParent {
    /// The parent named by a file's metadata; `None` for a whole file.
    pub fn of(
        meta: &std::collections::HashMap<String, String>,
    ) -> Result<Option<Self>, WeightsError> {
        match (meta.get(PARENT_KEY), meta.get(PARENT_SHA256_KEY)) {
            (None, None) => Ok(None),
            (Some(path), Some(sha256)) => {
                if Path::new(path).is_absolute() || path.is_empty() {
                    return Err(WeightsError::Delta(format!(
                        "{PARENT_KEY} {path:?} must be a path relative to the repository root"
                    )));
                }
                if sha256.len() != 64 || !sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return Err(WeightsError::Delta(format!(
                        "{PARENT_SHA256_KEY} {sha256:?} is not a sha256 in hex"
                    )));
                }
                Ok(Some(Self {
                    path: path.clone(),
                    sha256: sha256.to_ascii_lowercase(),
                }))
            }
            _ => Err(WeightsError::Delta(format!(
                "metadata holds one of {PARENT_KEY} and {PARENT_SHA256_KEY} without the other"
            ))),
        }
    }

    /// The parent's file: `path` under the delta file's folder or one above it, else under
    /// the working directory; its bytes, checked against the sha256.
    pub fn read(&self, delta_file: &Path) -> Result<(PathBuf, Vec<u8>), WeightsError> {
        let start = delta_file
            .canonicalize()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf));
        let above = start
            .iter()
            .flat_map(|d| d.ancestors().map(Path::to_path_buf));
        let cwd = std::env::current_dir().ok();
        let found = above
            .chain(cwd.clone())
            .map(|d| d.join(&self.path))
            .find(|p| p.is_file())
            .ok_or_else(|| {
                WeightsError::Delta(format!(
                    "{} is a delta of {}, which is not in its folder or any above it, nor in \
                     the working directory {}",
                    delta_file.display(),
                    self.path,
                    cwd.as_deref().unwrap_or(Path::new("?")).display()
                ))
            })?;
        let bytes = std::fs::read(&found).map_err(|source| WeightsError::Read {
            path: found.display().to_string(),
            source,
        })?;
        let sha = hex(&Sha256::digest(&bytes));
        if sha != self.sha256 {
            return Err(WeightsError::Delta(format!(
                "parent {} has sha256 {sha}; {} was made from {}",
                found.display(),
                delta_file.display(),
                self.sha256
            )));
        }
        Ok((found, bytes))
    }
}

/// Parameter `name` rebuilt: the parent's value (any float dtype) + int8 steps × its row's
/// scale, in f32. The scale tensor is added to `seen`.
pub(crate) fn apply(
    delta: &safetensors::SafeTensors,
    parent: &safetensors::SafeTensors,
    name: &str,
    device: &Device,
    seen: &mut std::collections::BTreeSet<String>,
) -> Result<Tensor, WeightsError> {
    let bad = |what: String| WeightsError::Tensor {
        name: name.to_string(),
        what,
    };
    let steps = delta
        .tensor(name)
        .map_err(|_| bad("missing from the delta file".into()))?;
    if steps.dtype() != safetensors::Dtype::I8 {
        return Err(bad(format!(
            "a delta file's parameter must be I8, found {:?}",
            steps.dtype()
        )));
    }
    let shape = steps.shape().to_vec();
    let base = load_tensor(parent, name, &Device::Cpu)
        .map_err(|e| WeightsError::Delta(format!("the parent's {e}")))?;
    if base.dims() != shape.as_slice() {
        return Err(bad(format!(
            "shape {shape:?} in the delta, {:?} in the parent",
            base.dims()
        )));
    }
    let base: Vec<f32> = base.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
    let scale_name = format!("{name}{SCALE_SUFFIX}");
    let scale: Vec<f32> = load_tensor(delta, &scale_name, &Device::Cpu)?
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1()?;
    let (rows, cols) = match shape.as_slice() {
        [r, c] => (*r, *c),
        _ => (1, base.len()),
    };
    if scale.len() != rows {
        return Err(WeightsError::Tensor {
            name: scale_name,
            what: format!("holds {} scales for {rows} rows", scale.len()),
        });
    }
    let values: Vec<f32> = steps
        .data()
        .iter()
        .zip(&base)
        .enumerate()
        .map(|(i, (&q, &b))| b + f32::from(q as i8) * scale[i / cols.max(1)])
        .collect();
    seen.insert(scale_name);
    Ok(Tensor::from_vec(values, shape, device)?)
}
