//! The comparison trains for real (1 iteration, 8 envs), evaluates, and on a re-run redoes only
//! what is missing.

use keyest_analysis::compare::{run_name, CompareJob, SaliencyConfig};
use keyest_analysis::protocol::EvalConfig;
use keyest_learner::{Preset, TrainConfig};
use keyest_policy::Variant;
use keyest_sim::config::{SimConfig, TerrainKind};
use std::time::SystemTime;

fn job(out: &std::path::Path) -> CompareJob {
    let mut train = TrainConfig::preset(Preset::Cpu, Variant::Key2);
    train.ppo.num_envs = 8;
    train.ppo.steps_per_env = 8;
    train.ppo.mini_batches = 2;
    train.checkpoint_every = 1;
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    CompareJob {
        out_dir: out.to_path_buf(),
        variants: vec![Variant::Key2, Variant::FullEst],
        seeds: vec![0],
        iterations: 1,
        train,
        sim,
        eval: EvalConfig {
            num_envs: 4,
            tracking_commands: 4,
            tracking_duration_s: 0.3,
            template_trials: 1,
            traversal_trials: 1,
            traversal_time_limit_s: 0.3,
            ..Default::default()
        },
        saliency: SaliencyConfig {
            samples: 16,
            num_envs: 4,
            steps: 5,
            seed: 1,
        },
        device: Default::default(),
    }
}

fn mtime(p: &std::path::Path) -> SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

#[test]
fn comparison_resumes_without_redoing_finished_work() {
    let dir = std::env::temp_dir().join(format!("keyest-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let j = job(&dir);
    let first = j.run(|_| {}).unwrap();
    let names = [run_name(Variant::Key2, 0), run_name(Variant::FullEst, 0)];
    assert_eq!(first.trained, names);
    assert_eq!(first.evaluated, names);
    assert_eq!(first.saliency, vec![names[1].clone()]);
    assert!(first.table_markdown.contains("| Key2 | FullEst |"));
    assert!(first.table_markdown.contains("TSR_stairs"));
    let runs = dir.join("runs");
    let weights = runs.join(&names[0]).join("policy.safetensors");
    let eval0 = runs.join(&names[0]).join("eval.json");
    let (w_time, e_time) = (mtime(&weights), mtime(&eval0));

    // Everything done: nothing is trained or evaluated again.
    let second = j.run(|_| {}).unwrap();
    assert!(second.trained.is_empty() && second.evaluated.is_empty() && second.saliency.is_empty());
    assert_eq!(second.skipped, names);
    assert_eq!(second.table_markdown, first.table_markdown);
    assert_eq!(mtime(&weights), w_time);
    assert_eq!(mtime(&eval0), e_time);

    // One evaluation torn (a killed write of an older build): only it is redone, with the
    // same result, and the reason is said.
    let eval1 = runs.join(&names[1]).join("eval.json");
    std::fs::write(&eval1, b"{\"protocol_version\": 1, \"variant\"").unwrap();
    let mut said = Vec::new();
    let third = j.run(|l| said.push(l.to_string())).unwrap();
    assert!(
        said.iter()
            .any(|l| l.contains("unreadable") && l.contains(&names[1])),
        "{said:?}"
    );
    assert!(third.trained.is_empty());
    assert_eq!(third.evaluated, vec![names[1].clone()]);
    assert_eq!(third.table_markdown, first.table_markdown);

    // A run killed after its checkpoint (no done.json): resumed, not restarted.
    std::fs::remove_file(runs.join(&names[0]).join("done.json")).unwrap();
    let fourth = j.run(|_| {}).unwrap();
    assert_eq!(fourth.trained, vec![names[0].clone()]);
    assert!(
        fourth.evaluated.is_empty(),
        "resuming at the end changes no weights"
    );
    let lines = std::fs::read_to_string(runs.join(&names[0]).join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 1, "no iteration logged twice");

    // The same plan written by an older build (a config field it did not know yet) is the
    // same plan.
    let plan_path = dir.join("plan.json");
    let mut plan: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&plan_path).unwrap()).unwrap();
    let text = plan["train_toml"].as_str().unwrap().to_string();
    assert!(text.contains("clip_value_loss = true\n"), "{text}");
    let toml = text.replace("clip_value_loss = true\n", "");
    plan["train_toml"] = toml.into();
    std::fs::write(&plan_path, serde_json::to_vec(&plan).unwrap()).unwrap();
    let fifth = j.run(|_| {}).unwrap();
    assert_eq!(fifth.skipped, names);

    // Other settings in the same directory are refused, naming what differs.
    let mut other = job(&dir);
    other.iterations = 2;
    let e = other.run(|_| {}).unwrap_err().to_string();
    assert!(e.contains("iterations"), "{e}");
    let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
    assert!(csv.starts_with("metric,variant,mean,std,seeds,values"));
    let _ = std::fs::remove_dir_all(&dir);
}
