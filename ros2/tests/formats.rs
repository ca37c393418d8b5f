//! The ROS 2 formats against published values: ROS 2 Jazzy's RIHS01 hashes, CDR bytes laid
//! out by hand from the CDR rules, rmw_zenoh's key and token shapes; and what bad bytes get.

use keyest_ros2::cdr::CdrError;
use keyest_ros2::graph::{self, Attachment, EndpointKind, Node, Qos};
use keyest_ros2::msgs::*;
use keyest_ros2::{Message, TypeName};

/// ROS 2 Jazzy's type hashes (`ros2 interface` / the `.json` type descriptions it installs;
/// the same values rosbags 0.11's `hash_rihs01` computes).
const PUBLISHED: [(&str, &str, &str); 6] = [
    (
        "std_msgs",
        "String",
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    ),
    (
        "sensor_msgs",
        "JointState",
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    ),
    (
        "sensor_msgs",
        "Imu",
        "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
    ),
    (
        "geometry_msgs",
        "Twist",
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    ),
    (
        "geometry_msgs",
        "TwistStamped",
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    ),
    (
        "std_msgs",
        "Float64MultiArray",
        "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    ),
];

#[test]
fn type_hashes_are_ros2_jazzys() {
    for (package, name, hash) in PUBLISHED {
        let t = TypeName::new(package, name);
        assert_eq!(t.rihs01().as_deref(), Some(hash), "{}", t.ros_name());
    }
    assert_eq!(TypeName::new("std_msgs", "Nothing").rihs01(), None);
    // The message structs name the types whose hashes these are.
    assert_eq!(JointState::TYPE.ros_name(), "sensor_msgs/msg/JointState");
    assert_eq!(
        Float64MultiArray::TYPE.dds_name(),
        "std_msgs::msg::dds_::Float64MultiArray_"
    );
}

#[test]
fn string_cdr_is_laid_out_as_the_rules_say() {
    let b = StringMsg { data: "hi".into() }.to_cdr();
    // Header, length 3 (counting the NUL), 'h' 'i' NUL.
    assert_eq!(b, [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
    // A Twist: six doubles, aligned from the end of the header.
    let t = Twist {
        linear: Vector3 {
            x: 1.0,
            y: 0.0,
            z: 0.0,
        },
        angular: Vector3::default(),
    }
    .to_cdr();
    assert_eq!(t.len(), 4 + 48);
    assert_eq!(&t[4..12], &1.0f64.to_le_bytes());
}

#[test]
fn joint_state_pads_doubles_to_eight_bytes() {
    let js = JointState {
        header: Header {
            stamp: Time { sec: 5, nanosec: 7 },
            frame_id: "a".into(),
        },
        name: vec!["j".into()],
        position: vec![0.5],
        velocity: vec![],
        effort: vec![],
    };
    let b = js.to_cdr();
    // sec, nanosec (8), frame_id: len 2 + "a\0" (6 → 14), pad to 16, names: count 1 (20),
    // len 2 + "j\0" (26), pad to 28, position count (32), the double at 32 (aligned), then
    // two empty counts.
    let body = &b[4..];
    assert_eq!(&body[20..24], &2u32.to_le_bytes());
    assert_eq!(&body[28..32], &1u32.to_le_bytes());
    assert_eq!(&body[32..40], &0.5f64.to_le_bytes());
    assert_eq!(body.len(), 48);
    assert_eq!(JointState::from_cdr(&b).unwrap(), js);
}

#[test]
fn every_message_round_trips() {
    let imu = Imu {
        header: Header {
            stamp: Time::from_secs_f64(12.25),
            frame_id: "imu_link".into(),
        },
        orientation: Quaternion {
            x: 0.1,
            y: 0.2,
            z: 0.3,
            w: 0.9,
        },
        orientation_covariance: [0.5; 9],
        angular_velocity: Vector3 {
            x: 1.0,
            y: -2.0,
            z: 3.0,
        },
        angular_velocity_covariance: [-1.0; 9],
        linear_acceleration: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 9.81,
        },
        linear_acceleration_covariance: [0.0; 9],
    };
    assert_eq!(Imu::from_cdr(&imu.to_cdr()).unwrap(), imu);
    assert_eq!(imu.header.stamp.nanosec, 250_000_000);
    let ts = TwistStamped {
        header: Header::default(),
        twist: Twist {
            linear: Vector3 {
                x: 0.5,
                y: 0.1,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.2,
            },
        },
    };
    assert_eq!(TwistStamped::from_cdr(&ts.to_cdr()).unwrap(), ts);
    let fa = Float64MultiArray {
        dim: vec![MultiArrayDimension {
            label: "joints".into(),
            size: 12,
            stride: 12,
        }],
        data_offset: 0,
        data: (0..12).map(|i| i as f64 * 0.1).collect(),
    };
    assert_eq!(Float64MultiArray::from_cdr(&fa.to_cdr()).unwrap(), fa);
}

#[test]
fn bad_bytes_are_refused_naming_the_field() {
    let js = JointState {
        name: vec!["a".into(), "b".into()],
        position: vec![1.0, 2.0],
        ..Default::default()
    }
    .to_cdr();
    // Cut short inside the positions.
    let e = JointState::from_cdr(&js[..js.len() - 20]).unwrap_err();
    assert!(e.to_string().contains("position"), "{e}");
    // Big-endian CDR is not read.
    let mut be = js.clone();
    be[1] = 0;
    assert!(matches!(
        JointState::from_cdr(&be),
        Err(CdrError::Encapsulation { .. })
    ));
    // A count that cannot fit does not allocate it.
    let mut huge = js.clone();
    // The name count sits after the header (8 + frame_id 5 → 13, padded to 16).
    huge[4 + 16..4 + 20].copy_from_slice(&u32::MAX.to_le_bytes());
    let e = JointState::from_cdr(&huge).unwrap_err();
    assert!(matches!(e, CdrError::Count { field: "name", .. }), "{e}");
    // Bytes after the message.
    let mut long = js.clone();
    long.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8, 9]);
    assert!(matches!(
        JointState::from_cdr(&long),
        Err(CdrError::Trailing { .. })
    ));
    // Another type's bytes on the topic: a Twist is too short for an Imu.
    let twist = Twist::default().to_cdr();
    assert!(Imu::from_cdr(&twist).is_err());
    assert!(JointState::from_cdr(&[0, 1]).is_err());
}

#[test]
fn keys_and_tokens_have_rmw_zenohs_shape() {
    let hash = JointState::TYPE.rihs01().unwrap();
    let topic = graph::fully_qualified("", "/joint_states");
    assert_eq!(
        graph::topic_key(0, &topic, JointState::TYPE, &hash),
        format!("0/joint_states/sensor_msgs::msg::dds_::JointState_/{hash}")
    );
    assert_eq!(
        graph::fully_qualified("/wukong", "joint_states"),
        "/wukong/joint_states"
    );
    let node = Node {
        domain: 3,
        zid: "a1b2".into(),
        id: 0,
        namespace: String::new(),
        name: "keyest_agent".into(),
    };
    assert_eq!(node.token(), "@ros2_lv/3/a1b2/0/0/NN/%/%/keyest_agent");
    assert_eq!(
        node.endpoint_token(
            2,
            EndpointKind::Subscription,
            &topic,
            JointState::TYPE,
            &hash,
            Qos::DEFAULT
        ),
        format!(
            "@ros2_lv/3/a1b2/0/2/MS/%/%/keyest_agent/%joint_states/\
             sensor_msgs::msg::dds_::JointState_/{hash}/::,10:,:,:,,"
        )
    );
    assert_eq!(Qos::SENSOR_DATA.key(), "2::,5:,:,:,,");
    let ns = Node {
        namespace: "/robot".into(),
        ..node
    };
    assert_eq!(ns.token(), "@ros2_lv/3/a1b2/0/0/NN/%/%robot/keyest_agent");
    let a = Attachment {
        sequence: 9,
        source_timestamp_ns: 1_700_000_000_123,
        gid: graph::gid_of("x"),
    };
    let b = a.encode();
    assert_eq!(b.len(), 33);
    assert_eq!(b[16], 16);
    assert_eq!(Attachment::decode(&b), Some(a));
    assert_eq!(Attachment::decode(&b[..32]), None);
}

#[test]
fn ros2msg_schemas_carry_every_referenced_type_once() {
    let js = JointState::TYPE.ros2msg_schema().expect("described");
    let sep = "=".repeat(80);
    let want = format!(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
         float64[] effort\n{sep}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
         {sep}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    );
    assert_eq!(js, want);
    let imu = Imu::TYPE.ros2msg_schema().expect("described");
    assert!(imu.contains("float64[9] orientation_covariance\n"), "{imu}");
    assert_eq!(
        imu.matches("MSG: geometry_msgs/Vector3\n").count(),
        1,
        "{imu}"
    );
    assert!(TypeName::new("std_msgs", "Bool").ros2msg_schema().is_none());
}
