//! The weights file: safetensors, with metadata that says what the tensors are.
//!
//! Metadata keys: `format` = "keyest-policy", `format_version`, `variant`, `network` (the layer
//! sizes as JSON), `policy_version`, `normalizer_clip`, `base_height_reference_m` (the height
//! the privileged base-height field is centred on; files from before it was centred lack the
//! key and act the same, but cannot resume training: `tools/center_base_height.py`). Tensors: every parameter by its
//! [`ActorCritic::named_parameters`] name (f32) and the normalizers' statistics
//! (`normalizer.frame.{mean,var,count}`, `normalizer.privileged.*`, f64); a kept copy may hold
//! the parameters in f16 or bf16 (`tools/half_policy.py`, half the bytes in git), widened to
//! f32 on load, or as int8 differences from a parent file (`tools/delta_policy.py`, [`crate::delta`]),
//! rebuilt on [`PolicyWeights::load`]. Python's
//! `safetensors` reads it as plain tensors. Loading checks all of it and names what does not
//! match; files are written to a temporary name and renamed, so a reader never sees half a file.

use crate::delta::DeltaParent;
use crate::networks::{ActorCritic, NetworkConfig};
use crate::normalizer::RunningNorm;
use crate::variant::Variant;
use candle_core::{DType, Device, Tensor};
use keyest_proto::control::ControlConstants;
use keyest_proto::{frame, obs, privileged};
use std::collections::HashMap;
use std::path::Path;

pub const FORMAT: &str = "keyest-policy";
pub const FORMAT_VERSION: u32 = 1;
/// Metadata key of the base-height field's centre (`keyest_proto::privileged`).
pub const BASE_HEIGHT_REFERENCE_KEY: &str = "base_height_reference_m";
/// Metadata key of the control constants (JSON of `keyest_proto::control::ControlConstants`).
pub const CONTROL_KEY: &str = "control";

/// Does a weights file say it was trained on the centred base-height field?
pub fn has_centred_base_height(bytes: &[u8]) -> bool {
    safetensors::SafeTensors::read_metadata(bytes).is_ok_and(|(_, h)| {
        h.metadata()
            .as_ref()
            .is_some_and(|m| m.contains_key(BASE_HEIGHT_REFERENCE_KEY))
    })
}

/// A weights file that cannot be used, and why.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("cannot read weights {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write weights {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("not a safetensors file (truncated or corrupted?): {0}")]
    Safetensors(String),
    #[error("weights metadata: {0}")]
    Metadata(String),
    #[error("weights format version {found} is not supported (this build reads {FORMAT_VERSION})")]
    Version { found: String },
    #[error("weights are for variant {found}, expected {expected}")]
    VariantMismatch { found: Variant, expected: Variant },
    #[error("weights have layer sizes {found}, expected {expected}")]
    NetworkMismatch { found: String, expected: String },
    #[error("tensor {name}: {what}")]
    Tensor { name: String, what: String },
    #[error("delta weights: {0}")]
    Delta(String),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Everything a policy needs, as saved and loaded.
#[derive(Debug, Clone)]
pub struct PolicyWeights {
    pub model: ActorCritic,
    /// Statistics of the 49-float actor frames.
    pub frame_norm: RunningNorm,
    /// Statistics of the 154-float privileged states (critic input).
    pub privileged_norm: RunningNorm,
    /// Incremented by the learner at every update.
    pub policy_version: u64,
    /// How the policy must be driven (metadata `control`); `None` in files written before
    /// weights carried them.
    pub control: Option<ControlConstants>,
}

fn norm_tensors(
    prefix: &str,
    n: &RunningNorm,
    out: &mut Vec<(String, Tensor)>,
) -> candle_core::Result<()> {
    out.push((
        format!("{prefix}.mean"),
        Tensor::new(n.mean.as_slice(), &Device::Cpu)?,
    ));
    out.push((
        format!("{prefix}.var"),
        Tensor::new(n.var.as_slice(), &Device::Cpu)?,
    ));
    out.push((
        format!("{prefix}.count"),
        Tensor::new(&[n.count], &Device::Cpu)?,
    ));
    Ok(())
}

impl PolicyWeights {
    /// Serializes to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, WeightsError> {
        let mut tensors: Vec<(String, Tensor)> = self
            .model
            .named_parameters()
            .into_iter()
            .map(|(n, v)| v.as_tensor().to_device(&Device::Cpu).map(|t| (n, t)))
            .collect::<candle_core::Result<_>>()?;
        norm_tensors("normalizer.frame", &self.frame_norm, &mut tensors)?;
        norm_tensors("normalizer.privileged", &self.privileged_norm, &mut tensors)?;
        let network = serde_json::to_string(&self.model.config)
            .map_err(|e| WeightsError::Metadata(e.to_string()))?;
        let meta: HashMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("format_version", FORMAT_VERSION.to_string()),
            ("variant", self.model.variant.name().to_string()),
            ("network", network),
            ("policy_version", self.policy_version.to_string()),
            ("normalizer_clip", self.frame_norm.clip.to_string()),
            (
                BASE_HEIGHT_REFERENCE_KEY,
                privileged::BASE_HEIGHT_REFERENCE_M.to_string(),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let mut meta = meta;
        if let Some(c) = &self.control {
            let json =
                serde_json::to_string(c).map_err(|e| WeightsError::Metadata(e.to_string()))?;
            meta.insert(CONTROL_KEY.into(), json);
        }
        safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta))
            .map_err(|e| WeightsError::Safetensors(e.to_string()))
    }

    /// Parses and checks safetensors bytes; `expect` pins the variant and layer sizes.
    /// Everything the metadata says is checked before anything it sizes is allocated. A delta
    /// file is refused: its parent is found from its path ([`Self::from_file_bytes`]).
    pub fn from_bytes(
        bytes: &[u8],
        device: &Device,
        expect: Option<(Variant, &NetworkConfig)>,
    ) -> Result<Self, WeightsError> {
        Self::decode(bytes, device, expect, None)
    }

    /// [`Self::from_bytes`] of the bytes read from `path`; a delta file is rebuilt on the
    /// parent its metadata names (found from `path`, its sha256 checked; not itself a delta).
    pub fn from_file_bytes(
        path: &Path,
        bytes: &[u8],
        device: &Device,
        expect: Option<(Variant, &NetworkConfig)>,
    ) -> Result<Self, WeightsError> {
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| WeightsError::Safetensors(e.to_string()))?;
        let Some(parent) = DeltaParent::of(&header.metadata().clone().unwrap_or_default())? else {
            return Self::decode(bytes, device, expect, None);
        };
        let (parent_path, parent_bytes) = parent.read(path)?;
        let in_parent = |e: safetensors::SafeTensorError| {
            WeightsError::Delta(format!("parent {}: {e}", parent_path.display()))
        };
        let (_, parent_header) =
            safetensors::SafeTensors::read_metadata(&parent_bytes).map_err(in_parent)?;
        if DeltaParent::of(&parent_header.metadata().clone().unwrap_or_default())?.is_some() {
            return Err(WeightsError::Delta(format!(
                "parent {} is itself a delta; a delta's parent must be a whole file",
                parent_path.display()
            )));
        }
        let parent_st = safetensors::SafeTensors::deserialize(&parent_bytes).map_err(in_parent)?;
        Self::decode(bytes, device, expect, Some(&parent_st))
    }

    fn decode(
        bytes: &[u8],
        device: &Device,
        expect: Option<(Variant, &NetworkConfig)>,
        parent: Option<&safetensors::SafeTensors>,
    ) -> Result<Self, WeightsError> {
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| WeightsError::Safetensors(e.to_string()))?;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| WeightsError::Safetensors(e.to_string()))?;
        let h = Header::parse(&header.metadata().clone().unwrap_or_default(), bytes.len())?;
        if let (Some(d), None) = (&h.delta, parent) {
            return Err(WeightsError::Delta(format!(
                "a delta of {}: read it from its file, where the parent can be found",
                d.path
            )));
        }
        if let Some((v, n)) = expect {
            if v != h.variant {
                return Err(WeightsError::VariantMismatch {
                    found: h.variant,
                    expected: v,
                });
            }
            if n != &h.network {
                return Err(WeightsError::NetworkMismatch {
                    found: format!("{:?}", h.network),
                    expected: format!("{n:?}"),
                });
            }
        }
        let model = ActorCritic::zeroed(h.variant, h.network.clone(), device)?;
        let mut seen = std::collections::BTreeSet::new();
        for (name, var) in model.named_parameters() {
            let mut t = match parent {
                Some(p) => crate::delta::apply(&st, p, &name, device, &mut seen)?,
                None => load_tensor(&st, &name, device)?,
            };
            if matches!(t.dtype(), DType::F16 | DType::BF16) {
                // A compact copy (`tools/half_policy.py`): trained in f32, kept in 16 bits.
                t = t.to_dtype(DType::F32)?;
            }
            if name == CRITIC_INPUT_LAYER {
                if let Some(w) = widen_critic_input(&t)? {
                    t = w;
                }
            }
            if t.dims() != var.as_tensor().dims() || t.dtype() != DType::F32 {
                return Err(WeightsError::Tensor {
                    name,
                    what: format!(
                        "shape {:?} {:?}, expected {:?} F32",
                        t.dims(),
                        t.dtype(),
                        var.as_tensor().dims()
                    ),
                });
            }
            var.set(&t)?;
            seen.insert(name);
        }
        let frame_norm = read_norm(&st, "normalizer.frame", frame::DIM, h.clip, &mut seen)?;
        let stored = load_tensor(&st, "normalizer.privileged.mean", &Device::Cpu)?.elem_count();
        let privileged_norm = if stored == privileged::DIM_PAPER {
            let paper = read_norm(
                &st,
                "normalizer.privileged",
                privileged::DIM_PAPER,
                h.clip,
                &mut seen,
            )?;
            widen_privileged_norm(paper, &frame_norm)
        } else {
            read_norm(
                &st,
                "normalizer.privileged",
                privileged::DIM,
                h.clip,
                &mut seen,
            )?
        };
        if let Some(extra) = st.names().into_iter().find(|n| !seen.contains(*n)) {
            return Err(WeightsError::Tensor {
                name: extra.to_string(),
                what: "unexpected in a weights file of this variant".into(),
            });
        }
        Ok(Self {
            model,
            frame_norm,
            privileged_norm,
            policy_version: h.policy_version,
            control: h.control,
        })
    }

    /// Writes atomically: a temporary file beside `path`, then a rename.
    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        let bytes = self.to_bytes()?;
        write_atomic(path, &bytes).map_err(|source| WeightsError::Write {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads and checks a weights file.
    pub fn load(
        path: &Path,
        device: &Device,
        expect: Option<(Variant, &NetworkConfig)>,
    ) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_file_bytes(path, &bytes, device, expect)
    }
}

/// The critic's first layer, whose input columns are (o_t, command, privileged).
pub const CRITIC_INPUT_LAYER: &str = "critic.0.weight";

/// The critic's first-layer weight (or its Adam moment) of a file from before the privileged
/// state held the robot's parameters and the clean observation, with zero columns for those
/// inputs: the same function of the inputs it had. `None` when `t` is not of that width.
pub fn widen_critic_input(t: &Tensor) -> candle_core::Result<Option<Tensor>> {
    let old = crate::networks::CURRENT_DIM + privileged::DIM_PAPER;
    match t.dims() {
        &[rows, cols] if cols == old => {
            let zeros = Tensor::zeros(
                (rows, privileged::DIM - privileged::DIM_PAPER),
                t.dtype(),
                t.device(),
            )?;
            Ok(Some(Tensor::cat(&[t, &zeros], 1)?))
        }
        _ => Ok(None),
    }
}

/// The privileged normalizer of a file from before the robot's parameters and the clean
/// observation: the clean observation starts from the actor's observation statistics (the
/// same quantities, with noise), the parameters (scaled to order one) at mean 0, variance 1.
fn widen_privileged_norm(paper: RunningNorm, frame_norm: &RunningNorm) -> RunningNorm {
    let mut mean = paper.mean;
    let mut var = paper.var;
    let params = privileged::FIELDS[privileged::ROBOT_PARAMS].len;
    mean.extend(std::iter::repeat_n(0.0, params));
    var.extend(std::iter::repeat_n(1.0, params));
    mean.extend_from_slice(&frame_norm.mean[..obs::DIM]);
    var.extend_from_slice(&frame_norm.var[..obs::DIM]);
    RunningNorm { mean, var, ..paper }
}

/// Writes `bytes` to `path` through a temporary file and a rename (never half-written).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension(format!(
        "{}.tmp{}",
        path.extension().and_then(|e| e.to_str()).unwrap_or(""),
        std::process::id()
    ));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}
/// A weights file's metadata, every field checked.
struct Header {
    variant: Variant,
    network: NetworkConfig,
    policy_version: u64,
    clip: f32,
    control: Option<ControlConstants>,
    delta: Option<DeltaParent>,
}

impl Header {
    /// Checks the metadata of a file of `file_len` bytes.
    fn parse(
        meta: &std::collections::HashMap<String, String>,
        file_len: usize,
    ) -> Result<Self, WeightsError> {
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| WeightsError::Metadata(format!("missing key {k:?}")))
        };
        if get("format")? != FORMAT {
            return Err(WeightsError::Metadata(format!(
                "format is {:?}, not {FORMAT:?}",
                get("format")?
            )));
        }
        let version = get("format_version")?;
        if version != FORMAT_VERSION.to_string() {
            return Err(WeightsError::Version { found: version });
        }
        let variant: Variant = get("variant")?
            .parse()
            .map_err(|e: crate::variant::UnknownVariant| WeightsError::Metadata(e.to_string()))?;
        let network: NetworkConfig = serde_json::from_str(&get("network")?)
            .map_err(|e| WeightsError::Metadata(format!("network: {e}")))?;
        let policy_version: u64 = get("policy_version")?
            .parse()
            .map_err(|_| WeightsError::Metadata("policy_version is not an integer".into()))?;
        let clip: f32 = get("normalizer_clip")?
            .parse()
            .map_err(|_| WeightsError::Metadata("normalizer_clip is not a number".into()))?;
        // `f32::clamp` panics on a NaN or negative bound: the clip is checked here, once.
        if !(clip.is_finite() && clip > 0.0) {
            return Err(WeightsError::Metadata(format!(
                "normalizer_clip = {clip} must be finite and > 0"
            )));
        }
        // Layer sizes come from the file: bound them before anything is allocated, and a file
        // must hold two bytes (a 16-bit copy) or one (a delta) for every parameter its
        // metadata announces.
        let delta = DeltaParent::of(meta)?;
        let bytes_per_parameter = if delta.is_some() { 1 } else { 2 };
        network
            .validate()
            .map_err(|e| WeightsError::Metadata(format!("network: {e}")))?;
        // A file of the paper's privileged layout holds fewer critic inputs (widened on load).
        let narrower = network.critic_hidden.first().copied().unwrap_or(1)
            * (privileged::DIM - privileged::DIM_PAPER);
        let announced = network.num_parameters(variant).saturating_sub(narrower);
        if announced.saturating_mul(bytes_per_parameter) > file_len {
            return Err(WeightsError::Metadata(format!(
                "network metadata announces {announced} parameters but the file has only {file_len} bytes"
            )));
        }
        if let Some(r) = meta.get(BASE_HEIGHT_REFERENCE_KEY) {
            if r.parse::<f32>().ok() != Some(privileged::BASE_HEIGHT_REFERENCE_M) {
                return Err(WeightsError::Metadata(format!(
                    "{BASE_HEIGHT_REFERENCE_KEY} is {r:?}; this build centres the base height on {} m",
                    privileged::BASE_HEIGHT_REFERENCE_M
                )));
            }
        }
        let control = match meta.get(CONTROL_KEY) {
            Some(j) => Some(
                serde_json::from_str::<ControlConstants>(j)
                    .map_err(|e| WeightsError::Metadata(format!("{CONTROL_KEY}: {e}")))?,
            ),
            None => None,
        };
        Ok(Self {
            variant,
            network,
            policy_version,
            clip,
            control,
            delta,
        })
    }
}

/// Tensor `name` of the file, its raw bytes checked finite before any tensor is built.
pub(crate) fn load_tensor(
    st: &safetensors::SafeTensors,
    name: &str,
    device: &Device,
) -> Result<Tensor, WeightsError> {
    let view = st.tensor(name).map_err(|_| WeightsError::Tensor {
        name: name.to_string(),
        what: "missing".into(),
    })?;
    // An all-ones exponent is NaN or infinity in each format.
    let non_finite = match view.dtype() {
        safetensors::Dtype::F32 => view
            .data()
            .chunks_exact(4)
            .position(|b| !f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite()),
        safetensors::Dtype::F16 => view
            .data()
            .chunks_exact(2)
            .position(|b| u16::from_le_bytes([b[0], b[1]]) & 0x7C00 == 0x7C00),
        safetensors::Dtype::BF16 => view
            .data()
            .chunks_exact(2)
            .position(|b| u16::from_le_bytes([b[0], b[1]]) & 0x7F80 == 0x7F80),
        _ => None,
    };
    if let Some(i) = non_finite {
        return Err(WeightsError::Tensor {
            name: name.to_string(),
            what: format!("contains NaN or infinity (element {i})"),
        });
    }
    Ok(candle_core::safetensors::Load::load(&view, device)?)
}

/// A normalizer (`<prefix>.{mean,var,count}`) of `dim` values: all finite, variances and
/// counts never negative (a square root follows). Its tensors are marked `seen`.
fn read_norm(
    st: &safetensors::SafeTensors,
    prefix: &str,
    dim: usize,
    clip: f32,
    seen: &mut std::collections::BTreeSet<String>,
) -> Result<RunningNorm, WeightsError> {
    let mut read = |k: &str, len: usize| -> Result<Vec<f64>, WeightsError> {
        let name = format!("{prefix}.{k}");
        let v = load_tensor(st, &name, &Device::Cpu)?
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        if v.len() != len || v.iter().any(|x| !x.is_finite()) {
            return Err(WeightsError::Tensor {
                name,
                what: format!("expected {len} finite values, got {}", v.len()),
            });
        }
        if k != "mean" && v.iter().any(|x| *x < 0.0) {
            return Err(WeightsError::Tensor {
                name,
                what: "holds a negative value".into(),
            });
        }
        seen.insert(name);
        Ok(v)
    };
    Ok(RunningNorm {
        mean: read("mean", dim)?,
        var: read("var", dim)?,
        count: read("count", 1)?[0],
        clip,
    })
}
