//! What signed weights cost a receiver (`cargo run --release -p keyest-policy --example
//! accept_bench`): per preset, the time of the whole acceptance (`WeightsGate::accept`: decode,
//! sha256, file load) with and without a trusted key, and of the Ed25519 check alone. Prints
//! one JSON line per preset; best of `REPEATS`.

use candle_core::Device;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant, WeightsGate};
use keyest_proto::sign::{TrustedKeys, WeightsSigner};
use keyest_proto::wire::WeightsMessage;
use keyest_proto::{frame, privileged};
use std::time::Instant;

const REPEATS: usize = 7;

fn best_us(mut f: impl FnMut()) -> f64 {
    (0..REPEATS)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() -> anyhow::Result<()> {
    let signer = WeightsSigner::from_secret([42; 32]);
    let trusted = TrustedKeys::from_public(&[signer.public()])?;
    for (name, net) in [
        ("cpu", NetworkConfig::cpu()),
        ("paper", NetworkConfig::paper()),
    ] {
        let w = PolicyWeights {
            model: ActorCritic::new(Variant::Key2, net, 1, &Device::Cpu)?,
            frame_norm: RunningNorm::new(frame::DIM),
            privileged_norm: RunningNorm::new(privileged::DIM),
            policy_version: 1,
            control: None,
        };
        let mut msg = WeightsMessage::new(1, 1, "Key2", w.to_bytes()?);
        let unsigned = msg.encode();
        signer.sign(&mut msg);
        let signed = msg.encode();
        let open_us = best_us(|| {
            let _ = WeightsGate::new(TrustedKeys::default(), None).accept(&unsigned);
        });
        let signed_us = best_us(|| {
            let _ = WeightsGate::new(trusted.clone(), None).accept(&signed);
        });
        let verify_us = best_us(|| {
            for _ in 0..100 {
                let _ = trusted.check(&msg);
            }
        }) / 100.0;
        let sign_us = best_us(|| {
            for _ in 0..100 {
                signer.sign(&mut msg);
            }
        }) / 100.0;
        println!(
            "{{\"preset\":\"{name}\",\"message_bytes\":{},\"accept_unsigned_us\":{open_us:.0},\"accept_signed_us\":{signed_us:.0},\"ratio\":{:.3},\"ed25519_verify_us\":{verify_us:.1},\"ed25519_sign_us\":{sign_us:.1}}}",
            signed.len(),
            signed_us / open_us
        );
    }
    Ok(())
}
