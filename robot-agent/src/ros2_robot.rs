//! A ROS 2 robot as the agent's robot: the agent is a ROS 2 node on rmw_zenoh (`keyest-ros2`
//! has the formats), so a robot that runs ros2_control needs no bridge process. State in as
//! `sensor_msgs/JointState` (matched to the policy's joints by name) and `sensor_msgs/Imu`
//! (orientation → projected gravity, angular velocity, both of the base), the command as
//! `geometry_msgs/Twist`; joint position targets out as `std_msgs/Float64MultiArray` in the
//! controller's joint order, each sample with rmw_zenoh's attachment, and the node and its
//! endpoints announced as graph tokens (`ros2 node list`, `ros2 topic list`).
//!
//! Bad input never reaches the loop: every sample is decoded and checked in the subscriber,
//! refused by reason (`malformed`, `wrong_type`, `missing_joints`, `unknown_joints`,
//! `wrong_length`, `non_finite`, `implausible`; `cmd_vel` for a command), and the last good
//! reading stays; a reading older than the staleness limit makes the state stale, which the
//! loop damps on. While it damps without a fresh state, no targets go out (a position
//! controller holds its last command; the model's default pose could be far from where the
//! joints are).

use crate::config::Ros2Config;
use crate::interface::{RobotError, RobotInterface};
use keyest_net::zenoh::{self, Wait};
use keyest_net::RateLimitedLog;
use keyest_proto::wire::{
    CmdVel, JointTargets, RobotState, MAX_ANG_VEL_RAD_S, MAX_JOINT_POS_RAD, MAX_JOINT_VEL_RAD_S,
};
use keyest_proto::NUM_JOINTS;
use keyest_ros2::graph::{self, Attachment, EndpointKind, Node, Qos};
use keyest_ros2::msgs::{Float64MultiArray, Imu, JointState, MultiArrayDimension, Twist};
use keyest_ros2::{Message, TypeName};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The policy's joints as the robot names them, and the controller's order.
#[derive(Debug, Clone)]
pub struct JointMap {
    names: Vec<String>,
    /// For each command slot, the policy's joint index.
    command_order: Vec<usize>,
}

impl JointMap {
    /// Checks the config's names: 12 distinct joints, a command order that is a permutation
    /// of them.
    pub fn new(cfg: &Ros2Config) -> anyhow::Result<Self> {
        let names = cfg.joint_names.clone();
        if names.len() != NUM_JOINTS {
            anyhow::bail!(
                "ros2.joint_names has {} names; the policy drives {NUM_JOINTS} joints",
                names.len()
            );
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(d) = names.iter().find(|n| !seen.insert(n.as_str())) {
            anyhow::bail!("ros2.joint_names names {d:?} twice");
        }
        let order = if cfg.command_joints.is_empty() {
            (0..NUM_JOINTS).collect()
        } else {
            let mut order = Vec::with_capacity(NUM_JOINTS);
            for j in &cfg.command_joints {
                let k = names.iter().position(|n| n == j).ok_or_else(|| {
                    anyhow::anyhow!("ros2.command_joints names {j:?}, not one of ros2.joint_names")
                })?;
                if order.contains(&k) {
                    anyhow::bail!("ros2.command_joints names {j:?} twice");
                }
                order.push(k);
            }
            if order.len() != NUM_JOINTS {
                let missing: Vec<&str> = (0..NUM_JOINTS)
                    .filter(|k| !order.contains(k))
                    .map(|k| names[k].as_str())
                    .collect();
                anyhow::bail!("ros2.command_joints leaves out {missing:?}");
            }
            order
        };
        Ok(Self {
            names,
            command_order: order,
        })
    }

    /// Positions and velocities in the policy's order, or why the message is refused.
    pub fn read(&self, js: &JointState) -> Result<[[f32; NUM_JOINTS]; 2], Refusal> {
        let n = js.name.len();
        if js.position.len() != n || js.velocity.len() != n {
            return Err(Refusal::new(
                "wrong_length",
                format!(
                    "{n} names, {} positions, {} velocities (each joint needs both)",
                    js.position.len(),
                    js.velocity.len()
                ),
            ));
        }
        let missing: Vec<&str> = self
            .names
            .iter()
            .filter(|w| !js.name.contains(w))
            .map(String::as_str)
            .collect();
        if !missing.is_empty() {
            return Err(Refusal::new(
                "missing_joints",
                format!("missing {missing:?}"),
            ));
        }
        let unknown: Vec<&str> = js
            .name
            .iter()
            .filter(|h| !self.names.contains(h))
            .map(String::as_str)
            .collect();
        if !unknown.is_empty() || n != NUM_JOINTS {
            return Err(Refusal::new(
                "unknown_joints",
                format!("joints the policy does not drive (or named twice): {unknown:?}"),
            ));
        }
        let mut out = [[0.0f32; NUM_JOINTS]; 2];
        for (k, want) in self.names.iter().enumerate() {
            let i = js.name.iter().position(|h| h == want).unwrap_or(k);
            for (row, (v, limit, what)) in [
                (js.position[i], MAX_JOINT_POS_RAD, "position"),
                (js.velocity[i], MAX_JOINT_VEL_RAD_S, "velocity"),
            ]
            .into_iter()
            .enumerate()
            {
                if !v.is_finite() {
                    return Err(Refusal::new("non_finite", format!("{want} {what} {v}")));
                }
                if v.abs() > f64::from(limit) {
                    return Err(Refusal::new(
                        "implausible",
                        format!("{want} {what} {v} (limit ±{limit})"),
                    ));
                }
                out[row][k] = v as f32;
            }
        }
        Ok(out)
    }

    /// Targets in the controller's order.
    pub fn command(&self, targets_rad: &[f32; NUM_JOINTS]) -> Vec<f64> {
        self.command_order
            .iter()
            .map(|&k| f64::from(targets_rad[k]))
            .collect()
    }

    /// The controller's joint names, in its order.
    pub fn command_names(&self) -> Vec<&str> {
        self.command_order
            .iter()
            .map(|&k| self.names[k].as_str())
            .collect()
    }
}

/// Why a sample was refused: a reason to count by and what was wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    pub reason: &'static str,
    pub what: String,
}

impl Refusal {
    fn new(reason: &'static str, what: String) -> Self {
        Self { reason, what }
    }
}

/// Projected gravity and angular velocity in the base frame from an IMU message.
pub fn read_imu(imu: &Imu) -> Result<[[f32; 3]; 2], Refusal> {
    let q = imu.orientation;
    let w = imu.angular_velocity.to_array();
    if ![q.x, q.y, q.z, q.w].iter().chain(&w).all(|v| v.is_finite()) {
        return Err(Refusal::new(
            "non_finite",
            format!("orientation {q:?}, angular velocity {w:?}"),
        ));
    }
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if (norm - 1.0).abs() > 0.1 {
        return Err(Refusal::new(
            "implausible",
            format!("orientation quaternion of norm {norm:.3} (a rotation has 1)"),
        ));
    }
    if let Some(v) = w.iter().find(|v| v.abs() > f64::from(MAX_ANG_VEL_RAD_S)) {
        return Err(Refusal::new(
            "implausible",
            format!("angular velocity {v} rad/s (limit ±{MAX_ANG_VEL_RAD_S})"),
        ));
    }
    let (x, y, z, qw) = (q.x / norm, q.y / norm, q.z / norm, q.w / norm);
    // R(q)ᵀ·(0, 0, −1) with R world←base: minus the third row of R.
    let g = [
        -2.0 * (x * z - y * qw),
        -2.0 * (y * z + x * qw),
        -(1.0 - 2.0 * (x * x + y * y)),
    ];
    Ok([g.map(|v| v as f32), w.map(|v| v as f32)])
}

/// A velocity command from a Twist (x, y, yaw rate), held to the limits of keyest's own
/// command message, or why it is refused.
pub fn read_twist(t: &Twist) -> Result<CmdVel, Refusal> {
    CmdVel::checked(t.linear.x as f32, t.linear.y as f32, t.angular.z as f32)
        .map_err(|e| Refusal::new("cmd_vel", e.to_string()))
}

/// The newest good readings and the books on refused ones, shared with the subscribers.
#[derive(Default)]
struct Inbox {
    joints: Option<([[f32; NUM_JOINTS]; 2], f64, Instant)>,
    imu: Option<([[f32; 3]; 2], Instant)>,
    command: Option<CmdVel>,
    states_received: u64,
    refused: BTreeMap<&'static str, u64>,
    refused_total: u64,
}

struct Shared {
    inbox: Mutex<Inbox>,
    warn: Mutex<RateLimitedLog>,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn refuse(&self, topic: &str, r: Refusal) {
        {
            let mut i = self.lock();
            *i.refused.entry(r.reason).or_default() += 1;
            i.refused_total += 1;
        }
        self.warn
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .warn(|| format!("robot agent: {topic} refused ({}): {}", r.reason, r.what));
    }
}

/// One subscribed topic: its key, and the check of a sample's type from the key it came on.
struct Topic {
    name: String,
    key: String,
    /// `/<dds type>/<hash>`: what a sample's key must end with.
    suffix: String,
    t: TypeName,
}

impl Topic {
    fn new(domain: u32, name: String, t: TypeName) -> anyhow::Result<Self> {
        let hash = t
            .rihs01()
            .ok_or_else(|| anyhow::anyhow!("no type description for {}", t.ros_name()))?;
        Ok(Self {
            key: graph::topic_key(domain, &name, t, &hash),
            suffix: format!("/{}/{hash}", t.dds_name()),
            name,
            t,
        })
    }

    /// Every type on the topic: `<domain>/<topic>/*/*`, so a publisher of another type is
    /// seen and refused by name rather than never heard.
    fn any_type_key(&self) -> String {
        let cut = self.key.len() - self.suffix.len();
        format!("{}/*/*", &self.key[..cut])
    }
}

/// The agent's ROS 2 node: same session, same configured name, whichever part declares an
/// endpoint of it (the robot interface, the telemetry thread).
pub fn node(session: &zenoh::Session, cfg: &Ros2Config) -> Node {
    Node {
        domain: cfg.domain_id,
        zid: session.zid().to_string(),
        id: 0,
        namespace: cfg.namespace.clone(),
        name: cfg.node_name.clone(),
    }
}

/// A publisher as rmw_zenoh makes one: the topic's key, its graph token, and rmw_zenoh's
/// attachment (sequence number, source time, GID) on every sample.
pub struct Ros2Publisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Ros2Publisher {
    /// Declares endpoint `entity_id` of `node` on `topic` (resolved in the node's namespace).
    pub fn declare(
        session: &zenoh::Session,
        node: &Node,
        entity_id: u64,
        topic: &str,
        t: TypeName,
        qos: Qos,
    ) -> anyhow::Result<Self> {
        let topic = Topic::new(
            node.domain,
            graph::fully_qualified(&node.namespace, topic),
            t,
        )?;
        let hash = topic.suffix.rsplit('/').next().unwrap_or_default();
        let token_key = node.endpoint_token(
            entity_id,
            EndpointKind::Publisher,
            &topic.name,
            t,
            hash,
            qos,
        );
        let zerr = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(zerr)?;
        let publisher = session
            .declare_publisher(topic.key)
            .express(true)
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            publisher,
            gid: graph::gid_of(&token_key),
            sequence: 0,
            _token: token,
        })
    }

    /// Puts one CDR-encoded message with its attachment.
    pub fn put(&mut self, cdr: Vec<u8>) -> Result<(), zenoh::Error> {
        self.sequence += 1;
        let attachment = Attachment {
            sequence: self.sequence,
            source_timestamp_ns: keyest_proto::wire::unix_ns() as i64,
            gid: self.gid,
        };
        self.publisher
            .put(cdr)
            .attachment(attachment.encode().to_vec())
            .wait()
    }
}

pub struct Ros2Robot {
    shared: Arc<Shared>,
    map: JointMap,
    publisher: Ros2Publisher,
    stale_after: Duration,
    /// Whether the last state read was fresh (a damping command then holds the joints where
    /// they are; without one nothing is sent).
    fresh: bool,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

impl Ros2Robot {
    pub fn new(
        session: &zenoh::Session,
        cfg: &Ros2Config,
        stale_after: Duration,
    ) -> anyhow::Result<Self> {
        let map = JointMap::new(cfg)?;
        let node = node(session, cfg);
        let fq = |t: &str| graph::fully_qualified(&cfg.namespace, t);
        let joints = Topic::new(cfg.domain_id, fq(&cfg.joint_states_topic), JointState::TYPE)?;
        let imu = Topic::new(cfg.domain_id, fq(&cfg.imu_topic), Imu::TYPE)?;
        let cmd = Topic::new(cfg.domain_id, fq(&cfg.cmd_vel_topic), Twist::TYPE)?;
        let shared = Arc::new(Shared {
            inbox: Mutex::new(Inbox::default()),
            warn: Mutex::new(RateLimitedLog::new(Duration::from_secs(5))),
        });
        let zerr = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let mut subs = Vec::new();
        let mut tokens = vec![session
            .liveliness()
            .declare_token(node.token())
            .wait()
            .map_err(zerr)?];
        let mut token = |id: u64, kind, topic: &Topic, qos| -> anyhow::Result<()> {
            let hash = topic
                .suffix
                .rsplit('/')
                .next()
                .unwrap_or_default()
                .to_string();
            let key = node.endpoint_token(id, kind, &topic.name, topic.t, &hash, qos);
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key.clone())
                    .wait()
                    .map_err(zerr)?,
            );
            Ok(())
        };
        token(1, EndpointKind::Subscription, &joints, Qos::SENSOR_DATA)?;
        token(2, EndpointKind::Subscription, &imu, Qos::SENSOR_DATA)?;
        token(3, EndpointKind::Subscription, &cmd, Qos::DEFAULT)?;
        for (topic, handle) in [
            (&joints, Handler::Joints(map.clone())),
            (&imu, Handler::Imu),
            (&cmd, Handler::Twist),
        ] {
            let (s, name, suffix) = (shared.clone(), topic.name.clone(), topic.suffix.clone());
            let sub = session
                .declare_subscriber(topic.any_type_key())
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    if !key.ends_with(&suffix) {
                        let seen = key.rsplitn(3, '/').skip(1).collect::<Vec<_>>();
                        s.refuse(
                            &name,
                            Refusal::new("wrong_type", format!("a publisher of {seen:?}")),
                        );
                        return;
                    }
                    handle.take(&s, &name, &sample.payload().to_bytes());
                })
                .wait()
                .map_err(zerr)?;
            subs.push(sub);
        }
        let publisher = Ros2Publisher::declare(
            session,
            &node,
            4,
            &cfg.command_topic,
            Float64MultiArray::TYPE,
            Qos::DEFAULT,
        )?;
        tracing::info!(
            "robot agent: ROS 2 node {} on domain {}: {} and {} in, {} in, {} out (joints {:?})",
            cfg.node_name,
            cfg.domain_id,
            joints.name,
            imu.name,
            cmd.name,
            fq(&cfg.command_topic),
            map.command_names()
        );
        Ok(Self {
            shared,
            map,
            publisher,
            stale_after,
            fresh: false,
            _subs: subs,
            _tokens: tokens,
        })
    }
}

/// What a subscriber does with a sample of the right type.
enum Handler {
    Joints(JointMap),
    Imu,
    Twist,
}

impl Handler {
    fn take(&self, s: &Shared, topic: &str, bytes: &[u8]) {
        let malformed = |e: keyest_ros2::CdrError| Refusal::new("malformed", e.to_string());
        let now = Instant::now();
        let result = match self {
            Handler::Joints(map) => JointState::from_cdr(bytes)
                .map_err(malformed)
                .and_then(|js| {
                    let r = map.read(&js)?;
                    let mut i = s.lock();
                    i.joints = Some((r, js.header.stamp.as_secs_f64(), now));
                    i.states_received += 1;
                    Ok(())
                }),
            Handler::Imu => Imu::from_cdr(bytes)
                .map_err(malformed)
                .and_then(|m| read_imu(&m))
                .map(|r| s.lock().imu = Some((r, now))),
            Handler::Twist => Twist::from_cdr(bytes)
                .map_err(malformed)
                .and_then(|t| read_twist(&t))
                .map(|c| s.lock().command = Some(c)),
        };
        if let Err(r) = result {
            s.refuse(topic, r);
        }
    }
}

impl RobotInterface for Ros2Robot {
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        self.fresh = false;
        let i = self.shared.lock();
        let (Some((joints, stamp_s, at_j)), Some((imu, at_i))) = (&i.joints, &i.imu) else {
            return Err(RobotError::NoState);
        };
        // The state is as old as its older half.
        let age = at_j.elapsed().max(at_i.elapsed());
        if age > self.stale_after {
            return Err(RobotError::Stale {
                age_ms: age.as_secs_f64() * 1e3,
                limit_ms: self.stale_after.as_secs_f64() * 1e3,
            });
        }
        self.fresh = true;
        Ok(RobotState {
            sequence: i.states_received,
            stamp_s: *stamp_s,
            base_ang_vel_rad_s: imu[1],
            projected_gravity: imu[0],
            joint_pos_rad: joints[0],
            joint_vel_rad_s: joints[1],
        })
    }

    fn send(&mut self, t: &JointTargets) -> Result<(), RobotError> {
        if t.damping && !self.fresh {
            return Ok(());
        }
        let msg = Float64MultiArray {
            dim: vec![MultiArrayDimension {
                label: "joints".into(),
                size: NUM_JOINTS as u32,
                stride: NUM_JOINTS as u32,
            }],
            data_offset: 0,
            data: self.map.command(&t.joint_pos_target_rad),
        };
        self.publisher
            .put(msg.to_cdr())
            .map_err(|e| RobotError::Other(e.to_string()))
    }

    fn name(&self) -> &'static str {
        "ros2"
    }

    fn states_refused(&self) -> u64 {
        self.shared.lock().refused_total
    }

    fn states_refused_by_reason(&self) -> BTreeMap<String, u64> {
        self.shared
            .lock()
            .refused
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect()
    }

    fn command(&self) -> Option<CmdVel> {
        self.shared.lock().command
    }
}
