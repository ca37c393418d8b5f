//! keyest-analysis: the paper's questions asked of trained policies.
//!
//! - [`driver`]: runs a weights file in simulated envs (deterministic mean action), exposing
//!   each step's estimates and backbone input.
//! - [`protocol`]: the evaluation protocol of section III-D (velocity tracking, orientation
//!   fluctuation on a template command trajectory, traversal success on the four evaluation
//!   terrains, estimate errors) and its metric functions.
//! - [`saliency`]: integrated gradients and the importance measures of section II-E.
//! - [`play`]: one robot through a command script, recorded to MCAP with estimates beside
//!   their truth (`keyest play`).
//! - [`probe`]: linear probes of the randomized robot parameters from the latent and the
//!   backbone's last hidden layer (what the actor's representations carry about the robot).
//! - [`compare`]: trains the six variants over several seeds under one budget, evaluates each,
//!   resumes a partly done comparison, and writes the paper's Table I as Markdown and CSV.
//!
//! Does not own: training (`keyest-learner`), networks (`keyest-policy`), physics
//! (`keyest-sim`), figures (`tools/plot_results.py` reads what this crate writes).

pub mod compare;
pub mod driver;
pub mod play;
pub mod probe;
pub mod protocol;
pub mod saliency;

/// Why an analysis step failed.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Env(#[from] keyest_sim::env::EnvError),
    #[error(transparent)]
    Weights(#[from] keyest_policy::weights::WeightsError),
    #[error(transparent)]
    Record(#[from] keyest_record::RecordError),
    #[error("{0}")]
    Invalid(String),
}
