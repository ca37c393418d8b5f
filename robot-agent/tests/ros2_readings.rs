//! The ROS 2 robot's readings on their own: joints matched by name, the IMU's orientation as the
//! policy's projected gravity, the velocity command, and what each refuses. The whole path
//! (Zenoh, CDR, an independent robot) is `tools/mujoco_ros2_robot.py`'s, run in CI.

use keyest_proto::JOINT_NAMES;
use keyest_robot_agent::ros2_robot::{read_imu, read_twist, JointMap};
use keyest_robot_agent::Ros2Config;
use keyest_ros2::msgs::{Header, Imu, JointState, Quaternion, Twist, Vector3};

fn joint_state(names: &[&str], q: impl Fn(&str) -> f64) -> JointState {
    JointState {
        header: Header::default(),
        name: names.iter().map(|n| n.to_string()).collect(),
        position: names.iter().map(|n| q(n)).collect(),
        velocity: names.iter().map(|n| -q(n)).collect(),
        effort: vec![],
    }
}

/// A value per joint that says which joint it is.
fn tag(name: &str) -> f64 {
    JOINT_NAMES
        .iter()
        .position(|n| *n == name)
        .map_or(9.0, |k| 0.1 * k as f64)
}

#[test]
fn joints_are_matched_by_name_whatever_their_order() {
    let map = JointMap::new(&Ros2Config::default()).expect("default joints");
    let mut shuffled: Vec<&str> = JOINT_NAMES.to_vec();
    shuffled.reverse();
    shuffled.swap(2, 7);
    let [pos, vel] = map
        .read(&joint_state(&shuffled, tag))
        .expect("a full state");
    for k in 0..JOINT_NAMES.len() {
        assert!(
            (pos[k] as f64 - 0.1 * k as f64).abs() < 1e-6,
            "joint {k}: {pos:?}"
        );
        assert!((vel[k] as f64 + 0.1 * k as f64).abs() < 1e-6);
    }
}

#[test]
fn missing_extra_short_and_nan_joints_are_refused_naming_them() {
    let map = JointMap::new(&Ros2Config::default()).expect("default joints");
    let missing = map.read(&joint_state(&JOINT_NAMES[1..], tag)).unwrap_err();
    assert_eq!(missing.reason, "missing_joints");
    assert!(missing.what.contains(JOINT_NAMES[0]), "{}", missing.what);

    let mut extra: Vec<&str> = JOINT_NAMES.to_vec();
    extra.push("head_pan");
    let unknown = map.read(&joint_state(&extra, tag)).unwrap_err();
    assert_eq!(unknown.reason, "unknown_joints");
    assert!(unknown.what.contains("head_pan"), "{}", unknown.what);

    let mut short = joint_state(&JOINT_NAMES, tag);
    short.velocity.truncate(5);
    assert_eq!(map.read(&short).unwrap_err().reason, "wrong_length");

    let mut nan = joint_state(&JOINT_NAMES, tag);
    nan.position[4] = f64::NAN;
    let r = map.read(&nan).unwrap_err();
    assert_eq!(r.reason, "non_finite");
    assert!(r.what.contains(JOINT_NAMES[4]), "{}", r.what);

    let mut wild = joint_state(&JOINT_NAMES, tag);
    wild.velocity[0] = 1e6;
    assert_eq!(map.read(&wild).unwrap_err().reason, "implausible");
}

#[test]
fn the_command_goes_out_in_the_controllers_order() {
    let mut cfg = Ros2Config {
        command_joints: JOINT_NAMES.iter().rev().map(|n| n.to_string()).collect(),
        ..Ros2Config::default()
    };
    let map = JointMap::new(&cfg).expect("a permutation");
    let targets: [f32; 12] = std::array::from_fn(|k| k as f32);
    let out = map.command(&targets);
    assert_eq!(out[0], 11.0);
    assert_eq!(out[11], 0.0);

    cfg.command_joints.pop();
    let e = JointMap::new(&cfg).unwrap_err().to_string();
    assert!(
        e.contains("leaves out") && e.contains(JOINT_NAMES[0]),
        "{e}"
    );
    cfg.command_joints.push("elbow".into());
    let e = JointMap::new(&cfg).unwrap_err().to_string();
    assert!(e.contains("elbow"), "{e}");
}

/// World gravity (0, 0, −1) seen in a frame rotated by unit quaternion `q` (world←base):
/// rotated by q's inverse, v' = v + w·t + u×t with t = 2·u×v, u = −(x, y, z).
fn gravity_in_base(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let u = [-x, -y, -z];
    let v = [0.0, 0.0, -1.0];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
}

#[test]
fn orientation_becomes_the_policys_projected_gravity() {
    let imu = |q: [f64; 4], w: [f64; 3]| Imu {
        orientation: Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        },
        angular_velocity: Vector3 {
            x: w[0],
            y: w[1],
            z: w[2],
        },
        ..Imu::default()
    };
    let upright = read_imu(&imu([0.0, 0.0, 0.0, 1.0], [0.1, 0.2, 0.3])).expect("upright");
    assert_eq!(upright[0], [0.0, 0.0, -1.0]);
    assert_eq!(upright[1], [0.1, 0.2, 0.3]);
    // Pitched forward 0.3 rad about y: gravity leans toward the base's +x.
    let s = (0.15f64).sin();
    let pitched = read_imu(&imu([0.0, s, 0.0, (0.15f64).cos()], [0.0; 3])).expect("pitched");
    assert!(
        (pitched[0][0] as f64 - (0.3f64).sin()).abs() < 1e-6,
        "{pitched:?}"
    );
    // Any rotation, against the rotation of the vector itself.
    for q in [
        [0.1, -0.2, 0.3, 0.9],
        [-0.4, 0.1, 0.7, 0.2],
        [0.5, 0.5, -0.5, 0.5],
    ] {
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        let q = q.map(|c| c / n);
        let g = read_imu(&imu(q, [0.0; 3])).expect("a rotation")[0];
        let want = gravity_in_base(q);
        for i in 0..3 {
            assert!(
                (g[i] as f64 - want[i]).abs() < 1e-6,
                "{q:?}: {g:?} vs {want:?}"
            );
        }
    }
    assert_eq!(
        read_imu(&imu([0.0, 0.0, 0.0, 0.5], [0.0; 3]))
            .unwrap_err()
            .reason,
        "implausible"
    );
    assert_eq!(
        read_imu(&imu([0.0, 0.0, 0.0, 1.0], [f64::NAN, 0.0, 0.0]))
            .unwrap_err()
            .reason,
        "non_finite"
    );
}

#[test]
fn cmd_vel_out_of_range_or_nan_is_refused() {
    let twist = |vx: f64, yaw: f64| Twist {
        linear: Vector3 {
            x: vx,
            y: 0.0,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: yaw,
        },
    };
    let c = read_twist(&twist(0.5, -0.2)).expect("in range");
    assert_eq!((c.lin_vel_x_m_s, c.yaw_rate_rad_s), (0.5, -0.2));
    assert_eq!(
        read_twist(&twist(f64::NAN, 0.0)).unwrap_err().reason,
        "cmd_vel"
    );
    assert_eq!(read_twist(&twist(50.0, 0.0)).unwrap_err().reason, "cmd_vel");
}
