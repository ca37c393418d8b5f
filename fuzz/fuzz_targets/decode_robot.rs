//! Any bytes on a robot's state, joint-target and cmd_vel keys: decoded or refused.
#![no_main]
use keyest_proto::wire::{CmdVel, JointTargets, RobotState};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(s) = RobotState::decode(data) {
        assert_eq!(s.encode(), data);
    }
    if let Ok(t) = JointTargets::decode(data) {
        assert_eq!(t.encode(), data);
    }
    if let Ok(c) = CmdVel::decode(data) {
        assert_eq!(c.encode(), data);
    }
});
