//! The six-variant comparison: train every (variant, seed) under one budget, evaluate each,
//! compute saliency for the full-estimation policies, and tabulate (the paper's Table I).
//!
//! Everything lives under one directory:
//! `plan.json` (what was asked: refuses to resume under different settings),
//! `runs/<Variant>-seed<k>/` (a `keyest train` run dir plus `done.json` and `eval.json`),
//! `saliency-FullEst-seed<k>.json`, `table.md` and `table.csv`.
//!
//! Resuming: a run with `done.json` is not trained again; a run with checkpoints but no
//! `done.json` resumes from its latest checkpoint; an `eval.json` whose weights hash matches
//! the run's weights is not evaluated again. So a killed comparison re-run with the same
//! command redoes only the unfinished piece.

use crate::protocol::{self, EvalConfig, Evaluation, EVAL_TERRAINS};
use crate::saliency::{self, SaliencyReport};
use anyhow::{bail, Context, Result};
use keyest_learner::metrics::IterationMetrics;
use keyest_learner::train::{self, TrainJob};
use keyest_learner::TrainConfig;
use keyest_policy::{PolicyWeights, Variant};
use keyest_sim::config::SimConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Iterations between progress lines of a training run.
const PROGRESS_EVERY: usize = 10;

/// Saliency settings of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SaliencyConfig {
    /// Backbone inputs attributed (N of the paper).
    pub samples: usize,
    pub num_envs: usize,
    /// Integral horizon p. Paper: 25.
    pub steps: usize,
    pub seed: u64,
}

impl Default for SaliencyConfig {
    fn default() -> Self {
        Self {
            samples: 2048,
            num_envs: 32,
            steps: saliency::PAPER_STEPS,
            seed: 77,
        }
    }
}

/// What a comparison is: stored as `plan.json`, compared on resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComparePlan {
    pub variants: Vec<Variant>,
    pub seeds: Vec<u64>,
    /// The training budget of every run, in iterations of `train.ppo` samples.
    pub iterations: usize,
    /// Training config (TOML) shared by every run; variant, seed and iterations are per run.
    pub train_toml: String,
    pub sim_toml: String,
    pub eval: EvalConfig,
    pub saliency: SaliencyConfig,
}

/// What one call did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CompareReport {
    pub trained: Vec<String>,
    pub evaluated: Vec<String>,
    pub saliency: Vec<String>,
    pub skipped: Vec<String>,
    pub table_markdown: String,
}

/// A comparison to run or resume.
#[derive(Debug, Clone)]
pub struct CompareJob {
    pub out_dir: PathBuf,
    pub variants: Vec<Variant>,
    pub seeds: Vec<u64>,
    pub iterations: usize,
    pub train: TrainConfig,
    pub sim: SimConfig,
    pub eval: EvalConfig,
    pub saliency: SaliencyConfig,
    pub device: keyest_learner::config::ComputeDevice,
}

/// Name of a run inside the comparison.
pub fn run_name(v: Variant, seed: u64) -> String {
    format!("{}-seed{seed}", v.name())
}

/// SHA-256 of a file, lower-case hex (what an evaluation records of its weights).
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value)?;
    keyest_policy::weights::write_atomic(path, &bytes)
        .with_context(|| format!("writing {}", path.display()))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// A run's metrics, one per iteration (the last line for an iteration wins).
pub fn read_metrics(run_dir: &Path) -> Result<Vec<IterationMetrics>> {
    let path = run_dir.join("metrics.jsonl");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut out: Vec<IterationMetrics> = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let m: IterationMetrics = serde_json::from_str(line)
            .with_context(|| format!("{} line {}", path.display(), k + 1))?;
        out.retain(|o| o.iteration < m.iteration);
        out.push(m);
    }
    Ok(out)
}

#[derive(Debug, Serialize, Deserialize)]
struct Done {
    iteration: usize,
}

impl CompareJob {
    fn plan(&self) -> ComparePlan {
        ComparePlan {
            variants: self.variants.clone(),
            seeds: self.seeds.clone(),
            iterations: self.iterations,
            train_toml: self.train.to_toml(),
            sim_toml: self.sim.to_toml(),
            eval: self.eval.clone(),
            saliency: self.saliency.clone(),
        }
    }

    fn check_plan(&self) -> Result<()> {
        if self.variants.is_empty() || self.seeds.is_empty() || self.iterations == 0 {
            bail!("a comparison needs at least one variant, one seed and one iteration");
        }
        self.eval.validate()?;
        let path = self.out_dir.join("plan.json");
        let plan = self.plan();
        if path.exists() {
            let old: ComparePlan = read_json(&path)?;
            if old != plan {
                let what: Vec<&str> = [
                    ("variants", old.variants != plan.variants),
                    ("seeds", old.seeds != plan.seeds),
                    ("iterations", old.iterations != plan.iterations),
                    // Parsed, not as text: a field added since (with its default) is no change.
                    (
                        "training config",
                        TrainConfig::from_toml_str(&old.train_toml, "plan.json")
                            .map_or(true, |t| t != self.train),
                    ),
                    (
                        "sim config",
                        SimConfig::from_toml_str(&old.sim_toml, "plan.json")
                            .map_or(true, |s| s != self.sim),
                    ),
                    ("eval config", old.eval != plan.eval),
                    ("saliency config", old.saliency != plan.saliency),
                ]
                .into_iter()
                .filter_map(|(name, differs)| differs.then_some(name))
                .collect();
                // Empty: the same plan in other words (a config field added since).
                if !what.is_empty() {
                    bail!(
                        "{} holds a comparison planned with other settings ({}); resume it with \
                         the same ones or choose another --out",
                        self.out_dir.display(),
                        what.join(", ")
                    );
                }
            }
        } else {
            std::fs::create_dir_all(&self.out_dir)
                .with_context(|| format!("creating {}", self.out_dir.display()))?;
            write_json(&path, &plan)?;
        }
        Ok(())
    }

    fn run_dir(&self, name: &str) -> PathBuf {
        self.out_dir.join("runs").join(name)
    }

    /// Trains, evaluates and tabulates what is not done yet; `say` gets progress lines.
    /// Each run is three steps, each skipped when its output is there and current: train,
    /// evaluate, and (FullEst) saliency.
    pub fn run(&self, mut say: impl FnMut(&str)) -> Result<CompareReport> {
        self.check_plan()?;
        let mut report = CompareReport::default();
        let mut evaluations: Vec<(Variant, Evaluation)> = Vec::new();
        for &v in &self.variants {
            for &seed in &self.seeds {
                let name = run_name(v, seed);
                let trained = self.train_one(v, seed, &name, &mut say)?;
                let weights_path = train::weights_path(&self.run_dir(&name));
                let sha = sha256_file(&weights_path)?;
                let weights = || {
                    PolicyWeights::load(
                        &weights_path,
                        &candle_core::Device::Cpu,
                        Some((v, &self.train.network)),
                    )
                    .with_context(|| format!("loading {}", weights_path.display()))
                };
                let (evaluation, evaluated) = self.evaluate_one(&name, &sha, weights, &mut say)?;
                let saliency =
                    v == Variant::FullEst && self.saliency_one(&name, &sha, weights, &mut say)?;
                for (did, list) in [
                    (trained, &mut report.trained),
                    (evaluated, &mut report.evaluated),
                    (saliency, &mut report.saliency),
                ] {
                    if did {
                        list.push(name.clone());
                    }
                }
                if !(trained || evaluated || saliency) {
                    report.skipped.push(name.clone());
                }
                evaluations.push((v, evaluation));
            }
        }
        report.table_markdown = self.write_table(&evaluations)?;
        Ok(report)
    }

    /// Trains run `name` (resuming its checkpoints) unless its `done.json` says it finished;
    /// whether it trained.
    fn train_one(
        &self,
        v: Variant,
        seed: u64,
        name: &str,
        say: &mut dyn FnMut(&str),
    ) -> Result<bool> {
        let dir = self.run_dir(name);
        let done = dir.join("done.json");
        if done.exists() {
            return Ok(false);
        }
        let mut cfg = self.train.clone();
        cfg.variant = v;
        cfg.seed = seed;
        cfg.iterations = self.iterations;
        let job = TrainJob {
            cfg,
            sim: self.sim.clone(),
            run_dir: dir.clone(),
            resume: dir.join("checkpoints").join("latest").exists(),
            minutes: None,
            device: self.device,
            stop: None,
        };
        let progress = std::cell::RefCell::new(say);
        let out = train::run(
            &job,
            |line, it| (progress.borrow_mut())(&format!("{name}: {line} (from iteration {it})")),
            |m| {
                if m.iteration.is_multiple_of(PROGRESS_EVERY) {
                    (progress.borrow_mut())(&format!(
                        "{name}: iteration {} return {:.1} episode {:.2} s",
                        m.iteration, m.mean_return, m.mean_episode_length_s
                    ));
                }
            },
        )
        .with_context(|| format!("training {name}"))?;
        write_json(
            &done,
            &Done {
                iteration: out.iteration,
            },
        )?;
        Ok(true)
    }

    /// The run's evaluation: the stored one when it is of these weights, this protocol and
    /// these settings, else measured and stored; whether it was measured.
    fn evaluate_one(
        &self,
        name: &str,
        sha: &str,
        weights: impl Fn() -> Result<PolicyWeights>,
        say: &mut dyn FnMut(&str),
    ) -> Result<(Evaluation, bool)> {
        let dir = self.run_dir(name);
        let eval_path = dir.join("eval.json");
        let stored = match eval_path
            .exists()
            .then(|| read_json::<Evaluation>(&eval_path))
        {
            Some(Ok(e)) => Some(e),
            Some(Err(err)) => {
                say(&format!(
                    "{name}: measuring again, the stored evaluation is unreadable: {err:#}"
                ));
                None
            }
            None => None,
        };
        if let Some(e) = stored.filter(|e| {
            e.weights_sha256 == sha
                && e.config == self.eval
                && e.protocol_version == protocol::PROTOCOL_VERSION
        }) {
            return Ok((e, false));
        }
        say(&format!("{name}: evaluating"));
        let metrics = read_metrics(&dir)?;
        let e = protocol::evaluate(
            &weights()?,
            sha.to_string(),
            &self.sim,
            &self.eval,
            Some(&metrics),
        )?;
        write_json(&eval_path, &e)?;
        Ok((e, true))
    }

    /// FullEst's saliency, unless a stored one describes these weights; whether it ran.
    fn saliency_one(
        &self,
        name: &str,
        sha: &str,
        weights: impl Fn() -> Result<PolicyWeights>,
        say: &mut dyn FnMut(&str),
    ) -> Result<bool> {
        let path = self.out_dir.join(format!("saliency-{name}.json"));
        let fresh = path.exists()
            && read_json::<SaliencyStored>(&path)
                .is_ok_and(|s| s.weights_sha256 == sha && s.report.importance_nominal.is_some());
        if fresh {
            return Ok(false);
        }
        say(&format!("{name}: saliency"));
        let c = &self.saliency;
        let r = saliency::policy_saliency(
            &weights()?,
            &self.sim,
            c.samples,
            c.num_envs,
            c.seed,
            c.steps,
        )?;
        write_json(
            &path,
            &SaliencyStored {
                weights_sha256: sha.to_string(),
                report: r,
            },
        )?;
        Ok(true)
    }

    /// Writes `table.md` and `table.csv`; the Markdown.
    fn write_table(&self, evaluations: &[(Variant, Evaluation)]) -> Result<String> {
        let table = Table::new(&self.variants, evaluations);
        let markdown = table.markdown();
        keyest_policy::weights::write_atomic(&self.out_dir.join("table.md"), markdown.as_bytes())?;
        keyest_policy::weights::write_atomic(
            &self.out_dir.join("table.csv"),
            table.csv().as_bytes(),
        )?;
        Ok(markdown)
    }
}

/// A saliency report tied to the weights it describes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SaliencyStored {
    pub weights_sha256: String,
    pub report: SaliencyReport,
}

/// Whether a row's best value is its largest or its smallest.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Better {
    Higher,
    Lower,
}

/// One row of the table: per variant, the value of each seed.
#[derive(Debug, Clone)]
pub struct Row {
    pub label: String,
    better: Better,
    pub values: Vec<Vec<f64>>,
}

/// Mean and sample standard deviation (0 for one value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, 0.0);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// The paper's Table I from evaluations, one column per variant.
#[derive(Debug, Clone)]
pub struct Table {
    pub variants: Vec<Variant>,
    pub rows: Vec<Row>,
}

impl Table {
    pub fn new(variants: &[Variant], evals: &[(Variant, Evaluation)]) -> Self {
        let col = |f: &dyn Fn(&Evaluation) -> Option<f64>| -> Vec<Vec<f64>> {
            variants
                .iter()
                .map(|v| {
                    evals
                        .iter()
                        .filter(|(w, _)| w == v)
                        .filter_map(|(_, e)| f(e))
                        .collect()
                })
                .collect()
        };
        let mut rows = vec![
            Row {
                label: "r̄_final".into(),
                better: Better::Higher,
                values: col(&|e| e.final_reward),
            },
            Row {
                label: "RMS(Δv_sim) m/s".into(),
                better: Better::Lower,
                values: col(&|e| Some(e.tracking.rms_planar_m_s)),
            },
            Row {
                label: "RMS(Δv_sim) sagittal m/s".into(),
                better: Better::Lower,
                values: col(&|e| Some(e.tracking.rms_sagittal_m_s)),
            },
            Row {
                label: "RMS(Δv_sim) coronal m/s".into(),
                better: Better::Lower,
                values: col(&|e| Some(e.tracking.rms_coronal_m_s)),
            },
            Row {
                label: "RMS(Δg_sim)".into(),
                better: Better::Lower,
                values: col(&|e| Some(e.template.rms_orientation)),
            },
        ];
        for (_, name) in EVAL_TERRAINS {
            rows.push(Row {
                label: format!("TSR_{name}"),
                better: Better::Higher,
                values: col(&|e| {
                    e.traversal
                        .iter()
                        .find(|t| t.terrain == name)
                        .map(|t| t.success_rate)
                }),
            });
        }
        rows.push(Row {
            label: "tracking falls (fraction)".into(),
            better: Better::Lower,
            values: col(&|e| Some(e.tracking.fall_fraction)),
        });
        rows.push(Row {
            label: "velocity estimate RMS m/s".into(),
            better: Better::Lower,
            values: col(&|e| {
                e.tracking
                    .estimate_rms
                    .iter()
                    .find(|(n, _)| n == keyest_policy::Estimate::BaseLinVel.name())
                    .map(|(_, v)| *v)
            }),
        });
        Self {
            variants: variants.to_vec(),
            rows,
        }
    }

    /// Markdown: one column per variant, mean ± standard deviation over seeds, best in bold.
    pub fn markdown(&self) -> String {
        let mut s = String::from("| |");
        for v in &self.variants {
            s.push_str(&format!(" {} |", v.name()));
        }
        s.push_str("\n|---|");
        for _ in &self.variants {
            s.push_str("---|");
        }
        s.push('\n');
        for r in &self.rows {
            let stats: Vec<(f64, f64, usize)> = r
                .values
                .iter()
                .map(|v| {
                    let (m, sd) = mean_std(v);
                    (m, sd, v.len())
                })
                .collect();
            let best = stats
                .iter()
                .filter(|(m, _, n)| *n > 0 && m.is_finite())
                .map(|(m, _, _)| *m)
                .fold(None, |acc: Option<f64>, m| {
                    Some(match (acc, r.better) {
                        (None, _) => m,
                        (Some(a), Better::Higher) => a.max(m),
                        (Some(a), Better::Lower) => a.min(m),
                    })
                });
            let means: Vec<f64> = stats.iter().filter(|x| x.2 > 0).map(|x| x.0).collect();
            let all_equal = means.windows(2).all(|w| w[0] == w[1]);
            s.push_str(&format!("| {} |", r.label));
            for (m, sd, n) in stats {
                if n == 0 {
                    s.push_str(" – |");
                    continue;
                }
                let cell = if n > 1 {
                    format!("{} ± {}", fmt(m), fmt(sd))
                } else {
                    fmt(m)
                };
                // Bold marks a winner: not when every variant has the same value.
                let bold = best == Some(m) && !all_equal;
                if bold {
                    s.push_str(&format!(" **{cell}** |"));
                } else {
                    s.push_str(&format!(" {cell} |"));
                }
            }
            s.push('\n');
        }
        s
    }

    /// CSV, long form: metric, variant, mean, std, seeds, the per-seed values.
    pub fn csv(&self) -> String {
        let mut s = String::from("metric,variant,mean,std,seeds,values\n");
        for r in &self.rows {
            for (v, vals) in self.variants.iter().zip(&r.values) {
                let (m, sd) = mean_std(vals);
                let joined: Vec<String> = vals.iter().map(|x| format!("{x}")).collect();
                s.push_str(&format!(
                    "\"{}\",{},{},{},{},\"{}\"\n",
                    r.label,
                    v.name(),
                    if vals.is_empty() {
                        String::new()
                    } else {
                        format!("{m}")
                    },
                    sd,
                    vals.len(),
                    joined.join(";")
                ));
            }
        }
        s
    }
}

/// Four significant figures, plain notation.
fn fmt(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if x.abs() >= 100.0 {
        format!("{x:.0}")
    } else if x.abs() >= 1.0 {
        format!("{x:.3}")
    } else {
        format!("{x:.4}")
    }
}
