//! The cluster end to end: real `learner` and `actor-worker` processes on loopback.

use keyest_net::zenoh::Wait;
use keyest_proto::keys;
use keyest_proto::wire::{TrajectoryChunk, WeightsMessage, HISTORY_BEFORE};
use keyest_proto::{frame, privileged, NUM_JOINTS};
use keyest_tests::*;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(120);

/// Two workers train three iterations (metrics answer meanwhile); a killed worker leaves
/// training going and a late joiner gets the current weights and contributes; the learner
/// killed and restarted with --resume continues from its checkpoint while the same workers,
/// never restarted, carry on.
#[test]
fn cluster_trains_survives_worker_and_learner_loss() {
    let mut c = Cluster::start("churn", &["w0", "w1"]);
    let run = c.run.clone();
    let v = c.wait_version(3);
    let history = query(&c.session, &run, "history").expect("history answers during training");
    assert!(
        history.as_array().is_some_and(|h| h.len() >= 3),
        "{history}"
    );
    assert!(c.accepted("w0") > 0 && c.accepted("w1") > 0);

    // A worker dies: training goes on with the other one.
    c.workers[1].kill();
    wait_for("learner notices w1 left", LONG, &[&c.learner], || {
        query(&c.session, &run, "workers").filter(|w| w["w1"]["alive"] == false)
    });
    c.wait_version(v + 2);

    // A late joiner receives the current weights and its chunks are accepted.
    let w2 = c.spawn_worker("w2");
    wait_for(
        "late joiner w2 contributes",
        LONG,
        &[&c.learner, &w2],
        || (c.accepted("w2") > 0).then_some(()),
    );

    // The learner dies and restarts from its checkpoint; w0 and w2 keep running.
    let before = policy_version(&c.session, &run).expect("version");
    c.learner.kill();
    let latest = c.dir.join("runs").join(&run).join("checkpoints/latest");
    let ck = std::fs::read_to_string(latest).expect("a checkpoint was written");
    let ck_iter: u64 = ck
        .trim()
        .trim_start_matches("iter-")
        .parse()
        .expect("iter-N");
    assert!(
        ck_iter >= 2 && ck_iter <= before,
        "checkpoint {ck_iter}, version {before}"
    );
    c.learner = c.spawn_resumed_learner("learner2");
    let resumed = wait_for("restarted learner answers", LONG, &[&c.learner], || {
        policy_version(&c.session, &run)
    });
    assert!(
        resumed >= ck_iter,
        "resumed at {resumed}, checkpoint {ck_iter}"
    );
    let h = query(&c.session, &run, "history").expect("history");
    assert!(
        h.as_array().is_some_and(|h| h.len() as u64 >= ck_iter),
        "history restored"
    );
    // Accepted counts restart with the new learner: these are the resumed session's.
    wait_for(
        "resumed learner trains on the old workers",
        LONG,
        &[&c.learner, &w2],
        || {
            (policy_version(&c.session, &run)? >= resumed + 2
                && c.accepted("w0") > 0
                && c.accepted("w2") > 0)
                .then_some(())
        },
    );
    assert!(
        c.learner.log_text().contains("resumed"),
        "{}",
        c.learner.log_text()
    );
}

fn valid_chunk(session_id: u64, version: u64) -> TrajectoryChunk {
    let (n, t) = (1, 2);
    TrajectoryChunk {
        worker_id: "evil".into(),
        sequence: 0,
        learner_session: session_id,
        policy_version: version,
        num_envs: n,
        num_steps: t,
        log_std: vec![0.0; NUM_JOINTS],
        history_before: vec![0.0; n * HISTORY_BEFORE * frame::DIM],
        frames: vec![0.0; (t + 1) * n * frame::DIM],
        privileged: vec![0.0; (t + 1) * n * privileged::DIM],
        actions: vec![0.0; t * n * NUM_JOINTS],
        action_means: vec![0.0; t * n * NUM_JOINTS],
        log_probs: vec![0.0; t * n],
        rewards: vec![0.0; t * n],
        terminated: vec![false; t * n],
        truncated: vec![false; t * n],
        episodes: vec![],
    }
}

/// Malformed chunks (truncated, wrong version, NaN, oversized), chunks of another learner
/// session and stale chunks are each counted by reason, and the learner keeps training;
/// malformed weights are refused by a worker, which keeps working on the good ones.
#[test]
fn malformed_and_stale_messages_are_counted_and_nothing_crashes() {
    let c = Cluster::start("malformed", &["w0", "w1"]);
    let (run, s) = (c.run.as_str(), &c.session);
    c.wait_version(2);
    // The learner's session id, from its weights cache.
    let replies = s
        .get(keys::weights_latest(run))
        .timeout(Duration::from_secs(5))
        .wait()
        .expect("get");
    let reply = replies.recv().expect("weights cache answers");
    let w = WeightsMessage::decode(&reply.result().expect("ok").payload().to_bytes())
        .expect("valid weights");

    let evil = s
        .declare_publisher(keys::traj(run, "evil"))
        .congestion_control(keyest_net::zenoh::qos::CongestionControl::Block)
        .wait()
        .expect("publisher");
    let good = valid_chunk(w.learner_session, w.version).encode();
    let mut wrong_version = good.clone();
    wrong_version[4] = 99;
    let mut nan = valid_chunk(w.learner_session, w.version);
    nan.frames[5] = f32::NAN;
    let mut oversized = good.clone();
    let at = 8 + 2 + "evil".len() + 24;
    oversized[at..at + 4].copy_from_slice(&100_000u32.to_le_bytes());
    let other_session = valid_chunk(w.learner_session ^ 1, w.version).encode();
    let stale = valid_chunk(w.learner_session, 0).encode();
    let future = valid_chunk(w.learner_session, w.version + 100).encode();
    // Each bad message with the reason it must be counted under; one is sent again while its
    // count is missing (a worker's chunks beyond a few queued count as a flood instead).
    let bad: Vec<(&str, Vec<u8>)> = vec![
        ("truncated", good[..good.len() / 2].to_vec()),
        ("wrong_version", wrong_version),
        ("non_finite", nan.encode()),
        ("implausible", oversized),
        ("other_session", other_session),
        ("stale", stale),
        ("future_version", future),
        ("not_a_chunk", b"not a chunk at all".to_vec()),
    ];
    // Garbage on the weights key: every worker must refuse it and keep going.
    let weights_pub = s
        .declare_publisher(keys::weights(run))
        .wait()
        .expect("publisher");
    // A version ahead of the learner's, so that it is no replay and reaches the hash check.
    let mut ahead = w.clone();
    ahead.version += 1_000_000;
    let mut bad_weights = ahead.encode();
    // The file's last byte (the message ends with the signature kind).
    let last = bad_weights.len() - 2;
    bad_weights[last] ^= 0xFF;
    let w0 = &c.workers[0];
    wait_for("a worker refuses the bad weights", LONG, &[w0], || {
        weights_pub.put(bad_weights.clone()).wait().expect("put");
        std::thread::sleep(Duration::from_millis(400));
        w0.log_text().contains("weights refused").then_some(())
    });

    let dropped = wait_for("every bad chunk counted", LONG, &[&c.learner], || {
        let d = query(s, run, "dropped")?;
        let e = d["by_worker"]["evil"].clone();
        let missing: Vec<&(&str, Vec<u8>)> = bad
            .iter()
            .filter(|(reason, _)| e[*reason].as_u64().unwrap_or(0) == 0)
            .collect();
        for (_, bytes) in &missing {
            evil.put(bytes.clone()).wait().expect("put");
            std::thread::sleep(Duration::from_millis(50));
        }
        missing.is_empty().then_some(d)
    });
    let after = policy_version(s, run).expect("learner still answers");
    c.wait_version(after + 2);
    // Nothing bad reached the policy: the evil worker contributed no samples.
    assert_eq!(c.accepted("evil"), 0, "{dropped}");
    assert!(w0.log_text().contains("sha256"), "{}", w0.log_text());
}

/// SIGTERM ends the learner within 10 s with exit 0, a loadable checkpoint of the iteration it
/// reached and a finalized metrics MCAP, which a resumed learner leaves alone; a worker ends
/// likewise and the learner sees it leave.
#[test]
fn sigterm_ends_the_learner_and_a_worker_cleanly() {
    let dir = scratch("sigterm");
    let port = free_port();
    let run = "sigterm";
    let mut args = learner_args(run, port, 1000, false);
    // Checkpoints only on the way out: the one found afterwards is the stop's.
    let at = args
        .iter()
        .position(|a| a == "--checkpoint-every")
        .expect("flag");
    args[at + 1] = "1000".into();
    let mut learner = Proc::spawn("learner", "learner", &args, &dir);
    let mut worker = Proc::spawn("w0", "worker", &worker_args(run, port, "w0", &dir), &dir);
    let s = listening_session(&format!("tcp/127.0.0.1:{port}"));
    wait_for("three iterations", LONG, &[&learner, &worker], || {
        policy_version(&s, run).filter(|&v| v >= 3)
    });
    let status = worker.terminate(Duration::from_secs(10));
    assert!(
        status.is_some_and(|s| s.success()),
        "worker: {status:?}\n{}",
        worker.log_text()
    );
    wait_for("learner sees the worker leave", LONG, &[&learner], || {
        query(&s, run, "workers").filter(|w| w["w0"]["alive"] == false)
    });
    let status = learner.terminate(Duration::from_secs(10));
    assert!(
        status.is_some_and(|s| s.success()),
        "learner: {status:?}\n{}",
        learner.log_text()
    );
    let run_dir = dir.join("runs").join(run);
    let last = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .expect("metrics")
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|m| m["iteration"].as_u64())
        .max()
        .expect("an iteration");
    let latest = std::fs::read_to_string(run_dir.join("checkpoints/latest")).expect("checkpoint");
    assert_eq!(latest.trim(), format!("iter-{last:06}"));
    assert!(run_dir
        .join("checkpoints")
        .join(latest.trim())
        .join("policy.safetensors")
        .exists());
    assert!(mcap_is_finalized(&run_dir.join("metrics.mcap")));
    // The checkpoint loads: a learner resumes from it.
    // `--resume auto` finds it and says so.
    let mut args = learner_args(run, port, last as usize + 1, false);
    args.extend(["--resume".to_string(), "auto".to_string()]);
    let mut resumed = Proc::spawn("resumed", "learner", &args, &dir);
    wait_for("the resumed learner starts", LONG, &[], || {
        let log = resumed.log_text();
        (log.contains("continuing from") && log.contains("resumed")).then_some(())
    });
    // It records beside the first learner's metrics, which stay whole.
    wait_for("the resumed learner's recording", LONG, &[&resumed], || {
        run_dir
            .join(format!("metrics-from-{last:06}.mcap"))
            .exists()
            .then_some(())
    });
    assert!(mcap_is_finalized(&run_dir.join("metrics.mcap")));
    resumed.kill();
}

/// A learner that receives no chunk says so instead of waiting mute, naming the workers it saw;
/// `--resume auto` with no checkpoint starts it fresh.
#[test]
fn a_learner_without_chunks_says_so() {
    let dir = scratch("silence");
    let port = free_port();
    std::fs::write(dir.join("learner.toml"), "silence_warn_s = 1.0\n").expect("config");
    // `--resume auto` without a checkpoint starts fresh, and says so.
    let mut args = learner_args("silence", port, 10, false);
    args.extend(["--config", "learner.toml", "--resume", "auto"].map(String::from));
    let learner = Proc::spawn("learner", "learner", &args, &dir);
    wait_for("the silence warning", LONG, &[&learner], || {
        let log = learner.log_text();
        (log.contains("starting fresh")
            && log.contains("no chunk for")
            && log.contains("workers seen: none"))
        .then_some(())
    });
}

/// A peer sending chunks as fast as it can, under its own id and under hundreds of invented
/// ones, does not starve an honest worker: the learner keeps training on the honest chunks,
/// counts the flood (`flood`, `too_many_workers`) and keeps its books bounded.
#[test]
fn a_flooding_peer_does_not_starve_an_honest_worker() {
    let c = Cluster::start("flood", &["w0"]);
    let (run, s) = (c.run.clone(), &c.session);
    let v0 = c.wait_version(1);
    let before = c.accepted("w0");
    let flooding = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let flooder = {
        let (flooding, endpoint, run) = (flooding.clone(), c.endpoint.clone(), run.clone());
        std::thread::spawn(move || {
            let s = session(&endpoint);
            let junk = vec![0u8; 256 * 1024];
            let mut k = 0u64;
            while flooding.load(std::sync::atomic::Ordering::Relaxed) {
                // Mostly one id as fast as possible, and a stream of invented ones.
                let id = if k.is_multiple_of(4) {
                    format!("ghost{k}")
                } else {
                    "evil".to_string()
                };
                let _ = s.put(keys::traj(&run, &id), junk.as_slice()).wait();
                k += 1;
            }
            k
        })
    };
    let v = wait_for(
        "training goes on under the flood",
        LONG,
        &[&c.learner],
        || policy_version(s, &run).filter(|v| *v >= v0 + 3),
    );
    flooding.store(false, std::sync::atomic::Ordering::Relaxed);
    let sent = flooder.join().expect("flooder");
    assert!(
        c.accepted("w0") > before,
        "the honest worker's chunks are accepted"
    );
    let d = query(s, &run, "dropped").expect("dropped answers");
    let workers = query(s, &run, "workers").expect("workers answer");
    let n = workers.as_object().map_or(0, |w| w.len());
    assert!(n <= 256 + 2, "bounded books: {n} workers");
    let flood = d["by_worker"]["evil"]["flood"].as_u64().unwrap_or(0);
    let unattributed = d["unattributed"]["too_many_workers"].as_u64().unwrap_or(0);
    assert!(sent > 300, "the flooder sent {sent}");
    assert!(
        flood > 0 && unattributed > 0,
        "the flood is counted: {d} (sent {sent}, reached v{v})"
    );
}
