//! The weights acceptance every receiver applies: real weights files, real signatures.

use candle_core::Device;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant, WeightsGate};
use keyest_proto::sign::{TrustedKeys, WeightsSigner};
use keyest_proto::wire::WeightsMessage;
use keyest_proto::{frame, privileged};

fn file(variant: Variant, version: u64) -> Vec<u8> {
    PolicyWeights {
        model: ActorCritic::new(variant, NetworkConfig::cpu(), 3, &Device::Cpu).unwrap(),
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: version,
        control: None,
    }
    .to_bytes()
    .unwrap()
}

fn signed(signer: &WeightsSigner, session: u64, version: u64) -> Vec<u8> {
    let mut m = WeightsMessage::new(session, version, "Key2", file(Variant::Key2, version));
    signer.sign(&mut m);
    m.encode()
}

fn reason(gate: &mut WeightsGate, bytes: &[u8]) -> &'static str {
    match gate.accept(bytes) {
        Ok(_) => "accepted",
        Err(e) => e.reason(),
    }
}

#[test]
fn only_fresh_weights_signed_by_a_trusted_key_are_accepted() {
    let learner = WeightsSigner::from_secret([1; 32]);
    let stranger = WeightsSigner::from_secret([2; 32]);
    let trusted = TrustedKeys::from_public(&[learner.public()]).unwrap();
    let mut gate = WeightsGate::new(trusted, Some(Variant::Key2));
    assert!(gate.authenticates());

    let v5 = signed(&learner, 10, 5);
    assert_eq!(reason(&mut gate, &v5), "accepted");
    // The cache's copy of the running version: no swap, no refusal.
    assert!(matches!(gate.accept(&v5), Ok(None)));
    // Unsigned, another key's, an altered signed field: refused by reason.
    let unsigned = WeightsMessage::new(10, 6, "Key2", file(Variant::Key2, 6)).encode();
    assert_eq!(reason(&mut gate, &unsigned), "unsigned");
    assert_eq!(
        reason(&mut gate, &signed(&stranger, 10, 6)),
        "untrusted_signer"
    );
    let mut forged = WeightsMessage::decode(&signed(&learner, 10, 6)).unwrap();
    forged.version = 60;
    assert_eq!(reason(&mut gate, &forged.encode()), "bad_signature");
    // An older version of the running session: a replay.
    assert_eq!(reason(&mut gate, &signed(&learner, 10, 4)), "replayed");
    assert_eq!(reason(&mut gate, &signed(&learner, 10, 6)), "accepted");
    // A restarted learner (new session) is taken; the old session never again.
    assert_eq!(reason(&mut gate, &signed(&learner, 11, 6)), "accepted");
    assert_eq!(reason(&mut gate, &signed(&learner, 10, 7)), "replayed");
    // Another variant than this receiver runs.
    let mut m = WeightsMessage::new(11, 8, "Key1", file(Variant::Key1, 8));
    learner.sign(&mut m);
    assert_eq!(reason(&mut gate, &m.encode()), "variant");
    // A file that does not hash to the signed sha256.
    let mut bytes = signed(&learner, 11, 9);
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    assert!(matches!(
        reason(&mut gate, &bytes),
        "malformed" | "bad_file"
    ));
    assert_eq!(reason(&mut gate, b"KEYEnot a message"), "malformed");
}

#[test]
fn without_trusted_keys_unsigned_weights_pass_and_replays_still_do_not() {
    let mut gate = WeightsGate::new(TrustedKeys::default(), None);
    assert!(!gate.authenticates());
    let v2 = WeightsMessage::new(3, 2, "Key2", file(Variant::Key2, 2)).encode();
    assert_eq!(reason(&mut gate, &v2), "accepted");
    let v1 = WeightsMessage::new(3, 1, "Key2", file(Variant::Key2, 1)).encode();
    assert_eq!(reason(&mut gate, &v1), "replayed");
}

/// Weights carrying other control constants than the receiver's are refused, naming the field.
#[test]
fn weights_for_another_robot_configuration_are_refused() {
    use keyest_proto::control::{layout_sha256, ControlConstants};
    let mine = ControlConstants {
        default_angle_rad: [0.0; 12],
        action_scale: [0.25; 12],
        kp_nm_rad: [100.0; 12],
        kd_nms_rad: [3.0; 12],
        action_clip: 10.0,
        policy_hz: 100.0,
        pd_hz: 1000.0,
        gait_frequency_hz: [1.2, 1.6],
        swing_ratio: [0.4, 0.4],
        layout_sha256: layout_sha256(),
    };
    let with = |control: Option<ControlConstants>, version: u64| {
        let mut w =
            PolicyWeights::from_bytes(&file(Variant::Key2, version), &Device::Cpu, None).unwrap();
        w.control = control;
        WeightsMessage::new(1, version, "Key2", w.to_bytes().unwrap()).encode()
    };
    let mut gate = WeightsGate::new(TrustedKeys::default(), None).expect_control(mine.clone());
    assert_eq!(reason(&mut gate, &with(Some(mine.clone()), 1)), "accepted");
    let mut doubled = mine.clone();
    doubled.kp_nm_rad = [200.0; 12];
    match gate.accept(&with(Some(doubled), 2)) {
        Err(e) => {
            assert_eq!(e.reason(), "control");
            assert!(e.to_string().contains("kp_nm_rad"), "{e}");
        }
        Ok(_) => panic!("accepted weights for doubled gains"),
    }
    // A file from before weights carried constants still runs.
    assert_eq!(reason(&mut gate, &with(None, 3)), "accepted");
}
