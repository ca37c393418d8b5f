//! What an episode reset costs beside a policy step (`cargo run --release -p keyest-sim
//! --example reset_cost`): flat ground and the curriculum grid, the default randomization.

use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::{Env, EnvShared};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    println!("| terrain | reset µs | policy step µs | resets per step at equal cost |");
    println!("|---|---|---|---|");
    for kind in [TerrainKind::Flat, TerrainKind::Curriculum] {
        let mut cfg = SimConfig::default();
        cfg.terrain.kind = kind;
        let mut env = Env::new(EnvShared::wukong4(cfg)?, 3)?;
        let n = 200;
        let t = Instant::now();
        for _ in 0..n {
            env.reset()?;
        }
        let reset_us = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        env.reset()?;
        let t = Instant::now();
        let mut steps = 0;
        while steps < 300 {
            let r = env.step(&[0.0; 12])?;
            steps += 1;
            if r.terminated || r.truncated {
                env.reset()?;
            }
        }
        let step_us = t.elapsed().as_secs_f64() * 1e6 / steps as f64;
        println!(
            "| {kind:?} | {reset_us:.0} | {step_us:.0} | {:.2} |",
            step_us / reset_us
        );
    }
    Ok(())
}
