//! The curricula on the cluster: `keyest up` (a learner and a worker over Zenoh on loopback)
//! moves the randomization and command curricula along the path `keyest train` takes with the
//! same configs and seed, and a resumed cluster run continues from its checkpointed scales.
//!
//! The difference allowed, and why: a raise reaches the cluster's envs with the next weights
//! version, and a chunk already being collected under the previous one still runs at the old
//! scales (the learner counts only episodes run at the current ones), so each raise may come
//! up to two iterations later than in `keyest train`, never earlier.

use std::path::{Path, PathBuf};
use std::process::Command;

const ITERATIONS: usize = 8;

fn keyest(dir: &Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_keyest"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("keyest runs");
    assert!(
        out.status.success(),
        "keyest {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// 5-step episodes on flat ground (every 16-step iteration ends episodes in every env), and
/// both curricula raised by half whenever four episodes at the current scale end; the command
/// curriculum also needs tracking that a standing robot gives only at the zero command.
fn write_configs(dir: &Path) -> (PathBuf, PathBuf) {
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/key2-cpu.toml");
    let train = dir.join("train.toml");
    std::fs::write(
        &train,
        format!(
            r#"extends = "{base}"
seed = 3
checkpoint_every = 2

[network]
encoder_hidden = [32]
decoder_hidden = [16]
backbone_hidden = [32]
critic_hidden = [32]
latent_dim = 4

[ppo]
num_envs = 8
steps_per_env = 16
learning_epochs = 1
mini_batches = 2

[randomization_curriculum]
enabled = true
initial_scale = 0.0
step = 0.5
raise_at_episode_s = 0.04
min_episodes = 4

[command_curriculum]
enabled = true
initial_scale = 0.0
step = 0.5
raise_at_episode_s = 0.04
raise_below_rms_error_m_s = 0.15
min_episodes = 4
"#
        ),
    )
    .expect("train config");
    let sim = dir.join("sim.toml");
    std::fs::write(
        &sim,
        "[terrain]\nkind = \"flat\"\n\n[episode]\nlength_s = 0.05\n",
    )
    .expect("sim config");
    (train, sim)
}

/// (randomization, command) scale of each metrics row of a run.
fn scales(run_dir: &Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).expect("metrics.jsonl");
    text.lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("a JSON row");
            let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {l}"));
            (f("randomization_scale"), f("command_scale"))
        })
        .collect()
}

/// The row index at which each new value first appears: [(value, row)].
fn raises(path: &[f64]) -> Vec<(f64, usize)> {
    let mut out: Vec<(f64, usize)> = Vec::new();
    for (i, &v) in path.iter().enumerate() {
        if out.last().is_none_or(|&(last, _)| last != v) {
            out.push((v, i));
        }
    }
    out
}

#[test]
fn the_cluster_moves_the_curricula_as_keyest_train_does() {
    let dir = std::env::temp_dir().join(format!("keyest-curricula-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (train, sim) = write_configs(&dir);
    let (train, sim) = (train.to_str().unwrap(), sim.to_str().unwrap());
    let iterations = ITERATIONS.to_string();
    let common = [
        "--train-config",
        train,
        "--sim-config",
        sim,
        "--runs-dir",
        "runs",
    ];
    keyest(
        &dir,
        &[
            &["train", "--run", "alone", "--iterations", &iterations][..],
            &common,
        ]
        .concat(),
    );
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
        .to_string();
    let up = |iterations: &str, resume: bool| {
        let mut args = vec![
            "up",
            "--run",
            "cluster",
            "--workers",
            "1",
            "--envs-per-worker",
            "8",
            "--no-robot",
            "--port",
            &port,
            "--iterations",
            iterations,
        ];
        args.extend(common);
        if resume {
            args.push("--resume");
        }
        keyest(&dir, &args);
    };
    up(&iterations, false);

    let alone = scales(&dir.join("runs/alone"));
    let cluster = scales(&dir.join("runs/cluster"));
    eprintln!("keyest train {alone:?}\ncluster {cluster:?}");
    assert_eq!(alone.len(), ITERATIONS);
    assert_eq!(cluster.len(), ITERATIONS);
    for (what, pick) in [
        (
            "randomization",
            (|s: &(f64, f64)| s.0) as fn(&(f64, f64)) -> f64,
        ),
        ("commands", |s: &(f64, f64)| s.1),
    ] {
        let a: Vec<f64> = alone.iter().map(pick).collect();
        let c: Vec<f64> = cluster.iter().map(pick).collect();
        let (ra, rc) = (raises(&a), raises(&c));
        let values = |r: &[(f64, usize)]| r.iter().map(|x| x.0).collect::<Vec<_>>();
        assert_eq!(
            values(&ra),
            values(&rc),
            "{what}: keyest train {a:?}, cluster {c:?}"
        );
        assert!(ra.len() >= 2, "{what} never raised in keyest train: {a:?}");
        for ((_, at_a), (v, at_c)) in ra.iter().zip(&rc) {
            assert!(
                *at_c >= *at_a && *at_c <= at_a + 2,
                "{what} reached {v} at row {at_c} on the cluster, {at_a} in keyest train: \
                 {a:?} / {c:?}"
            );
        }
    }
    // Both reached the full randomization; the commands held at half (a standing robot does
    // not track them), as in keyest train.
    assert_eq!(cluster.last(), Some(&(1.0, 0.5)), "{cluster:?}");

    // Resumed, the cluster continues from the checkpointed scales instead of starting over.
    up(&(ITERATIONS + 2).to_string(), true);
    let resumed = scales(&dir.join("runs/cluster"));
    assert_eq!(resumed.len(), ITERATIONS + 2, "{resumed:?}");
    assert_eq!(resumed[ITERATIONS], (1.0, 0.5), "{resumed:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
