//! Checkpoints: everything needed to continue a run exactly.
//!
//! A checkpoint is a directory `iter-NNNNNN/` with `policy.safetensors` (the weights file:
//! networks and normalizers), `optimizer.safetensors` (Adam's moments by parameter name) and
//! `state.json` (iteration, learning rate, Adam step, terrain levels, randomization and command
//! curricula, seed, and the metrics of the last [`STATE_METRICS`] iterations: the whole history
//! is the run's `metrics.jsonl`, and a checkpoint stays a few hundred kB at any iteration).
//! It is written under a temporary name and renamed into place, then `latest` (a one-line file)
//! is replaced atomically; a reader sees a whole checkpoint or none.

use crate::curriculum::{CommandCurriculum, RandomizationCurriculum};
use crate::metrics::IterationMetrics;
use candle_core::{Device, Tensor};
use keyest_policy::weights::{write_atomic, WeightsError};
use keyest_policy::{NetworkConfig, PolicyWeights, Variant};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("no checkpoint to resume from in {0} (no `latest` file): start without --resume, or point at a run that has checkpoints")]
    Missing(String),
    #[error("checkpoint {path}: {what}")]
    Invalid { path: String, what: String },
    #[error("checkpoint {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    format_version: u32,
    iteration: usize,
    learning_rate: f64,
    adam_step: u64,
    terrain_levels: Vec<usize>,
    /// Absent in checkpoints written before the curriculum existed: the full ranges.
    #[serde(default)]
    randomization: RandomizationCurriculum,
    /// Absent before the command curriculum existed: the full command ranges.
    #[serde(default)]
    commands: CommandCurriculum,
    seed: u64,
    /// The factor the run's rewards were scaled by (its values are in those units); absent
    /// before the factor existed: 1.
    #[serde(default = "unit_scale")]
    reward_scale: f64,
    #[serde(default)]
    metrics: Vec<IterationMetrics>,
}

fn unit_scale() -> f64 {
    1.0
}

const STATE_VERSION: u32 = 1;
/// Iterations of metrics a checkpoint's state keeps.
pub const STATE_METRICS: usize = 10;

/// A checkpoint in memory.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub weights: PolicyWeights,
    pub first_moment: Vec<Tensor>,
    pub second_moment: Vec<Tensor>,
    pub adam_step: u64,
    pub learning_rate: f64,
    pub iteration: usize,
    pub terrain_levels: Vec<usize>,
    pub randomization: RandomizationCurriculum,
    pub commands: CommandCurriculum,
    pub seed: u64,
    /// `ppo.reward_scale` of the run that wrote it: its critic predicts returns in those units.
    pub reward_scale: f64,
    pub metrics: Vec<IterationMetrics>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes `ck` under `dir` and updates `dir/latest`. Returns the checkpoint's directory.
pub fn save(dir: &Path, ck: &Checkpoint) -> Result<PathBuf, CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let name = format!("iter-{:06}", ck.iteration);
    let tmp = dir.join(format!(".{name}.tmp"));
    let fin = dir.join(&name);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    ck.weights.save(&tmp.join("policy.safetensors"))?;
    let names: Vec<String> = ck
        .weights
        .model
        .named_parameters()
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    for (k, n) in names.iter().enumerate() {
        tensors.push((
            format!("m.{n}"),
            ck.first_moment[k].to_device(&Device::Cpu)?,
        ));
        tensors.push((
            format!("v.{n}"),
            ck.second_moment[k].to_device(&Device::Cpu)?,
        ));
    }
    let bytes = safetensors::serialize(
        tensors.iter().map(|(n, t)| (n.as_str(), t)),
        None::<HashMap<String, String>>,
    )
    .map_err(|e| CheckpointError::Invalid {
        path: tmp.display().to_string(),
        what: e.to_string(),
    })?;
    let opt = tmp.join("optimizer.safetensors");
    write_atomic(&opt, &bytes).map_err(io(&opt))?;
    let state = State {
        format_version: STATE_VERSION,
        iteration: ck.iteration,
        learning_rate: ck.learning_rate,
        adam_step: ck.adam_step,
        terrain_levels: ck.terrain_levels.clone(),
        randomization: ck.randomization.clone(),
        commands: ck.commands.clone(),
        seed: ck.seed,
        reward_scale: ck.reward_scale,
        metrics: ck.metrics[ck.metrics.len().saturating_sub(STATE_METRICS)..].to_vec(),
    };
    let json = serde_json::to_vec_pretty(&state).map_err(|e| CheckpointError::Invalid {
        path: tmp.display().to_string(),
        what: e.to_string(),
    })?;
    let st = tmp.join("state.json");
    write_atomic(&st, &json).map_err(io(&st))?;
    if fin.exists() {
        std::fs::remove_dir_all(&fin).map_err(io(&fin))?;
    }
    std::fs::rename(&tmp, &fin).map_err(io(&fin))?;
    let latest = dir.join("latest");
    write_atomic(&latest, name.as_bytes()).map_err(io(&latest))?;
    Ok(fin)
}

impl Checkpoint {
    /// Loads the checkpoint `dir/latest` points at, checking it against the run's variant and
    /// layer sizes.
    pub fn load(
        dir: &Path,
        device: &Device,
        variant: Variant,
        network: &NetworkConfig,
    ) -> Result<Self, CheckpointError> {
        let latest = dir.join("latest");
        let name = std::fs::read_to_string(&latest)
            .map_err(|_| CheckpointError::Missing(dir.display().to_string()))?;
        let path = dir.join(name.trim());
        let invalid = |what: String| CheckpointError::Invalid {
            path: path.display().to_string(),
            what,
        };
        let policy_path = path.join("policy.safetensors");
        let policy_bytes = std::fs::read(&policy_path).map_err(io(&policy_path))?;
        let weights = PolicyWeights::from_file_bytes(
            &policy_path,
            &policy_bytes,
            device,
            Some((variant, network)),
        )?;
        if !keyest_policy::weights::has_centred_base_height(&policy_bytes) {
            return Err(invalid(
                "policy.safetensors predates the centred base-height field (its critic \
                 statistics would be 21 network units off): run \
                 `python tools/center_base_height.py` on it first"
                    .into(),
            ));
        }
        let st_path = path.join("state.json");
        let st_bytes = std::fs::read(&st_path).map_err(io(&st_path))?;
        let state: State =
            serde_json::from_slice(&st_bytes).map_err(|e| invalid(format!("state.json: {e}")))?;
        if state.format_version != STATE_VERSION {
            return Err(invalid(format!(
                "state format version {} is not supported",
                state.format_version
            )));
        }
        let opt_path = path.join("optimizer.safetensors");
        let opt_bytes = std::fs::read(&opt_path).map_err(io(&opt_path))?;
        let opt = safetensors::SafeTensors::deserialize(&opt_bytes)
            .map_err(|e| invalid(format!("optimizer.safetensors: {e}")))?;
        let mut first_moment = Vec::new();
        let mut second_moment = Vec::new();
        for (n, var) in weights.model.named_parameters() {
            for (prefix, out) in [("m", &mut first_moment), ("v", &mut second_moment)] {
                let key = format!("{prefix}.{n}");
                let view = opt
                    .tensor(&key)
                    .map_err(|_| invalid(format!("optimizer state lacks {key}")))?;
                let mut t: Tensor = candle_core::safetensors::Load::load(&view, device)?;
                if n == keyest_policy::weights::CRITIC_INPUT_LAYER {
                    // A checkpoint from before the critic saw the robot: its new inputs' moments
                    // start at zero, as their weights do.
                    if let Some(w) = keyest_policy::weights::widen_critic_input(&t)? {
                        t = w;
                    }
                }
                if t.dims() != var.as_tensor().dims() {
                    return Err(invalid(format!("optimizer {key} has shape {:?}", t.dims())));
                }
                out.push(t);
            }
        }
        Ok(Self {
            weights,
            first_moment,
            second_moment,
            adam_step: state.adam_step,
            learning_rate: state.learning_rate,
            iteration: state.iteration,
            terrain_levels: state.terrain_levels,
            randomization: state.randomization,
            commands: state.commands,
            seed: state.seed,
            reward_scale: state.reward_scale,
            metrics: state.metrics,
        })
    }
}

impl Checkpoint {
    /// Puts the parameters, Adam moments and learning rate into `ppo` (the caller restores
    /// normalizers, iteration and anything of its own). Where `ppo.cfg.reward_scale` differs
    /// from the checkpoint's, the critic's output layer comes over multiplied by the ratio
    /// (its Adam moments by the ratio and its square, as its gradients scale): the value
    /// function of the rescaled rewards, so a run can change the factor and keep its critic.
    pub fn restore_optimization(&self, ppo: &mut crate::ppo::Ppo) -> candle_core::Result<()> {
        let ratio = ppo.cfg.reward_scale / self.reward_scale;
        let rescale = (ratio - 1.0).abs() > 1e-12;
        if rescale {
            tracing::info!(
                "the checkpoint's rewards were scaled by {}, this run's by {}: the critic's \
                 output layer is rescaled to keep its value function",
                self.reward_scale,
                ppo.cfg.reward_scale
            );
        }
        let head = critic_output_layer(&self.weights.model);
        let mut first = self.first_moment.clone();
        let mut second = self.second_moment.clone();
        for (k, ((name, dst), (_, src))) in ppo
            .model
            .named_parameters()
            .iter()
            .zip(self.weights.model.named_parameters().iter())
            .enumerate()
        {
            if rescale && head.contains(name) {
                dst.set(&(src.as_tensor() * ratio)?)?;
                first[k] = (&first[k] * ratio)?;
                second[k] = (&second[k] * (ratio * ratio))?;
            } else {
                dst.set(src.as_tensor())?;
            }
        }
        ppo.optimizer.set_moments(&first, &second)?;
        ppo.optimizer.step = self.adam_step;
        ppo.learning_rate = self.learning_rate;
        Ok(())
    }
}

/// Names of the critic's output layer's weight and bias.
fn critic_output_layer(model: &keyest_policy::ActorCritic) -> Vec<String> {
    let prefix = format!("{}.", keyest_policy::networks::CRITIC_PREFIX);
    let last = model
        .named_parameters()
        .iter()
        .filter_map(|(n, _)| {
            n.strip_prefix(&prefix)?
                .split('.')
                .next()?
                .parse::<usize>()
                .ok()
        })
        .max();
    last.map(|l| vec![format!("{prefix}{l}.weight"), format!("{prefix}{l}.bias")])
        .unwrap_or_default()
}

/// When to continue from a run's checkpoint: the `--resume` flag of every training command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Resume {
    /// Start fresh.
    #[default]
    No,
    /// Continue; no checkpoint is an error (`--resume` alone).
    Yes,
    /// Continue when a checkpoint exists, else start fresh: one command starts and restarts.
    Auto,
}

impl Resume {
    /// Whether to resume from the checkpoint directory `dir`, saying which for `Auto`.
    pub fn resolve(self, dir: &Path) -> bool {
        match self {
            Resume::No => false,
            Resume::Yes => true,
            Resume::Auto => {
                let found = dir.join("latest").exists();
                if found {
                    tracing::info!("--resume auto: continuing from {}", dir.display());
                } else {
                    tracing::info!(
                        "--resume auto: no checkpoint in {}, starting fresh",
                        dir.display()
                    );
                }
                found
            }
        }
    }
}
