//! Writes a fresh weights file (CPU preset; Key2 unless a variant is named) to the given path;
//! CI reads it with Python's `safetensors`, and exports and checks its actor with onnxruntime.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    use keyest_policy::*;
    let mut args = std::env::args().skip(1);
    let path = args.next().ok_or("usage: write_weights PATH [VARIANT]")?;
    let variant: Variant = match args.next() {
        Some(v) => v.parse()?,
        None => Variant::Key2,
    };
    let model = ActorCritic::new(variant, NetworkConfig::cpu(), 0, &candle_core::Device::Cpu)?;
    let w = PolicyWeights {
        model,
        frame_norm: RunningNorm::new(keyest_proto::frame::DIM),
        privileged_norm: RunningNorm::new(keyest_proto::privileged::DIM),
        policy_version: 1,
        // Placeholder constants (not the robot's): the export must carry whatever the file says.
        control: Some(keyest_proto::control::ControlConstants {
            default_angle_rad: [0.0; keyest_proto::NUM_JOINTS],
            action_scale: [0.25; keyest_proto::NUM_JOINTS],
            kp_nm_rad: [100.0; keyest_proto::NUM_JOINTS],
            kd_nms_rad: [2.0; keyest_proto::NUM_JOINTS],
            action_clip: 10.0,
            policy_hz: 100.0,
            pd_hz: 1000.0,
            gait_frequency_hz: [1.5, 1.5],
            swing_ratio: [0.4, 0.4],
            layout_sha256: keyest_proto::control::layout_sha256(),
        }),
    };
    w.save(std::path::Path::new(&path))?;
    println!("wrote {path}");
    Ok(())
}
