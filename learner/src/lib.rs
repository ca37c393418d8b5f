//! keyest-learner: PPO with the key-estimation losses, and the one-process trainer.
//!
//! rsl_rl's split: [`ppo`] (the algorithm, one file; [`backprop`] its losses differentiated by
//! hand for the CPU; [`symmetry`] the mirror loss's mirrored histories), [`storage`] (rollouts and GAE),
//! [`runner`] (the collect–update loop, metrics, checkpoint boundaries), [`env`] (the
//! environment interface the runner drives), plus [`optimizer`] (Adam over one flat buffer,
//! checkpointable), [`checkpoint`] (and `--resume auto`), [`metrics`], [`curriculum`] (the randomization
//! and command curricula), [`config`] (every hyperparameter, with sources), [`train`] (one
//! run written under its [`run_dir`]), [`ingest`] (trajectory chunks into rollouts) and
//! [`service`] (the cluster's learner over Zenoh: chunk admission, PPO, weight broadcast, live
//! metrics, checkpoints).
//!
//! Does not own the networks (`keyest-policy`) or the simulator (`keyest-sim`).

pub mod admission;
pub mod backprop;
pub mod checkpoint;
pub mod config;
pub mod curriculum;
pub mod env;
pub mod ingest;
pub mod metrics;
pub mod optimizer;
pub mod ppo;
pub mod run_dir;
pub mod runner;
pub mod service;
pub mod storage;
pub mod symmetry;
pub mod train;

pub use config::{PpoConfig, Preset, TrainConfig};
pub use runner::Runner;
