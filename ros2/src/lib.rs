//! keyest-ros2: ROS 2 as rmw_zenoh (ROS 2's Zenoh middleware) puts it on Zenoh, so the robot
//! agent can be a ROS 2 node without a ROS installation: the messages a robot's driver and
//! ros2_control speak with their CDR encoding (`msgs`, `cdr`), their RIHS01 type hashes
//! (`type_hash`), and rmw_zenoh's key expressions, per-sample attachment and graph
//! liveliness tokens (`graph`).
//!
//! Owns: the ROS 2 formats. Does not own the Zenoh session (`keyest-net`), the robot
//! interface that uses them (`keyest-robot-agent`), or keyest's own messages (`keyest-proto`).

pub mod cdr;
pub mod graph;
pub mod msgs;
pub mod type_hash;

pub use cdr::CdrError;
pub use msgs::Message;
pub use type_hash::TypeName;
