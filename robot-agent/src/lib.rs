//! keyest-robot-agent: runs a trained policy on a robot at 100 Hz.
//!
//! Each tick is five steps (`agent.rs`): swap in validated weights, read the state, decide
//! ([`controller`], no I/O: tested alone), act (send targets), record (telemetry, timing).
//! The loop keeps absolute deadlines (`start + k·10 ms`; sleep, then spin the last 300 µs):
//! read the state, build the actor frame with `keyest_proto::observe` (the simulator's own
//! builder), push it into the 50-frame history, run encoder and backbone, send targets
//! `default + scale·clip(a)`. New weights are decoded and validated (sha256, metadata, shapes,
//! finite) on a validator thread and swapped in between ticks by moving one pointer. With no
//! weights, a stale state or a non-finite action the agent sends damping targets (the PD holds
//! the joints where they are: τ = −Kd·q̇) and says why; it leaves a NaN damping only for new
//! weights. It keeps running on the last good weights when the learner is gone. A robot tilted
//! past the training's fall limit is counted as a fall and damped until it stands; the policy
//! takes over as a training episode starts (fresh history, zero previous action, gait phase 0).
//!
//! The simulated robot advances on its own thread in real time, as a body does beside its
//! controller: the tick's work is the agent's alone.
//!
//! Owns: the loop, the robot interface trait with its simulated, Zenoh-bridge and ROS 2
//! implementations, telemetry (its own thread: Zenoh, MCAP, live Foxglove, ROS 2 messages),
//! status and timing statistics. Does not own the policy
//! (`keyest-policy`), the physics (`keyest-sim`) or the messages (`keyest-proto`).

mod agent;
pub mod config;
pub mod controller;
mod intake;
pub mod interface;
mod report;
pub mod ros2_robot;
pub mod ros2_telemetry;
pub mod stats;
pub mod telemetry;

pub use agent::{run, run_with};
pub use config::{AgentConfig, InterfaceKind, RecordFormat, Ros2Config};
pub use interface::{RobotError, RobotInterface, SimRobot, ZenohRobot};
pub use report::AgentReport;
pub use ros2_robot::Ros2Robot;
