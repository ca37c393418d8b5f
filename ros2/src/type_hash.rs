//! ROS 2 type names and their RIHS01 type hashes (REP 2011, ROS 2 Iron and later): the
//! SHA-256 of a type's description, its fields and those of every type it refers to, written
//! as JSON in one canonical form. rmw_zenoh puts the hash in every key expression and graph
//! token, so a subscriber with a different hash for the same name never matches.
//!
//! The canonical form: `{"type_description": T, "referenced_type_descriptions": [R...]}` with
//! the referenced types sorted by name, each type `{"type_name": "pkg/msg/Name", "fields":
//! [...]}`, each field `{"name": n, "type": {"type_id": id, "capacity": c, "string_capacity":
//! s, "nested_type_name": t}}` (default values are not part of it), separators `", "` and
//! `": "`. Type ids are `type_description_interfaces/msg/FieldType`'s: the element type's id,
//! plus 48 for a fixed array, 96 for a bounded and 144 for an unbounded sequence.

use sha2::{Digest, Sha256};

/// A message type: package and name (`sensor_msgs`, `JointState`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeName {
    pub package: &'static str,
    pub name: &'static str,
}

impl TypeName {
    pub const fn new(package: &'static str, name: &'static str) -> Self {
        Self { package, name }
    }

    /// `sensor_msgs/msg/JointState`.
    pub fn ros_name(&self) -> String {
        format!("{}/msg/{}", self.package, self.name)
    }

    /// The DDS-mangled name rmw_zenoh's keys carry: `sensor_msgs::msg::dds_::JointState_`.
    pub fn dds_name(&self) -> String {
        format!("{}::msg::dds_::{}_", self.package, self.name)
    }

    /// Its RIHS01 hash, `RIHS01_<64 hex digits>`; `None` for a type this crate does not
    /// describe.
    pub fn rihs01(&self) -> Option<String> {
        let ros_name = self.ros_name();
        describe(&ros_name)?;
        let digest = Sha256::digest(canonical_json(&ros_name).as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        Some(format!("RIHS01_{hex}"))
    }

    /// Its definition as MCAP's `ros2msg` schema encoding wants it: the type's `.msg` fields,
    /// then each type it refers to after a line of 80 `=` and `MSG: pkg/Name`; `None` for a
    /// type this crate does not describe.
    pub fn ros2msg_schema(&self) -> Option<String> {
        let ros_name = self.ros_name();
        let mut text = msg_text(describe(&ros_name)?);
        for r in referenced(&ros_name).iter().filter(|r| **r != ros_name) {
            text.push_str(&"=".repeat(80));
            text.push_str(&format!("\nMSG: {}\n", r.replace("/msg/", "/")));
            text.push_str(&msg_text(describe(r).unwrap_or(&[])));
        }
        Some(text)
    }
}

/// A type's fields as `.msg` lines (`float64[9] orientation_covariance`).
fn msg_text(fields: &[Field]) -> String {
    fields
        .iter()
        .map(|&(name, element, container)| {
            let element = match element {
                Int32 => "int32".to_string(),
                Uint32 => "uint32".to_string(),
                Float64 => "float64".to_string(),
                Str => "string".to_string(),
                Nested(t) => t.replace("/msg/", "/"),
            };
            let container = match container {
                One => String::new(),
                Array(n) => format!("[{n}]"),
                Sequence => "[]".to_string(),
            };
            format!("{element}{container} {name}\n")
        })
        .collect()
}

/// Every type `ros_name` refers to, itself included, sorted by name.
fn referenced(ros_name: &str) -> std::collections::BTreeSet<String> {
    let mut seen = std::collections::BTreeSet::from([ros_name.to_string()]);
    let mut todo = vec![ros_name.to_string()];
    while let Some(t) = todo.pop() {
        for &(_, element, _) in describe(&t).unwrap_or(&[]) {
            if let Nested(n) = element {
                if seen.insert(n.to_string()) {
                    todo.push(n.to_string());
                }
            }
        }
    }
    seen
}

/// A field's element type.
#[derive(Debug, Clone, Copy)]
enum Element {
    Int32,
    Uint32,
    Float64,
    String,
    /// A message type, by its ROS name.
    Nested(&'static str),
}

impl Element {
    fn id(self) -> u32 {
        match self {
            Element::Nested(_) => 1,
            Element::Int32 => 6,
            Element::Uint32 => 7,
            Element::Float64 => 11,
            Element::String => 17,
        }
    }
}

/// How many elements a field holds.
#[derive(Debug, Clone, Copy)]
enum Container {
    One,
    Array(u32),
    Sequence,
}

type Field = (&'static str, Element, Container);

use Container::{Array, One, Sequence};
use Element::{Float64, Int32, Nested, String as Str, Uint32};

/// The fields of each type the agent speaks (ROS 2 Jazzy's `.msg` files).
fn describe(ros_name: &str) -> Option<&'static [Field]> {
    const XYZ: &[Field] = &[
        ("x", Float64, One),
        ("y", Float64, One),
        ("z", Float64, One),
    ];
    Some(match ros_name {
        "builtin_interfaces/msg/Time" => &[("sec", Int32, One), ("nanosec", Uint32, One)],
        "std_msgs/msg/Header" => &[
            ("stamp", Nested("builtin_interfaces/msg/Time"), One),
            ("frame_id", Str, One),
        ],
        "std_msgs/msg/String" => &[("data", Str, One)],
        "std_msgs/msg/MultiArrayDimension" => &[
            ("label", Str, One),
            ("size", Uint32, One),
            ("stride", Uint32, One),
        ],
        "std_msgs/msg/MultiArrayLayout" => &[
            ("dim", Nested("std_msgs/msg/MultiArrayDimension"), Sequence),
            ("data_offset", Uint32, One),
        ],
        "std_msgs/msg/Float64MultiArray" => &[
            ("layout", Nested("std_msgs/msg/MultiArrayLayout"), One),
            ("data", Float64, Sequence),
        ],
        "geometry_msgs/msg/Vector3" => XYZ,
        "geometry_msgs/msg/Quaternion" => &[
            ("x", Float64, One),
            ("y", Float64, One),
            ("z", Float64, One),
            ("w", Float64, One),
        ],
        "geometry_msgs/msg/Twist" => &[
            ("linear", Nested("geometry_msgs/msg/Vector3"), One),
            ("angular", Nested("geometry_msgs/msg/Vector3"), One),
        ],
        "geometry_msgs/msg/TwistStamped" => &[
            ("header", Nested("std_msgs/msg/Header"), One),
            ("twist", Nested("geometry_msgs/msg/Twist"), One),
        ],
        "sensor_msgs/msg/JointState" => &[
            ("header", Nested("std_msgs/msg/Header"), One),
            ("name", Str, Sequence),
            ("position", Float64, Sequence),
            ("velocity", Float64, Sequence),
            ("effort", Float64, Sequence),
        ],
        "sensor_msgs/msg/Imu" => &[
            ("header", Nested("std_msgs/msg/Header"), One),
            ("orientation", Nested("geometry_msgs/msg/Quaternion"), One),
            ("orientation_covariance", Float64, Array(9)),
            ("angular_velocity", Nested("geometry_msgs/msg/Vector3"), One),
            ("angular_velocity_covariance", Float64, Array(9)),
            (
                "linear_acceleration",
                Nested("geometry_msgs/msg/Vector3"),
                One,
            ),
            ("linear_acceleration_covariance", Float64, Array(9)),
        ],
        _ => return None,
    })
}

/// One type's description as canonical JSON.
fn type_json(ros_name: &str, fields: &[Field]) -> String {
    let fields: Vec<String> = fields
        .iter()
        .map(|&(name, element, container)| {
            let (offset, capacity) = match container {
                One => (0, 0),
                Array(n) => (48, n),
                Sequence => (144, 0),
            };
            let nested = match element {
                Nested(t) => t,
                _ => "",
            };
            format!(
                "{{\"name\": \"{name}\", \"type\": {{\"type_id\": {}, \"capacity\": {capacity}, \
                 \"string_capacity\": 0, \"nested_type_name\": \"{nested}\"}}}}",
                element.id() + offset
            )
        })
        .collect();
    format!(
        "{{\"type_name\": \"{ros_name}\", \"fields\": [{}]}}",
        fields.join(", ")
    )
}

/// The hashed text of `ros_name` (a described type).
fn canonical_json(ros_name: &str) -> String {
    let refs: Vec<String> = referenced(ros_name)
        .iter()
        .filter(|n| n.as_str() != ros_name)
        .map(|n| type_json(n, describe(n).unwrap_or(&[])))
        .collect();
    format!(
        "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
        type_json(ros_name, describe(ros_name).unwrap_or(&[])),
        refs.join(", ")
    )
}
