//! keyest-sim: the Wukong-IV locomotion environment on rapier3d.
//!
//! Owns the robot model ([`model`], from `assets/wukong4.urdf`), its rapier multibody and PD
//! control ([`robot`]), the terrain grid and curriculum ([`terrain`]), rewards ([`rewards`]),
//! one environment with randomization, observation and termination ([`env`]), the vectorized
//! env ([`vec_env`]), the configuration ([`config`]), MCAP recording ([`record`]) and a
//! standing controller that stands in for a policy ([`stand_in`]).
//!
//! Does not own: the layouts of observation, command and privileged state (`keyest-proto`),
//! networks or learning.

pub mod config;
pub mod env;
pub mod model;
pub mod record;
pub mod rewards;
pub mod robot;
pub mod stand_in;
pub mod terrain;
pub mod vec_env;

pub use config::SimConfig;
pub use env::{EndReason, Env, EnvShared, EpisodeInfo, StepResult};
pub use vec_env::VecEnv;
