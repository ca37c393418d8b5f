//! keyest-learner: PPO with the key-estimation losses, and the one-process trainer.
//!
//! rsl_rl's split: [`ppo`] (the algorithm, one file), [`storage`] (rollouts and GAE),
//! [`runner`] (the collect–update loop, metrics, checkpoint boundaries), [`env`] (the
//! environment interface the runner drives), plus [`optimizer`] (Adam with checkpointable
//! state), [`checkpoint`], [`metrics`], [`curriculum`] (the randomization curriculum), [`config`] (every hyperparameter, with sources) and [`train`]
//! (one run written under its run directory).
//!
//! Does not own the networks (`keyest-policy`) or the simulator (`keyest-sim`). The Zenoh
//! service comes with the cluster and will reuse all of this.

pub mod checkpoint;
pub mod config;
pub mod curriculum;
pub mod env;
pub mod ingest;
pub mod metrics;
pub mod optimizer;
pub mod ppo;
pub mod runner;
pub mod service;
pub mod storage;
pub mod train;

pub use config::{PpoConfig, Preset, TrainConfig};
pub use runner::Runner;
