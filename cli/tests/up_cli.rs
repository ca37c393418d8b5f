//! `keyest up` fails loudly: a role that cannot start ends the whole command with its error.

use std::process::Command;
use std::time::{Duration, Instant};

/// With an unreadable robot model every role that simulates fails at once; the command exits
/// non-zero within seconds, naming the file, instead of a learner waiting for chunks forever.
#[test]
fn up_with_an_unreadable_robot_model_exits_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("keyest-up-model-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("no-such-model.urdf");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap();
    let t0 = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_keyest"))
        .args([
            "up",
            "--iterations",
            "2",
            "--port",
            &port.to_string(),
            "--runs-dir",
        ])
        .arg(dir.join("runs"))
        .env("KEYEST_MODEL", &missing)
        .output()
        .unwrap();
    let took = t0.elapsed();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("no-such-model.urdf"),
        "the error names the file: {stderr}"
    );
    assert!(took < Duration::from_secs(60), "took {took:?}");
}

/// A flag that contradicts the training config is refused, naming both, not silently ignored.
#[test]
fn up_refuses_a_variant_its_training_config_contradicts() {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/key2-cpu.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_keyest"))
        .args(["up", "--train-config", config, "--variant", "FullEst"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("FullEst") && stderr.contains("Key2") && stderr.contains("key2-cpu.toml"),
        "{stderr}"
    );
}
