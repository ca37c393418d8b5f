//! keyest-sim: the Wukong-IV locomotion environment.
//!
//! Owns the robot model ([`model`], from `assets/wukong4.urdf`), the physics seam with its
//! two engines and PD control ([`physics`]: keyest's native articulated-body engine and
//! rapier3d's multibody, the reference), the terrain grid and curriculum ([`terrain`]), rewards ([`rewards`]),
//! one environment with randomization, observation and termination ([`env`]), the vectorized
//! env ([`vec_env`]), the configuration ([`config`]), MCAP recording ([`record`]) and a
//! standing controller that stands in for a policy ([`stand_in`]).
//!
//! Does not own: the layouts of observation, command and privileged state (`keyest-proto`),
//! networks or learning.

pub mod config;
pub mod env;
pub mod model;
pub mod physics;
pub mod randomization;
pub mod record;
pub mod rewards;
pub mod stand_in;
pub mod terrain;
pub mod vec_env;

pub use config::SimConfig;
pub use env::{EndReason, Env, EnvShared, EpisodeInfo, StepResult};
pub use vec_env::VecEnv;
