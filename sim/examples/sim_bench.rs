//! The `sim_bench` example (`cargo run --release -p keyest-sim --example sim_bench`): policy steps per second of the keyest environment, printed as JSON lines.
//!
//! Scenarios: both physics backends (native, rapier), 1 env and 64 envs, flat and rough ground
//! (the rough-slope column at level 0: ±1 cm, no slope), dt 1 ms × 10 and 2 ms × 5, the robot
//! standing under the ankle-pitch stand-in (gains ×3, no randomization). Per-core figures run on a one-thread rayon pool;
//! 64 envs also run on every core. `bench/sim_bench.sh` runs MuJoCo beside it and prints ratios.

use anyhow::Result;
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::{Backend, SimConfig, TerrainKind};
use keyest_sim::{stand_in, Env, EnvShared};
use rayon::prelude::*;
use std::time::Instant;

fn config(backend: Backend, dt_s: f32, substeps: usize, rough: bool) -> SimConfig {
    let mut c = SimConfig::default();
    c.physics.backend = backend;
    c.physics.dt_s = dt_s;
    c.physics.substeps = substeps;
    c.randomization.enabled = false;
    c.episode.spawn_offset_m = 0.0;
    c.episode.length_s = 1000.0;
    stand_in::stiffen(&mut c);
    if rough {
        c.terrain.kind = TerrainKind::Curriculum;
        c.terrain.levels = 1;
        c.terrain.max_init_level = 0;
    } else {
        c.terrain.kind = TerrainKind::Flat;
    }
    c
}

/// The rough-slope column.
const ROUGH_TYPE: usize = 2;

struct Outcome {
    steps: usize,
    secs: f64,
    falls: usize,
    physics_secs: f64,
}

fn run_envs(envs: &mut [Env], steps: usize) -> Outcome {
    let t0 = Instant::now();
    let (falls, physics_ns): (usize, u128) = envs
        .par_iter_mut()
        .map(|env| {
            let mut falls = 0;
            let mut phys = 0u128;
            for _ in 0..steps {
                let t = stand_in::ankle_feedback_targets(env, stand_in::ANKLE_FEEDBACK);
                let p0 = Instant::now();
                env.step_physics(&t);
                phys += p0.elapsed().as_nanos();
                if let Ok(r) = env.finish_step_with(&[0.0; NUM_JOINTS]) {
                    falls += usize::from(r.terminated);
                }
            }
            (falls, phys)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    Outcome {
        steps: steps * envs.len(),
        secs: t0.elapsed().as_secs_f64(),
        falls,
        physics_secs: physics_ns as f64 * 1e-9,
    }
}

fn main() -> Result<()> {
    let seconds: f32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    for (dt, sub) in [(0.001, 10), (0.002, 5)] {
        for rough in [false, true] {
            for backend in [Backend::Native, Backend::Rapier] {
                let shared = EnvShared::wukong4(config(backend, dt, sub, rough))?;
                for (n_envs, threads) in [(1, 1), (64, 1), (64, cores)] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?;
                    let mut envs = (0..n_envs)
                        .map(|i| {
                            let mut e = Env::new(shared.clone(), i as u64)?;
                            if rough {
                                e.set_terrain_cell(0, ROUGH_TYPE);
                                e.reset()?;
                            }
                            Ok(e)
                        })
                        .collect::<Result<Vec<_>>>()?;
                    let total_steps = (seconds / (dt * sub as f32)).round() as usize;
                    let steps = (total_steps / n_envs).max(100);
                    let out = pool.install(|| run_envs(&mut envs, steps));
                    let base_h = envs[0].base_state().0.translation.z
                        - envs[0]
                            .terrain()
                            .height_at(envs[0].base_xy()[0], envs[0].base_xy()[1]);
                    let sps = out.steps as f64 / out.secs;
                    println!(
                    "{{\"engine\":\"keyest-{}\",\"terrain\":\"{}\",\"dt_ms\":{},\"substeps\":{},\"envs\":{},\"threads\":{},\"policy_steps\":{},\"policy_steps_per_s\":{:.1},\"policy_steps_per_s_per_core\":{:.1},\"us_per_physics_step\":{:.2},\"physics_share\":{:.3},\"falls\":{},\"base_height_m\":{:.4}}}",
                    backend.name(),
                    if rough { "rough" } else { "flat" },
                    dt * 1e3,
                    sub,
                    n_envs,
                    threads,
                    out.steps,
                    sps,
                    sps / threads as f64,
                    out.secs * threads as f64 / (out.steps * sub) as f64 * 1e6,
                    out.physics_secs / (out.secs * threads as f64),
                    out.falls,
                    base_h
                );
                }
            }
        }
    }
    Ok(())
}
