//! The `walking_bench` example: policy steps per second of the environment on each physics
//! backend while a trained policy walks (`models/key2-flat-2ms`, the nominal robot, its own
//! random commands, flat ground), printed as JSON lines for `bench/sim_bench.sh`.
//!
//! Only the envs' stepping is timed (physics, rewards, observations, resets); the policy's
//! batched inference is not. 64 envs on a one-thread pool, dt 1 ms × 10 and 2 ms × 5.
//! Usage: walking_bench [simulated seconds per env, default 5]

use anyhow::{Context, Result};
use keyest_analysis::driver::Driver;
use keyest_policy::PolicyWeights;
use keyest_sim::config::{Backend, SimConfig};
use keyest_sim::{EnvShared, VecEnv};

const WEIGHTS: &str = "models/key2-flat-2ms/checkpoint/iter-012657/policy.safetensors";
const SIM: &str = "models/key2-flat-2ms/sim.toml";

fn main() -> Result<()> {
    let seconds: f32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let weights = PolicyWeights::load(WEIGHTS.as_ref(), &candle_core::Device::Cpu, None)
        .with_context(|| format!("loading {WEIGHTS} (run from the repository root)"))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    for (dt, sub) in [(0.001f32, 10usize), (0.002, 5)] {
        for backend in [Backend::Native, Backend::Rapier] {
            let mut sim = SimConfig::from_file(SIM.as_ref())?;
            sim.physics.backend = backend;
            sim.physics.dt_s = dt;
            sim.physics.substeps = sub;
            sim.randomization.enabled = false;
            let n = 64;
            let env = VecEnv::new(EnvShared::wukong4(sim)?, n, 1)?;
            let mut d = Driver::new(weights.clone(), env);
            let steps = (seconds / (dt * sub as f32)).round() as usize;
            let mut falls = 0;
            pool.install(|| -> Result<()> {
                for _ in 0..steps {
                    let (_, s) = d.step(false)?;
                    falls += s.terminated.iter().filter(|&&t| t).count();
                }
                Ok(())
            })?;
            let policy_steps = steps * n;
            let sps = policy_steps as f64 / d.env_seconds;
            println!(
                "{{\"engine\":\"keyest-{}\",\"scenario\":\"walking\",\"terrain\":\"flat\",\"dt_ms\":{},\"substeps\":{},\"envs\":{},\"threads\":1,\"policy_steps\":{},\"policy_steps_per_s\":{:.1},\"policy_steps_per_s_per_core\":{:.1},\"us_per_physics_step\":{:.2},\"falls\":{}}}",
                backend.name(),
                dt * 1e3,
                sub,
                n,
                policy_steps,
                sps,
                sps,
                d.env_seconds / (policy_steps * sub) as f64 * 1e6,
                falls
            );
        }
    }
    Ok(())
}
