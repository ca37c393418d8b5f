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
        control: None,
    };
    w.save(std::path::Path::new(&path))?;
    println!("wrote {path}");
    Ok(())
}
