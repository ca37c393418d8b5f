//! keyest-policy: the paper's key-estimation actor-critic on candle.
//!
//! Owns the networks (encoder μ, decoder η, backbone ψ, critic; [`networks`]), the six
//! estimation variants ([`variant`]), running observation normalization ([`normalizer`]), the
//! safetensors weights file ([`weights`]; kept as a difference from a parent: [`delta`]), acting ([`inference`]) and whether a weights message
//! from the network may run ([`accept`]); the actor as ONNX ([`onnx`]).
//!
//! Does not own: how the networks are trained (`keyest-learner`), nor the observation layout
//! (`keyest-proto`). CPU by default; the `cuda` feature builds candle with CUDA.

pub mod accept;
pub mod delta;
pub mod history;
pub mod inference;
pub mod networks;
pub mod normalizer;
pub mod onnx;
pub mod variant;
pub mod weights;

pub use accept::{Refusal, WeightsGate};
pub use history::Histories;
pub use inference::{Policy, SingleStepActor};
pub use networks::{ActorCritic, NetworkConfig};
pub use normalizer::RunningNorm;
pub use variant::{Estimate, Variant};
pub use weights::PolicyWeights;
