//! Pure functions between protocol messages and a recording's channel payloads, both ways; no
//! I/O. The writer calls the `encode_*` side, replay and the tests the `decode_*` side.
//!
//! - A stereo frame becomes three MCAP messages with the same log time and sequence:
//!   `/camera/info` (JSON: size, intrinsics, baseline, neck at capture), `/camera/left` and
//!   `/camera/right` (`foxglove.CompressedImage`, the JPEG bytes untouched).
//! - A robot state becomes `/state` (JSON) and `/tf` (`foxglove.FrameTransforms`: the neck, the
//!   two cameras and the tool at the state's sample time, mounted as the robot's
//!   [`RobotModel`] says).
//! - Every other message is one JSON message: the envelope's `seq`, `stamp_ns`, `sent_ns`
//!   followed by the message's own fields (the protocol types' serde layout).
//!
//! Log time is always the envelope's `stamp_ns` (capture / sample time), the MCAP sequence its
//! `seq` (low 32 bits).
//!
//! Must not: do I/O, or use the sim's geometry constants for a robot (the mounting comes from
//! the [`RobotModel`] it is given).

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::messages::{NeckPose, RobotState, StereoFrame};
use kubi_protocol::rotation::{Pose10, RotationError, base_from_optical, head_rotation};
use kubi_protocol::validate::ValidationError;
use kubi_protocol::{Header, Message, MessageKind, PROTOCOL_VERSION};
use kubi_robot_model::{Eye, RobotModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use prost::Message as _;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::schema::{self, frames, topics};

/// Why a payload could not be turned into channel messages or back.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    #[error("protobuf: {0}")]
    Protobuf(#[from] prost::DecodeError),
    /// Decoded, but not a valid message (checked like the wire's).
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The state's end-effector pose is not a proper rotation.
    #[error("ee_pose: {0}")]
    Pose(#[source] RotationError),
}

/// One MCAP message to write.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelMessage {
    pub topic: &'static str,
    pub data: Vec<u8>,
}

/// A kubi JSON message: the envelope fields, then the message's own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stamped<T> {
    pub seq: u64,
    pub stamp_ns: u64,
    pub sent_ns: u64,
    #[serde(flatten)]
    pub msg: T,
}

/// `/camera/info`: everything of a stereo frame but the JPEGs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub seq: u64,
    pub stamp_ns: u64,
    pub sent_ns: u64,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub baseline_m: f64,
    pub neck: NeckPose,
    pub left_bytes: u64,
    pub right_bytes: u64,
}

fn json<T: Serialize>(v: &T) -> Result<Vec<u8>, CodecError> {
    Ok(serde_json::to_vec(v)?)
}

/// A message as JSON with its envelope.
pub fn encode_json<M: Message>(
    topic: &'static str,
    header: &Header,
    msg: &M,
) -> Result<ChannelMessage, CodecError> {
    Ok(ChannelMessage {
        topic,
        data: json(&Stamped {
            seq: header.seq,
            stamp_ns: header.stamp_ns,
            sent_ns: header.sent_ns,
            msg,
        })?,
    })
}

/// A kubi JSON message back into its envelope and message (validated like the wire's).
pub fn decode_json<M: Message + DeserializeOwned>(data: &[u8]) -> Result<(Header, M), CodecError> {
    let s: Stamped<M> = serde_json::from_slice(data)?;
    s.msg.validate()?;
    Ok((header_of::<M>(s.seq, s.stamp_ns, s.sent_ns), s.msg))
}

fn header_of<M: Message>(seq: u64, stamp_ns: u64, sent_ns: u64) -> Header {
    Header {
        version: PROTOCOL_VERSION,
        kind: M::KIND,
        seq,
        stamp_ns,
        sent_ns,
    }
}

/// A stereo frame: `[/camera/info, /camera/left, /camera/right]`.
pub fn encode_frame(header: &Header, f: &StereoFrame) -> Result<[ChannelMessage; 3], CodecError> {
    let info = CameraInfo {
        seq: header.seq,
        stamp_ns: header.stamp_ns,
        sent_ns: header.sent_ns,
        width: f.width,
        height: f.height,
        intrinsics: f.intrinsics,
        baseline_m: f.baseline_m,
        neck: f.neck,
        left_bytes: f.left_jpeg.len() as u64,
        right_bytes: f.right_jpeg.len() as u64,
    };
    let image = |frame_id: &str, data: &[u8]| {
        schema::CompressedImage {
            timestamp: Some(schema::Timestamp::from_ns(header.stamp_ns)),
            frame_id: frame_id.to_owned(),
            data: data.to_vec(),
            format: "jpeg".to_owned(),
        }
        .encode_to_vec()
    };
    Ok([
        ChannelMessage {
            topic: topics::CAMERA_INFO,
            data: json(&info)?,
        },
        ChannelMessage {
            topic: topics::CAMERA_LEFT,
            data: image(frames::CAMERA_LEFT, &f.left_jpeg),
        },
        ChannelMessage {
            topic: topics::CAMERA_RIGHT,
            data: image(frames::CAMERA_RIGHT, &f.right_jpeg),
        },
    ])
}

/// `/camera/info` back into the frame's envelope and everything but the JPEGs.
pub fn decode_camera_info(data: &[u8]) -> Result<CameraInfo, CodecError> {
    Ok(serde_json::from_slice(data)?)
}

/// A `foxglove.CompressedImage` (the JPEG and its stamp).
pub fn decode_image(data: &[u8]) -> Result<schema::CompressedImage, CodecError> {
    Ok(schema::CompressedImage::decode(data)?)
}

/// Rebuild the frame from its three channel messages (validated like the wire's).
pub fn decode_frame(
    info: &CameraInfo,
    left: schema::CompressedImage,
    right: schema::CompressedImage,
) -> Result<(Header, StereoFrame), CodecError> {
    let frame = StereoFrame {
        width: info.width,
        height: info.height,
        intrinsics: info.intrinsics,
        baseline_m: info.baseline_m,
        neck: info.neck,
        left_jpeg: left.data,
        right_jpeg: right.data,
    };
    frame.validate()?;
    Ok((
        header_of::<StereoFrame>(info.seq, info.stamp_ns, info.sent_ns),
        frame,
    ))
}

/// A robot state: `/state` and, when its end-effector pose is a proper rotation, `/tf` (the
/// mounting from `model`).
pub fn encode_state(
    header: &Header,
    s: &RobotState,
    model: &RobotModel,
) -> Result<(ChannelMessage, Option<ChannelMessage>), CodecError> {
    let tf = transforms(header.stamp_ns, s, model)
        .ok()
        .map(|t| ChannelMessage {
            topic: topics::TF,
            data: t.encode_to_vec(),
        });
    Ok((encode_json(topics::STATE, header, s)?, tf))
}

fn transform(
    stamp_ns: u64,
    parent: &str,
    child: &str,
    t: &Isometry3<f64>,
) -> schema::FrameTransform {
    let v = t.translation.vector;
    let q = t.rotation;
    schema::FrameTransform {
        timestamp: Some(schema::Timestamp::from_ns(stamp_ns)),
        parent_frame_id: parent.to_owned(),
        child_frame_id: child.to_owned(),
        translation: Some(schema::Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }),
        rotation: Some(schema::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// The transform tree at a state: `world → neck_base → head → camera_left / camera_right`
/// (the mounting from `model`'s head, the neck from the state) and `world → arm_base` (from
/// `model`'s arm mount), `world → tool` (the end effector from the state's 10-D pose).
pub fn transforms(
    stamp_ns: u64,
    s: &RobotState,
    model: &RobotModel,
) -> Result<schema::FrameTransforms, CodecError> {
    let pivot = model.neck_base();
    let head = Isometry3::from_parts(
        Translation3::identity(),
        head_rotation(s.neck.yaw, s.neck.pitch),
    );
    let optical = UnitQuaternion::from_rotation_matrix(&base_from_optical());
    let eye = |eye: Eye| Isometry3::from_parts(Translation3::from(model.eye_offset(eye)), optical);
    let tool = Pose10::from_array(&s.ee_pose)
        .map_err(CodecError::Pose)?
        .isometry();
    Ok(schema::FrameTransforms {
        transforms: vec![
            transform(stamp_ns, frames::WORLD, frames::NECK_BASE, &pivot),
            transform(stamp_ns, frames::NECK_BASE, frames::HEAD, &head),
            transform(stamp_ns, frames::HEAD, frames::CAMERA_LEFT, &eye(Eye::Left)),
            transform(
                stamp_ns,
                frames::HEAD,
                frames::CAMERA_RIGHT,
                &eye(Eye::Right),
            ),
            transform(stamp_ns, frames::WORLD, frames::ARM_BASE, &model.arm_base()),
            transform(stamp_ns, frames::WORLD, frames::TOOL, &tool),
        ],
    })
}

/// A `foxglove.FrameTransforms`.
pub fn decode_transforms(data: &[u8]) -> Result<schema::FrameTransforms, CodecError> {
    Ok(schema::FrameTransforms::decode(data)?)
}

/// The JSON topic a kind is written to (frames and states have their own encoders).
pub fn json_topic(kind: MessageKind) -> Option<&'static str> {
    match kind {
        MessageKind::TeleopCommand => Some(topics::COMMAND),
        MessageKind::GazeSample => Some(topics::GAZE),
        MessageKind::HeadPose => Some(topics::HEAD),
        MessageKind::ModeRequest => Some(topics::MODE),
        MessageKind::EStop => Some(topics::ESTOP),
        MessageKind::RobotState => Some(topics::STATE),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kubi_protocol::jpeg::JpegCodec;
    use kubi_protocol::messages::*;
    use kubi_protocol::test_scene;
    use kubi_robot_model::{Eye, scene};
    use serde_json::Value;
    use std::collections::BTreeMap;
    use std::error::Error as _;

    fn header<M: Message>(seq: u64) -> Header {
        Header::new::<M>(seq, 1_750_000_000_000_000_123, 1_750_000_000_000_500_000)
    }

    fn frame() -> StereoFrame {
        let (l, r) = test_scene::stereo_pair(64, 48);
        let (lj, rj) = JpegCodec::default().encode_stereo(&l, &r, 64, 48).unwrap();
        StereoFrame {
            width: 64,
            height: 48,
            intrinsics: Intrinsics::zed_mini(64, 48),
            baseline_m: 0.063,
            neck: NeckPose::new(0.3, 0.6),
            left_jpeg: lj,
            right_jpeg: rj,
        }
    }

    fn state() -> RobotState {
        let tool = scene::home_tcp();
        RobotState {
            step: 7,
            joints: scene::HOME_Q,
            ee_pose: Pose10::from_isometry(&tool, 0.25).to_array(),
            gripper: 0.25,
            neck: NeckPose::new(-0.4, 0.7),
            mode: Mode::Teleop,
            faults: 2,
            safety: SafetyCounters {
                malformed: 3,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    /// A small JSON Schema check: types, required, additionalProperties false, array sizes,
    /// enums and anyOf — enough to keep the published schemas and the encoder in step.
    fn conforms(schema: &Value, v: &Value, path: &str) -> Result<(), String> {
        if let Some(any) = schema.get("anyOf").and_then(Value::as_array) {
            return if any.iter().any(|s| conforms(s, v, path).is_ok()) {
                Ok(())
            } else {
                Err(format!("{path}: {v} matches none of anyOf"))
            };
        }
        if let Some(e) = schema.get("enum").and_then(Value::as_array)
            && !e.contains(v)
        {
            return Err(format!("{path}: {v} not in {e:?}"));
        }
        let types: Vec<&str> = match schema.get("type") {
            Some(Value::String(t)) => vec![t.as_str()],
            Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
            _ => vec![],
        };
        let ty = match v {
            Value::Null => "null",
            Value::Bool(_) => "boolean",
            Value::Number(n) if n.is_u64() || n.is_i64() => "integer",
            Value::Number(_) => "number",
            Value::String(_) => "string",
            Value::Array(_) => "array",
            Value::Object(_) => "object",
        };
        let ok = types.is_empty()
            || types.contains(&ty)
            || (ty == "integer" && types.contains(&"number"));
        if !ok {
            return Err(format!("{path}: {ty} is not {types:?}"));
        }
        match v {
            Value::Object(m) => {
                let props = schema["properties"]
                    .as_object()
                    .ok_or(format!("{path}: no properties"))?;
                for k in m.keys() {
                    if !props.contains_key(k) {
                        return Err(format!("{path}.{k} is not in the schema"));
                    }
                }
                for r in schema["required"]
                    .as_array()
                    .ok_or(format!("{path}: no required"))?
                {
                    if !m.contains_key(r.as_str().unwrap_or_default()) {
                        return Err(format!("{path}.{r} missing"));
                    }
                }
                for (k, sub) in m {
                    conforms(&props[k], sub, &format!("{path}.{k}"))?;
                }
            }
            Value::Array(a) => {
                let n = a.len() as u64;
                if schema
                    .get("minItems")
                    .and_then(Value::as_u64)
                    .is_some_and(|min| n < min)
                    || schema
                        .get("maxItems")
                        .and_then(Value::as_u64)
                        .is_some_and(|max| n > max)
                {
                    return Err(format!("{path}: {n} items"));
                }
                if let Some(items) = schema.get("items") {
                    for (i, x) in a.iter().enumerate() {
                        conforms(items, x, &format!("{path}[{i}]"))?;
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn check_schema(m: &ChannelMessage) {
        let (_, schema) = schema::json_schema(m.topic).unwrap();
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        conforms(&schema, &v, m.topic).unwrap();
    }

    #[test]
    fn frames_split_into_info_and_two_images_and_come_back() {
        let h = header::<StereoFrame>(41);
        let f = frame();
        let [info, left, right] = encode_frame(&h, &f).unwrap();
        assert_eq!(
            (info.topic, left.topic, right.topic),
            (
                topics::CAMERA_INFO,
                topics::CAMERA_LEFT,
                topics::CAMERA_RIGHT
            )
        );
        check_schema(&info);
        let l = decode_image(&left.data).unwrap();
        assert_eq!(l.format, "jpeg");
        assert_eq!(l.frame_id, frames::CAMERA_LEFT);
        assert_eq!(l.timestamp.unwrap().to_ns(), Some(h.stamp_ns));
        let i = decode_camera_info(&info.data).unwrap();
        assert_eq!(
            (i.left_bytes, i.right_bytes),
            (f.left_jpeg.len() as u64, f.right_jpeg.len() as u64)
        );
        let (h2, f2) = decode_frame(&i, l, decode_image(&right.data).unwrap()).unwrap();
        assert_eq!((h2, f2), (h, f));
    }

    #[test]
    fn a_frame_with_a_foreign_jpeg_is_refused() {
        let h = header::<StereoFrame>(1);
        let [info, left, _] = encode_frame(&h, &frame()).unwrap();
        let mut wrong = decode_image(&left.data).unwrap();
        wrong.data.truncate(10);
        let i = decode_camera_info(&info.data).unwrap();
        assert!(matches!(
            decode_frame(&i, decode_image(&left.data).unwrap(), wrong),
            Err(CodecError::Invalid(_))
        ));
    }

    /// A decoded `/tf` as child frame → (parent frame, pose in the parent).
    fn tree(tf: &schema::FrameTransforms) -> BTreeMap<String, (String, Isometry3<f64>)> {
        tf.transforms
            .iter()
            .map(|t| {
                let v = t.translation.unwrap();
                let q = t.rotation.unwrap();
                let pose = Isometry3::from_parts(
                    Translation3::new(v.x, v.y, v.z),
                    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
                );
                (t.child_frame_id.clone(), (t.parent_frame_id.clone(), pose))
            })
            .collect()
    }

    /// The world pose of `frame`, composed up the tree.
    fn world_pose(
        tree: &BTreeMap<String, (String, Isometry3<f64>)>,
        frame: &str,
    ) -> Isometry3<f64> {
        let mut pose = Isometry3::identity();
        let mut at = frame.to_owned();
        while at != frames::WORLD {
            let (parent, t) = &tree[&at];
            pose = t * pose;
            at = parent.clone();
        }
        pose
    }

    fn assert_same_pose(a: &Isometry3<f64>, b: &Isometry3<f64>) {
        assert!(
            (a.translation.vector - b.translation.vector).norm() < 1e-9,
            "{a} vs {b}"
        );
        assert!(a.rotation.angle_to(&b.rotation) < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn states_give_json_and_the_transform_tree() {
        let h = header::<RobotState>(9);
        let s = state();
        let (json, tf) = encode_state(&h, &s, &RobotModel::desk()).unwrap();
        check_schema(&json);
        assert_eq!(decode_json::<RobotState>(&json.data).unwrap(), (h, s));
        let tf = decode_transforms(&tf.unwrap().data).unwrap();
        let tree = tree(&tf);
        assert_eq!(tree[frames::NECK_BASE].0, frames::WORLD);
        assert_eq!(tree[frames::HEAD].0, frames::NECK_BASE);
        assert_eq!(tree[frames::CAMERA_LEFT].0, frames::HEAD);
        // Composing world → neck_base → head → camera_left gives the scene's camera pose.
        for (child, eye) in [
            (frames::CAMERA_LEFT, scene::Eye::Left),
            (frames::CAMERA_RIGHT, scene::Eye::Right),
        ] {
            assert_same_pose(&world_pose(&tree, child), &scene::camera_pose(&s.neck, eye));
        }
        assert_same_pose(&world_pose(&tree, frames::ARM_BASE), &scene::arm().base);
        let tool = world_pose(&tree, frames::TOOL);
        assert!((tool.translation.vector - scene::home_tcp().translation.vector).norm() < 1e-9);
        for t in &tf.transforms {
            assert_eq!(t.timestamp.unwrap().to_ns(), Some(h.stamp_ns));
        }
    }

    #[test]
    fn another_robot_model_moves_the_transform_tree_with_it() {
        let s = state();
        let mut model = RobotModel::desk();
        model.head.neck_pivot = [0.1, -0.05, 1.40];
        model.head.camera_offset = [0.09, 0.01, 0.05];
        model.head.stereo_baseline_m = 0.12;
        model.arm.base_position = [0.30, -0.45, 0.90];
        model.arm.base_yaw = 2.5;
        let desk = tree(&transforms(1, &s, &RobotModel::desk()).unwrap());
        let other = tree(&transforms(1, &s, &model).unwrap());
        for eye in Eye::BOTH {
            let child = match eye {
                Eye::Left => frames::CAMERA_LEFT,
                Eye::Right => frames::CAMERA_RIGHT,
            };
            let cam = world_pose(&other, child);
            // The robot's own geometry, not the sim's.
            assert_same_pose(&cam, &model.camera_pose(&s.neck, eye));
            let sim = world_pose(&desk, child);
            assert!((cam.translation.vector - sim.translation.vector).norm() > 0.05);
        }
        let l = world_pose(&other, frames::CAMERA_LEFT).translation.vector;
        let r = world_pose(&other, frames::CAMERA_RIGHT).translation.vector;
        assert!(((l - r).norm() - 0.12).abs() < 1e-12);
        assert_same_pose(&world_pose(&other, frames::NECK_BASE), &model.neck_base());
        assert_same_pose(&world_pose(&other, frames::ARM_BASE), &model.arm_base());
        assert!(
            world_pose(&other, frames::ARM_BASE)
                .rotation
                .angle_to(&world_pose(&desk, frames::ARM_BASE).rotation)
                > 0.5
        );
        // The tool comes from the state, whatever the model.
        assert_same_pose(
            &world_pose(&other, frames::TOOL),
            &world_pose(&desk, frames::TOOL),
        );
    }

    #[test]
    fn every_json_message_matches_its_schema_and_round_trips() {
        let cmd = TeleopCommand {
            arm_joints: Some([0.1, -1.0, 1.2, 0.0, 1.5, 0.0]),
            gripper: None,
            neck: Some(NeckPose::new(0.2, 0.4)),
        };
        let m = encode_json(topics::COMMAND, &header::<TeleopCommand>(1), &cmd).unwrap();
        check_schema(&m);
        assert_eq!(decode_json::<TeleopCommand>(&m.data).unwrap().1, cmd);
        let empty = encode_json(
            topics::COMMAND,
            &header::<TeleopCommand>(2),
            &TeleopCommand::default(),
        )
        .unwrap();
        check_schema(&empty);

        let gaze = GazeSample {
            frame_seq: 12,
            left_px: [640.25, 360.5],
            right_px: [-3.0, 1000.125],
            valid: true,
            head: HeadPose {
                orientation: [0.0, 0.6, 0.0, 0.8],
                position: [0.1, 0.0, 1.6],
            },
        };
        let m = encode_json(topics::GAZE, &header::<GazeSample>(3), &gaze).unwrap();
        check_schema(&m);
        assert_eq!(decode_json::<GazeSample>(&m.data).unwrap().1, gaze);

        let m = encode_json(topics::HEAD, &header::<HeadPose>(4), &gaze.head).unwrap();
        check_schema(&m);
        assert_eq!(decode_json::<HeadPose>(&m.data).unwrap().1, gaze.head);

        let mode = ModeRequest { mode: Mode::Policy };
        let m = encode_json(topics::MODE, &header::<ModeRequest>(5), &mode).unwrap();
        check_schema(&m);
        assert_eq!(decode_json::<ModeRequest>(&m.data).unwrap().1, mode);

        let e = EStop {
            action: EStopAction::Engage,
            issuer: "operator".into(),
            reason: "test".into(),
        };
        let m = encode_json(topics::ESTOP, &header::<EStop>(6), &e).unwrap();
        check_schema(&m);
        let (h, back) = decode_json::<EStop>(&m.data).unwrap();
        assert_eq!((h.seq, h.kind, back), (6, MessageKind::EStop, e));
    }

    #[test]
    fn malformed_channel_payloads_are_errors_not_panics() {
        assert!(decode_json::<RobotState>(b"{").is_err());
        assert!(decode_json::<RobotState>(b"{\"seq\":1}").is_err());
        // Valid JSON, invalid message (gripper outside 0..1).
        let h = header::<RobotState>(1);
        let mut s = state();
        s.gripper = 0.5;
        let mut v: Value =
            serde_json::from_slice(&encode_json(topics::STATE, &h, &s).unwrap().data).unwrap();
        v["gripper"] = serde_json::json!(7.0);
        assert!(matches!(
            decode_json::<RobotState>(&serde_json::to_vec(&v).unwrap()),
            Err(CodecError::Invalid(_))
        ));
        assert!(matches!(
            decode_image(&[0xff, 0xff, 0xff]),
            Err(CodecError::Protobuf(_))
        ));
        assert!(decode_transforms(&[0x0a, 0x05]).is_err());
        let mut bad = state();
        bad.ee_pose = [0.0; 10];
        let (json, tf) = encode_state(&h, &bad, &RobotModel::desk()).unwrap();
        assert!(tf.is_none(), "a degenerate pose has no transform");
        check_schema(&json);
    }

    #[test]
    fn codec_errors_keep_their_cause() {
        let e = decode_json::<RobotState>(b"{").unwrap_err();
        assert!(matches!(e, CodecError::Json(_)));
        let cause = e.source().unwrap();
        assert!(cause.downcast_ref::<serde_json::Error>().is_some());
        assert!(e.to_string().starts_with("json: "), "{e}");

        let e = decode_transforms(&[0x0a, 0x05]).unwrap_err();
        assert!(
            e.source()
                .unwrap()
                .downcast_ref::<prost::DecodeError>()
                .is_some()
        );

        let mut bad = state();
        bad.ee_pose = [0.0; 10];
        let e = transforms(1, &bad, &RobotModel::desk()).unwrap_err();
        assert_eq!(
            e.source().unwrap().downcast_ref::<RotationError>(),
            Some(&RotationError::Degenerate)
        );
        assert!(e.to_string().starts_with("ee_pose: "), "{e}");
    }
}
