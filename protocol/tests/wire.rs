//! Codec behaviour on good and bad input: round trips for every message kind, and every kind of
//! malformed payload gives its typed error (never a panic).
#![allow(clippy::unwrap_used)]

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::wire::{HEADER_LEN, MAGIC, peek_header};
use kubi_protocol::*;
use proptest::prelude::*;

fn frame(w: u32, h: u32) -> StereoFrame {
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    let codec = JpegCodec::default();
    StereoFrame {
        width: w,
        height: h,
        intrinsics: Intrinsics::zed_mini(w, h),
        baseline_m: 0.063,
        neck: NeckPose::new(0.3, 0.5),
        left_jpeg: codec.encode_rgb(&rgb, w, h).unwrap(),
        right_jpeg: codec.encode_rgb(&rgb, w, h).unwrap(),
    }
}

fn state() -> RobotState {
    RobotState {
        step: 42,
        joints: [0.1, -1.2, 1.5, -1.8, -1.57, 0.0],
        ee_pose: [0.4, -0.2, 0.1, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5],
        gripper: 0.5,
        neck: NeckPose::new(-0.4, 0.6),
        mode: Mode::Teleop,
        faults: faults::WATCHDOG_HOLD,
        ..Default::default()
    }
}

fn round_trip<M: Message + PartialEq + std::fmt::Debug>(msg: &M) {
    let h = Header::new::<M>(7, 1_000, 2_000);
    let bytes = encode(msg, &h).unwrap();
    let (h2, back) = decode::<M>(&bytes).unwrap();
    assert_eq!(h2, h);
    assert_eq!(&back, msg);
}

#[test]
fn every_kind_round_trips() {
    round_trip(&frame(64, 48));
    round_trip(&state());
    round_trip(&TeleopCommand {
        arm_joints: Some([0.0, -1.0, 1.0, 0.0, 1.0, 0.0]),
        gripper: Some(1.0),
        neck: Some(NeckPose::new(0.2, 0.1)),
    });
    round_trip(&TeleopCommand::default());
    round_trip(&EStop {
        action: EStopAction::Engage,
        issuer: "operator".into(),
        reason: "test".into(),
    });
    round_trip(&ModeRequest { mode: Mode::Policy });
    round_trip(&HeadPose::default());
    round_trip(&GazeSample {
        frame_seq: 3,
        left_px: [640.0, 360.0],
        right_px: [600.0, 361.0],
        valid: true,
        head: HeadPose::default(),
    });
    round_trip(&Observation {
        step: 9,
        frame_stamp_ns: 123,
        state: state(),
        frame: frame(32, 32),
    });
    round_trip(&PolicyOutput {
        step: 9,
        arm_chunk: vec![[0.5; 10]; 50],
        neck_chunk: vec![[0.01, -0.02]; 10],
        gaze: [1.0, 2.0, 3.0, 4.0],
        timings: PolicyTimings::default(),
    });
    round_trip(&RecordControl::Start(EpisodeInfo {
        task: "pick-apple".into(),
        apple_position: Some([0.5, -0.1, 0.755]),
        operator_mode: OperatorMode::NoNeck,
        notes: "grid 3".into(),
    }));
    round_trip(&RecordControl::Start(EpisodeInfo::default()));
    round_trip(&RecordControl::Stop {
        outcome: Outcome::Success,
    });
}

#[test]
fn record_control_checks_its_text_and_numbers() {
    let long = RecordControl::Start(EpisodeInfo {
        task: "x".repeat(129),
        ..Default::default()
    });
    assert!(long.validate().is_err());
    let nan = RecordControl::Start(EpisodeInfo {
        apple_position: Some([0.0, f64::NAN, 0.0]),
        ..Default::default()
    });
    assert!(matches!(
        encode(&nan, &Header::new::<RecordControl>(0, 0, 0)),
        Err(EncodeError::Invalid { .. })
    ));
    for m in [OperatorMode::Neck, OperatorMode::NoNeck] {
        assert_eq!(OperatorMode::from_name(m.name()), Some(m));
    }
    for o in [Outcome::Success, Outcome::Failure, Outcome::Unknown] {
        assert_eq!(Outcome::from_name(o.name()), Some(o));
    }
}

#[test]
fn header_layout_is_as_documented() {
    let bytes = encode(
        &ModeRequest { mode: Mode::Hold },
        &Header::new::<ModeRequest>(0x0102, 5, 6),
    )
    .unwrap();
    assert_eq!(&bytes[0..4], &MAGIC);
    assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), PROTOCOL_VERSION);
    assert_eq!(bytes[6], MessageKind::ModeRequest as u8);
    assert_eq!(bytes[7], 0);
    assert_eq!(&bytes[8..16], &0x0102u64.to_le_bytes());
    assert_eq!(&bytes[16..24], &5u64.to_le_bytes());
    assert_eq!(&bytes[24..32], &6u64.to_le_bytes());
    let body_len = u32::from_le_bytes([bytes[32], bytes[33], bytes[34], bytes[35]]) as usize;
    assert_eq!(bytes.len(), HEADER_LEN + body_len);
}

fn good_state_bytes() -> Vec<u8> {
    encode(&state(), &Header::new::<RobotState>(1, 2, 3)).unwrap()
}

#[test]
fn every_truncation_is_a_typed_error() {
    let bytes = good_state_bytes();
    for len in 0..bytes.len() {
        let err = decode::<RobotState>(&bytes[..len]).unwrap_err();
        assert_eq!(err.reason(), DropReason::Truncated, "prefix {len}: {err}");
    }
}

#[test]
fn trailing_bytes_are_rejected() {
    let mut bytes = good_state_bytes();
    bytes.push(0);
    assert!(matches!(
        decode::<RobotState>(&bytes).unwrap_err(),
        kubi_protocol::DecodeError::TrailingBytes(1)
    ));
    // A body_len that under-claims the real body is caught too.
    let mut bytes = good_state_bytes();
    let n = u32::from_le_bytes([bytes[32], bytes[33], bytes[34], bytes[35]]) - 1;
    bytes[32..36].copy_from_slice(&n.to_le_bytes());
    bytes.pop();
    assert!(decode::<RobotState>(&bytes).is_err());
}

#[test]
fn wrong_magic_version_kind_flags() {
    let good = good_state_bytes();
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(
        decode::<RobotState>(&b).unwrap_err().reason(),
        DropReason::BadMagic
    );
    let mut b = good.clone();
    b[4..6].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
    assert!(matches!(
        decode::<RobotState>(&b).unwrap_err(),
        kubi_protocol::DecodeError::WrongVersion { got, supported }
            if got == PROTOCOL_VERSION + 1 && supported == PROTOCOL_VERSION
    ));
    let mut b = good.clone();
    b[6] = MessageKind::TeleopCommand as u8;
    assert!(matches!(
        decode::<RobotState>(&b).unwrap_err(),
        kubi_protocol::DecodeError::WrongKind { expected: MessageKind::RobotState, got }
            if got == MessageKind::TeleopCommand as u8
    ));
    let mut b = good.clone();
    b[6] = 200;
    assert!(matches!(
        decode::<RobotState>(&b).unwrap_err(),
        kubi_protocol::DecodeError::UnknownKind(200)
    ));
    let mut b = good;
    b[7] = 1;
    assert_eq!(
        decode::<RobotState>(&b).unwrap_err().reason(),
        DropReason::BadFlags
    );
}

#[test]
fn oversized_is_rejected_before_decoding() {
    // Claimed body larger than the kind allows.
    let mut b = good_state_bytes();
    b[32..36].copy_from_slice(&(10u32 << 20).to_le_bytes());
    assert_eq!(
        decode::<RobotState>(&b).unwrap_err().reason(),
        DropReason::Oversized
    );
    // Real payload larger than the kind allows.
    let big = vec![0u8; HEADER_LEN + RobotState::MAX_BODY + 1];
    assert_eq!(
        decode::<RobotState>(&big).unwrap_err().reason(),
        DropReason::Oversized
    );
    // A sender cannot produce an oversized message either.
    let huge = PolicyOutput {
        step: 0,
        arm_chunk: vec![[0.0; 10]; 256],
        neck_chunk: vec![[0.0; 2]; 256],
        gaze: [0.0; 4],
        timings: PolicyTimings::default(),
    };
    assert!(encode(&huge, &Header::new::<PolicyOutput>(0, 0, 0)).is_ok());
    let too_long = PolicyOutput {
        arm_chunk: vec![[0.0; 10]; 257],
        ..huge
    };
    assert!(matches!(
        encode(&too_long, &Header::new::<PolicyOutput>(0, 0, 0)),
        Err(EncodeError::Invalid { .. })
    ));
}

#[test]
fn huge_claimed_vector_length_does_not_allocate() {
    // A PolicyOutput body whose arm_chunk claims u64::MAX entries.
    let mut body = vec![0u8]; // step = 0 (varint)
    body.push(253); // varint marker for u64
    body.extend_from_slice(&u64::MAX.to_le_bytes());
    let mut b = Vec::new();
    b.extend_from_slice(&MAGIC);
    b.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    b.push(MessageKind::PolicyOutput as u8);
    b.push(0);
    b.extend_from_slice(&[0u8; 24]);
    b.extend_from_slice(&(body.len() as u32).to_le_bytes());
    b.extend_from_slice(&body);
    let err = decode::<PolicyOutput>(&b).unwrap_err();
    assert_eq!(err.reason(), DropReason::Malformed);
    // bincode's own error is kept as the source, not flattened into text.
    let source = std::error::Error::source(&err).expect("bincode's error as the source");
    assert!(err.to_string().ends_with(&source.to_string()), "{err}");
}

#[test]
fn non_finite_fields_are_invalid_on_both_ends() {
    let mut s = state();
    s.joints[3] = f64::NAN;
    assert!(matches!(
        encode(&s, &Header::new::<RobotState>(0, 0, 0)),
        Err(EncodeError::Invalid { .. })
    ));
    // Forge the NaN on the wire by encoding a valid message and patching the float bytes.
    let cmd = TeleopCommand {
        arm_joints: None,
        gripper: Some(0.25),
        neck: None,
    };
    let mut b = encode(&cmd, &Header::new::<TeleopCommand>(0, 0, 0)).unwrap();
    let pos = b
        .windows(8)
        .position(|w| w == 0.25f64.to_le_bytes())
        .unwrap();
    b[pos..pos + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
    let err = decode::<TeleopCommand>(&b).unwrap_err();
    assert_eq!(err.reason(), DropReason::Invalid, "{err}");
}

#[test]
fn frame_whose_jpeg_disagrees_with_its_size_is_invalid() {
    let mut f = frame(64, 48);
    f.width = 65;
    assert!(matches!(
        encode(&f, &Header::new::<StereoFrame>(0, 0, 0)),
        Err(EncodeError::Invalid { .. })
    ));
    let mut f = frame(64, 48);
    f.right_jpeg = vec![1, 2, 3, 4, 5];
    // The JPEG error is kept as the source, with the field it was found in.
    match f.validate() {
        Err(kubi_protocol::validate::ValidationError::Jpeg { field, source }) => {
            assert_eq!(field, "right_jpeg");
            assert!(matches!(source, kubi_protocol::jpeg::JpegError::NotJpeg));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn peek_header_reads_any_kind() {
    let b = good_state_bytes();
    let (h, len) = peek_header(&b).unwrap();
    assert_eq!(h.kind, MessageKind::RobotState);
    assert_eq!(h.seq, 1);
    assert_eq!(len, b.len() - HEADER_LEN);
}

fn arb_neck() -> impl Strategy<Value = NeckPose> {
    (-3.0f64..3.0, -3.0f64..3.0).prop_map(|(y, p)| NeckPose::new(y, p))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn teleop_round_trips(j in proptest::option::of(proptest::array::uniform6(-10.0f64..10.0)),
                          g in proptest::option::of(-1.0f64..2.0),
                          n in proptest::option::of(arb_neck()),
                          seq: u64, stamp: u64, sent: u64) {
        let cmd = TeleopCommand { arm_joints: j, gripper: g, neck: n };
        let h = Header::new::<TeleopCommand>(seq, stamp, sent);
        let (h2, back) = decode::<TeleopCommand>(&encode(&cmd, &h).unwrap()).unwrap();
        prop_assert_eq!(h2, h);
        prop_assert_eq!(back, cmd);
    }

    #[test]
    fn state_round_trips(joints in proptest::array::uniform6(-6.3f64..6.3), g in 0.0f64..1.0,
                         step: u64, faults: u32, neck in arb_neck()) {
        let s = RobotState { step, joints, gripper: g, faults, neck, ..state() };
        let (_, back) = decode::<RobotState>(&encode(&s, &Header::new::<RobotState>(0, 0, 0)).unwrap()).unwrap();
        prop_assert_eq!(back, s);
    }

    #[test]
    fn policy_output_round_trips(arm in proptest::collection::vec(proptest::array::uniform10(-5.0f32..5.0), 1..60),
                                 neck in proptest::collection::vec(proptest::array::uniform2(-1.0f32..1.0), 0..12),
                                 step: u64) {
        let out = PolicyOutput { step, arm_chunk: arm, neck_chunk: neck, gaze: [1.0; 4], timings: PolicyTimings::default() };
        let (_, back) = decode::<PolicyOutput>(&encode(&out, &Header::new::<PolicyOutput>(0, 0, 0)).unwrap()).unwrap();
        prop_assert_eq!(back, out);
    }

    #[test]
    fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode::<StereoFrame>(&bytes);
        let _ = decode::<RobotState>(&bytes);
        let _ = decode::<TeleopCommand>(&bytes);
        let _ = decode::<EStop>(&bytes);
        let _ = decode::<GazeSample>(&bytes);
        let _ = decode::<Observation>(&bytes);
        let _ = decode::<PolicyOutput>(&bytes);
        let _ = decode::<RecordControl>(&bytes);
    }

    #[test]
    fn garbage_body_behind_a_valid_header_never_panics(body in proptest::collection::vec(any::<u8>(), 0..512), kind in 1u8..12) {
        let mut b = Vec::new();
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
        b.push(kind);
        b.push(0);
        b.extend_from_slice(&[0u8; 24]);
        b.extend_from_slice(&(body.len() as u32).to_le_bytes());
        b.extend_from_slice(&body);
        let _ = decode::<StereoFrame>(&b);
        let _ = decode::<RobotState>(&b);
        let _ = decode::<TeleopCommand>(&b);
        let _ = decode::<EStop>(&b);
        let _ = decode::<ModeRequest>(&b);
        let _ = decode::<HeadPose>(&b);
        let _ = decode::<GazeSample>(&b);
        let _ = decode::<Observation>(&b);
        let _ = decode::<PolicyOutput>(&b);
        let _ = decode::<RecordControl>(&b);
    }

    #[test]
    fn bit_flips_in_a_real_frame_never_panic(flips in proptest::collection::vec((0usize..4096, any::<u8>()), 1..8)) {
        let mut b = encode(&frame(32, 24), &Header::new::<StereoFrame>(0, 0, 0)).unwrap();
        let n = b.len();
        for (at, x) in flips {
            b[at % n] ^= x;
        }
        let _ = decode::<StereoFrame>(&b);
    }
}
