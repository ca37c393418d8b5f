//! keyest-record: what keyest writes for people to watch, in the formats their tools read.
//!
//! - [`Recording`]: a set of channels whose messages go to an MCAP file, to live Foxglove
//!   clients ([`Live`], Foxglove's WebSocket protocol), or both, through Foxglove's own SDK.
//!   Poses and the robot's body use Foxglove's typed schemas ([`messages`]: `FrameTransforms`,
//!   `SceneUpdate`, protobuf); keyest's own messages are JSON with a JSON schema
//!   ([`object_schema`]), so any MCAP reader decodes them without keyest.
//! - [`tensorboard`]: TensorBoard event files of scalars (the learner's metrics).
//!
//! Owns: the file formats and the live server. Does not own what is recorded (each role builds
//! its own messages) or the clock (callers pass Unix-epoch nanoseconds: the simulated or
//! wall-clock time a message describes).

pub mod live;
pub mod recording;
pub mod schema;
pub mod tensorboard;

pub use foxglove::messages;
/// Decodes the typed messages (`messages::FrameTransforms::decode(bytes)`): readers and tests.
pub use foxglove::Decode;
pub use live::{Live, LiveAddr, DEFAULT_LIVE_PORT};
pub use recording::{ChannelSpec, Recording, Sinks};
pub use schema::object_schema;

/// Why a recording or a live server failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("recording: {0}")]
    Foxglove(#[from] foxglove::FoxgloveError),
    #[error("JSON encoding failed: {0}")]
    Json(#[from] serde_json::Error),
    #[error("no channel {0:?} of that kind was declared")]
    UnknownChannel(String),
    #[error("{path}: {failed} writes failed ({first}); the file is incomplete")]
    WriteFailed {
        path: String,
        failed: u64,
        first: String,
    },
    #[error("live view address {0}")]
    LiveAddr(String),
    #[error("cannot serve Foxglove clients on {addr}: {reason}")]
    Serve { addr: String, reason: String },
}
