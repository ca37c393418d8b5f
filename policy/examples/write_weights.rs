//! Writes a fresh Key2 weights file (CPU preset) to the given path; CI reads it with Python's
//! `safetensors` to check interoperability.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    use keyest_policy::*;
    let path = std::env::args().nth(1).ok_or("usage: write_weights PATH")?;
    let model = ActorCritic::new(
        Variant::Key2,
        NetworkConfig::cpu(),
        0,
        &candle_core::Device::Cpu,
    )?;
    let w = PolicyWeights {
        model,
        frame_norm: RunningNorm::new(keyest_proto::frame::DIM),
        privileged_norm: RunningNorm::new(keyest_proto::privileged::DIM),
        policy_version: 1,
        control: None,
    };
    w.save(std::path::Path::new(&path))?;
    println!("wrote {path}");
    Ok(())
}
