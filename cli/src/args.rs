//! The flags every command shares, defined once and flattened into each subcommand.
//!
//! One precedence rule for every setting: a flag, else its `KEYEST_*` variable, else the
//! config file (`--config` and friends), else the built-in default. Clap resolves the first
//! two (a flag's `env`), so every flag here is an `Option` that overrides the file's value only
//! when given; `--print-config` shows the result.

use anyhow::{bail, Result};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Args, ValueEnum};
use keyest_learner::checkpoint::Resume;
use keyest_learner::config::ComputeDevice;
use keyest_learner::{Preset, TrainConfig};
use keyest_net::NetConfig;
use keyest_policy::Variant;
use keyest_sim::config::{SimConfig, TerrainKind};
use std::path::{Path, PathBuf};

/// A parser that lists `names` as the possible values (in `--help` and in errors) and maps
/// each through its serde name, so a config file and a flag spell an enum alike.
fn serde_enum<T>(names: &'static [&'static str]) -> impl TypedValueParser<Value = T>
where
    T: serde::de::DeserializeOwned + Clone + Send + Sync + 'static,
{
    PossibleValuesParser::new(names).try_map(|s: String| {
        serde_json::from_value::<T>(serde_json::Value::String(s.clone()))
            .map_err(|e| format!("{s:?}: {e}"))
    })
}

/// `--variant`: the paper's six, by their names.
pub fn variant_parser() -> impl TypedValueParser<Value = Variant> {
    PossibleValuesParser::new(["EstNet", "Key1", "Key2", "FullEst", "IrrEst", "Implicit"])
        .try_map(|s: String| s.parse::<Variant>().map_err(|e| e.to_string()))
}

/// `--terrain`: every ground the simulator builds.
pub fn terrain_parser() -> impl TypedValueParser<Value = TerrainKind> {
    serde_enum(&[
        "flat",
        "curriculum",
        "eval_stairs",
        "eval_slope",
        "eval_bars",
        "eval_soft",
    ])
}

/// `--preset`: network and PPO sizes.
#[derive(Copy, Clone, Debug, ValueEnum)]
pub enum PresetArg {
    /// Small networks and 64 envs: learns on a 2-core CPU.
    Cpu,
    /// The paper's sizes (wants a GPU learner).
    Paper,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Cpu => Preset::Cpu,
            PresetArg::Paper => Preset::Paper,
        }
    }
}

/// `--device`: where the learner's networks and PPO update run.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// The CPU, the update differentiated by hand.
    #[default]
    Cpu,
    /// The first CUDA GPU (a build with `--features cuda`).
    Cuda,
}

impl From<DeviceArg> for ComputeDevice {
    fn from(d: DeviceArg) -> Self {
        match d {
            DeviceArg::Cpu => ComputeDevice::Cpu,
            DeviceArg::Cuda => ComputeDevice::Cuda,
        }
    }
}

/// `--resume`.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ResumeArg {
    /// Start fresh.
    #[default]
    No,
    /// Continue from the run's latest checkpoint; none is an error (`--resume` alone).
    Yes,
    /// Continue when a checkpoint exists, else start fresh: one command starts and restarts.
    Auto,
}

impl From<ResumeArg> for Resume {
    fn from(r: ResumeArg) -> Self {
        match r {
            ResumeArg::No => Resume::No,
            ResumeArg::Yes => Resume::Yes,
            ResumeArg::Auto => Resume::Auto,
        }
    }
}

/// The run a role belongs to.
#[derive(Args, Debug, Clone, Default)]
pub struct RunName {
    /// Run name: the `<run>` of every Zenoh key [config: run; default: local].
    #[arg(long, env = "KEYEST_RUN")]
    pub run: Option<String>,
}

/// How stale a chunk the learner trains on may be (`keyest learner`, `keyest up`).
#[derive(Args, Debug, Clone, Default)]
pub struct PolicyLag {
    /// Chunks older than this many weights versions are dropped [config: max_policy_lag;
    /// default: 1]. 0 trains PPO on-policy: a chunk collected with an older version than
    /// the learner's is dropped and the learner waits for current ones (docs/cluster.md).
    #[arg(long)]
    pub max_policy_lag: Option<u64>,
}

impl PolicyLag {
    /// The flag over the learner's config, where given.
    pub fn apply(&self, cfg: &mut keyest_learner::service::ServiceConfig) {
        if let Some(v) = self.max_policy_lag {
            cfg.max_policy_lag = v;
        }
    }
}

/// Where a training run's files go.
#[derive(Args, Debug, Clone, Default)]
pub struct RunsDir {
    /// Directory holding one directory per run (`<runs-dir>/<run>/`) [config: runs_dir;
    /// default: runs].
    #[arg(long, env = "KEYEST_RUNS_DIR")]
    pub runs_dir: Option<PathBuf>,
}

/// Zenoh endpoints.
#[derive(Args, Debug, Clone, Default)]
pub struct NetArgs {
    /// Zenoh endpoint(s) to listen on, e.g. tcp/0.0.0.0:7447 (comma-separated in the
    /// variable) [config: net.listen].
    #[arg(long, env = "KEYEST_ZENOH_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Zenoh endpoint(s) to connect to: the learner or a router, e.g. tcp/127.0.0.1:7447
    /// [config: net.connect].
    #[arg(long, env = "KEYEST_ZENOH_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Zenoh config file (JSON5) the session starts from: TLS certificates, access control,
    /// anything Zenoh offers; the endpoints above are set over it [config: net.zenoh_config].
    #[arg(long, env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// How to join: `peer` (connect straight to a listening learner) or `client` (of a
    /// `keyest router`, across containers or hosts) [config: net.mode; default: peer].
    #[arg(long, value_enum, env = "KEYEST_ZENOH_MODE")]
    pub mode: Option<ModeArg>,
}

/// `--mode`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// Listen or connect straight to the learner.
    Peer,
    /// A client of a router.
    Client,
}

impl NetArgs {
    /// Replaces the config's endpoint lists (and Zenoh config file) that a flag or variable
    /// gave.
    pub fn apply(&self, net: &mut NetConfig) {
        if self.zenoh_config.is_some() {
            net.zenoh_config = self.zenoh_config.clone();
        }
        match self.mode {
            Some(ModeArg::Peer) => net.mode = keyest_net::Mode::Peer,
            Some(ModeArg::Client) => net.mode = keyest_net::Mode::Client,
            None => {}
        }
        if !self.listen.is_empty() {
            net.listen = self.listen.clone();
        }
        if !self.connect.is_empty() {
            net.connect = self.connect.clone();
        }
    }
}

/// Whose weights a receiver runs.
#[derive(Args, Debug, Clone, Default)]
pub struct TrustArgs {
    /// Public key (`*.pub` of `keyest keygen`) whose signed weights are accepted; repeat for
    /// several (comma-separated in the variable). Without one the role refuses to start
    /// unless --allow-unsigned-weights is given [config: trusted_keys].
    #[arg(
        long = "trusted-key",
        env = "KEYEST_TRUSTED_KEYS",
        value_delimiter = ','
    )]
    pub trusted_keys: Vec<PathBuf>,
    /// Run weights nobody signed when no --trusted-key is given: any peer that can put on the
    /// weights key then decides what runs. Logged at start and reported in the status
    /// ("weights_authenticated": false) [config: allow_unsigned_weights].
    #[arg(long, env = "KEYEST_ALLOW_UNSIGNED_WEIGHTS")]
    pub allow_unsigned_weights: bool,
}

impl TrustArgs {
    /// Overrides the config's trusted keys and opt-out with what was given.
    pub fn apply(&self, keys: &mut Vec<PathBuf>, allow_unsigned: &mut bool) {
        if !self.trusted_keys.is_empty() {
            *keys = self.trusted_keys.clone();
        }
        if self.allow_unsigned_weights {
            *allow_unsigned = true;
        }
    }
}

/// The simulator a role runs.
#[derive(Args, Debug, Clone, Default)]
pub struct SimArgs {
    /// Simulator config (TOML) [default: the built-in one, `keyest sim --print-default-config`].
    #[arg(long, env = "KEYEST_SIM_CONFIG")]
    pub sim_config: Option<PathBuf>,
    /// Ground, overriding the simulator config's.
    #[arg(long, value_parser = terrain_parser())]
    pub terrain: Option<TerrainKind>,
}

impl SimArgs {
    pub fn load(&self) -> Result<SimConfig> {
        let mut sim = SimConfig::from_file_or_default(self.sim_config.as_deref())?;
        if let Some(t) = self.terrain {
            sim.terrain.kind = t;
        }
        Ok(sim)
    }
}

/// The policy a tool runs: a weights file, or a model directory (`models/<name>`, or a run's
/// directory) standing for its newest checkpoint's weights and its `sim.toml`.
#[derive(Args, Debug, Clone, Default)]
pub struct PolicyArgs {
    /// Weights file (a run's or a checkpoint's policy.safetensors); its simulator config is
    /// the nearest sim.toml beside it or up to three folders above (a model's or a run's).
    #[arg(long, conflicts_with = "model")]
    pub weights: Option<PathBuf>,
    /// Model directory (models/<name> or runs/<name>): the policy of its newest checkpoint
    /// (`checkpoint/latest` or `checkpoints/latest`), else its policy.safetensors, with its
    /// sim.toml.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

impl PolicyArgs {
    /// The weights file meant.
    pub fn weights_path(&self) -> Result<PathBuf> {
        match (&self.weights, &self.model) {
            (Some(w), _) => Ok(w.clone()),
            (None, Some(m)) => model_weights(m),
            (None, None) => bail!("give --weights FILE or --model DIR"),
        }
    }

    /// The simulator config of the policy's run: `explicit`, else the nearest `sim.toml` (the
    /// model's, or near the weights); None: the built-in defaults.
    pub fn sim_config_path(&self, explicit: Option<&Path>) -> Result<Option<PathBuf>> {
        if let Some(p) = explicit {
            return Ok(Some(p.to_path_buf()));
        }
        if let Some(m) = &self.model {
            let p = m.join("sim.toml");
            if !p.is_file() {
                bail!(
                    "{}: a model directory holds its sim.toml, and this one has none (give --sim-config)",
                    m.display()
                );
            }
            return Ok(Some(p));
        }
        Ok(self.weights_path().ok().and_then(|w| sim_config_near(&w)))
    }
}

/// The newest checkpoint's weights of a model or run directory, else its policy.safetensors.
pub fn model_weights(dir: &Path) -> Result<PathBuf> {
    if !dir.is_dir() {
        bail!("model directory {} does not exist", dir.display());
    }
    for ck in ["checkpoint", "checkpoints"] {
        let latest = dir.join(ck).join("latest");
        if let Ok(name) = std::fs::read_to_string(&latest) {
            let p = dir.join(ck).join(name.trim()).join("policy.safetensors");
            if !p.is_file() {
                bail!(
                    "{} names {}, which has no policy.safetensors",
                    latest.display(),
                    name.trim()
                );
            }
            return Ok(p);
        }
    }
    let p = dir.join("policy.safetensors");
    if p.is_file() {
        return Ok(p);
    }
    bail!(
        "{}: no checkpoint/latest, checkpoints/latest or policy.safetensors (is it a model directory?)",
        dir.display()
    )
}

/// The `sim.toml` nearest a weights file: beside it, or up to three folders above it (a
/// checkpoint's file sits in `<model>/checkpoint/iter-N/`).
pub fn sim_config_near(weights: &Path) -> Option<PathBuf> {
    let mut dir = weights.parent();
    for _ in 0..4 {
        let d = dir?;
        let p = d.join("sim.toml");
        if p.is_file() {
            return Some(p);
        }
        dir = d.parent();
    }
    None
}

/// What to train: a training config, else a preset and a variant, with overrides.
#[derive(Args, Debug, Clone, Default)]
pub struct TrainArgs {
    /// Training config (TOML, every field of TrainConfig) [default: --preset with --variant].
    #[arg(long, env = "KEYEST_TRAIN_CONFIG")]
    pub train_config: Option<PathBuf>,
    /// The paper's variant to train [default: Key2, or the training config's; a config of
    /// another variant is refused].
    #[arg(long, value_parser = variant_parser())]
    pub variant: Option<Variant>,
    /// Network and PPO sizes when no training config is given [default: cpu].
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Iterations to train [config: iterations].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Parallel environments per iteration; an iteration is num_envs × steps_per_env samples
    /// [config: ppo.num_envs].
    #[arg(long)]
    pub num_envs: Option<usize>,
    /// Seed of networks and environments [config: seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Stop after this many minutes of wall time, checkpointing first (0: no limit).
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Continue from the run's latest checkpoint: `--resume` (an error without one) or
    /// `--resume auto` (start fresh when there is none).
    #[arg(long, value_enum, num_args = 0..=1, default_missing_value = "yes", default_value = "no")]
    pub resume: ResumeArg,
    /// Where the networks and the PPO update run [service config: device; default: cpu].
    #[arg(long, value_enum, env = "KEYEST_DEVICE")]
    pub device: Option<DeviceArg>,
}

impl TrainArgs {
    /// The training config: the file's, else the preset's, with the flags applied. A flag that
    /// contradicts the file (another variant, a preset beside a file) is refused, never
    /// ignored.
    pub fn resolve(&self, preset_iterations: Option<usize>) -> Result<TrainConfig> {
        let mut t = match &self.train_config {
            Some(p) => {
                let t = TrainConfig::from_file(p)?;
                if let Some(v) = self.variant.filter(|v| *v != t.variant) {
                    bail!(
                        "--variant {v} but {} trains {}: drop one of them",
                        p.display(),
                        t.variant
                    );
                }
                if self.preset.is_some() {
                    bail!(
                        "--preset and --train-config {} both give the sizes: drop one of them",
                        p.display()
                    );
                }
                t
            }
            None => {
                let preset = self.preset.unwrap_or(PresetArg::Cpu).into();
                let mut t = TrainConfig::preset(preset, self.variant.unwrap_or(Variant::Key2));
                if let Some(n) = preset_iterations {
                    t.iterations = n;
                }
                t
            }
        };
        if let Some(n) = self.iterations {
            t.iterations = n;
        }
        if let Some(n) = self.num_envs {
            t.ppo.num_envs = n;
        }
        if let Some(s) = self.seed {
            t.seed = s;
        }
        t.validate()?;
        Ok(t)
    }

    /// Whether to resume, given the run's checkpoint directory (`auto` says which it chose).
    pub fn resume(&self, checkpoints: &Path) -> bool {
        Resume::from(self.resume).resolve(checkpoints)
    }
}

/// Reads a role's config file (TOML, every field optional), else the role's defaults.
pub fn read_config<T>(path: Option<&Path>) -> Result<T>
where
    T: serde::de::DeserializeOwned + Default,
{
    Ok(match path {
        Some(p) => keyest_config::read_toml::<T>(p)?,
        None => T::default(),
    })
}

/// `--print-config`: the resolved config as TOML on stdout.
pub fn print_config<T: serde::Serialize>(cfg: &T) -> Result<()> {
    print!("{}", toml::to_string(cfg)?);
    Ok(())
}

/// The live view: a Foxglove WebSocket server of the command's channels.
#[derive(Args, Debug, Clone, Default)]
pub struct LiveArgs {
    /// Serve the channels live over Foxglove's WebSocket protocol at HOST:PORT (a bare PORT
    /// binds to loopback; the flag alone: 127.0.0.1:8765). Bind a non-loopback host only on a
    /// network you trust: any client sees every channel [config: foxglove].
    #[arg(
        long,
        env = "KEYEST_FOXGLOVE",
        value_name = "HOST:PORT",
        num_args = 0..=1,
        default_missing_value = "127.0.0.1:8765",
        value_parser = |s: &str| s.parse::<keyest_record::LiveAddr>().map_err(|e| e.to_string())
    )]
    pub foxglove: Option<keyest_record::LiveAddr>,
}

impl LiveArgs {
    /// Starts the server when asked for.
    pub fn serve(&self, name: &str) -> Result<Option<keyest_record::Live>> {
        Ok(match &self.foxglove {
            Some(addr) => Some(keyest_record::Live::serve(addr, name)?),
            None => None,
        })
    }
}

/// How long `keyest play --foxglove` waits for its first client, s.
pub const LIVE_WAIT_FOR_CLIENT_S: u64 = 30;

/// Waits until a client is connected or [`LIVE_WAIT_FOR_CLIENT_S`] have passed.
pub fn wait_for_client(live: &keyest_record::Live) {
    let until = std::time::Instant::now() + std::time::Duration::from_secs(LIVE_WAIT_FOR_CLIENT_S);
    while live.client_count() == 0 && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // A client subscribes just after it connects: give it a moment to.
    std::thread::sleep(std::time::Duration::from_millis(300));
}
