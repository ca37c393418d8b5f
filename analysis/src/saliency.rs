//! Integrated-gradients saliency, exactly the paper's section II-E equations.
//!
//! For N inputs x_t ∈ ℝⁿ of a policy F: ℝⁿ → ℝᵐ (here the backbone ψ, whose input is
//! (o_t, command, z, ê)), from the baseline x̂ (zero) over p steps:
//!
//! - G(x_{i,t}) = Σ_j | (x_{i,t} − x̂_{i,t}) / p · Σ_{k=1..p} ∂F_j(x̂ + k/p (x_t − x̂)) / ∂x_{i,t} |
//! - ε = mean of G over all i, t;  S_d = max(G − ε, 0);  S = S_d / max S_d (over all i, t)
//! - I_i = Σ_t S(x_{i,t});  I_o = mean of I_i over group o's h elements;  ι_o = I_o / Σ_k I_k
//!
//! Per sample, the same with the sum over t reduced to one t gives the distribution the box
//! plot shows (a sample whose S is zero everywhere carries no ranking and is left out).
//! The relative importance is reported over all groups and over the estimation groups alone
//! (the paper's pie ranks the estimates: velocity, foot heightmap, base height, latent), from
//! the paper's zero baseline and from the nominal standing state ([`nominal_baseline`]).

use crate::driver::Driver;
use crate::AnalysisError;
use candle_core::{Result as CResult, Tensor, Var};
use keyest_policy::PolicyWeights;
use keyest_proto::{command, frame, obs};
use keyest_sim::config::SimConfig;
use keyest_sim::{EnvShared, VecEnv};
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Integral horizon p of the paper.
pub const PAPER_STEPS: usize = 25;

/// Signed integrated gradients of each of F's m outputs: m tensors `[B, n]` whose rows sum
/// (over n) to F_j(x) − F_j(x̂) as p grows (completeness). Left Riemann sum over k = 1..p,
/// as the paper writes it.
pub fn integrated_gradients(
    f: impl Fn(&Tensor) -> CResult<Tensor>,
    x: &Tensor,
    baseline: &Tensor,
    steps: usize,
) -> CResult<Vec<Tensor>> {
    let (b, n) = x.dims2()?;
    let diff = (x - baseline)?;
    let points: Vec<Tensor> = (1..=steps)
        .map(|k| baseline + (&diff * (k as f64 / steps as f64))?)
        .collect::<CResult<_>>()?;
    let points = Var::from_tensor(&Tensor::cat(&points, 0)?)?;
    let y = f(points.as_tensor())?;
    let m = y.dim(1)?;
    let mut out = Vec::with_capacity(m);
    for j in 0..m {
        let grads = y.narrow(1, j, 1)?.sum_all()?.backward()?;
        let g = match grads.get(points.as_tensor()) {
            Some(g) => g.clone(),
            None => points.as_tensor().zeros_like()?,
        };
        let summed = g.reshape((steps, b, n))?.sum(0)?;
        out.push(((summed * &diff)? / steps as f64)?);
    }
    Ok(out)
}

/// G of the paper: Σ_j |IG_j|, flat `B × n`.
pub fn saliency_g(attributions: &[Tensor]) -> CResult<Vec<f32>> {
    let mut acc = attributions[0].abs()?;
    for a in &attributions[1..] {
        acc = (acc + a.abs()?)?;
    }
    acc.flatten_all()?.to_vec1()
}

/// A named group of input elements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Group {
    pub name: String,
    pub range: Range<usize>,
    /// True for the policy's estimates and latent (the paper's pie).
    pub estimate: bool,
}

/// The importance measures of N samples.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Importance {
    pub epsilon: f64,
    /// I_i per input element.
    pub element: Vec<f64>,
    /// I_o per group.
    pub group: Vec<f64>,
    /// ι_o over all groups.
    pub relative: Vec<f64>,
    /// ι_o over the estimation groups only (0 for the others).
    pub relative_estimates: Vec<f64>,
    /// Per-sample ι over all groups: `[group][sample]`.
    pub per_sample: Vec<Vec<f64>>,
    /// Per-sample ι over the estimation groups: `[group][sample]` (empty for the others).
    pub per_sample_estimates: Vec<Vec<f64>>,
    /// Samples whose S was zero everywhere (left out of the per-sample distributions).
    pub uninformative_samples: usize,
}

fn normalized(values: &[f64], keep: &[bool]) -> Option<Vec<f64>> {
    let total: f64 = values
        .iter()
        .zip(keep)
        .filter(|(_, k)| **k)
        .map(|(v, _)| v)
        .sum();
    (total > 0.0).then(|| {
        values
            .iter()
            .zip(keep)
            .map(|(v, k)| if *k { v / total } else { 0.0 })
            .collect()
    })
}

/// ε, S_d, S, I_i, I_o and ι of `g` (`samples × n`, row-major) over `groups`.
pub fn importance(g: &[f32], n: usize, groups: &[Group]) -> Result<Importance, AnalysisError> {
    if n == 0 || g.is_empty() || !g.len().is_multiple_of(n) {
        return Err(AnalysisError::Invalid(format!(
            "saliency: {} values are not a whole number of {n}-element samples",
            g.len()
        )));
    }
    if let Some(bad) = groups
        .iter()
        .find(|gr| gr.range.end > n || gr.range.is_empty())
    {
        return Err(AnalysisError::Invalid(format!(
            "saliency group {} spans {:?}, outside the {n} inputs",
            bad.name, bad.range
        )));
    }
    let samples = g.len() / n;
    let epsilon = g.iter().map(|&v| v as f64).sum::<f64>() / g.len() as f64;
    let s_d: Vec<f64> = g.iter().map(|&v| (v as f64 - epsilon).max(0.0)).collect();
    let max = s_d.iter().cloned().fold(0.0, f64::max);
    let s: Vec<f64> = s_d
        .iter()
        .map(|v| if max > 0.0 { v / max } else { 0.0 })
        .collect();
    let mut element = vec![0.0; n];
    for row in s.chunks_exact(n) {
        for (acc, v) in element.iter_mut().zip(row) {
            *acc += v;
        }
    }
    let group_mean = |values: &[f64], gr: &Group| {
        values[gr.range.clone()].iter().sum::<f64>() / gr.range.len() as f64
    };
    let all = vec![true; groups.len()];
    let est: Vec<bool> = groups.iter().map(|gr| gr.estimate).collect();
    let group: Vec<f64> = groups.iter().map(|gr| group_mean(&element, gr)).collect();
    let relative = normalized(&group, &all).unwrap_or_else(|| vec![0.0; groups.len()]);
    let relative_estimates = normalized(&group, &est).unwrap_or_else(|| vec![0.0; groups.len()]);
    let mut per_sample = vec![Vec::new(); groups.len()];
    let mut per_sample_estimates = vec![Vec::new(); groups.len()];
    let mut uninformative_samples = 0;
    for row in s.chunks_exact(n) {
        let gm: Vec<f64> = groups.iter().map(|gr| group_mean(row, gr)).collect();
        match normalized(&gm, &all) {
            Some(r) => {
                for (k, v) in r.into_iter().enumerate() {
                    per_sample[k].push(v);
                }
            }
            None => uninformative_samples += 1,
        }
        if let Some(r) = normalized(&gm, &est) {
            for (k, v) in r.into_iter().enumerate() {
                if est[k] {
                    per_sample_estimates[k].push(v);
                }
            }
        }
    }
    debug_assert_eq!(samples * n, s.len());
    Ok(Importance {
        epsilon,
        element,
        group,
        relative,
        relative_estimates,
        per_sample,
        per_sample_estimates,
        uninformative_samples,
    })
}

/// The groups of a variant's backbone input: the observation fields, the command, then the
/// latent and each explicit estimate in the order the network concatenates them.
pub fn policy_groups(weights: &PolicyWeights) -> Vec<Group> {
    let mut groups: Vec<Group> = obs::FIELDS
        .iter()
        .map(|f| Group {
            name: f.name.to_string(),
            range: f.range(),
            estimate: false,
        })
        .collect();
    groups.push(Group {
        name: "command".into(),
        range: frame::COMMAND_OFFSET..frame::COMMAND_OFFSET + command::DIM,
        estimate: false,
    });
    let mut at = frame::DIM;
    let m = &weights.model;
    if m.variant.has_latent() {
        groups.push(Group {
            name: "latent".into(),
            range: at..at + m.config.latent_dim,
            estimate: true,
        });
        at += m.config.latent_dim;
    }
    for e in m.variant.estimates() {
        groups.push(Group {
            name: e.name().to_string(),
            range: at..at + e.dim(),
            estimate: true,
        });
        at += e.dim();
    }
    groups
}

/// Saliency of a policy over real rollouts.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SaliencyReport {
    pub variant: String,
    pub samples: usize,
    pub steps_p: usize,
    pub groups: Vec<Group>,
    /// From the paper's zero baseline.
    pub importance: Importance,
    /// From the nominal standing state: zero everywhere except the base-height estimate, which
    /// starts at the standing height (the field is centred on the target height, so for a
    /// robot standing at its target this baseline is the zero baseline).
    #[serde(default)]
    pub importance_nominal: Option<Importance>,
}

/// The nominal baseline of a variant's backbone input: zero, except the base-height estimate
/// at `standing_height_m` (network units).
pub fn nominal_baseline(weights: &PolicyWeights, standing_height_m: f32) -> Vec<f32> {
    let groups = policy_groups(weights);
    let dim = groups.last().map(|g| g.range.end).unwrap_or(frame::DIM);
    let mut b = vec![0.0; dim];
    let f = keyest_policy::Estimate::BaseHeight.field();
    if let Some(g) = groups.iter().find(|g| g.name == f.name) {
        for v in &mut b[g.range.clone()] {
            *v = (standing_height_m - keyest_proto::privileged::BASE_HEIGHT_REFERENCE_M) * f.scale;
        }
    }
    b
}

/// Rolls the policy out on `sim` (its own randomization) for `samples` backbone inputs over
/// `num_envs` envs, then attributes its 12 action means with p = `steps` from a zero baseline.
pub fn policy_saliency(
    weights: &PolicyWeights,
    sim: &SimConfig,
    samples: usize,
    num_envs: usize,
    seed: u64,
    steps: usize,
) -> Result<SaliencyReport, AnalysisError> {
    if samples == 0 || num_envs == 0 || steps == 0 {
        return Err(AnalysisError::Invalid(
            "saliency needs at least one sample, env and integration step".into(),
        ));
    }
    let shared = EnvShared::wukong4(sim.clone())?;
    let mut d = Driver::new(weights.clone(), VecEnv::new(shared, num_envs, seed)?);
    let n = d.backbone_input_dim();
    let mut inputs = Vec::with_capacity(samples * n);
    while inputs.len() < samples * n {
        let (p, _) = d.step(true)?;
        if let Some(x) = p.backbone_inputs {
            inputs.extend_from_slice(&x);
        }
    }
    inputs.truncate(samples * n);
    let m = &weights.model;
    let groups = policy_groups(weights);
    let nominal = nominal_baseline(weights, sim.episode.base_height_target_m);
    let mut per_baseline = Vec::new();
    for baseline in [vec![0.0; n], nominal] {
        const BATCH: usize = 64;
        let mut g = Vec::with_capacity(samples * n);
        for chunk in inputs.chunks(BATCH * n) {
            let rows = chunk.len() / n;
            let x = Tensor::from_vec(chunk.to_vec(), (rows, n), &m.device)?;
            let base = Tensor::from_vec(baseline.repeat(rows), (rows, n), &m.device)?;
            let a = integrated_gradients(|t| m.backbone.forward(t), &x, &base, steps)?;
            g.extend(saliency_g(&a)?);
        }
        per_baseline.push(importance(&g, n, &groups)?);
    }
    let importance_nominal = per_baseline.pop();
    let importance = per_baseline
        .pop()
        .ok_or_else(|| AnalysisError::Invalid("saliency: no baseline ran".into()))?;
    Ok(SaliencyReport {
        variant: m.variant.name().to_string(),
        samples,
        steps_p: steps,
        groups,
        importance,
        importance_nominal,
    })
}
