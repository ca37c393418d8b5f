//! Only the learner's weights reach a robot: a real learner signing with a key made by
//! `keyest keygen`, a real worker and robot agent trusting its public key, and a peer on the
//! same Zenoh network putting unsigned, foreign, forged and replayed weights.

use keyest_net::zenoh::Wait;
use keyest_proto::keys;
use keyest_proto::sign::WeightsSigner;
use keyest_proto::wire::WeightsMessage;
use keyest_tests::*;
use std::time::Duration;

const LONG: Duration = Duration::from_secs(120);

fn keygen(dir: &std::path::Path, name: &str) {
    let out = std::process::Command::new(bin("keyest"))
        .args(["keygen", "--out", name])
        .current_dir(dir)
        .output()
        .expect("keyest keygen");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The learner's newest weights message, from its cache.
fn latest(s: &keyest_net::zenoh::Session, run: &str) -> Option<WeightsMessage> {
    let replies = s
        .get(keys::weights_latest(run))
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let r = replies.recv().ok()?;
    WeightsMessage::decode(&r.result().ok()?.payload().to_bytes()).ok()
}

/// `keyest <args>` to its end, in `dir`, with KEYEST_* variables of the caller's shell unset.
fn keyest_output(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(bin("keyest"))
        .args(args)
        .env_remove("KEYEST_TRUSTED_KEYS")
        .env_remove("KEYEST_ALLOW_UNSIGNED_WEIGHTS")
        .current_dir(dir)
        .output()
        .expect("keyest")
}

/// A worker or robot agent given no trusted key refuses to start, naming `--trusted-key` and
/// `keyest keygen`; only the explicit opt-out runs one, and the agent then reports that its
/// weights are not authenticated.
#[test]
fn receivers_without_a_trusted_key_refuse_to_start_unless_told() {
    let dir = scratch("untrusted");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let agent = [
        "agent",
        "--run",
        "u",
        "--id",
        "r9",
        "--connect",
        &ep,
        "--seconds",
        "1",
    ];
    let worker = [
        "worker",
        "--run",
        "u",
        "--id",
        "w9",
        "--connect",
        &ep,
        "--num-envs",
        "1",
    ];
    for args in [&agent[..], &worker[..]] {
        let out = keyest_output(&dir, args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{} started without a key", args[0]);
        for needle in [
            "no trusted key",
            "--trusted-key",
            "keyest keygen",
            "--allow-unsigned-weights",
        ] {
            assert!(err.contains(needle), "{}: {needle:?} not in {err}", args[0]);
        }
    }
    // With the opt-out, by flag and by variable, the agent runs and says so.
    let mut with_flag = agent.to_vec();
    with_flag.push("--allow-unsigned-weights");
    let by_var = std::process::Command::new(bin("keyest"))
        .args(agent)
        .env("KEYEST_ALLOW_UNSIGNED_WEIGHTS", "true")
        .current_dir(&dir)
        .output()
        .expect("keyest");
    for out in [keyest_output(&dir, &with_flag), by_var] {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        assert!(err.contains("not authenticated"), "{err}");
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report JSON");
        assert_eq!(report["weights_authenticated"], false, "{report}");
    }
    // A worker with the opt-out starts and stays up, saying its weights are not authenticated.
    let mut w = worker.to_vec();
    w.push("--allow-unsigned-weights");
    let w: Vec<String> = w[1..].iter().map(|s| s.to_string()).collect();
    let mut proc = Proc::spawn("w9", "worker", &w, &dir);
    wait_for("worker warns", LONG, &[], || {
        proc.log_text().contains("not authenticated").then_some(())
    });
    assert!(proc.is_running(), "{}", proc.log_text());
    proc.terminate(Duration::from_secs(10));
}

#[test]
fn a_robot_runs_only_the_signed_newest_weights_of_its_learner() {
    let run = "trust";
    let dir = scratch(run);
    keygen(&dir, "learner");
    keygen(&dir, "stranger");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut largs = learner_args(run, port, 1000, false);
    largs.extend(["--signing-key", "learner.key"].map(String::from));
    let learner = Proc::spawn("learner", "learner", &largs, &dir);
    let mut wargs = worker_args(run, port, "w0", &dir);
    wargs.extend(["--trusted-key", "learner.pub"].map(String::from));
    let worker = Proc::spawn("w0", "worker", &wargs, &dir);
    let s = listening_session(&endpoint);
    let agent_args: Vec<String> = [
        "--run",
        run,
        "--id",
        "t1",
        "--connect",
        &endpoint,
        "--trusted-key",
        "learner.pub",
    ]
    .map(String::from)
    .to_vec();
    let robot = Proc::spawn("robot", "agent", &agent_args, &dir);
    let procs = [&learner, &worker, &robot];

    let first = wait_for("the learner's signed first version", LONG, &procs, || {
        latest(&s, run).filter(|m| m.signature.is_some())
    });
    wait_for(
        "the robot runs a newer signed version",
        LONG,
        &procs,
        || robot_status(&s, "t1").filter(|st| st["policy_version"].as_u64() > Some(first.version)),
    );

    let put = s
        .declare_publisher(keys::weights(run))
        .wait()
        .expect("publisher");
    let stranger = WeightsSigner::load(&dir.join("stranger.key")).expect("stranger key");
    let st = wait_for(
        "every bad message refused and counted by reason",
        LONG,
        &procs,
        || {
            let current = latest(&s, run)?;
            let mut unsigned = current.clone();
            unsigned.version += 1000;
            unsigned.signature = None;
            let mut foreign = unsigned.clone();
            stranger.sign(&mut foreign);
            let mut forged = current.clone();
            forged.version += 1000;
            for m in [&unsigned, &foreign, &forged, &first] {
                put.put(m.encode()).wait().ok()?;
            }
            let st = robot_status(&s, "t1")?;
            let by = &st["weights_refused_by_reason"];
            let all = ["unsigned", "untrusted_signer", "bad_signature", "replayed"]
                .iter()
                .all(|r| by[r].as_u64() >= Some(1));
            all.then_some(st)
        },
    );
    assert_eq!(st["mode"], "policy", "the loop goes on: {st}");
    assert!(
        st["policy_version"].as_u64() < Some(1000),
        "no forged version runs: {st}"
    );
    // Training goes on under the flood: the robot still follows the learner.
    let v = st["policy_version"].as_u64().unwrap_or(0);
    wait_for("the robot follows the learner on", LONG, &procs, || {
        robot_status(&s, "t1").filter(|st| st["policy_version"].as_u64() > Some(v))
    });
}

fn certs(dir: &std::path::Path, out: &str, roles: &str) {
    certs_with(dir, &["--out", out, "--roles", roles]);
}

fn certs_with(dir: &std::path::Path, args: &[&str]) {
    let o = std::process::Command::new(bin("keyest"))
        .arg("certs")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("keyest certs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn tls_session(
    endpoint: &str,
    zenoh_config: Option<std::path::PathBuf>,
) -> keyest_net::zenoh::Session {
    keyest_net::open(&keyest_net::NetConfig {
        listen: vec![],
        connect: vec![endpoint.to_string()],
        zenoh_config,
        mode: keyest_net::Mode::Peer,
    })
    .expect("open session")
}

/// A learner listening only on the TLS `endpoint`, with the learner's certificate.
fn tls_learner(run: &str, port: u16, endpoint: &str, dir: &std::path::Path) -> Proc {
    let mut largs = learner_args(run, port, 1000, false);
    largs.retain(|a| !a.starts_with("tcp/"));
    let at = largs
        .iter()
        .position(|a| a == "--listen")
        .expect("--listen");
    largs.insert(at + 1, endpoint.to_string());
    largs.extend(["--zenoh-config", "certs/learner.json5"].map(String::from));
    Proc::spawn("learner", "learner", &largs, dir)
}

/// Worker w0 connecting to `endpoint` with the worker's certificate, and `extra` flags.
fn tls_worker(run: &str, port: u16, endpoint: &str, dir: &std::path::Path, extra: &[&str]) -> Proc {
    tls_worker_with(run, port, endpoint, dir, "certs/worker.json5", extra)
}

fn tls_worker_with(
    run: &str,
    port: u16,
    endpoint: &str,
    dir: &std::path::Path,
    zenoh_config: &str,
    extra: &[&str],
) -> Proc {
    let mut wargs = worker_args(run, port, "w0", dir);
    let at = wargs
        .iter()
        .position(|a| a == "--connect")
        .expect("--connect");
    wargs[at + 1] = endpoint.to_string();
    wargs.extend(["--zenoh-config", zenoh_config].map(String::from));
    wargs.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn("w0", "worker", &wargs, dir)
}

/// A client session of the router at `endpoint`, as a role's certificate presents it.
fn client_of(endpoint: &str, zenoh_config: std::path::PathBuf) -> keyest_net::zenoh::Session {
    keyest_net::open(&keyest_net::NetConfig {
        listen: vec![],
        connect: vec![endpoint.to_string()],
        zenoh_config: Some(zenoh_config),
        mode: keyest_net::Mode::Client,
    })
    .expect("open client session")
}

/// The cluster over mutual TLS with certificates from `keyest certs`: a learner and a worker
/// train and a peer of the same CA reads the metrics; a peer with another CA's certificate,
/// and one without TLS, get nothing; a peer certified as other than a worker cannot put
/// chunks (access control).
#[test]
fn mutual_tls_admits_only_peers_certified_by_the_cluster_ca() {
    let run = "mtls";
    let dir = scratch(run);
    certs(&dir, "certs", "learner,worker,observer");
    certs(&dir, "other", "observer");
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let learner = tls_learner(run, port, &endpoint, &dir);
    let worker = tls_worker(run, port, &endpoint, &dir, &[]);

    let observer = tls_session(&endpoint, Some(dir.join("certs/observer.json5")));
    let v = wait_for(
        "training over mutual TLS",
        LONG,
        &[&learner, &worker],
        || policy_version(&observer, run).filter(|v| *v >= 2),
    );
    assert!(v >= 2);
    let stranger = tls_session(&endpoint, Some(dir.join("other/observer.json5")));
    let plain = tls_session(&format!("tcp/127.0.0.1:{port}"), None);
    for _ in 0..4 {
        assert_eq!(
            policy_version(&stranger, run),
            None,
            "another CA's peer is refused"
        );
        assert_eq!(
            policy_version(&plain, run),
            None,
            "a peer without TLS gets nothing"
        );
    }
    // The cluster's own peer still reads on.
    assert!(policy_version(&observer, run).is_some());

    // Access control at the learner: only a worker's certificate may put chunks. The same
    // bytes from a worker-certified peer are counted as malformed; from the observer they
    // never reach the learner.
    let as_worker = tls_session(&endpoint, Some(dir.join("certs/worker.json5")));
    only_workers_chunks_arrive(
        run,
        &observer,
        &as_worker,
        &[&learner, &worker],
        "the observer's chunks were refused by access control before the learner saw them",
    );
}

/// Workers and robot agents with certificates of their own (`keyest certs --workers
/// --agents`): worker w0 trains with its own certificate (the default-deny policy allows all
/// it needs); a peer holding w1's certificate has its chunks counted under w1 but never under
/// w0; a peer holding agent r1's certificate delivers robot r1's telemetry but not robot r2's.
#[test]
fn a_worker_or_agent_with_its_own_certificate_puts_only_its_own_keys() {
    let run = "ownkeys";
    let dir = scratch(run);
    certs_with(
        &dir,
        &[
            "--out",
            "certs",
            "--roles",
            "learner,observer",
            "--workers",
            "w0,w1",
            "--agents",
            "r1,r2",
        ],
    );
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let learner = tls_learner(run, port, &endpoint, &dir);
    let worker = tls_worker_with(run, port, &endpoint, &dir, "certs/worker-w0.json5", &[]);
    let observer = tls_session(&endpoint, Some(dir.join("certs/observer.json5")));
    wait_for(
        "training with a worker's own certificate",
        LONG,
        &[&learner, &worker],
        || policy_version(&observer, run).filter(|v| *v >= 2),
    );

    // Chunks: w1's certificate under w1's id arrive (counted malformed), under w0's never.
    // (The real w0's own chunks may be dropped as stale; only these bytes are `not_a_chunk`.)
    let as_w1 = tls_session(&endpoint, Some(dir.join("certs/worker-w1.json5")));
    let dropped_from = |id: &str| -> Option<u64> {
        query(&observer, run, "dropped")?["by_worker"][id]["not_a_chunk"].as_u64()
    };
    let garbage = &b"not a chunk"[..];
    wait_for(
        "w1's malformed chunks under its own id are counted",
        LONG,
        &[&learner, &worker],
        || {
            for id in ["w1", "w0"] {
                as_w1.put(keys::traj(run, id), garbage).wait().expect("put");
            }
            dropped_from("w1").filter(|n| *n >= 3)
        },
    );
    assert_eq!(
        dropped_from("w0"),
        None,
        "w1's certificate cannot put chunks under w0's id"
    );

    // Telemetry: a subscriber with the observer's certificate, listening; agents r1 and r2
    // connect to it directly.
    let sub_port = free_port();
    let sub_endpoint = format!("tls/127.0.0.1:{sub_port}");
    let subscriber = keyest_net::open(&keyest_net::NetConfig {
        listen: vec![sub_endpoint.clone()],
        connect: vec![],
        zenoh_config: Some(dir.join("certs/observer.json5")),
        mode: keyest_net::Mode::Peer,
    })
    .expect("open subscriber");
    let telemetry = subscriber
        .declare_subscriber("keyest/robot/*/telemetry")
        .wait()
        .expect("subscribe");
    let as_r1 = tls_session(&sub_endpoint, Some(dir.join("certs/agent-r1.json5")));
    let mut seen = std::collections::BTreeMap::<String, u32>::new();
    wait_for(
        "robot r1's telemetry from r1's certificate",
        LONG,
        &[&learner],
        || {
            for robot in ["r1", "r2"] {
                as_r1
                    .put(
                        keys::robot(robot, "telemetry"),
                        format!("from r1 as {robot}"),
                    )
                    .wait()
                    .expect("put");
            }
            while let Ok(Some(s)) = telemetry.try_recv() {
                *seen.entry(s.key_expr().to_string()).or_default() += 1;
            }
            seen.get(&keys::robot("r1", "telemetry"))
                .filter(|n| **n >= 3)
                .copied()
        },
    );
    assert_eq!(
        seen.get(&keys::robot("r2", "telemetry")),
        None,
        "r1's certificate cannot put robot r2's telemetry: {seen:?}"
    );

    // Weights: only the learner's certificate delivers them; a worker's never does.
    let weights = subscriber
        .declare_subscriber(keys::weights(run))
        .wait()
        .expect("subscribe");
    let as_learner = tls_session(&sub_endpoint, Some(dir.join("certs/learner.json5")));
    let w1_here = tls_session(&sub_endpoint, Some(dir.join("certs/worker-w1.json5")));
    let mut from = std::collections::BTreeMap::<String, u32>::new();
    wait_for(
        "weights put with the learner's certificate",
        LONG,
        &[&learner],
        || {
            for (who, s) in [("learner", &as_learner), ("w1", &w1_here)] {
                s.put(keys::weights(run), who).wait().expect("put");
            }
            while let Ok(Some(s)) = weights.try_recv() {
                let who = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                *from.entry(who).or_default() += 1;
            }
            from.get("learner").filter(|n| **n >= 3).copied()
        },
    );
    assert_eq!(
        from.get("w1"),
        None,
        "a worker's certificate cannot deliver weights: {from:?}"
    );
}

/// Puts the same malformed bytes as a chunk from `as_worker` (a worker's certificate) and from
/// `observer` (another role's) until the learner has counted three of the worker's: the
/// observer's must never be counted, access control having refused them on the way.
fn only_workers_chunks_arrive(
    run: &str,
    observer: &keyest_net::zenoh::Session,
    as_worker: &keyest_net::zenoh::Session,
    procs: &[&Proc],
    why: &str,
) {
    let dropped_from = |id: &str| -> Option<u64> {
        query(observer, run, "dropped")?["by_worker"][id]
            .as_object()
            .map(|reasons| reasons.values().filter_map(|n| n.as_u64()).sum())
    };
    let garbage = &b"not a chunk"[..];
    let counted = wait_for(
        "a worker-certified peer's malformed chunk is counted",
        LONG,
        procs,
        || {
            as_worker
                .put(keys::traj(run, "rogue-worker"), garbage)
                .wait()
                .expect("put");
            observer
                .put(keys::traj(run, "rogue-observer"), garbage)
                .wait()
                .expect("put");
            dropped_from("rogue-worker").filter(|n| *n >= 3)
        },
    );
    assert!(counted >= 3);
    assert_eq!(dropped_from("rogue-observer"), None, "{why}");
}

/// A body and status line from `GET path` on `addr` (a bare HTTP/1.1 client).
fn http_get(addr: &str, path: &str) -> Option<(String, String)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    Some((head.lines().next()?.to_string(), body.to_string()))
}

/// The cluster through `keyest router` over mutual TLS: learner and worker reach each other
/// only through routers (the worker's router connected to the learner's); the router's HTTP face answers the metrics with `GET`; `keyest
/// status` finds the worker alive (a container's health check) and fails for an absent one; access control at
/// the router keeps an observer's chunks from the learner.
#[test]
fn a_router_joins_the_roles_serves_metrics_over_http_and_applies_access_control() {
    let run = "routed";
    let dir = scratch(run);
    certs(&dir, "certs", "router,learner,worker,observer");
    let (port, http_port) = (free_port(), free_port());
    let endpoint = format!("tls/127.0.0.1:{port}");
    let http = format!("127.0.0.1:{http_port}");
    let router = Proc::spawn(
        "router",
        "router",
        &[
            "--listen",
            &endpoint,
            "--zenoh-config",
            "certs/router.json5",
            "--http",
            &http,
        ]
        .map(String::from),
        &dir,
    );
    let mut largs = learner_args(run, port, 1000, false);
    let at = largs
        .iter()
        .position(|a| a == "--listen")
        .expect("--listen");
    largs[at] = "--connect".into();
    largs[at + 1] = endpoint.clone();
    largs.extend(["--zenoh-config", "certs/learner.json5", "--mode", "client"].map(String::from));
    let learner = Proc::spawn("learner", "learner", &largs, &dir);
    // The worker joins through a second router connected to the first, as a worker host's
    // router joins the learner host's (docs/deploy.md).
    let far = format!("tls/127.0.0.1:{}", free_port());
    let far_router = Proc::spawn(
        "far-router",
        "router",
        &["--listen", &far, "--connect", &endpoint]
            .map(String::from)
            .into_iter()
            .chain(["--zenoh-config", "certs/router.json5"].map(String::from))
            .collect::<Vec<_>>(),
        &dir,
    );
    let worker = tls_worker(run, port, &far, &dir, &["--mode", "client"]);

    let path = format!("/{}", keys::metrics_item(run, "latest"));
    let version = wait_for(
        "training through two routers, read over HTTP",
        LONG,
        &[&router, &far_router, &learner, &worker],
        || {
            let (status, body) = http_get(&http, &path)?;
            let v: serde_json::Value = serde_json::from_str(&body).ok()?;
            (status.contains("200"))
                .then(|| v["policy_version"].as_u64())
                .flatten()
                .filter(|v| *v >= 2)
        },
    );
    assert!(version >= 2);
    let (status, _) = http_get(&http, "/keyest/routed/nothing-here").expect("HTTP reply");
    assert!(status.contains("404"), "{status}");

    let health = |id: &str| {
        std::process::Command::new(bin("keyest"))
            .args(["status", "--run", run, "--role", "worker", "--id", id])
            .args([
                "--connect",
                &endpoint,
                "--zenoh-config",
                "certs/observer.json5",
            ])
            .current_dir(&dir)
            .output()
            .expect("keyest status")
    };
    let live = health("w0");
    assert!(
        live.status.success(),
        "{}",
        String::from_utf8_lossy(&live.stderr)
    );
    assert!(String::from_utf8_lossy(&live.stdout).contains("worker w0 of routed: alive"));
    let absent = health("w9");
    assert!(!absent.status.success(), "an absent worker fails the check");
    assert!(String::from_utf8_lossy(&absent.stderr).contains("no live worker w9"));

    let observer = client_of(&endpoint, dir.join("certs/observer.json5"));
    let as_worker = client_of(&endpoint, dir.join("certs/worker.json5"));
    only_workers_chunks_arrive(
        run,
        &observer,
        &as_worker,
        &[&router, &learner, &worker],
        "the router's access control refused the observer's chunks",
    );
}
