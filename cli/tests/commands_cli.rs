//! The `keyest` command's conventions: every subcommand documents itself, and every setting
//! follows one precedence (flag > KEYEST_* variable > config file > default), seen through
//! `--print-config`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SUBCOMMANDS: [&str; 17] = [
    "up", "train", "learner", "worker", "agent", "router", "metrics", "status", "sim", "play",
    "export", "eval", "saliency", "probe", "compare", "keygen", "certs",
];

/// `keyest` with none of the caller's KEYEST_* variables.
fn keyest() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_keyest"));
    for (k, _) in std::env::vars() {
        if k.starts_with("KEYEST_") {
            c.env_remove(k);
        }
    }
    c
}

fn stdout(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("keyest-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The resolved worker config as TOML.
fn worker_config(config: &Path, env: &[(&str, &str)], flags: &[&str]) -> toml::Table {
    let mut c = keyest();
    c.args(["worker", "--print-config", "--config"])
        .arg(config)
        .args(flags);
    for (k, v) in env {
        c.env(k, v);
    }
    toml::from_str(&stdout(&c.output().unwrap())).unwrap()
}

#[test]
fn every_subcommand_has_help_and_the_command_a_version() {
    for sub in SUBCOMMANDS {
        let text = stdout(&keyest().args([sub, "--help"]).output().unwrap());
        assert!(
            text.contains(&format!("Usage: keyest {sub}")),
            "{sub}: {text}"
        );
        // Every flag says what it does: beside it (short help) or on the next line (long).
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let Some(flag) = line.trim_start().strip_prefix("--") else {
                continue;
            };
            let beside = flag
                .split_once("  ")
                .map(|(_, d)| d.trim())
                .is_some_and(|d| !d.is_empty() && !d.starts_with('['));
            let below = lines.get(i + 1).is_some_and(|n| {
                n.starts_with("          ") && !n.trim().is_empty() && !n.trim().starts_with('[')
            });
            assert!(beside || below, "{sub}: {line:?} has no help");
        }
    }
    let v = stdout(&keyest().arg("--version").output().unwrap());
    assert!(v.starts_with("keyest "), "{v}");
}

#[test]
fn a_flag_beats_its_variable_which_beats_the_config_file() {
    let dir = scratch("precedence");
    let file = dir.join("worker.toml");
    std::fs::write(
        &file,
        "run = \"from-file\"\nseed = 5\nnum_envs = 8\n[net]\nconnect = [\"tcp/10.0.0.1:7447\"]\n",
    )
    .unwrap();
    // The file over the defaults.
    let c = worker_config(&file, &[], &[]);
    assert_eq!(c["run"].as_str(), Some("from-file"));
    assert_eq!(c["seed"].as_integer(), Some(5));
    assert_eq!(c["worker_id"].as_str(), Some("worker-0"), "default kept");
    // A variable over the file.
    let env = [
        ("KEYEST_RUN", "from-env"),
        ("KEYEST_ZENOH_CONNECT", "tcp/10.0.0.2:1,tcp/10.0.0.3:2"),
    ];
    let c = worker_config(&file, &env, &[]);
    assert_eq!(c["run"].as_str(), Some("from-env"));
    assert_eq!(
        c["seed"].as_integer(),
        Some(5),
        "the file's, no variable set"
    );
    let connect: Vec<&str> = c["net"]["connect"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert_eq!(connect, ["tcp/10.0.0.2:1", "tcp/10.0.0.3:2"]);
    // A flag over the variable.
    let c = worker_config(&file, &env, &["--run", "from-flag", "--seed", "9"]);
    assert_eq!(c["run"].as_str(), Some("from-flag"));
    assert_eq!(c["seed"].as_integer(), Some(9));
}

#[test]
fn the_learner_resolves_its_training_config_and_refuses_contradictions() {
    let train = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/key2-cpu.toml");
    let out = keyest()
        .args(["learner", "--print-config", "--train-config", train])
        .args(["--iterations", "7", "--run", "r9"])
        .output()
        .unwrap();
    let c: toml::Table = toml::from_str(&stdout(&out)).unwrap();
    assert_eq!(c["service"]["run"].as_str(), Some("r9"));
    assert_eq!(c["train"]["iterations"].as_integer(), Some(7));
    assert_eq!(c["train"]["variant"].as_str(), Some("Key2"));
    // A preset beside a training config would be ignored: refused instead.
    let out = keyest()
        .args(["learner", "--train-config", train, "--preset", "paper"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--preset") && err.contains("key2-cpu.toml"),
        "{err}"
    );
}

#[test]
fn a_learner_behind_a_router_listens_nowhere_unless_told() {
    let learner = |extra: &[&str]| -> toml::Table {
        let out = keyest()
            .args(["learner", "--print-config"])
            .args(extra)
            .output()
            .unwrap();
        toml::from_str(&stdout(&out)).unwrap()
    };
    let net = |c: &toml::Table, k: &str| -> toml::Value { c["service"]["net"][k].clone() };
    let alone = learner(&[]);
    assert_eq!(net(&alone, "mode").as_str(), Some("peer"));
    assert_eq!(
        net(&alone, "listen").as_array().map(|a| a.len()),
        Some(1),
        "on its own a learner listens on loopback"
    );
    let routed = learner(&[
        "--connect",
        "tls/router:7447",
        "--mode",
        "client",
        "--device",
        "cuda",
    ]);
    assert_eq!(net(&routed, "mode").as_str(), Some("client"));
    assert_eq!(net(&routed, "listen").as_array().map(|a| a.len()), Some(0));
    assert_eq!(routed["service"]["device"].as_str(), Some("cuda"));
    let both = learner(&[
        "--connect",
        "tls/router:7447",
        "--listen",
        "tls/0.0.0.0:7448",
    ]);
    assert_eq!(
        net(&both, "listen").as_array().and_then(|a| a[0].as_str()),
        Some("tls/0.0.0.0:7448")
    );
}

#[test]
fn a_broken_config_file_is_named_with_what_is_wrong() {
    let dir = scratch("broken");
    let file = dir.join("agent.toml");
    std::fs::write(&file, "run = \"a\"\nrate_hz = \"fast\"\n").unwrap();
    let out = keyest()
        .args(["agent", "--print-config", "--config"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("agent.toml") && err.contains("rate_hz"),
        "{err}"
    );
    // An unknown enum value names the ones there are.
    let out = keyest()
        .args(["worker", "--terrain", "ice", "--print-config"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("ice") && err.contains("eval_stairs"), "{err}");
}

/// A scaled container's worker takes its id from the host name and a seed from the id, so
/// replicas of one service differ; a given --seed still wins.
#[test]
fn a_worker_takes_its_id_and_seed_from_the_host_name() {
    let print = |host: &str, extra: &[&str]| -> toml::Table {
        let out = keyest()
            .args(["worker", "--id-from-hostname", "--print-config"])
            .args(extra)
            .env("HOSTNAME", host)
            .output()
            .unwrap();
        toml::from_str(&stdout(&out)).unwrap()
    };
    let a = print("58cc903e5004", &[]);
    let b = print("host.with.dots", &[]);
    assert_eq!(a["worker_id"].as_str(), Some("58cc903e5004"));
    assert_eq!(b["worker_id"].as_str(), Some("host-with-dots"));
    assert_ne!(a["seed"], b["seed"]);
    assert_eq!(print("x", &["--seed", "3"])["seed"].as_integer(), Some(3));
}

/// The compose deployment's Zenoh configs (`deploy/zenoh/`) are what `keyest certs` writes
/// for its roles: regenerate them with the command below when access control changes.
#[test]
fn the_shipped_zenoh_configs_are_what_keyest_certs_writes() {
    let dir = scratch("zenoh-configs");
    let roles = "router,learner,worker,agent,operator";
    let out = keyest()
        .args(["certs", "--configs-only", "--out"])
        .arg(&dir)
        .args(["--roles", roles, "--config-dir", "/secrets/certs"])
        .output()
        .unwrap();
    stdout(&out);
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
    for role in roles.split(',') {
        let name = format!("{role}.json5");
        let want = std::fs::read_to_string(dir.join(&name)).unwrap();
        let got = std::fs::read_to_string(shipped.join(&name)).unwrap();
        assert_eq!(
            got, want,
            "deploy/zenoh/{name} is stale: rm -r deploy/zenoh && keyest certs --configs-only \
             --out deploy/zenoh --roles {roles} --config-dir /secrets/certs"
        );
    }
    // Only the configs: no certificate or key is written.
    assert!(!dir.join("ca.pem").exists() && !dir.join("worker.key").exists());
}

/// The repository's root (the models live there).
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn a_model_directory_stands_for_its_newest_checkpoint_and_its_simulator_config() {
    let dir = scratch("model-dir");
    let model = repo().join("models/key2-recipe");
    let latest = std::fs::read_to_string(model.join("checkpoint/latest")).unwrap();
    let onnx = dir.join("actor.onnx");
    let out = stdout(
        &keyest()
            .arg("export")
            .arg("--model")
            .arg(&model)
            .arg("--onnx")
            .arg(&onnx)
            .output()
            .unwrap(),
    );
    assert!(onnx.is_file(), "{out}");
    let v: u64 = latest.trim().trim_start_matches("iter-").parse().unwrap();
    assert!(out.contains(&format!("v{v}")), "{out}");
    // A checkpoint's file finds the model's sim.toml two folders up: the play runs (its
    // control constants are checked against that config).
    let weights = model
        .join("checkpoint")
        .join(latest.trim())
        .join("policy.safetensors");
    let out = stdout(
        &keyest()
            .arg("play")
            .arg("--weights")
            .arg(&weights)
            .args(["--seconds", "0.5", "--out"])
            .arg(dir.join("p.mcap"))
            .output()
            .unwrap(),
    );
    assert!(out.contains("key2-recipe/sim.toml"), "{out}");
    // What is not a model says so, naming it; both flags at once are refused.
    let bad = keyest()
        .args(["eval", "--model"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("is it a model directory"), "{err}");
    let both = keyest()
        .args(["eval", "--model"])
        .arg(&model)
        .arg("--weights")
        .arg(&weights)
        .output()
        .unwrap();
    assert!(!both.status.success());
    // A simulator config the weights were not trained for fails before any wait for a viewer.
    let wrong = keyest()
        .args(["play", "--model"])
        .arg(&model)
        .arg("--sim-config")
        .arg(repo().join("configs/flat-tracking.toml"))
        .args(["--foxglove", "0", "--seconds", "0.5", "--out"])
        .arg(dir.join("q.mcap"))
        .output()
        .unwrap();
    assert!(!wrong.status.success());
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(err.contains("control constants differ"), "{err}");
}
