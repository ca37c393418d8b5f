//! `keyest eval`, `keyest saliency` and `keyest compare`: the paper's analysis from the
//! command line (the work is in `keyest-analysis`).

use anyhow::{bail, Context, Result};
use clap::Args;
use keyest_analysis::compare::{self, CompareJob, SaliencyConfig};
use keyest_analysis::protocol::{self, EvalConfig};
use keyest_analysis::saliency;
use keyest_learner::{Preset, TrainConfig};
use keyest_policy::{PolicyWeights, Variant};
use keyest_sim::config::SimConfig;
use std::path::{Path, PathBuf};

/// Protocol settings shared by `eval` and `compare`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Evaluation config (TOML, fields of EvalConfig); defaults are the paper's protocol.
    #[arg(long)]
    eval_config: Option<PathBuf>,
    /// Overrides: random constant commands (paper 1024).
    #[arg(long)]
    tracking_commands: Option<usize>,
    /// Overrides: trials per evaluation terrain (paper 20).
    #[arg(long)]
    traversal_trials: Option<usize>,
    /// Overrides: trials of the template trajectory.
    #[arg(long)]
    template_trials: Option<usize>,
    /// Overrides: fraction of the randomization ranges (1: the paper's protocol; the scale a
    /// randomization curriculum reached, to judge a policy where it was trained).
    #[arg(long)]
    randomization_scale: Option<f32>,
    /// Overrides: start every trial at a uniform gait phase instead of 0 (at rest, default
    /// pose), as a robot agent may hand the policy a stride at any moment.
    #[arg(long)]
    random_start_phase: bool,
    /// Overrides: draw each tracking trial's robot from the trial's own seed, so two policies
    /// meet the same robots trial by trial (a paired A/B; off: the draws of earlier figures).
    #[arg(long)]
    paired_trials: bool,
    /// Overrides: blend the policy's action with the mirror image of its action on the
    /// mirrored history, by this weight in [0, 1] (1: the mirror image; 0.5: the symmetric
    /// average), to measure what the policy's left-right asymmetry does.
    #[arg(long)]
    mirror_weight: Option<f32>,
}

impl EvalArgs {
    fn config(&self) -> Result<EvalConfig> {
        let mut c = match &self.eval_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
            }
            None => EvalConfig::default(),
        };
        if let Some(n) = self.tracking_commands {
            c.tracking_commands = n;
        }
        if let Some(n) = self.traversal_trials {
            c.traversal_trials = n;
        }
        if let Some(n) = self.template_trials {
            c.template_trials = n;
        }
        if let Some(s) = self.randomization_scale {
            c.randomization_scale = s;
        }
        if self.random_start_phase {
            c.random_start_phase = true;
        }
        if self.paired_trials {
            c.paired_trials = true;
        }
        if let Some(w) = self.mirror_weight {
            c.mirror_weight = w;
        }
        c.validate()?;
        Ok(c)
    }
}

fn sim_config(path: Option<&Path>) -> Result<SimConfig> {
    Ok(SimConfig::from_file_or_default(path)?)
}

/// The policy's weights and its run's simulator config (saying which file it is).
fn policy_and_sim(
    p: &crate::args::PolicyArgs,
    explicit: Option<&Path>,
) -> Result<(PathBuf, PolicyWeights, SimConfig)> {
    let path = p.weights_path()?;
    let weights = load_weights(&path)?;
    let sim_path = p.sim_config_path(explicit)?;
    match &sim_path {
        Some(s) => println!(
            "policy {}, simulator config {}",
            path.display(),
            s.display()
        ),
        None => println!(
            "policy {}, the built-in simulator config (no sim.toml near the weights)",
            path.display()
        ),
    }
    let sim = sim_config(sim_path.as_deref())?;
    Ok((path, weights, sim))
}

/// Writes `value` as JSON to `path` when one was given.
fn write_out<T: serde::Serialize>(path: Option<&Path>, value: &T) -> Result<()> {
    if let Some(p) = path {
        std::fs::write(p, serde_json::to_vec_pretty(value)?)
            .with_context(|| format!("writing {}", p.display()))?;
        println!("written {}", p.display());
    }
    Ok(())
}

fn load_weights(path: &Path) -> Result<PolicyWeights> {
    PolicyWeights::load(path, &candle_core::Device::Cpu, None)
        .with_context(|| format!("loading {}", path.display()))
}

#[derive(Args, Debug)]
pub struct Eval {
    #[command(flatten)]
    policy: crate::args::PolicyArgs,
    /// Simulator config of the run (default: the model's sim.toml, or the nearest one near the
    /// weights, else the defaults).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    #[command(flatten)]
    eval: EvalArgs,
    /// Write the full evaluation as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn eval(a: Eval) -> Result<()> {
    let (path, weights, sim) = policy_and_sim(&a.policy, a.sim_config.as_deref())?;
    let cfg = a.eval.config()?;
    let sha = compare::sha256_file(&path)?;
    let metrics = path.parent().and_then(|d| compare::read_metrics(d).ok());
    let e = protocol::evaluate(&weights, sha, &sim, &cfg, metrics.as_deref())?;
    println!(
        "{} v{}: tracking RMS {:.3} m/s (sagittal {:.3}, coronal {:.3}), falls {:.0} %; \
         orientation RMS {:.4}; final reward {}",
        e.variant,
        e.policy_version,
        e.tracking.rms_planar_m_s,
        e.tracking.rms_sagittal_m_s,
        e.tracking.rms_coronal_m_s,
        100.0 * e.tracking.fall_fraction,
        e.template.rms_orientation,
        e.final_reward
            .map(|r| format!("{r:.1}"))
            .unwrap_or_else(|| "– (no metrics.jsonl beside the weights)".into())
    );
    for (name, rms) in &e.tracking.estimate_rms {
        println!("  estimate {name}: RMS {rms:.4}");
    }
    for t in &e.traversal {
        println!(
            "  traversal {}: {:.2} success over {} trials",
            t.terrain,
            t.success_rate,
            t.outcomes.len()
        );
    }
    println!("  ({:.0} s)", e.wall_s);
    write_out(a.out.as_deref(), &e)
}

#[derive(Args, Debug)]
pub struct Probe {
    #[command(flatten)]
    policy: crate::args::PolicyArgs,
    /// Simulator config of the run (default: the model's sim.toml, or the nearest one near the
    /// weights, else the defaults).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Robots run at once (even ones fit the read-out, odd ones test it).
    #[arg(long, default_value_t = 64)]
    num_envs: usize,
    /// Simulated seconds.
    #[arg(long, default_value_t = 30.0)]
    seconds: f32,
    /// Fraction of the randomization ranges the robots are drawn from (1: the paper's).
    #[arg(long, default_value_t = 1.0)]
    randomization_scale: f32,
    /// Seed of the robots' draws and their commands.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the result as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn probe(a: Probe) -> Result<()> {
    let (_, weights, sim) = policy_and_sim(&a.policy, a.sim_config.as_deref())?;
    let cfg = keyest_analysis::probe::ProbeConfig {
        num_envs: a.num_envs,
        seconds: a.seconds,
        randomization_scale: a.randomization_scale,
        seed: a.seed,
        ..Default::default()
    };
    let r = keyest_analysis::probe::probe(&weights, &sim, &cfg)?;
    println!(
        "linear probes of the randomized parameters, R² on {} test samples (fit on {}):",
        r.test_samples, r.train_samples
    );
    print!("{:>22} {:>5} {:>9}", "representation", "width", "variance");
    for p in &r.parameters {
        print!(" {p:>14}");
    }
    println!();
    for f in &r.fits {
        print!(
            "{:>22} {:>5} {:>9.4}",
            f.representation, f.width, f.mean_feature_variance
        );
        for v in &f.r2 {
            print!(" {v:>14.3}");
        }
        println!();
    }
    write_out(a.out.as_deref(), &r)
}

#[derive(Args, Debug)]
pub struct Saliency {
    #[command(flatten)]
    policy: crate::args::PolicyArgs,
    /// Simulator config of the run (default: the model's sim.toml, or the nearest one near the
    /// weights, else the defaults).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Backbone inputs attributed (N).
    #[arg(long, default_value_t = 2048)]
    samples: usize,
    /// Integral horizon p (paper 25).
    #[arg(long, default_value_t = saliency::PAPER_STEPS)]
    steps: usize,
    /// Parallel environments that collect the attributed inputs.
    #[arg(long, default_value_t = 32)]
    num_envs: usize,
    /// Seed of the environments.
    #[arg(long, default_value_t = 77)]
    seed: u64,
    /// Write the saliency as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn saliency(a: Saliency) -> Result<()> {
    let (_, weights, sim) = policy_and_sim(&a.policy, a.sim_config.as_deref())?;
    let r = saliency::policy_saliency(&weights, &sim, a.samples, a.num_envs, a.seed, a.steps)?;
    println!(
        "{}: {} samples, p = {}, ε = {:.4}",
        r.variant, r.samples, r.steps_p, r.importance.epsilon
    );
    let nominal = r.importance_nominal.as_ref();
    println!(
        "{:<22} {:>5} {:>10} {:>10} {:>14} {:>22}",
        "group", "dim", "I_o", "ι (all)", "ι (estimates)", "ι (estimates, nominal)"
    );
    for (k, g) in r.groups.iter().enumerate() {
        let est = |i: &saliency::Importance| {
            if g.estimate {
                format!("{:.3}", i.relative_estimates[k])
            } else {
                String::new()
            }
        };
        println!(
            "{:<22} {:>5} {:>10.3} {:>10.3} {:>14} {:>22}",
            g.name,
            g.range.len(),
            r.importance.group[k],
            r.importance.relative[k],
            est(&r.importance),
            nominal.map(est).unwrap_or_default()
        );
    }
    write_out(a.out.as_deref(), &r)
}

#[derive(Args, Debug)]
pub struct Compare {
    /// Everything of the comparison goes here; re-running the same command resumes it.
    #[arg(long, default_value = "runs/compare")]
    out: PathBuf,
    /// Variants, comma-separated, or "all".
    #[arg(long, default_value = "all")]
    variants: String,
    /// Seeds, comma-separated.
    #[arg(long, default_value = "0,1")]
    seeds: String,
    /// Training budget of every run, iterations.
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    /// Training config (TOML) shared by every run; else the CPU preset.
    #[arg(long)]
    train_config: Option<PathBuf>,
    /// Parallel environments per run (overrides the training config).
    #[arg(long)]
    num_envs: Option<usize>,
    /// Simulator config of every run (default: the built-in one).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    #[command(flatten)]
    eval: EvalArgs,
    /// Backbone inputs attributed for the FullEst saliency.
    #[arg(long, default_value_t = 2048)]
    saliency_samples: usize,
    /// Where the learners' networks and PPO updates run.
    #[arg(long, value_enum, env = "KEYEST_DEVICE", default_value = "cpu")]
    device: crate::args::DeviceArg,
}

fn parse_list<T: std::str::FromStr>(s: &str, what: &str) -> Result<Vec<T>>
where
    T::Err: std::fmt::Display,
{
    s.split(',')
        .map(|x| x.trim())
        .filter(|x| !x.is_empty())
        .map(|x| {
            x.parse::<T>()
                .map_err(|e| anyhow::anyhow!("{what} {x:?}: {e}"))
        })
        .collect()
}

pub fn compare(a: Compare) -> Result<()> {
    let variants: Vec<Variant> = if a.variants == "all" {
        Variant::ALL.to_vec()
    } else {
        parse_list(&a.variants, "variant")?
    };
    let seeds: Vec<u64> = parse_list(&a.seeds, "seed")?;
    if variants.is_empty() || seeds.is_empty() {
        bail!("--variants and --seeds must each name at least one");
    }
    let mut train = match &a.train_config {
        Some(p) => TrainConfig::from_file(p)?,
        None => TrainConfig::preset(Preset::Cpu, Variant::Key2),
    };
    if let Some(n) = a.num_envs {
        train.ppo.num_envs = n;
    }
    let job = CompareJob {
        out_dir: a.out.clone(),
        variants,
        seeds,
        iterations: a.iterations,
        train,
        sim: sim_config(a.sim_config.as_deref())?,
        eval: a.eval.config()?,
        saliency: SaliencyConfig {
            samples: a.saliency_samples,
            ..Default::default()
        },
        device: a.device.into(),
    };
    let started = std::time::Instant::now();
    let r = job.run(|line| println!("[{:>6.0} s] {line}", started.elapsed().as_secs_f64()))?;
    println!(
        "trained {}, evaluated {}, saliency {}, already done {}",
        r.trained.len(),
        r.evaluated.len(),
        r.saliency.len(),
        r.skipped.len()
    );
    println!("\n{}", r.table_markdown);
    println!(
        "table: {} and {}",
        a.out.join("table.md").display(),
        a.out.join("table.csv").display()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct Play {
    #[command(flatten)]
    policy: crate::args::PolicyArgs,
    /// Simulator config of the run (default: the model's sim.toml, or the nearest one near the
    /// weights, else the defaults).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Ground, overriding the simulator config's.
    #[arg(long, value_parser = crate::args::terrain_parser())]
    terrain: Option<keyest_sim::config::TerrainKind>,
    /// Command `VX,VY,YAW` (m/s, m/s, rad/s), or `VX,VY,YAW@T` from T seconds on; repeat for
    /// a script [default: 0.5,0,0].
    #[arg(long = "command")]
    commands: Vec<keyest_analysis::play::ScriptedCommand>,
    /// Simulated seconds to play.
    #[arg(long, default_value_t = 20.0)]
    seconds: f32,
    /// Fraction of the randomization ranges the robot is drawn from (0: the nominal robot).
    #[arg(long, default_value_t = 0.0)]
    randomization_scale: f32,
    /// Seed of the robot's draw and the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The MCAP recording to write (open it in Foxglove).
    #[arg(long, default_value = "play.mcap")]
    out: PathBuf,
    /// Hold the simulated clock to the wall clock (what a live view needs).
    #[arg(long)]
    realtime: bool,
    #[command(flatten)]
    live: crate::args::LiveArgs,
}

pub fn play(a: Play) -> Result<()> {
    let (_, weights, mut sim) = policy_and_sim(&a.policy, a.sim_config.as_deref())?;
    if let Some(t) = a.terrain {
        sim.terrain.kind = t;
    }
    // Before any wait for a viewer: weights the simulator cannot drive fail now.
    keyest_policy::accept::check_control(&weights, Some(&sim.control_constants())).map_err(
        |e| {
            anyhow::anyhow!(
                "the weights' control constants differ from the simulator config's: {e} \
             (give the run's sim.toml with --sim-config, or --model DIR)"
            )
        },
    )?;
    let script = if a.commands.is_empty() {
        vec!["0.5,0,0".parse().map_err(anyhow::Error::msg)?]
    } else {
        a.commands.clone()
    };
    let live = a.live.serve("keyest play")?;
    if let Some(l) = &live {
        println!(
            "live view on ws://{}:{} (Foxglove: Open connection); the play waits up to {} s for a client",
            l.addr().host,
            l.port(),
            crate::args::LIVE_WAIT_FOR_CLIENT_S
        );
        crate::args::wait_for_client(l);
    }
    let settings = keyest_analysis::play::PlaySettings {
        script,
        seconds: a.seconds,
        seed: a.seed,
        randomization_scale: a.randomization_scale,
        // A live view at simulation speed would be over before it is seen.
        realtime: a.realtime || live.is_some(),
    };
    let sinks = keyest_record::Sinks {
        mcap: Some(&a.out),
        live: live.as_ref(),
    };
    let r = keyest_analysis::play::play(&weights, &sim, &settings, sinks)?;
    println!(
        "{} v{}: {} policy steps ({:.0} s), {} falls, planar velocity RMS error {:.3} m/s; \
         recorded to {}",
        weights.model.variant,
        weights.policy_version,
        r.policy_steps,
        r.seconds,
        r.falls,
        r.rms_planar_error_m_s,
        a.out.display()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct Export {
    #[command(flatten)]
    policy: crate::args::PolicyArgs,
    /// Write the actor (history → action means and estimates) as an ONNX model here.
    #[arg(long)]
    onnx: PathBuf,
    /// Also write random raw histories and keyest's own outputs for them as JSON here (what
    /// `tools/check_onnx.py` compares an ONNX runtime against).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Histories in the reference.
    #[arg(long, default_value_t = 16)]
    reference_samples: usize,
}

pub fn export(a: Export) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let weights = load_weights(&a.policy.weights_path()?)?;
    let bytes = keyest_policy::onnx::export_actor(&weights)?;
    std::fs::write(&a.onnx, &bytes).with_context(|| format!("writing {}", a.onnx.display()))?;
    println!(
        "{} v{}: actor written to {} ({} bytes; input history [N, {}], outputs action_mean{})",
        weights.model.variant,
        weights.policy_version,
        a.onnx.display(),
        bytes.len(),
        keyest_policy::networks::HISTORY_DIM,
        if weights.model.variant.estimate_dim() > 0 {
            ", estimates"
        } else {
            ""
        }
    );
    if let Some(path) = &a.reference {
        // Histories around the file's own statistics, wide enough that the clip acts too.
        let mean: Vec<f32> = weights.frame_norm.mean.iter().map(|&m| m as f32).collect();
        let std: Vec<f32> = weights
            .frame_norm
            .inv_std()
            .iter()
            .map(|s| 1.0 / s)
            .collect();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let d = keyest_policy::networks::HISTORY_DIM;
        let histories: Vec<f32> = (0..a.reference_samples * d)
            .map(|i| {
                let k = i % keyest_proto::frame::DIM;
                mean[k] + std[k] * rng.gen_range(-8.0f32..8.0)
            })
            .collect();
        let (actions, estimates) = keyest_policy::onnx::reference(&weights, &histories)?;
        let doc = serde_json::json!({
            "samples": a.reference_samples,
            "history": histories,
            "action_mean": actions,
            "estimates": estimates,
        });
        write_out(Some(path), &doc)?;
    }
    Ok(())
}
