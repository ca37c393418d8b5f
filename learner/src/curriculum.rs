//! Curricula that widen what the policy faces as it learns: the domain randomization's ranges
//! (as the policy learns to stay up) and the velocity command ranges (as it learns to track).
//!
//! On the CPU budget the paper's full randomization (±0.15 m base CoM, −2…12.5 kg payload,
//! 0–2 steps latency) holds episodes at ~1 s, while the nominal robot lets PPO double them in
//! the same samples (docs/learning.md). So the ranges are scaled about the nominal robot
//! (`keyest_sim::Env::set_randomization_scale`): a run starts at `initial_scale` and raises the
//! scale by `step` whenever the last `min_episodes` episodes that ended at the current scale
//! last `raise_at_episode_s` on average (a window, not the mean since the scale changed, which
//! the first hundreds of short episodes would hold down for a whole run). The scale never
//! falls: a level once earned is kept, as the terrain curriculum keeps a level until the robot
//! fails on it.
//!
//! The command curriculum (legged_gym's idea, our criterion): a policy that stands gets almost
//! nothing from the tracking kernel when the commands span −1…1.5 m/s, so it learns to stand
//! and lean (docs/learning.md, the critic-rate runs). The command ranges start at `initial_scale` of the
//! configured ranges (0: every command is "stand", the gait signal still asks for steps) and
//! widen by `step` once the last `min_episodes` episodes at the current scale both last
//! `raise_at_episode_s` and track with an RMS velocity error under `raise_below_rms_error_m_s`.
//! With `wait_for_full_commands` the randomization holds until the commands are full, so the
//! two cannot race (the learning bar is about tracking the full commands).
//!
//! A resumed run takes both scales from its checkpoint; a curriculum turned off in the resumed
//! config holds its checkpointed scale rather than jumping to the full ranges.
//!
//! [`Curricula`] moves both from an iteration's ended episodes, the same in `keyest train` and
//! in the cluster's learner: there the scales go out with every weights version, the workers
//! draw their next robots and commands at them and report each episode's scales back.

use keyest_proto::wire::CurriculumScales;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Appends `items` to a window of at most `window` entries, oldest dropped first.
fn push_window<T>(deque: &mut VecDeque<T>, items: impl IntoIterator<Item = T>, window: usize) {
    for item in items {
        deque.push_back(item);
        if deque.len() > window {
            deque.pop_front();
        }
    }
}

fn mean(values: &VecDeque<f64>) -> f64 {
    values.iter().sum::<f64>() / values.len().max(1) as f64
}

/// How the randomization curriculum moves (off by default: the paper trains under the full
/// ranges from the first iteration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationCurriculumConfig {
    pub enabled: bool,
    /// Scale of the first iteration (0: the nominal robot).
    pub initial_scale: f32,
    /// Increment of a raise.
    pub step: f32,
    /// Mean episode length at the current scale that earns a raise, s (half the 20 s episode).
    pub raise_at_episode_s: f64,
    /// Episodes averaged: the window that must fill at the current scale before it can be
    /// raised (one per env of the CPU preset, so one lucky env cannot raise it).
    pub min_episodes: usize,
    /// Hold the scale until the command curriculum has reached the full command ranges, and
    /// count only episodes under them (the command-curriculum runs: raised on episode length alone, the
    /// randomization outran the commands, which stalled at 0.4 while each randomization step
    /// cost episode length).
    pub wait_for_full_commands: bool,
}

impl Default for RandomizationCurriculumConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            initial_scale: 0.0,
            step: 0.1,
            raise_at_episode_s: 10.0,
            min_episodes: 64,
            wait_for_full_commands: false,
        }
    }
}

/// Where the curriculum stands (checkpointed, so a resumed run continues it exactly).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RandomizationCurriculum {
    /// Fraction of the configured ranges sampled at reset.
    pub scale: f32,
    /// Lengths in s of the latest episodes ended at this scale, oldest first (at most
    /// `min_episodes`).
    #[serde(default)]
    pub recent_lengths_s: VecDeque<f64>,
}

impl Default for RandomizationCurriculum {
    /// The full randomization (what runs without a curriculum, and older checkpoints, use).
    fn default() -> Self {
        Self {
            scale: 1.0,
            recent_lengths_s: VecDeque::new(),
        }
    }
}

impl RandomizationCurriculum {
    /// The state of a run's first iteration.
    pub fn start(cfg: &RandomizationCurriculumConfig) -> Self {
        Self {
            scale: if cfg.enabled { cfg.initial_scale } else { 1.0 },
            ..Self::default()
        }
    }

    /// Counts finished episodes (lengths in s) run at `command_scale` of the command ranges;
    /// returns the new scale when it was raised.
    pub fn observe(
        &mut self,
        cfg: &RandomizationCurriculumConfig,
        episode_lengths_s: impl IntoIterator<Item = f64>,
        command_scale: f32,
    ) -> Option<f32> {
        if !cfg.enabled || self.scale >= 1.0 {
            return None;
        }
        if cfg.wait_for_full_commands && command_scale < 1.0 {
            self.recent_lengths_s.clear();
            return None;
        }
        let window = cfg.min_episodes.max(1);
        push_window(&mut self.recent_lengths_s, episode_lengths_s, window);
        if self.recent_lengths_s.len() >= window
            && mean(&self.recent_lengths_s) >= cfg.raise_at_episode_s
        {
            self.scale = (self.scale + cfg.step).min(1.0);
            self.recent_lengths_s.clear();
            return Some(self.scale);
        }
        None
    }
}

/// How the command curriculum moves (off by default: the paper samples the full command ranges
/// from the first iteration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandCurriculumConfig {
    pub enabled: bool,
    /// Scale of the first iteration (0: stand in place).
    pub initial_scale: f32,
    /// Increment of a raise.
    pub step: f32,
    /// Mean episode length at the current scale that a raise needs, s.
    pub raise_at_episode_s: f64,
    /// Mean RMS velocity error at the current scale that a raise needs, m/s (under the
    /// learning bar's 0.35 m/s, so full ranges are reached only by a policy near the bar).
    pub raise_below_rms_error_m_s: f64,
    /// Episodes averaged (the window that must fill at the current scale).
    pub min_episodes: usize,
}

impl Default for CommandCurriculumConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            initial_scale: 0.0,
            step: 0.1,
            raise_at_episode_s: 10.0,
            raise_below_rms_error_m_s: 0.3,
            min_episodes: 64,
        }
    }
}

/// Where the command curriculum stands (checkpointed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandCurriculum {
    /// Fraction of the configured command ranges sampled.
    pub scale: f32,
    /// Lengths in s of the latest episodes ended at this scale, oldest first.
    #[serde(default)]
    pub recent_lengths_s: VecDeque<f64>,
    /// Their RMS velocity errors, m/s, same order.
    #[serde(default)]
    pub recent_rms_error_m_s: VecDeque<f64>,
}

impl Default for CommandCurriculum {
    /// The full command ranges (runs without the curriculum, and older checkpoints).
    fn default() -> Self {
        Self {
            scale: 1.0,
            recent_lengths_s: VecDeque::new(),
            recent_rms_error_m_s: VecDeque::new(),
        }
    }
}

impl CommandCurriculum {
    /// The state of a run's first iteration.
    pub fn start(cfg: &CommandCurriculumConfig) -> Self {
        Self {
            scale: if cfg.enabled { cfg.initial_scale } else { 1.0 },
            ..Self::default()
        }
    }

    /// Counts finished episodes as (length s, RMS velocity error m/s); returns the new scale
    /// when it was raised.
    pub fn observe(
        &mut self,
        cfg: &CommandCurriculumConfig,
        episodes: impl IntoIterator<Item = (f64, f64)>,
    ) -> Option<f32> {
        if !cfg.enabled || self.scale >= 1.0 {
            return None;
        }
        let window = cfg.min_episodes.max(1);
        let (lengths, errors): (Vec<f64>, Vec<f64>) = episodes.into_iter().unzip();
        push_window(&mut self.recent_lengths_s, lengths, window);
        push_window(&mut self.recent_rms_error_m_s, errors, window);
        if self.recent_lengths_s.len() >= window
            && mean(&self.recent_lengths_s) >= cfg.raise_at_episode_s
            && mean(&self.recent_rms_error_m_s) <= cfg.raise_below_rms_error_m_s
        {
            self.scale = (self.scale + cfg.step).min(1.0);
            self.recent_lengths_s.clear();
            self.recent_rms_error_m_s.clear();
            return Some(self.scale);
        }
        None
    }
}

/// A finished episode as the curricula judge it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndedEpisode {
    pub length_s: f64,
    /// RMS planar velocity error over the episode, m/s.
    pub rms_error_m_s: f64,
    /// The scales the episode ran at (its robot's draw, its first command's).
    pub randomization_scale: f32,
    pub command_scale: f32,
}

/// Both curricula: the state `keyest train`'s runner and the cluster's learner move alike
/// from the episodes that ended in an iteration, checkpoint, and hand to their envs (the
/// runner's own, or the workers' with every weights version).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Curricula {
    pub randomization: RandomizationCurriculum,
    pub commands: CommandCurriculum,
}

impl Curricula {
    /// The state of a run's first iteration.
    pub fn start(
        randomization: &RandomizationCurriculumConfig,
        commands: &CommandCurriculumConfig,
    ) -> Self {
        Self {
            randomization: RandomizationCurriculum::start(randomization),
            commands: CommandCurriculum::start(commands),
        }
    }

    /// The fractions of the configured ranges the envs draw from.
    pub fn scales(&self) -> CurriculumScales {
        CurriculumScales {
            randomization: self.randomization.scale,
            commands: self.commands.scale,
        }
    }

    /// Counts an iteration's finished episodes; true when either scale was raised. Each
    /// curriculum is judged by the episodes run at its current scale: right after a raise,
    /// the episodes that end are the long ones begun before it (and on the cluster, those
    /// of chunks collected under the previous weights).
    pub fn observe(
        &mut self,
        randomization: &RandomizationCurriculumConfig,
        commands: &CommandCurriculumConfig,
        ended: &[EndedEpisode],
    ) -> bool {
        let at = |a: f32, b: f32| (a - b).abs() < 1e-6;
        let (r_scale, c_scale) = (self.randomization.scale, self.commands.scale);
        let at_randomization = ended
            .iter()
            .filter(|e| at(e.randomization_scale, r_scale))
            .map(|e| e.length_s);
        let at_commands = ended
            .iter()
            .filter(|e| at(e.command_scale, c_scale))
            .map(|e| (e.length_s, e.rms_error_m_s));
        let raised_r = self
            .randomization
            .observe(randomization, at_randomization, c_scale)
            .is_some();
        let raised_c = self.commands.observe(commands, at_commands).is_some();
        raised_r || raised_c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RandomizationCurriculumConfig {
        RandomizationCurriculumConfig {
            enabled: true,
            initial_scale: 0.0,
            step: 0.25,
            raise_at_episode_s: 5.0,
            min_episodes: 4,
            wait_for_full_commands: false,
        }
    }

    #[test]
    fn raises_only_on_enough_long_episodes_at_the_current_scale() {
        let c = cfg();
        let mut s = RandomizationCurriculum::start(&c);
        assert_eq!(s.scale, 0.0);
        // Three long episodes are not enough episodes.
        assert_eq!(s.observe(&c, [9.0, 9.0, 9.0], 1.0), None);
        // The fourth brings the mean to 7 s ≥ 5 s: raised, and the window starts again.
        assert_eq!(s.observe(&c, [1.0], 1.0), Some(0.25));
        assert!(s.recent_lengths_s.is_empty());
        // Short episodes at the new scale do not raise it, and it never falls.
        assert_eq!(s.observe(&c, [1.0; 10], 1.0), None);
        assert_eq!(s.scale, 0.25);
        // Only the last 4 count: after ten short ones, one long one is not enough (mean 3 s),
        // two are (mean 5 s).
        assert_eq!(s.observe(&c, [9.0], 1.0), None);
        assert_eq!(s.observe(&c, [9.0], 1.0), Some(0.5));
    }

    #[test]
    fn stops_at_the_full_ranges_and_does_nothing_when_off() {
        let c = cfg();
        let mut s = RandomizationCurriculum::start(&c);
        for _ in 0..10 {
            s.observe(&c, [20.0; 4], 1.0);
        }
        assert_eq!(s.scale, 1.0);
        assert_eq!(s.observe(&c, [20.0; 4], 1.0), None);
        let off = RandomizationCurriculumConfig::default();
        let mut s = RandomizationCurriculum::start(&off);
        assert_eq!(s.scale, 1.0);
        assert_eq!(s.observe(&off, [20.0; 100], 1.0), None);
    }

    #[test]
    fn waits_for_the_full_commands_and_counts_only_episodes_under_them() {
        let c = RandomizationCurriculumConfig {
            wait_for_full_commands: true,
            ..cfg()
        };
        let mut s = RandomizationCurriculum::start(&c);
        // Long episodes at reduced commands neither raise it nor count later.
        assert_eq!(s.observe(&c, [20.0; 3], 0.9), None);
        assert_eq!(s.observe(&c, [20.0; 10], 0.9), None);
        assert!(s.recent_lengths_s.is_empty());
        // Under the full commands three long ones are not yet a window; the fourth is.
        assert_eq!(s.observe(&c, [20.0; 3], 1.0), None);
        assert_eq!(s.observe(&c, [20.0], 1.0), Some(0.25));
    }

    fn command_cfg() -> CommandCurriculumConfig {
        CommandCurriculumConfig {
            enabled: true,
            initial_scale: 0.0,
            step: 0.5,
            raise_at_episode_s: 5.0,
            raise_below_rms_error_m_s: 0.3,
            min_episodes: 3,
        }
    }

    #[test]
    fn commands_widen_only_on_long_and_tracking_episodes() {
        let c = command_cfg();
        let mut s = CommandCurriculum::start(&c);
        assert_eq!(s.scale, 0.0);
        // Long episodes that do not track hold the scale.
        assert_eq!(s.observe(&c, [(20.0, 0.5); 5]), None);
        // Tracking episodes that fall early hold it too.
        assert_eq!(s.observe(&c, [(2.0, 0.1); 3]), None);
        // Long and tracking: raised, window cleared.
        assert_eq!(s.observe(&c, [(20.0, 0.1); 3]), Some(0.5));
        assert!(s.recent_lengths_s.is_empty() && s.recent_rms_error_m_s.is_empty());
        // Only the three-episode window counts: after four bad episodes one good one leaves a
        // mean error of 0.37 m/s (held), a second one 0.23 m/s over 14 s (raised).
        assert_eq!(s.observe(&c, [(2.0, 0.5); 4]), None);
        assert_eq!(s.observe(&c, [(20.0, 0.1)]), None);
        assert_eq!(s.observe(&c, [(20.0, 0.1)]), Some(1.0));
        // Full ranges: nothing more happens, and the curriculum off is the full ranges.
        assert_eq!(s.observe(&c, [(20.0, 0.0); 10]), None);
        let off = CommandCurriculumConfig::default();
        let mut s = CommandCurriculum::start(&off);
        assert_eq!(s.scale, 1.0);
        assert_eq!(s.observe(&off, [(20.0, 0.0); 100]), None);
    }
}
