//! The robot agent as a real process beside a training cluster.

use keyest_net::zenoh::Wait;
use keyest_proto::keys;
use keyest_proto::wire::{CmdVel, JointTargets, RobotState};
use keyest_proto::NUM_JOINTS;
use keyest_tests::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(120);

fn robot_args(run: &str, port: u16, id: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "--run",
        run,
        "--id",
        id,
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        // The test learner signs nothing; the signed path has its own tests (trust.rs).
        "--allow-unsigned-weights",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// A robot agent joining a running cluster gets the current weights from the cache, then swaps
/// in each new version while two workers and the learner load both cores; bad cmd_vel messages
/// are refused and counted, good ones reach the loop. What the loop must do is asserted here;
/// its deadlines, jitter and swap latency depend on the machine and are measured by
/// `bench/main_command_bench.py` (docs/benchmarks.md), not judged by a test.
#[test]
fn robot_agent_follows_weights_under_load() {
    let c = Cluster::start("robotload", &["w0", "w1"]);
    let (run, port, dir, s) = (c.run.as_str(), c.port, &c.dir, &c.session);
    let v0 = c.wait_version(2);
    let robot = Proc::spawn("robot", "agent", &robot_args(run, port, "r1", &[]), dir);
    let st = wait_for(
        "late-joining robot holds the current weights",
        LONG,
        &[&robot],
        || robot_status(s, "r1").filter(|st| st["policy_version"].as_u64() >= Some(v0)),
    );
    let swaps0 = st["weights_swapped"].as_u64().unwrap_or(0);
    // Commands: garbage is refused, a valid one is used.
    let cmd = s
        .declare_publisher(keys::robot("r1", "cmd_vel"))
        .wait()
        .expect("publisher");
    let good = CmdVel {
        lin_vel_x_m_s: 0.5,
        lin_vel_y_m_s: 0.0,
        yaw_rate_rad_s: 0.1,
    };
    let too_fast = CmdVel {
        lin_vel_x_m_s: 50.0,
        ..good
    };
    let st = wait_for(
        "robot swaps 3 more versions; cmd_vel handled",
        LONG,
        &[&robot, &c.learner],
        || {
            cmd.put(good.encode()).wait().expect("put");
            cmd.put(too_fast.encode()).wait().expect("put");
            cmd.put(&b"\x00\x01"[..]).wait().expect("put");
            let st = robot_status(s, "r1")?;
            (st["weights_swapped"].as_u64()? >= swaps0 + 3 && st["cmd_vel_refused"].as_u64()? >= 2)
                .then_some(st)
        },
    );
    assert_eq!(st["mode"], "policy", "{st}");
    assert_eq!(st["weights_refused"], 0, "{st}");
    // The loop runs a version the learner published after the one it joined with.
    assert!(st["policy_version"].as_u64() > Some(v0), "{st}");
    assert!(
        st["ticks"].as_u64() > st["weights_swapped"].as_u64(),
        "{st}"
    );
}

/// Over the Zenoh bridge: with fresh states the agent runs the policy and publishes targets;
/// when states stop it goes to damping and says the state is stale; malformed states are
/// counted and never reach the policy. SIGTERM then ends it within 10 s with exit 0, a last
/// damping command to the driver and a finalized telemetry MCAP.
#[test]
fn robot_bridge_damps_on_stale_state_and_refuses_malformed() {
    // A learner alone publishes version 0: enough weights to drive the robot.
    let c = Cluster::start("bridge", &[]);
    let (run, port, dir, s) = (c.run.as_str(), c.port, &c.dir, &c.session);
    c.wait_version(0);
    let robot = Proc::spawn(
        "robot",
        "agent",
        &robot_args(
            run,
            port,
            "b1",
            &["--interface", "zenoh-bridge", "--record", "telemetry.mcap"],
        ),
        dir,
    );
    let targets: Arc<Mutex<Vec<JointTargets>>> = Arc::default();
    let t2 = targets.clone();
    let _sub = s
        .declare_subscriber(keys::robot("b1", "joint_targets"))
        .callback(move |x| {
            if let Ok(t) = JointTargets::decode(&x.payload().to_bytes()) {
                t2.lock().expect("lock").push(t);
            }
        })
        .wait()
        .expect("subscriber");
    wait_for("bridge agent up", LONG, &[&robot], || robot_status(s, "b1"));

    // A driver publishing states at 100 Hz, with a malformed one every 10th.
    let publishing = Arc::new(AtomicBool::new(true));
    let driver = drive_states(s, "b1", publishing.clone(), 0, true);
    let st = wait_for("policy mode on fresh states", LONG, &[&robot], || {
        robot_status(s, "b1").filter(|st| st["mode"] == "policy")
    });
    assert!(st["policy_version"].as_u64().is_some(), "{st}");
    wait_for("policy targets arrive", LONG, &[&robot], || {
        targets
            .lock()
            .expect("lock")
            .iter()
            .any(|t| !t.damping && t.joint_pos_target_rad.iter().all(|x| x.is_finite()))
            .then_some(())
    });
    publishing.store(false, Ordering::Relaxed);
    driver.join().expect("driver");
    let st = wait_for("damping on stale state", LONG, &[&robot], || {
        robot_status(s, "b1").filter(|st| st["mode"] == "damping")
    });
    assert!(
        st["mode_reason"]
            .as_str()
            .is_some_and(|r| r.contains("stale")),
        "{st}"
    );
    assert!(st["states_refused"].as_u64() >= Some(1), "{st}");
    let n = targets.lock().expect("lock").len();
    wait_for("damping targets keep coming", LONG, &[&robot], || {
        let t = targets.lock().expect("lock");
        (t.len() > n + 5 && t.last().is_some_and(|t| t.damping)).then_some(())
    });
    // States flow again: the policy runs, and then the agent is told to stop.
    let again = Arc::new(AtomicBool::new(true));
    let driver = drive_states(s, "b1", again.clone(), 1_000_000, false);
    wait_for("policy mode again", LONG, &[&robot], || {
        robot_status(s, "b1").filter(|st| st["mode"] == "policy")
    });
    let mut robot = robot;
    let status = robot.terminate(Duration::from_secs(10));
    again.store(false, Ordering::Relaxed);
    driver.join().expect("driver");
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        robot.log_text()
    );
    std::thread::sleep(Duration::from_millis(200));
    assert!(targets
        .lock()
        .expect("lock")
        .last()
        .is_some_and(|t| t.damping));
    assert!(mcap_is_finalized(&dir.join("telemetry.mcap")));
}

/// A robot driver publishing `robot`'s states at 100 Hz while `running`, sequences from
/// `first_sequence` (and a malformed state every 10th when `malformed`).
fn drive_states(
    s: &keyest_net::zenoh::Session,
    robot: &str,
    running: Arc<AtomicBool>,
    first_sequence: u64,
    malformed: bool,
) -> std::thread::JoinHandle<()> {
    let state_pub = s
        .declare_publisher(keys::robot(robot, "state"))
        .wait()
        .expect("publisher");
    std::thread::spawn(move || {
        let mut seq = first_sequence;
        while running.load(Ordering::Relaxed) {
            seq += 1;
            let st = RobotState {
                sequence: seq,
                stamp_s: seq as f64 * 0.01,
                base_ang_vel_rad_s: [0.0; 3],
                projected_gravity: [0.0, 0.0, -1.0],
                joint_pos_rad: [0.1; NUM_JOINTS],
                joint_vel_rad_s: [0.0; NUM_JOINTS],
            };
            state_pub.put(st.encode()).wait().expect("put");
            if malformed && seq % 10 == 1 {
                let mut bad = st.encode();
                bad.truncate(20);
                state_pub.put(bad).wait().expect("put");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    })
}
