//! The robot under pure PD and under a simple ankle feedback (real rapier worlds).
mod common;
use common::*;

#[test]
fn pure_pd_falls_within_three_seconds() {
    let mut env = env_with(flat_nominal(), 1);
    let (t, h) = stand(&mut env, 5.0, None);
    eprintln!("pure PD: fell after {t:.2} s (base {h:.3} m)");
    assert!(t < 3.0, "pure PD stood {t} s; MuJoCo falls in 1.5–2.3 s");
}

#[test]
fn ankle_feedback_stands_ten_seconds_near_071() {
    let mut cfg = flat_nominal();
    keyest_sim::stand_in::stiffen(&mut cfg);
    cfg.episode.length_s = 30.0;
    let mut env = env_with(cfg, 1);
    let (t, h) = stand(&mut env, 10.0, Some((1.0, 0.1)));
    eprintln!("feedback: stood {t:.2} s, base {h:.4} m");
    assert_eq!(t, 10.0, "fell after {t} s");
    assert!((h - 0.71).abs() < 0.02, "base height {h}");
}
