//! keyest-tests: multi-process tests of the cluster. The tests start the real `keyest learner`,
//! `keyest worker` and `keyest agent` (the `keyest` binary built by `cargo test --workspace`,
//! found next to the test executable), talk to them over real Zenoh sessions on loopback, and
//! kill and restart them.
//!
//! This library holds the shared plumbing: finding binaries, free ports, child processes that
//! die with the test, and queries of the learner's live metrics.

use keyest_net::zenoh::{self, Wait};
use keyest_net::NetConfig;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A workspace binary from the same target directory as the running test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: run the tests with `cargo test --workspace` (it builds every binary)",
        p.display()
    );
    p
}

/// A loopback port nobody listens on now, never the same twice in this test process (tests
/// run in parallel, and a port handed out is bound by its process only a moment later).
pub fn free_port() -> u16 {
    static GIVEN: std::sync::Mutex<Vec<u16>> = std::sync::Mutex::new(Vec::new());
    let mut given = GIVEN.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind port 0");
        let port = l.local_addr().expect("local addr").port();
        if !given.contains(&port) {
            given.push(port);
            return port;
        }
    }
}

/// A child process killed when dropped; its output goes to `log`.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// Starts `keyest <subcommand> <args>` in `dir`.
    pub fn spawn(name: &str, subcommand: &str, args: &[String], dir: &Path) -> Self {
        let log = dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log).expect("log file");
        let err = out.try_clone().expect("log file");
        let child = Command::new(bin("keyest"))
            .arg(subcommand)
            .args(args)
            .current_dir(dir)
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .expect("spawn");
        Self {
            name: name.to_string(),
            child,
            log,
        }
    }
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    /// Sends SIGTERM and waits up to `limit` for the exit; the exit status, or None if the
    /// process was still running (it is killed then).
    pub fn terminate(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        // SAFETY: kill(2) on our own child's pid with a valid signal number.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = std::time::Instant::now();
        while t0.elapsed() < limit {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.kill();
        None
    }
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A Zenoh session connected to `endpoint`.
pub fn session(endpoint: &str) -> zenoh::Session {
    keyest_net::open(&NetConfig {
        listen: vec![],
        connect: vec![endpoint.to_string()],
        zenoh_config: None,
        mode: keyest_net::Mode::Peer,
    })
    .expect("open session")
}

/// A session connected to `endpoint` that also listens, so that the other peers (learned by
/// gossip) connect to it directly and receive what it publishes.
pub fn listening_session(endpoint: &str) -> zenoh::Session {
    keyest_net::open(&NetConfig {
        // Port 0: Zenoh binds a free port itself, so nothing can take it in between.
        listen: vec!["tcp/127.0.0.1:0".to_string()],
        connect: vec![endpoint.to_string()],
        zenoh_config: None,
        mode: keyest_net::Mode::Peer,
    })
    .expect("open session")
}

/// One metrics item of a learner (`latest`, `history`, `workers`, `dropped`), or `None`.
pub fn query(s: &zenoh::Session, run: &str, item: &str) -> Option<serde_json::Value> {
    let replies = s
        .get(keyest_proto::keys::metrics_item(run, item))
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// The learner's current policy version, if it answers.
pub fn policy_version(s: &zenoh::Session, run: &str) -> Option<u64> {
    query(s, run, "latest")?["policy_version"].as_u64()
}

/// Polls `f` until it returns `Some` or `timeout` passes; panics with `what` and the logs.
pub fn wait_for<T>(
    what: &str,
    timeout: Duration,
    procs: &[&Proc],
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        if start.elapsed() > timeout {
            let logs: Vec<String> = procs
                .iter()
                .map(|p| format!("--- {} ---\n{}", p.name, p.log_text()))
                .collect();
            panic!(
                "timed out after {timeout:?} waiting for {what}\n{}",
                logs.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Learner arguments for a small, fast run.
pub fn learner_args(run: &str, port: u16, iterations: usize, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = [
        "--run",
        run,
        "--listen",
        &format!("tcp/127.0.0.1:{port}"),
        "--iterations",
        &iterations.to_string(),
        "--num-envs",
        "8",
        "--checkpoint-every",
        "2",
        "--runs-dir",
        "runs",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if resume {
        a.push("--resume".into());
    }
    a
}

/// Worker arguments: 4 envs × 48 steps, flat ground, a short wait for the next version.
pub fn worker_args(run: &str, port: u16, id: &str, dir: &Path) -> Vec<String> {
    let cfg = dir.join(format!("{id}.toml"));
    std::fs::write(
        &cfg,
        "num_envs = 4\nsteps_per_chunk = 48\nchunks_per_version = 1\nweights_wait_s = 0.5\nterrain = \"flat\"\n",
    )
    .expect("worker config");
    [
        "--config",
        cfg.to_str().expect("utf-8 path"),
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
    .collect()
}

/// A fresh scratch directory under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("keyest-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// A robot agent's status, if it answers.
pub fn robot_status(s: &zenoh::Session, robot: &str) -> Option<serde_json::Value> {
    let replies = s
        .get(keyest_proto::keys::robot(robot, "status"))
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// A learner and workers started for one test, with a listening session to watch them.
pub struct Cluster {
    pub dir: PathBuf,
    pub port: u16,
    pub run: String,
    pub endpoint: String,
    pub learner: Proc,
    pub workers: Vec<Proc>,
    pub session: zenoh::Session,
}

impl Cluster {
    /// A learner (1000 iterations of 384 samples, checkpoint every 2) and the named workers.
    pub fn start(run: &str, worker_ids: &[&str]) -> Self {
        let dir = scratch(run);
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let learner = Proc::spawn(
            "learner",
            "learner",
            &learner_args(run, port, 1000, false),
            &dir,
        );
        let workers = worker_ids
            .iter()
            .map(|id| Proc::spawn(id, "worker", &worker_args(run, port, id, &dir), &dir))
            .collect();
        let session = listening_session(&endpoint);
        Self {
            dir,
            port,
            run: run.to_string(),
            endpoint,
            learner,
            workers,
            session,
        }
    }

    /// Another worker.
    pub fn spawn_worker(&self, id: &str) -> Proc {
        Proc::spawn(
            id,
            "worker",
            &worker_args(&self.run, self.port, id, &self.dir),
            &self.dir,
        )
    }

    /// A learner resuming the run from its checkpoint.
    pub fn spawn_resumed_learner(&self, name: &str) -> Proc {
        Proc::spawn(
            name,
            "learner",
            &learner_args(&self.run, self.port, 1000, true),
            &self.dir,
        )
    }

    /// Waits until the learner has published at least `version`; returns the version seen.
    pub fn wait_version(&self, version: u64) -> u64 {
        let mut procs: Vec<&Proc> = vec![&self.learner];
        procs.extend(self.workers.iter());
        wait_for(
            &format!("weights version {version}"),
            Duration::from_secs(120),
            &procs,
            || policy_version(&self.session, &self.run).filter(|&v| v >= version),
        )
    }

    /// Chunks of `worker` the learner has accepted.
    pub fn accepted(&self, worker: &str) -> u64 {
        query(&self.session, &self.run, "workers")
            .and_then(|w| w[worker]["chunks_accepted"].as_u64())
            .unwrap_or(0)
    }
}

/// Does the MCAP file at `path` read back whole, with the summary a finished writer leaves?
pub fn mcap_is_finalized(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| matches!(mcap::Summary::read(&b), Ok(Some(_))))
}

/// A Foxglove WebSocket client, as the Foxglove app is one: it connects with the protocol's
/// subprotocol, reads the server's channel advertisements, subscribes, and reads message data
/// (Foxglove's published WebSocket protocol, `foxglove.sdk.v1`).
pub struct FoxgloveClient {
    ws: tungstenite::WebSocket<std::net::TcpStream>,
    /// Advertised channels by topic: (channel id, message encoding, schema name).
    pub channels: std::collections::BTreeMap<String, (u64, String, String)>,
    /// What the server said it lets clients do (`serverInfo`'s capabilities).
    pub capabilities: Option<Vec<String>>,
    subscriptions: std::collections::BTreeMap<u32, String>,
}

/// One message a live server sent.
pub struct LiveMessage {
    pub topic: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

impl FoxgloveClient {
    /// Connects to a live server on loopback, retrying until `limit` (the server may still be
    /// starting).
    pub fn connect(port: u16, limit: Duration) -> Self {
        let until = Instant::now() + limit;
        loop {
            if let Ok(c) = Self::try_connect(port) {
                return c;
            }
            assert!(Instant::now() < until, "no live server on port {port}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn try_connect(port: u16) -> Result<Self, String> {
        use tungstenite::client::IntoClientRequest;
        let stream =
            std::net::TcpStream::connect(("127.0.0.1", port)).map_err(|e| e.to_string())?;
        stream
            .set_read_timeout(Some(Duration::from_millis(500)))
            .map_err(|e| e.to_string())?;
        let mut req = format!("ws://127.0.0.1:{port}/")
            .into_client_request()
            .map_err(|e| e.to_string())?;
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1"),
        );
        let (ws, resp) = tungstenite::client(req, stream).map_err(|e| e.to_string())?;
        let proto = resp
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok());
        if proto != Some("foxglove.sdk.v1") {
            return Err(format!("subprotocol {proto:?}"));
        }
        Ok(Self {
            ws,
            channels: Default::default(),
            capabilities: None,
            subscriptions: Default::default(),
        })
    }

    /// Reads what the server sends until `topics` are all advertised (or `limit`).
    pub fn wait_for_channels(&mut self, topics: &[&str], limit: Duration) {
        let until = Instant::now() + limit;
        while !topics.iter().all(|t| self.channels.contains_key(*t)) {
            assert!(
                Instant::now() < until,
                "channels {topics:?} not advertised; seen {:?}",
                self.channels.keys().collect::<Vec<_>>()
            );
            self.read_one();
        }
    }

    /// Subscribes to an advertised topic.
    pub fn subscribe(&mut self, topic: &str) {
        let (id, _, _) = self.channels[topic];
        let sub = self.subscriptions.len() as u32 + 1;
        self.subscriptions.insert(sub, topic.to_string());
        let msg = serde_json::json!({"op": "subscribe",
            "subscriptions": [{"id": sub, "channelId": id}]});
        self.ws
            .send(tungstenite::Message::Text(msg.to_string().into()))
            .expect("send subscribe");
    }

    /// The next message of a subscription (None after `limit`).
    pub fn next_message(&mut self, limit: Duration) -> Option<LiveMessage> {
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Some(m) = self.read_one() {
                return Some(m);
            }
        }
        None
    }

    /// Messages until each of `topics` has `n` (panics after `limit`).
    pub fn collect(&mut self, topics: &[&str], n: usize, limit: Duration) -> Vec<LiveMessage> {
        let until = Instant::now() + limit;
        let mut got: Vec<LiveMessage> = Vec::new();
        let count = |got: &Vec<LiveMessage>, t: &str| got.iter().filter(|m| m.topic == t).count();
        while !topics.iter().all(|t| count(&got, t) >= n) {
            assert!(
                Instant::now() < until,
                "fewer than {n} messages of {topics:?}: {:?}",
                topics.iter().map(|t| count(&got, t)).collect::<Vec<_>>()
            );
            if let Some(m) = self.read_one() {
                got.push(m);
            }
        }
        got
    }

    /// One frame: advertisements are noted, message data returned.
    fn read_one(&mut self) -> Option<LiveMessage> {
        match self.ws.read() {
            Ok(tungstenite::Message::Text(t)) => {
                let v: serde_json::Value = serde_json::from_str(&t).expect("server JSON");
                if v["op"] == "serverInfo" {
                    self.capabilities = Some(
                        v["capabilities"]
                            .as_array()
                            .into_iter()
                            .flatten()
                            .filter_map(|c| c.as_str().map(String::from))
                            .collect(),
                    );
                }
                if v["op"] == "advertise" {
                    for c in v["channels"].as_array().into_iter().flatten() {
                        self.channels.insert(
                            c["topic"].as_str().unwrap_or_default().to_string(),
                            (
                                c["id"].as_u64().unwrap_or_default(),
                                c["encoding"].as_str().unwrap_or_default().to_string(),
                                c["schemaName"].as_str().unwrap_or_default().to_string(),
                            ),
                        );
                    }
                }
                None
            }
            // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
            Ok(tungstenite::Message::Binary(b)) if b.len() >= 13 && b[0] == 1 => {
                let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
                let log_time_ns = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
                let topic = self.subscriptions.get(&sub)?.clone();
                Some(LiveMessage {
                    topic,
                    log_time_ns,
                    data: b[13..].to_vec(),
                })
            }
            Ok(_) => None,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(e) => panic!("live server connection: {e}"),
        }
    }
}

/// The plot paths of a Foxglove layout file on `topic`, each as the part after the topic
/// (`.field[index]…`).
pub fn layout_paths(layout: &Path, topic: &str) -> Vec<String> {
    let text = std::fs::read_to_string(layout).expect("layout file");
    let v: serde_json::Value = serde_json::from_str(&text).expect("layout JSON");
    let mut out = Vec::new();
    for panel in v["configById"].as_object().expect("configById").values() {
        let paths = panel["paths"].as_array().into_iter().flatten();
        for p in paths.chain(std::iter::once(&panel["xAxisPath"])) {
            if let Some(rest) = p["value"].as_str().and_then(|s| s.strip_prefix(topic)) {
                if rest.starts_with('.') {
                    out.push(rest.to_string());
                }
            }
        }
    }
    out
}

/// A Foxglove message path (`.field.sub[index]`) in a JSON message.
pub fn resolve_path<'a>(v: &'a serde_json::Value, rest: &str) -> Option<&'a serde_json::Value> {
    let mut v = v;
    for part in rest.split('.').filter(|p| !p.is_empty()) {
        let (field, indices) = part.split_once('[').unwrap_or((part, ""));
        v = v.get(field)?;
        for i in indices.split('[').filter(|i| !i.is_empty()) {
            v = v.get(i.trim_end_matches(']').parse::<usize>().ok()?)?;
        }
    }
    Some(v)
}
