//! The cluster's binary messages (docs/cluster.md's table): trajectory chunks, weights, and the
//! robot agent's state, joint targets and velocity commands. Metrics, status and telemetry
//! are JSON (`serde_json`), for people and Foxglove.
//!
//! Every decoder validates what a peer could get wrong (header, lengths against the declared
//! shape, NaN/Inf, implausible sizes, flag values, sha256) and returns a [`DecodeError`] that
//! names the field; it never panics on any input (the fuzz targets in `fuzz/` check that).

use crate::codec::{in_range, DecodeError, Reader, Writer};
use crate::sign::WeightsSignature;
use crate::{frame, privileged, NUM_JOINTS};
use sha2::{Digest, Sha256};

/// Message kinds (header byte 6).
pub mod kind {
    pub const TRAJECTORY_CHUNK: u8 = 1;
    pub const WEIGHTS: u8 = 2;
    pub const ROBOT_STATE: u8 = 3;
    pub const JOINT_TARGETS: u8 = 4;
    pub const CMD_VEL: u8 = 5;
}

/// Longest worker or robot id, bytes.
pub const MAX_ID_LEN: usize = 64;
/// Most envs one chunk may carry.
pub const MAX_CHUNK_ENVS: usize = 4096;
/// Most steps per env one chunk may carry.
pub const MAX_CHUNK_STEPS: usize = 1024;
/// Most samples (envs × steps) one chunk may carry: 64 Ki samples is about 60 MB.
pub const MAX_CHUNK_SAMPLES: usize = 65_536;
/// Most reward terms an episode summary may carry.
pub const MAX_REWARD_TERMS: usize = 32;
/// Largest weights file accepted (the paper preset is about 25 MB).
pub const MAX_WEIGHTS_BYTES: usize = 512 << 20;
/// Largest plausible commanded planar speed, m/s, and yaw rate, rad/s.
pub const MAX_CMD_SPEED_M_S: f32 = 3.0;
pub const MAX_CMD_YAW_RATE_RAD_S: f32 = 3.0;

/// Frames before a chunk's first step that complete its first history (50 − 1).
pub const HISTORY_BEFORE: usize = frame::HISTORY_LEN - 1;

fn check_id(field: &'static str, id: &str) -> Result<(), DecodeError> {
    if id.is_empty()
        || !id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(DecodeError::Implausible {
            field,
            value: format!("{id:?}"),
            allowed: "1-64 of [A-Za-z0-9_-]".into(),
        });
    }
    Ok(())
}

/// Summary of one episode that ended inside a chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSummary {
    /// Env index within the chunk.
    pub env: u32,
    pub return_sum: f32,
    pub length_steps: u32,
    pub timed_out: bool,
    pub rms_lin_vel_error_m_s: f32,
    pub terrain_level: u32,
    /// The randomization scale the episode's robot was drawn at (the curriculum's criterion
    /// counts only episodes run at its current scale).
    pub randomization_scale: f32,
    /// The command scale the episode's first command was drawn at.
    pub command_scale: f32,
    /// Per-term reward sums, in the simulator's term order.
    pub term_sums: Vec<f32>,
}

/// `T` steps of `N` envs from one worker (time-major: index `t * N + env`).
///
/// `frames` holds `T + 1` rows: the actor frame each step acted on, then the one after the
/// last step; `privileged` likewise (raw, physical units × layout scale). With
/// `history_before` (the 49 frames before `frames[0]`, oldest first, per env) the learner
/// rebuilds every 50-frame history: after a done, a history restarts as the new episode's
/// first frame repeated.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryChunk {
    pub worker_id: String,
    pub sequence: u64,
    /// The learner session whose weights produced it (a restarted learner starts a new one).
    pub learner_session: u64,
    pub policy_version: u64,
    pub num_envs: usize,
    pub num_steps: usize,
    /// Behaviour policy's log standard deviation, 12.
    pub log_std: Vec<f32>,
    /// `N × 49 × 49`.
    pub history_before: Vec<f32>,
    /// `(T + 1) × N × 49`.
    pub frames: Vec<f32>,
    /// `(T + 1) × N × 103`.
    pub privileged: Vec<f32>,
    /// `T × N × 12`.
    pub actions: Vec<f32>,
    /// `T × N × 12`, the behaviour means (for the KL of the adaptive learning rate).
    pub action_means: Vec<f32>,
    /// `T × N`.
    pub log_probs: Vec<f32>,
    /// `T × N`, without any bootstrap.
    pub rewards: Vec<f32>,
    /// `T × N`: failed after this step.
    pub terminated: Vec<bool>,
    /// `T × N`: timed out after this step (bootstrapped by the learner).
    pub truncated: Vec<bool>,
    pub episodes: Vec<EpisodeSummary>,
}

impl TrajectoryChunk {
    pub fn samples(&self) -> usize {
        self.num_envs * self.num_steps
    }

    pub fn encode(&self) -> Vec<u8> {
        let floats = self.history_before.len()
            + self.frames.len()
            + self.privileged.len()
            + self.actions.len() * 2
            + self.log_probs.len() * 2;
        let mut w = Writer::new(kind::TRAJECTORY_CHUNK, floats * 4 + 1024);
        w.str(&self.worker_id);
        w.u64(self.sequence);
        w.u64(self.learner_session);
        w.u64(self.policy_version);
        w.u32(self.num_envs as u32);
        w.u32(self.num_steps as u32);
        w.f32s(&self.log_std);
        w.f32s(&self.history_before);
        w.f32s(&self.frames);
        w.f32s(&self.privileged);
        w.f32s(&self.actions);
        w.f32s(&self.action_means);
        w.f32s(&self.log_probs);
        w.f32s(&self.rewards);
        w.flags(&self.terminated);
        w.flags(&self.truncated);
        w.u32(self.episodes.len() as u32);
        for e in &self.episodes {
            w.u32(e.env);
            w.f32(e.return_sum);
            w.u32(e.length_steps);
            w.u8(e.timed_out as u8);
            w.f32(e.rms_lin_vel_error_m_s);
            w.u32(e.terrain_level);
            w.f32(e.randomization_scale);
            w.f32(e.command_scale);
            w.f32s(&e.term_sums);
        }
        w.finish()
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes, kind::TRAJECTORY_CHUNK)?;
        let worker_id = r.str("worker_id", MAX_ID_LEN)?;
        check_id("worker_id", &worker_id)?;
        let sequence = r.u64("sequence")?;
        let learner_session = r.u64("learner_session")?;
        let policy_version = r.u64("policy_version")?;
        let n = in_range("num_envs", r.u32("num_envs")? as usize, 1, MAX_CHUNK_ENVS)?;
        let t = in_range(
            "num_steps",
            r.u32("num_steps")? as usize,
            1,
            MAX_CHUNK_STEPS,
        )?;
        in_range("num_envs × num_steps", n * t, 1, MAX_CHUNK_SAMPLES)?;
        let log_std = r.f32s("log_std", NUM_JOINTS)?;
        let history_before = r.f32s("history_before", n * HISTORY_BEFORE * frame::DIM)?;
        let frames = r.f32s("frames", (t + 1) * n * frame::DIM)?;
        let privileged = r.f32s("privileged", (t + 1) * n * privileged::DIM)?;
        let actions = r.f32s("actions", t * n * NUM_JOINTS)?;
        let action_means = r.f32s("action_means", t * n * NUM_JOINTS)?;
        let log_probs = r.f32s("log_probs", t * n)?;
        let rewards = r.f32s("rewards", t * n)?;
        let terminated = r.flags("terminated", t * n)?;
        let truncated = r.flags("truncated", t * n)?;
        if let Some(i) = (0..t * n).find(|&i| terminated[i] && truncated[i]) {
            return Err(DecodeError::Implausible {
                field: "terminated/truncated",
                value: format!("both set at {i}"),
                allowed: "at most one".into(),
            });
        }
        let num_episodes = in_range("episodes", r.u32("episodes")? as usize, 0, n * t)?;
        let mut episodes = Vec::with_capacity(num_episodes);
        for _ in 0..num_episodes {
            episodes.push(EpisodeSummary::decode(&mut r, n)?);
        }
        r.finish()?;
        Ok(Self {
            worker_id,
            sequence,
            learner_session,
            policy_version,
            num_envs: n,
            num_steps: t,
            log_std,
            history_before,
            frames,
            privileged,
            actions,
            action_means,
            log_probs,
            rewards,
            terminated,
            truncated,
            episodes,
        })
    }
}

impl EpisodeSummary {
    /// One episode summary of a chunk of `n` envs.
    fn decode(r: &mut Reader<'_>, n: usize) -> Result<Self, DecodeError> {
        let env = in_range("episode.env", r.u32("episode.env")?, 0, n as u32 - 1)?;
        let return_sum = r.f32("episode.return")?;
        let length_steps = r.u32("episode.length_steps")?;
        let timed_out = match r.u8("episode.timed_out")? {
            0 => false,
            1 => true,
            other => {
                return Err(DecodeError::Implausible {
                    field: "episode.timed_out",
                    value: other.to_string(),
                    allowed: "0 or 1".into(),
                })
            }
        };
        let rms = r.f32("episode.rms_lin_vel_error_m_s")?;
        let terrain_level = r.u32("episode.terrain_level")?;
        let randomization_scale = scale("episode.randomization_scale", r)?;
        let command_scale = scale("episode.command_scale", r)?;
        // The term count is the array's own; bound it before reading.
        let mut peek = r.peek_u32("episode.term_sums")? as usize;
        peek = in_range("episode.term_sums", peek, 0, MAX_REWARD_TERMS)?;
        let term_sums = r.f32s("episode.term_sums", peek)?;
        Ok(Self {
            env,
            return_sum,
            length_steps,
            timed_out,
            rms_lin_vel_error_m_s: rms,
            terrain_level,
            randomization_scale,
            command_scale,
            term_sums,
        })
    }
}

/// A curriculum scale (a fraction of the configured ranges): finite, within 0..=1.
fn scale(field: &'static str, r: &mut Reader<'_>) -> Result<f32, DecodeError> {
    let v = r.f32(field)?;
    if !(0.0..=1.0).contains(&v) {
        return Err(DecodeError::Implausible {
            field,
            value: v.to_string(),
            allowed: "0..=1".into(),
        });
    }
    Ok(v)
}

/// Where the learner's curricula stand: the fractions of the configured randomization and
/// command ranges the workers' envs draw from (their next reset and command on). Both 1 with
/// the curricula off; robot agents ignore them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurriculumScales {
    pub randomization: f32,
    pub commands: f32,
}

impl Default for CurriculumScales {
    /// The full ranges.
    fn default() -> Self {
        Self {
            randomization: 1.0,
            commands: 1.0,
        }
    }
}

/// A weights version broadcast by the learner.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsMessage {
    pub learner_session: u64,
    pub version: u64,
    /// Publisher's wall clock at publication, ns since the Unix epoch (swap latency).
    pub published_unix_ns: u64,
    /// Variant name (the policy crate checks it against the file's own metadata).
    pub variant: String,
    /// The curricula the workers collect this version's chunks under (signed with the rest).
    pub curriculum: CurriculumScales,
    pub sha256: [u8; 32],
    /// The safetensors weights file.
    pub safetensors: Vec<u8>,
    /// The learner's signature (`crate::sign`); `None` from a learner without a key.
    pub signature: Option<WeightsSignature>,
}

impl WeightsMessage {
    /// Builds the message, hashing the file.
    pub fn new(learner_session: u64, version: u64, variant: &str, safetensors: Vec<u8>) -> Self {
        // Hash first: the publication time is stamped when the message is ready to go.
        let sha = sha256(&safetensors);
        Self {
            learner_session,
            version,
            published_unix_ns: unix_ns(),
            variant: variant.to_owned(),
            curriculum: CurriculumScales::default(),
            sha256: sha,
            safetensors,
            signature: None,
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new(kind::WEIGHTS, self.safetensors.len() + 128);
        w.u64(self.learner_session);
        w.u64(self.version);
        w.u64(self.published_unix_ns);
        w.str(&self.variant);
        w.f32(self.curriculum.randomization);
        w.f32(self.curriculum.commands);
        w.bytes_fixed(&self.sha256);
        w.blob(&self.safetensors);
        match &self.signature {
            None => w.u8(0),
            Some(s) => {
                w.u8(1);
                w.bytes_fixed(&s.signer);
                w.bytes_fixed(&s.signature);
            }
        }
        w.finish()
    }

    /// Decodes and checks the sha256 against the bytes.
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let m = Self::decode_unverified(bytes)?;
        m.verify()?;
        Ok(m)
    }

    /// Decodes everything but the hash check; call [`WeightsMessage::verify`] before using
    /// the file (a receiver may verify in parallel with parsing the file).
    pub fn decode_unverified(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes, kind::WEIGHTS)?;
        let learner_session = r.u64("learner_session")?;
        let version = r.u64("version")?;
        let published_unix_ns = r.u64("published_unix_ns")?;
        let variant = r.str("variant", MAX_ID_LEN)?;
        check_id("variant", &variant)?;
        let curriculum = CurriculumScales {
            randomization: scale("curriculum.randomization", &mut r)?,
            commands: scale("curriculum.commands", &mut r)?,
        };
        let sha = r.bytes_fixed::<32>("sha256")?;
        let file = r.blob("safetensors", MAX_WEIGHTS_BYTES)?;
        let signature = match r.u8("signature kind")? {
            0 => None,
            1 => Some(WeightsSignature {
                signer: r.bytes_fixed::<32>("signer")?,
                signature: r.bytes_fixed::<64>("signature")?,
            }),
            k => {
                return Err(DecodeError::Implausible {
                    field: "signature kind",
                    value: k.to_string(),
                    allowed: "0 (unsigned) or 1 (Ed25519)".into(),
                })
            }
        };
        r.finish()?;
        Ok(Self {
            learner_session,
            version,
            published_unix_ns,
            variant,
            curriculum,
            sha256: sha,
            safetensors: file.to_vec(),
            signature,
        })
    }

    /// `Ok` when the file's sha256 is the message's.
    pub fn verify(&self) -> Result<(), DecodeError> {
        if sha256(&self.safetensors) == self.sha256 {
            Ok(())
        } else {
            Err(DecodeError::ShaMismatch)
        }
    }

    /// Lower-case hex of the sha256.
    pub fn sha256_hex(&self) -> String {
        self.sha256.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Wall clock, ns since the Unix epoch (0 if the clock is before it).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

/// What a robot's driver reports each tick (the measured part of the observation).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    pub sequence: u64,
    /// Driver clock, s.
    pub stamp_s: f64,
    /// Base angular velocity in the base frame, rad/s.
    pub base_ang_vel_rad_s: [f32; 3],
    /// Gravity direction in the base frame (unit vector).
    pub projected_gravity: [f32; 3],
    /// Joint positions, rad, action order.
    pub joint_pos_rad: [f32; NUM_JOINTS],
    /// Joint velocities, rad/s, action order.
    pub joint_vel_rad_s: [f32; NUM_JOINTS],
}

/// Plausibility bounds of a robot state: |ω| in rad/s and |q̇| in rad/s well past Wukong-IV's.
pub const MAX_ANG_VEL_RAD_S: f32 = 50.0;
pub const MAX_JOINT_POS_RAD: f32 = 2.0 * std::f32::consts::PI;
pub const MAX_JOINT_VEL_RAD_S: f32 = 100.0;

fn put3(w: &mut Writer, v: &[f32]) {
    for &x in v {
        w.f32(x);
    }
}

fn get_array<const N: usize>(
    r: &mut Reader,
    field: &'static str,
    bound: f32,
) -> Result<[f32; N], DecodeError> {
    let mut a = [0.0; N];
    for (i, x) in a.iter_mut().enumerate() {
        *x = r.f32(field)?;
        if x.abs() > bound {
            return Err(DecodeError::Implausible {
                field,
                value: format!("[{i}] = {x}"),
                allowed: format!("|x| <= {bound}"),
            });
        }
    }
    Ok(a)
}

impl RobotState {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new(kind::ROBOT_STATE, 160);
        w.u64(self.sequence);
        w.f64(self.stamp_s);
        put3(&mut w, &self.base_ang_vel_rad_s);
        put3(&mut w, &self.projected_gravity);
        put3(&mut w, &self.joint_pos_rad);
        put3(&mut w, &self.joint_vel_rad_s);
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes, kind::ROBOT_STATE)?;
        let s = Self {
            sequence: r.u64("sequence")?,
            stamp_s: r.f64("stamp_s")?,
            base_ang_vel_rad_s: get_array(&mut r, "base_ang_vel_rad_s", MAX_ANG_VEL_RAD_S)?,
            projected_gravity: get_array(&mut r, "projected_gravity", 1.01)?,
            joint_pos_rad: get_array(&mut r, "joint_pos_rad", MAX_JOINT_POS_RAD)?,
            joint_vel_rad_s: get_array(&mut r, "joint_vel_rad_s", MAX_JOINT_VEL_RAD_S)?,
        };
        r.finish()?;
        Ok(s)
    }
}

/// What the robot agent sends the driver each tick.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTargets {
    pub sequence: u64,
    /// Agent clock, s.
    pub stamp_s: f64,
    /// PD position targets, rad, action order.
    pub joint_pos_target_rad: [f32; NUM_JOINTS],
    /// True while the agent is in its damping mode (targets are then ignored, Kp = 0).
    pub damping: bool,
    pub policy_version: u64,
}

impl JointTargets {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new(kind::JOINT_TARGETS, 80);
        w.u64(self.sequence);
        w.f64(self.stamp_s);
        put3(&mut w, &self.joint_pos_target_rad);
        w.u8(self.damping as u8);
        w.u64(self.policy_version);
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes, kind::JOINT_TARGETS)?;
        let sequence = r.u64("sequence")?;
        let stamp_s = r.f64("stamp_s")?;
        let joint_pos_target_rad = get_array(&mut r, "joint_pos_target_rad", MAX_JOINT_POS_RAD)?;
        let damping = in_range("damping", r.u8("damping")?, 0, 1)? == 1;
        let policy_version = r.u64("policy_version")?;
        r.finish()?;
        Ok(Self {
            sequence,
            stamp_s,
            joint_pos_target_rad,
            damping,
            policy_version,
        })
    }
}

/// A velocity command for a robot: planar base velocity (base frame) and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CmdVel {
    pub lin_vel_x_m_s: f32,
    pub lin_vel_y_m_s: f32,
    pub yaw_rate_rad_s: f32,
}

impl CmdVel {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new(kind::CMD_VEL, 12);
        w.f32(self.lin_vel_x_m_s);
        w.f32(self.lin_vel_y_m_s);
        w.f32(self.yaw_rate_rad_s);
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(bytes, kind::CMD_VEL)?;
        let c = Self::checked(
            r.f32("lin_vel_x_m_s")?,
            r.f32("lin_vel_y_m_s")?,
            r.f32("yaw_rate_rad_s")?,
        )?;
        r.finish()?;
        Ok(c)
    }

    /// A command within the limits every receiver holds it to, from whatever it came in as
    /// (keyest's message, a ROS 2 Twist): finite, speeds within ±[`MAX_CMD_SPEED_M_S`], the
    /// yaw rate within ±[`MAX_CMD_YAW_RATE_RAD_S`]; the error names the field.
    pub fn checked(
        lin_vel_x_m_s: f32,
        lin_vel_y_m_s: f32,
        yaw_rate_rad_s: f32,
    ) -> Result<Self, DecodeError> {
        let (s, r) = (MAX_CMD_SPEED_M_S, MAX_CMD_YAW_RATE_RAD_S);
        let field = |name: &'static str, v: f32, limit: f32| {
            if v.is_finite() {
                in_range(name, v, -limit, limit)
            } else {
                Err(DecodeError::NonFinite {
                    field: name,
                    index: 0,
                    value: v,
                })
            }
        };
        Ok(Self {
            lin_vel_x_m_s: field("lin_vel_x_m_s", lin_vel_x_m_s, s)?,
            lin_vel_y_m_s: field("lin_vel_y_m_s", lin_vel_y_m_s, s)?,
            yaw_rate_rad_s: field("yaw_rate_rad_s", yaw_rate_rad_s, r)?,
        })
    }
}
