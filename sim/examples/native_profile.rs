//! Steps one native env standing for a while: a target for `perf record`.
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::{Backend, SimConfig, TerrainKind};
use keyest_sim::{stand_in, Env, EnvShared};
fn main() -> anyhow::Result<()> {
    let mut c = SimConfig::default();
    c.physics.backend = Backend::Native;
    c.randomization.enabled = false;
    c.episode.spawn_offset_m = 0.0;
    c.terrain.kind = TerrainKind::Flat;
    stand_in::stiffen(&mut c);
    let mut env = Env::new(EnvShared::wukong4(c)?, 1)?;
    for _ in 0..20000 {
        let t = stand_in::ankle_feedback_targets(&env, stand_in::ANKLE_FEEDBACK);
        env.step_physics(&t);
        env.finish_step_with(&[0.0; NUM_JOINTS])?;
    }
    Ok(())
}
