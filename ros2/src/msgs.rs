//! The ROS 2 messages a robot's driver and ros2_control speak, as Rust structs with their CDR
//! encoding (field order and types of ROS 2 Jazzy's `.msg` files: `std_msgs`, `sensor_msgs`,
//! `geometry_msgs`, `builtin_interfaces`).

use crate::cdr::{CdrError, CdrReader, CdrWriter};
use crate::type_hash::TypeName;

/// A ROS 2 message this crate encodes and decodes.
pub trait Message: Sized {
    /// Its type (`sensor_msgs/msg/JointState`), which gives the key expression and hash.
    const TYPE: TypeName;
    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The message as CDR with its encapsulation header.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }

    /// Decodes a whole CDR message; bytes past it (beyond padding) are refused.
    fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let m = Self::read(&mut r)?;
        r.finish()?;
        Ok(m)
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From seconds since the epoch (the agent's clock).
    pub fn from_secs_f64(t: f64) -> Self {
        let sec = t.floor();
        Self {
            sec: sec as i32,
            nanosec: ((t - sec) * 1e9).round().min(999_999_999.0) as u32,
        }
    }

    pub fn as_secs_f64(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time {
                sec: r.i32("header.stamp.sec")?,
                nanosec: r.u32("header.stamp.nanosec")?,
            },
            frame_id: r.string("header.frame_id")?,
        })
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vector3 {
    fn write(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }

    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64(field)?,
            y: r.f64(field)?,
            z: r.f64(field)?,
        })
    }

    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `sensor_msgs/msg/JointState`: names, and positions, velocities and efforts in name order
/// (each may be empty).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl Message for JointState {
    const TYPE: TypeName = TypeName::new("sensor_msgs", "JointState");
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string_seq(&self.name);
        w.f64_seq(&self.position);
        w.f64_seq(&self.velocity);
        w.f64_seq(&self.effort);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            name: r.string_seq("name")?,
            position: r.f64_seq("position")?,
            velocity: r.f64_seq("velocity")?,
            effort: r.f64_seq("effort")?,
        })
    }
}

/// `sensor_msgs/msg/Imu`: orientation world←sensor, angular velocity in the sensor frame,
/// linear acceleration with gravity's reaction; covariances row-major (−1 at [0]: unknown).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

impl Message for Imu {
    const TYPE: TypeName = TypeName::new("sensor_msgs", "Imu");
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        let q = &self.orientation;
        for v in [q.x, q.y, q.z, q.w] {
            w.f64(v);
        }
        self.orientation_covariance.iter().for_each(|&v| w.f64(v));
        self.angular_velocity.write(w);
        self.angular_velocity_covariance
            .iter()
            .for_each(|&v| w.f64(v));
        self.linear_acceleration.write(w);
        self.linear_acceleration_covariance
            .iter()
            .for_each(|&v| w.f64(v));
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let [x, y, z, w] = r.f64_array::<4>("orientation")?;
        Ok(Self {
            header,
            orientation: Quaternion { x, y, z, w },
            orientation_covariance: r.f64_array("orientation_covariance")?,
            angular_velocity: Vector3::read(r, "angular_velocity")?,
            angular_velocity_covariance: r.f64_array("angular_velocity_covariance")?,
            linear_acceleration: Vector3::read(r, "linear_acceleration")?,
            linear_acceleration_covariance: r.f64_array("linear_acceleration_covariance")?,
        })
    }
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

impl Message for Twist {
    const TYPE: TypeName = TypeName::new("geometry_msgs", "Twist");
    fn write(&self, w: &mut CdrWriter) {
        self.linear.write(w);
        self.angular.write(w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            linear: Vector3::read(r, "linear")?,
            angular: Vector3::read(r, "angular")?,
        })
    }
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

impl Message for TwistStamped {
    const TYPE: TypeName = TypeName::new("geometry_msgs", "TwistStamped");
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.twist.write(w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            twist: Twist::read(r)?,
        })
    }
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/msg/Float64MultiArray`: what ros2_control's forward command controllers take,
/// one value per joint in the controller's joint order (an empty layout: a flat array).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Float64MultiArray {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
    pub data: Vec<f64>,
}

impl Message for Float64MultiArray {
    const TYPE: TypeName = TypeName::new("std_msgs", "Float64MultiArray");
    fn write(&self, w: &mut CdrWriter) {
        w.count(self.dim.len());
        for d in &self.dim {
            w.string(&d.label);
            w.u32(d.size);
            w.u32(d.stride);
        }
        w.u32(self.data_offset);
        w.f64_seq(&self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        // Each dimension is at least a label's length and NUL and two u32s.
        let n = r.count("layout.dim", 13)?;
        let mut dim = Vec::with_capacity(n);
        for _ in 0..n {
            dim.push(MultiArrayDimension {
                label: r.string("layout.dim.label")?,
                size: r.u32("layout.dim.size")?,
                stride: r.u32("layout.dim.stride")?,
            });
        }
        Ok(Self {
            dim,
            data_offset: r.u32("layout.data_offset")?,
            data: r.f64_seq("data")?,
        })
    }
}

/// `std_msgs/msg/String` (the type hash the published values are checked against).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StringMsg {
    pub data: String,
}

impl Message for StringMsg {
    const TYPE: TypeName = TypeName::new("std_msgs", "String");
    fn write(&self, w: &mut CdrWriter) {
        w.string(&self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            data: r.string("data")?,
        })
    }
}
