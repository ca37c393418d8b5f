//! Wire messages: round trips, and every kind of bad input refused with the field named.

use keyest_proto::codec::{DecodeError, HEADER_LEN};
use keyest_proto::wire::*;
use keyest_proto::{frame, privileged, NUM_JOINTS};

fn chunk(n: usize, t: usize) -> TrajectoryChunk {
    let f = |len: usize, k: f32| {
        (0..len)
            .map(|i| (i as f32 * 0.37 + k).sin())
            .collect::<Vec<_>>()
    };
    let mut terminated = vec![false; n * t];
    let mut truncated = vec![false; n * t];
    terminated[1] = true;
    truncated[n * t - 1] = true;
    TrajectoryChunk {
        worker_id: "worker-7".into(),
        sequence: 42,
        learner_session: 0xDEAD_BEEF,
        policy_version: 3,
        num_envs: n,
        num_steps: t,
        log_std: f(NUM_JOINTS, 0.1),
        history_before: f(n * HISTORY_BEFORE * frame::DIM, 0.2),
        frames: f((t + 1) * n * frame::DIM, 0.3),
        privileged: f((t + 1) * n * privileged::DIM, 0.4),
        actions: f(t * n * NUM_JOINTS, 0.5),
        action_means: f(t * n * NUM_JOINTS, 0.6),
        log_probs: f(t * n, 0.7),
        rewards: f(t * n, 0.8),
        terminated,
        truncated,
        episodes: vec![EpisodeSummary {
            env: 1,
            return_sum: 3.5,
            length_steps: 17,
            timed_out: false,
            rms_lin_vel_error_m_s: 0.4,
            terrain_level: 2,
            randomization_scale: 0.5,
            command_scale: 0.25,
            term_sums: vec![1.0; 10],
        }],
    }
}

/// Byte offset of the first float of the `frames` array in an encoded chunk.
fn frames_offset(c: &TrajectoryChunk) -> usize {
    HEADER_LEN
        + 2
        + c.worker_id.len()
        + 8 * 3
        + 4 * 2
        + (4 + 4 * NUM_JOINTS)
        + (4 + 4 * c.history_before.len())
        + 4
}

#[test]
fn chunk_round_trips_bit_exactly() {
    let c = chunk(3, 5);
    let bytes = c.encode();
    let back = TrajectoryChunk::decode(&bytes).expect("decodes");
    assert_eq!(back, c);
    assert_eq!(back.encode(), bytes);
}

#[test]
fn chunk_refusals_name_the_field() {
    let c = chunk(2, 4);
    let bytes = c.encode();
    // Truncated anywhere.
    for cut in [
        0,
        3,
        HEADER_LEN,
        HEADER_LEN + 5,
        bytes.len() / 2,
        bytes.len() - 1,
    ] {
        let e = TrajectoryChunk::decode(&bytes[..cut]).unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { .. }), "cut {cut}: {e}");
    }
    // Wrong magic, version, kind.
    let mut b = bytes.clone();
    b[0] = b'X';
    assert!(matches!(
        TrajectoryChunk::decode(&b),
        Err(DecodeError::BadMagic(_))
    ));
    let mut b = bytes.clone();
    b[4] = 9;
    assert_eq!(
        TrajectoryChunk::decode(&b).unwrap_err(),
        DecodeError::UnknownVersion {
            got: 9,
            supported: keyest_proto::codec::WIRE_VERSION
        }
    );
    assert!(matches!(
        WeightsMessage::decode(&bytes),
        Err(DecodeError::WrongKind {
            expected: 2,
            got: 1
        })
    ));
    // NaN in a frame.
    let mut b = bytes.clone();
    let at = frames_offset(&c) + 4 * 7;
    b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = TrajectoryChunk::decode(&b).unwrap_err();
    assert!(
        matches!(
            e,
            DecodeError::NonFinite {
                field: "frames",
                index: 7,
                ..
            }
        ),
        "{e}"
    );
    // Infinity in a reward.
    let mut bad = c.clone();
    bad.rewards[3] = f32::INFINITY;
    let e = TrajectoryChunk::decode(&bad.encode()).unwrap_err();
    assert!(matches!(
        e,
        DecodeError::NonFinite {
            field: "rewards",
            index: 3,
            ..
        }
    ));
    // Shapes that disagree with num_envs × num_steps.
    let mut bad = c.clone();
    bad.privileged.pop();
    let e = TrajectoryChunk::decode(&bad.encode()).unwrap_err();
    assert!(
        matches!(
            e,
            DecodeError::ShapeMismatch {
                field: "privileged",
                ..
            }
        ),
        "{e}"
    );
    // Implausible sizes.
    let mut bad = c.clone();
    bad.num_envs = MAX_CHUNK_ENVS + 1;
    let e = TrajectoryChunk::decode(&bad.encode()).unwrap_err();
    assert!(
        matches!(
            e,
            DecodeError::Implausible {
                field: "num_envs",
                ..
            }
        ),
        "{e}"
    );
    // Both done flags at once, an episode on a missing env, a bad id, trailing bytes.
    let mut bad = c.clone();
    bad.terminated[0] = true;
    bad.truncated[0] = true;
    assert!(TrajectoryChunk::decode(&bad.encode()).is_err());
    let mut bad = c.clone();
    bad.episodes[0].env = 2;
    let e = TrajectoryChunk::decode(&bad.encode()).unwrap_err();
    assert!(matches!(
        e,
        DecodeError::Implausible {
            field: "episode.env",
            ..
        }
    ));
    let mut bad = c.clone();
    bad.worker_id = "a/b".into();
    let e = TrajectoryChunk::decode(&bad.encode()).unwrap_err();
    assert!(matches!(
        e,
        DecodeError::Implausible {
            field: "worker_id",
            ..
        }
    ));
    let mut b = bytes.clone();
    b.push(0);
    assert_eq!(
        TrajectoryChunk::decode(&b).unwrap_err(),
        DecodeError::TrailingBytes(1)
    );
}

#[test]
fn hostile_counts_do_not_allocate() {
    // A chunk header that declares the largest shape but carries nothing after it.
    let c = chunk(1, 2);
    let mut b = c.encode();
    let at = HEADER_LEN + 2 + c.worker_id.len() + 8 * 3;
    b[at..at + 4].copy_from_slice(&(MAX_CHUNK_ENVS as u32).to_le_bytes());
    b[at + 4..at + 8].copy_from_slice(&16u32.to_le_bytes());
    let e = TrajectoryChunk::decode(&b).unwrap_err();
    assert!(
        matches!(
            e,
            DecodeError::ShapeMismatch { .. } | DecodeError::Truncated { .. }
        ),
        "{e}"
    );
}

#[test]
fn weights_message_checks_its_hash() {
    let m = WeightsMessage::new(7, 12, "Key2", vec![1, 2, 3, 4, 5]);
    let b = m.encode();
    assert_eq!(WeightsMessage::decode(&b).expect("decodes"), m);
    assert_eq!(m.sha256_hex().len(), 64);
    // The file's last byte (an unsigned message ends with the signature kind, 0).
    let mut bad = b.clone();
    let last = bad.len() - 2;
    bad[last] ^= 0xFF;
    assert_eq!(
        WeightsMessage::decode(&bad).unwrap_err(),
        DecodeError::ShaMismatch
    );
    let mut bad = b.clone();
    let kind = bad.len() - 1;
    bad[kind] = 7;
    assert!(matches!(
        WeightsMessage::decode(&bad),
        Err(DecodeError::Implausible {
            field: "signature kind",
            ..
        })
    ));
    // A signature round-trips.
    let mut signed = m.clone();
    keyest_proto::sign::WeightsSigner::from_secret([5; 32]).sign(&mut signed);
    assert_eq!(WeightsMessage::decode(&signed.encode()).unwrap(), signed);
    // The curricula' scales round-trip; one outside 0..=1 or NaN is refused by name, and
    // the signature covers them.
    let mut staged = m.clone();
    staged.curriculum = CurriculumScales {
        randomization: 0.3,
        commands: 0.7,
    };
    assert_eq!(WeightsMessage::decode(&staged.encode()).unwrap(), staged);
    for (value, field) in [
        (1.5, "curriculum.randomization"),
        (f32::NAN, "curriculum.randomization"),
        (-0.1, "curriculum.commands"),
    ] {
        let mut bad = m.clone();
        if field.ends_with("commands") {
            bad.curriculum.commands = value;
        } else {
            bad.curriculum.randomization = value;
        }
        let e = WeightsMessage::decode(&bad.encode()).unwrap_err();
        assert!(e.to_string().contains(field), "{value}: {e}");
    }
    let key = keyest_proto::sign::WeightsSigner::from_secret([5; 32]);
    let mut signed_staged = staged.clone();
    key.sign(&mut signed_staged);
    let mut altered = signed_staged.clone();
    altered.curriculum.randomization = 1.0;
    let trusted = keyest_proto::sign::TrustedKeys::from_public(&[key.public()]).unwrap();
    assert!(trusted.check(&signed_staged).is_ok());
    assert!(
        trusted.check(&altered).is_err(),
        "an altered curriculum breaks the signature"
    );
    let mut bad = m.clone();
    bad.variant = "no such/variant".into();
    assert!(matches!(
        WeightsMessage::decode(&bad.encode()),
        Err(DecodeError::Implausible {
            field: "variant",
            ..
        })
    ));
}

#[test]
fn robot_messages_round_trip_and_refuse_implausible_values() {
    let s = RobotState {
        sequence: 5,
        stamp_s: 1.25,
        base_ang_vel_rad_s: [0.1, -0.2, 0.3],
        projected_gravity: [0.0, 0.0, -1.0],
        joint_pos_rad: [0.2; NUM_JOINTS],
        joint_vel_rad_s: [-1.0; NUM_JOINTS],
    };
    assert_eq!(RobotState::decode(&s.encode()).expect("decodes"), s);
    let mut bad = s.clone();
    bad.joint_vel_rad_s[4] = 1e6;
    assert!(matches!(
        RobotState::decode(&bad.encode()),
        Err(DecodeError::Implausible {
            field: "joint_vel_rad_s",
            ..
        })
    ));
    let mut bad = s.clone();
    bad.projected_gravity[2] = f32::NAN;
    assert!(matches!(
        RobotState::decode(&bad.encode()),
        Err(DecodeError::NonFinite {
            field: "projected_gravity",
            ..
        })
    ));

    let j = JointTargets {
        sequence: 9,
        stamp_s: 3.0,
        joint_pos_target_rad: [0.5; NUM_JOINTS],
        damping: true,
        policy_version: 4,
    };
    assert_eq!(JointTargets::decode(&j.encode()).expect("decodes"), j);

    let c = CmdVel {
        lin_vel_x_m_s: 0.8,
        lin_vel_y_m_s: -0.1,
        yaw_rate_rad_s: 0.2,
    };
    assert_eq!(CmdVel::decode(&c.encode()).expect("decodes"), c);
    let bad = CmdVel {
        lin_vel_x_m_s: 30.0,
        ..c
    };
    assert!(matches!(
        CmdVel::decode(&bad.encode()),
        Err(DecodeError::Implausible {
            field: "lin_vel_x_m_s",
            ..
        })
    ));
}

/// Deterministic mutations of valid messages (flipped bytes, cuts, splices) never panic: each
/// decodes to a message or to an error. The coverage-guided version is `fuzz/`.
#[test]
fn mutated_messages_never_panic() {
    let seeds: Vec<Vec<u8>> = vec![
        chunk(2, 3).encode(),
        WeightsMessage::new(1, 2, "Key1", vec![9; 40]).encode(),
        CmdVel {
            lin_vel_x_m_s: 0.1,
            lin_vel_y_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }
        .encode(),
    ];
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut decoded = 0;
    for round in 0..3000 {
        let mut b = seeds[round % seeds.len()].clone();
        for _ in 0..1 + next() % 4 {
            let i = (next() as usize) % b.len();
            match next() % 3 {
                0 => b[i] ^= 1 << (next() % 8),
                1 => b.truncate(i.max(1)),
                _ => b.insert(i, next() as u8),
            }
        }
        decoded += TrajectoryChunk::decode(&b).is_ok() as usize;
        decoded += WeightsMessage::decode(&b).is_ok() as usize;
        decoded += RobotState::decode(&b).is_ok() as usize;
        decoded += JointTargets::decode(&b).is_ok() as usize;
        decoded += CmdVel::decode(&b).is_ok() as usize;
    }
    // Some flips land in float payloads and still decode; most mutations must be refused.
    assert!(decoded < 3000, "{decoded} of 3000 mutated messages decoded");
}
