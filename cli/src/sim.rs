//! `keyest sim`: the simulator on its own. It loads the model, builds the terrain, runs
//! episodes with a stand-in controller (ankle-pitch feedback, or zero actions), prints each
//! episode's length, end reason, return and per-term rewards, and can record MCAP.

use crate::args::SimArgs;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::SimConfig;
use keyest_sim::env::EpisodeInfo;
use keyest_sim::record::Recorder;
use keyest_sim::rewards::TERM_NAMES;
use keyest_sim::{stand_in, Env, EnvShared};
use std::path::PathBuf;

#[derive(Copy, Clone, Debug, ValueEnum)]
enum Controller {
    /// Zero actions: the default pose under pure PD (falls in about 2 s, as in MuJoCo).
    Zero,
    /// Ankle-pitch feedback standing in for a policy (stands).
    Ankle,
}

#[derive(Args, Debug)]
pub struct Sim {
    #[command(flatten)]
    sim: SimArgs,
    /// Print the full default configuration as TOML and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Episodes to run.
    #[arg(long, default_value_t = 2)]
    episodes: usize,
    /// Episode length override, s.
    #[arg(long, default_value_t = 5.0)]
    seconds: f32,
    /// What drives the joints.
    #[arg(long, value_enum, default_value_t = Controller::Ankle)]
    controller: Controller,
    /// Seed of the randomization and the commands.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Record the first episode to this MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
}

pub fn sim(args: Sim) -> Result<()> {
    if args.print_default_config {
        print!("{}", SimConfig::default().to_toml());
        return Ok(());
    }
    let mut cfg = args.sim.load()?;
    cfg.episode.length_s = args.seconds;
    if matches!(args.controller, Controller::Ankle) {
        stand_in::stiffen(&mut cfg);
    }
    cfg.validate()?;
    let t0 = std::time::Instant::now();
    let shared = EnvShared::wukong4(cfg).context("building the environment")?;
    println!(
        "model: {} bodies, {:.2} kg; terrain {:?} built in {:.2} s; policy {} Hz, physics {} Hz",
        shared.model.bodies.len(),
        shared.model.total_mass_kg(),
        shared.cfg.terrain.kind,
        t0.elapsed().as_secs_f32(),
        (1.0 / shared.cfg.policy_dt_s()).round(),
        (1.0 / shared.cfg.physics.dt_s).round(),
    );
    let mut env = Env::new(shared, args.seed)?;
    let mut recorder = match &args.record {
        Some(p) => Some(Recorder::create(
            keyest_record::Sinks::file(p),
            env.model(),
            &[],
        )?),
        None => None,
    };
    let dt = env.config().policy_dt_s();
    let wall = std::time::Instant::now();
    let mut steps = 0usize;
    for ep in 0..args.episodes {
        print_episode_start(ep, &env);
        let info = run_episode(&mut env, args.controller, recorder.as_mut(), &mut steps)?;
        print_episode_end(&info, dt);
        if let Some(rec) = recorder.take() {
            rec.finish()?;
            if let Some(p) = &args.record {
                println!("  recorded to {}", p.display());
            }
        }
    }
    let secs = wall.elapsed().as_secs_f64();
    println!(
        "{steps} policy steps in {secs:.2} s: {:.0} steps/s ({:.1}x real time) on one thread",
        steps as f64 / secs,
        steps as f64 * dt as f64 / secs
    );
    Ok(())
}

/// Steps `env` under `controller` until its episode ends (recording each step when given a
/// recorder); the episode's summary.
fn run_episode(
    env: &mut Env,
    controller: Controller,
    mut recorder: Option<&mut Recorder>,
    steps: &mut usize,
) -> Result<EpisodeInfo> {
    let dt = env.config().policy_dt_s() as f64;
    loop {
        let r = match controller {
            Controller::Zero => env.step(&[0.0; NUM_JOINTS])?,
            Controller::Ankle => {
                let targets = stand_in::ankle_feedback_targets(env, stand_in::ANKLE_FEEDBACK);
                env.step_physics(&targets);
                env.finish_step_with(&[0.0; NUM_JOINTS])?
            }
        };
        *steps += 1;
        if let Some(rec) = recorder.as_deref_mut() {
            rec.record(env, *steps as f64 * dt, Some(r.reward))?;
        }
        if let Some(info) = r.episode {
            return Ok(info);
        }
    }
}

fn print_episode_start(ep: usize, env: &Env) {
    let p = *env.params();
    println!(
        "episode {ep}: terrain cell {:?}, payload {:+.1} kg, friction {:.2}, latency {} steps, command vx {:+.2} vy {:+.2} yaw {:+.2}",
        env.terrain_cell(),
        p.robot.payload_kg,
        p.robot.friction,
        p.latency_steps,
        env.command.lin_vel_x_m_s,
        env.command.lin_vel_y_m_s,
        env.command.yaw_rate_rad_s
    );
}

fn print_episode_end(info: &EpisodeInfo, dt: f32) {
    println!(
        "  ended after {:.2} s ({:?}), return {:.2}, walked {:.2} m, base velocity RMS error {:.2} m/s",
        info.length_steps as f32 * dt,
        info.reason,
        info.return_sum,
        info.walked_m,
        info.rms_lin_vel_error_m_s
    );
    let terms: Vec<String> = TERM_NAMES
        .iter()
        .zip(info.term_sums)
        .map(|(n, s)| format!("{n} {s:.1}"))
        .collect();
    println!("  reward terms: {}", terms.join(", "));
}
