//! The live view: a Foxglove WebSocket client (the protocol the Foxglove app speaks) connects
//! to a running learner, robot agent and `keyest play`, sees their channels advertised with
//! their schemas, subscribes, and decodes what arrives. A client that vanishes or stops
//! reading costs the others nothing. The loop's deadlines with a client connected are measured
//! by `bench/live_bench.py`, not judged here.

use keyest_record::messages::{FrameTransforms, SceneUpdate};
use keyest_record::Decode;
use keyest_tests::*;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(120);

#[test]
fn foxglove_clients_see_the_learner_the_robot_and_a_play_live() {
    let run = "live";
    let dir = scratch(run);
    let port = free_port();
    let (learner_live, robot_live, play_live) = (free_port(), free_port(), free_port());
    let mut args = learner_args(run, port, 1000, false);
    args.extend(["--foxglove".into(), format!("127.0.0.1:{learner_live}")]);
    let learner = Proc::spawn("learner", "learner", &args, &dir);
    let worker = Proc::spawn("w0", "worker", &worker_args(run, port, "w0", &dir), &dir);
    let robot = Proc::spawn(
        "robot",
        "agent",
        &[
            "--run",
            run,
            "--id",
            "r1",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--allow-unsigned-weights",
            "--foxglove",
            &robot_live.to_string(),
        ]
        .map(String::from),
        &dir,
    );
    let s = listening_session(&format!("tcp/127.0.0.1:{port}"));

    // The learner: each iteration's metrics, JSON with its schema's name.
    let mut metrics = FoxgloveClient::connect(learner_live, LONG);
    metrics.wait_for_channels(&["/metrics"], LONG);
    assert_eq!(
        metrics.channels["/metrics"].1, "json",
        "{:?}",
        metrics.channels
    );
    assert_eq!(metrics.channels["/metrics"].2, "keyest.IterationMetrics");
    metrics.subscribe("/metrics");
    let got = metrics.collect(&["/metrics"], 2, LONG);
    let iterations: Vec<u64> = got
        .iter()
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("metrics JSON");
            v["iteration"].as_u64().expect("an iteration")
        })
        .collect();
    assert!(iterations.windows(2).all(|w| w[1] > w[0]), "{iterations:?}");
    // Every path the training layout plots is a number in the metrics.
    let layout = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/foxglove/training-layout.json");
    let last: serde_json::Value = serde_json::from_slice(&got[got.len() - 1].data).expect("JSON");
    let paths = layout_paths(&layout, "/metrics");
    assert!(paths.len() >= 5, "{paths:?}");
    for p in &paths {
        assert!(
            resolve_path(&last, p).is_some_and(|v| v.is_number()),
            "/metrics{p}"
        );
    }

    // The robot: 100 Hz telemetry. One client vanishes after subscribing and one subscribes
    // and never reads: the first still gets a steady stream and the loop keeps ticking.
    let mut watcher = FoxgloveClient::connect(robot_live, LONG);
    watcher.wait_for_channels(&["/telemetry"], LONG);
    // A viewer may subscribe and nothing else: no publishing, services or parameters.
    assert_eq!(watcher.capabilities.as_deref(), Some(&[][..]));
    watcher.subscribe("/telemetry");
    {
        let mut gone = FoxgloveClient::connect(robot_live, LONG);
        gone.wait_for_channels(&["/telemetry"], LONG);
        gone.subscribe("/telemetry");
    }
    let mut stalled = FoxgloveClient::connect(robot_live, LONG);
    stalled.wait_for_channels(&["/telemetry"], LONG);
    stalled.subscribe("/telemetry");
    let ticks0 = wait_for("the robot driven by the policy", LONG, &[&robot], || {
        robot_status(&s, "r1")
            .filter(|st| st["mode"] == "policy")
            .and_then(|st| st["ticks"].as_u64())
    });
    let got = watcher.collect(&["/telemetry"], 300, LONG);
    let stamps: Vec<f64> = got
        .iter()
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("telemetry JSON");
            assert!(v["joint_target_rad"]
                .as_array()
                .is_some_and(|a| a.len() == 12));
            v["t_s"].as_f64().expect("t_s")
        })
        .collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "out of order");
    // The robot agent's paths of the training layout (inference is a number while the policy
    // drives).
    let driving = got
        .iter()
        .map(|m| serde_json::from_slice::<serde_json::Value>(&m.data).expect("JSON"))
        .find(|v| v["mode"] == "policy")
        .expect("telemetry of the policy driving");
    let paths = layout_paths(&layout, "/telemetry");
    assert!(paths.len() >= 3, "{paths:?}");
    for p in &paths {
        assert!(
            resolve_path(&driving, p).is_some_and(|v| v.is_number()),
            "/telemetry{p}"
        );
    }
    // Wall-clock log times, a tick apart on average.
    let span_s = (got[got.len() - 1].log_time_ns - got[0].log_time_ns) as f64 / 1e9;
    let per_tick_s = span_s / (got.len() - 1) as f64;
    assert!(
        (0.005..0.05).contains(&per_tick_s),
        "{per_tick_s} s per tick"
    );
    let ticks1 = robot_status(&s, "r1")
        .and_then(|st| st["ticks"].as_u64())
        .expect("robot status");
    assert!(ticks1 >= ticks0 + 250, "{ticks0} -> {ticks1}");
    drop(stalled);

    // `keyest play` of the run's weights: the robot drawn (SceneUpdate of its collision shapes
    // per body) and its frames moving (FrameTransforms), Foxglove's typed schemas.
    let weights = dir.join("runs").join(run).join("policy.safetensors");
    wait_for("the run's weights file", LONG, &[&learner, &worker], || {
        weights.exists().then_some(())
    });
    let play_out = dir.join("play.mcap");
    let mut play = Proc::spawn(
        "play",
        "play",
        &[
            "--weights",
            weights.to_str().expect("utf-8"),
            "--seconds",
            "3",
            "--out",
            play_out.to_str().expect("utf-8"),
            "--foxglove",
            &format!("127.0.0.1:{play_live}"),
        ]
        .map(String::from),
        &dir,
    );
    let mut viewer = FoxgloveClient::connect(play_live, LONG);
    viewer.wait_for_channels(&["/tf", "/robot", "/joint_states", "/rewards"], LONG);
    assert_eq!(viewer.channels["/robot"].1, "protobuf");
    assert_eq!(viewer.channels["/robot"].2, "foxglove.SceneUpdate");
    assert_eq!(viewer.channels["/tf"].2, "foxglove.FrameTransforms");
    viewer.subscribe("/robot");
    viewer.subscribe("/tf");
    let got = viewer.collect(&["/robot", "/tf"], 2, LONG);
    let scene = got
        .iter()
        .find(|m| m.topic == "/robot")
        .map(|m| SceneUpdate::decode(&m.data[..]).expect("SceneUpdate"))
        .expect("a scene");
    let tf = got
        .iter()
        .find(|m| m.topic == "/tf")
        .map(|m| FrameTransforms::decode(&m.data[..]).expect("FrameTransforms"))
        .expect("poses");
    assert!(
        scene.entities.len() >= 10,
        "{} bodies",
        scene.entities.len()
    );
    for e in &scene.entities {
        assert!(e.frame_locked);
        assert!(
            tf.transforms.iter().any(|t| t.child_frame_id == e.frame_id),
            "{} has no pose",
            e.frame_id
        );
    }
    let shapes: usize = scene
        .entities
        .iter()
        .map(|e| e.cubes.len() + e.cylinders.len() + e.spheres.len())
        .sum();
    assert!(shapes >= scene.entities.len(), "{shapes} shapes");
    // The play's 3 simulated seconds take 3 s of wall time (held to the clock for the view).
    let status = wait_for("the play's end", LONG, &[], || {
        play.child.try_wait().ok().flatten()
    });
    assert!(status.success(), "{}", play.log_text());
    assert!(mcap_is_finalized(&play_out));
    drop((learner, worker, robot));
}
