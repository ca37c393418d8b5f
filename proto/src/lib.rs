//! keyest-proto: the vocabulary every keyest process shares.
//!
//! Owns the layouts of the paper's spaces (section II-B): the 42-float proprioceptive
//! observation `o_t`, the 7-float command, the 49-float actor frame (observation then command),
//! the 103-float privileged state `P_t`, and the 12-joint action order. Each layout is a list
//! of named, scaled fields so that the simulator, the learner and the robot agent index the
//! same float the same way; `mirror` maps the actor's frame and action to the robot's mirror
//! image.
//!
//! It also owns the cluster's vocabulary: key expressions (`keys`) and the binary wire
//! messages with their validating decoders (`wire`, over `codec`).
//!
//! Does not own: how the values are computed (that is `keyest-sim` for simulation and the robot
//! agent for hardware), nor the transport (Zenoh sessions are `keyest-net`'s).

pub mod codec;
pub mod control;
pub mod keys;
pub mod layout;
pub mod mirror;
pub mod observe;
pub mod sign;
pub mod wire;

pub use layout::*;
