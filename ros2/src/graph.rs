//! rmw_zenoh's names on Zenoh (ROS 2 Jazzy): where a topic's samples go, what each sample's
//! attachment holds, and the liveliness tokens `ros2 node list` / `ros2 topic list` read.
//!
//! - Data: `<domain>/<topic without its leading />/<DDS type name>/<RIHS01 hash>`.
//! - Attachment: sequence number (i64), source timestamp (i64 ns), then the publisher's
//!   16-byte GID as a length-prefixed byte array (zenoh-ext's serialization: 33 bytes).
//! - Graph: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
//!   for a node (`NN`, entity id = node id), with `/<topic>/<type>/<hash>/<qos>` after it for a
//!   publisher (`MP`) or subscription (`MS`); a `/` inside a part is written `%`, an empty
//!   namespace or enclave is `%`.
//! - QoS in a token: `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan
//!   s>,<ns>:<liveliness>,<lease s>,<ns>`, rmw_qos numbers, each field left empty where it is
//!   rmw_zenoh's default (reliable, volatile, keep last, depth 42, infinite durations,
//!   automatic liveliness).

use crate::type_hash::TypeName;
use sha2::{Digest, Sha256};

/// The graph's key prefix.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// A ROS name part with `/` written `%` (an empty one is `%`).
pub fn mangle(part: &str) -> String {
    if part.is_empty() {
        "%".into()
    } else {
        part.replace('/', "%")
    }
}

/// `topic` resolved in `namespace` (`/robot` + `joint_states` = `/robot/joint_states`); an
/// absolute topic stays as it is.
pub fn fully_qualified(namespace: &str, topic: &str) -> String {
    if topic.starts_with('/') {
        topic.to_string()
    } else {
        format!("{}/{topic}", namespace.trim_end_matches('/'))
    }
}

/// Where samples of `topic` (fully qualified) of type `t` go in `domain`.
pub fn topic_key(domain: u32, topic: &str, t: TypeName, hash: &str) -> String {
    format!(
        "{domain}/{}/{}/{hash}",
        topic.trim_start_matches('/'),
        t.dds_name()
    )
}

/// A topic endpoint's QoS, as its graph token states it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Qos {
    pub reliable: bool,
    pub transient_local: bool,
    pub keep_all: bool,
    pub depth: u32,
}

impl Qos {
    /// ROS 2's default profile: reliable, volatile, keep last 10.
    pub const DEFAULT: Qos = Qos {
        reliable: true,
        transient_local: false,
        keep_all: false,
        depth: 10,
    };
    /// ROS 2's sensor-data profile: best effort, volatile, keep last 5.
    pub const SENSOR_DATA: Qos = Qos {
        reliable: false,
        transient_local: false,
        keep_all: false,
        depth: 5,
    };

    /// The token's QoS part.
    pub fn key(&self) -> String {
        let or_default = |is_default: bool, v: &str| if is_default { "" } else { v }.to_string();
        let depth = if self.depth == 42 {
            String::new()
        } else {
            self.depth.to_string()
        };
        format!(
            "{}:{}:{},{depth}:,:,:,,",
            or_default(self.reliable, "2"),
            or_default(!self.transient_local, "1"),
            or_default(!self.keep_all, "2"),
        )
    }
}

/// Publisher or subscription.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndpointKind {
    Publisher,
    Subscription,
}

/// The node a process's endpoints belong to.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub domain: u32,
    /// The Zenoh session's id (its `Display`, lower-case hex).
    pub zid: String,
    pub id: u64,
    pub namespace: String,
    pub name: String,
}

impl Node {
    fn prefix(&self, entity_id: u64, kind: &str) -> String {
        let ns = self.namespace.trim_start_matches('/');
        let ns = if ns.is_empty() {
            "%".to_string()
        } else {
            format!("%{}", mangle(ns))
        };
        format!(
            "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{kind}/%/{ns}/{}",
            self.domain, self.zid, self.id, self.name
        )
    }

    /// The node's own token.
    pub fn token(&self) -> String {
        self.prefix(self.id, "NN")
    }

    /// The token of one of its endpoints: `topic` fully qualified.
    pub fn endpoint_token(
        &self,
        entity_id: u64,
        kind: EndpointKind,
        topic: &str,
        t: TypeName,
        hash: &str,
        qos: Qos,
    ) -> String {
        let kind = match kind {
            EndpointKind::Publisher => "MP",
            EndpointKind::Subscription => "MS",
        };
        format!(
            "{}/{}/{}/{hash}/{}",
            self.prefix(entity_id, kind),
            mangle(topic),
            t.dds_name(),
            qos.key()
        )
    }
}

/// The attachment rmw_zenoh sends with every sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attachment {
    pub sequence: i64,
    pub source_timestamp_ns: i64,
    pub gid: [u8; 16],
}

/// Length of an encoded [`Attachment`].
pub const ATTACHMENT_LEN: usize = 8 + 8 + 1 + 16;

impl Attachment {
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0u8; ATTACHMENT_LEN];
        b[..8].copy_from_slice(&self.sequence.to_le_bytes());
        b[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        b[16] = 16;
        b[17..].copy_from_slice(&self.gid);
        b
    }

    /// `None` for anything but a 33-byte attachment with a 16-byte GID.
    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != ATTACHMENT_LEN || b[16] != 16 {
            return None;
        }
        let i64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            i64::from_le_bytes(a)
        };
        let mut gid = [0u8; 16];
        gid.copy_from_slice(&b[17..]);
        Some(Self {
            sequence: i64_at(0),
            source_timestamp_ns: i64_at(8),
            gid,
        })
    }
}

/// A stable 16-byte GID for an endpoint: the first half of its token's SHA-256 (an identity
/// that only has to be unique and the same in every sample).
pub fn gid_of(token: &str) -> [u8; 16] {
    let d = Sha256::digest(token.as_bytes());
    let mut g = [0u8; 16];
    g.copy_from_slice(&d[..16]);
    g
}
