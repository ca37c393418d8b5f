//! Any bytes a receiver could be handed as weights, through the whole acceptance of workers
//! and robot agents (signature, replay, hash, the safetensors file and its metadata): accepted
//! or refused with a reason, never a panic or an allocation the message did not pay for.
#![no_main]
use keyest_policy::WeightsGate;
use keyest_proto::sign::{TrustedKeys, WeightsSigner};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Unauthenticated: everything past the signature is reached.
    let _ = WeightsGate::new(TrustedKeys::default(), None).accept(data);
    let trusted = WeightsSigner::from_secret([1; 32]).public();
    if let Ok(keys) = TrustedKeys::from_public(&[trusted]) {
        let _ = WeightsGate::new(keys, None).accept(data);
    }
});
