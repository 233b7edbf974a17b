//! The channels of a recording and their schemas.
//!
//! Images and transforms use Foxglove's well-known protobuf schemas so that Foxglove shows them
//! without plugins: `foxglove.CompressedImage` and `foxglove.FrameTransforms` (field numbers as
//! in Foxglove's published `.proto` files; see `docs/recording.md`). Their schema data is a
//! serialized `google.protobuf.FileDescriptorSet`, built here with `prost-types` (no `protoc`,
//! no build script), and the messages are encoded with `prost` structs that mirror it field for
//! field (a test checks the two agree).
//!
//! kubi's own channels (state, command, gaze, head pose, mode, e-stop, camera info) are JSON
//! with a JSON Schema (draft 2020-12), so Python or any other language reads them with nothing
//! but a JSON parser. [`json_schema`] gives each schema.
//!
//! Must not: do I/O or encode messages (that is [`crate::encode`]); it only describes channels.

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use serde_json::{Value, json};

/// MCAP topics of a recording.
pub mod topics {
    pub const CAMERA_LEFT: &str = "/camera/left";
    pub const CAMERA_RIGHT: &str = "/camera/right";
    pub const CAMERA_INFO: &str = "/camera/info";
    pub const TF: &str = "/tf";
    pub const STATE: &str = "/state";
    pub const COMMAND: &str = "/command";
    pub const GAZE: &str = "/gaze";
    pub const HEAD: &str = "/head";
    pub const MODE: &str = "/mode";
    pub const ESTOP: &str = "/estop";
}

/// Frame ids of the transform tree (`/tf`).
pub mod frames {
    pub const WORLD: &str = "world";
    pub const NECK_BASE: &str = "neck_base";
    pub const HEAD: &str = "head";
    pub const CAMERA_LEFT: &str = "camera_left";
    pub const CAMERA_RIGHT: &str = "camera_right";
    pub const ARM_BASE: &str = "arm_base";
    pub const TOOL: &str = "tool";
}

/// Schema names.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";

/// `google.protobuf.Timestamp`.
#[derive(Clone, Copy, PartialEq, Eq, prost::Message)]
pub struct Timestamp {
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

impl Timestamp {
    pub fn from_ns(ns: u64) -> Self {
        Timestamp {
            seconds: (ns / 1_000_000_000) as i64,
            nanos: (ns % 1_000_000_000) as i32,
        }
    }

    /// Back to ns since the epoch (`None` for negative or out-of-range values).
    pub fn to_ns(self) -> Option<u64> {
        let s = u64::try_from(self.seconds).ok()?;
        let n = u64::try_from(self.nanos)
            .ok()
            .filter(|n| *n < 1_000_000_000)?;
        s.checked_mul(1_000_000_000)?.checked_add(n)
    }
}

/// `foxglove.CompressedImage`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "4")]
    pub frame_id: String,
    #[prost(bytes = "vec", tag = "2")]
    pub data: Vec<u8>,
    #[prost(string, tag = "3")]
    pub format: String,
}

/// `foxglove.Vector3`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Vector3 {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, Copy, PartialEq, prost::Message)]
pub struct Quaternion {
    #[prost(double, tag = "1")]
    pub x: f64,
    #[prost(double, tag = "2")]
    pub y: f64,
    #[prost(double, tag = "3")]
    pub z: f64,
    #[prost(double, tag = "4")]
    pub w: f64,
}

/// `foxglove.FrameTransform`: the pose of `child_frame_id` in `parent_frame_id`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransform {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    pub parent_frame_id: String,
    #[prost(string, tag = "3")]
    pub child_frame_id: String,
    #[prost(message, optional, tag = "4")]
    pub translation: Option<Vector3>,
    #[prost(message, optional, tag = "5")]
    pub rotation: Option<Quaternion>,
}

/// `foxglove.FrameTransforms`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransforms {
    #[prost(message, repeated, tag = "1")]
    pub transforms: Vec<FrameTransform>,
}

fn field(name: &str, number: i32, ty: Type, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_owned()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(ty as i32),
        type_name: type_name.map(str::to_owned),
        json_name: Some(json_name(name)),
        ..Default::default()
    }
}

fn repeated(mut f: FieldDescriptorProto) -> FieldDescriptorProto {
    f.label = Some(Label::Repeated as i32);
    f
}

/// protoc's lowerCamelCase JSON name.
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

fn file(
    name: &str,
    package: &str,
    deps: &[&str],
    message: &str,
    fields: Vec<FieldDescriptorProto>,
) -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(name.to_owned()),
        package: Some(package.to_owned()),
        dependency: deps.iter().map(|d| (*d).to_owned()).collect(),
        message_type: vec![DescriptorProto {
            name: Some(message.to_owned()),
            field: fields,
            ..Default::default()
        }],
        syntax: Some("proto3".to_owned()),
        ..Default::default()
    }
}

fn timestamp_file() -> FileDescriptorProto {
    file(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        "Timestamp",
        vec![
            field("seconds", 1, Type::Int64, None),
            field("nanos", 2, Type::Int32, None),
        ],
    )
}

const TS: &str = ".google.protobuf.Timestamp";

/// Schema data of `foxglove.CompressedImage`: a `FileDescriptorSet` with its dependencies.
pub fn compressed_image_descriptor() -> Vec<u8> {
    FileDescriptorSet {
        file: vec![
            timestamp_file(),
            file(
                "foxglove/CompressedImage.proto",
                "foxglove",
                &["google/protobuf/timestamp.proto"],
                "CompressedImage",
                vec![
                    field("timestamp", 1, Type::Message, Some(TS)),
                    field("frame_id", 4, Type::String, None),
                    field("data", 2, Type::Bytes, None),
                    field("format", 3, Type::String, None),
                ],
            ),
        ],
    }
    .encode_to_vec()
}

/// Schema data of `foxglove.FrameTransforms`: a `FileDescriptorSet` with its dependencies.
pub fn frame_transforms_descriptor() -> Vec<u8> {
    let xyz = |w: bool| {
        let mut f = vec![
            field("x", 1, Type::Double, None),
            field("y", 2, Type::Double, None),
            field("z", 3, Type::Double, None),
        ];
        if w {
            f.push(field("w", 4, Type::Double, None));
        }
        f
    };
    FileDescriptorSet {
        file: vec![
            timestamp_file(),
            file(
                "foxglove/Vector3.proto",
                "foxglove",
                &[],
                "Vector3",
                xyz(false),
            ),
            file(
                "foxglove/Quaternion.proto",
                "foxglove",
                &[],
                "Quaternion",
                xyz(true),
            ),
            file(
                "foxglove/FrameTransform.proto",
                "foxglove",
                &[
                    "foxglove/Quaternion.proto",
                    "foxglove/Vector3.proto",
                    "google/protobuf/timestamp.proto",
                ],
                "FrameTransform",
                vec![
                    field("timestamp", 1, Type::Message, Some(TS)),
                    field("parent_frame_id", 2, Type::String, None),
                    field("child_frame_id", 3, Type::String, None),
                    field("translation", 4, Type::Message, Some(".foxglove.Vector3")),
                    field("rotation", 5, Type::Message, Some(".foxglove.Quaternion")),
                ],
            ),
            file(
                "foxglove/FrameTransforms.proto",
                "foxglove",
                &["foxglove/FrameTransform.proto"],
                "FrameTransforms",
                vec![repeated(field(
                    "transforms",
                    1,
                    Type::Message,
                    Some(".foxglove.FrameTransform"),
                ))],
            ),
        ],
    }
    .encode_to_vec()
}

// ---- JSON Schemas of kubi's channels -------------------------------------------------------

fn num(desc: &str) -> Value {
    json!({"type": "number", "description": desc})
}

fn int(desc: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "description": desc})
}

fn nums(n: usize, desc: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": desc})
}

fn nullable(mut v: Value) -> Value {
    if let Some(t) = v.get("type").cloned() {
        v["type"] = json!([t, "null"]);
    }
    v
}

fn object(desc: &str, props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    json!({
        "type": "object",
        "description": desc,
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
}

/// The envelope fields every kubi JSON message starts with.
fn envelope(mut props: Value) -> Value {
    if let Some(m) = props.as_object_mut() {
        m.insert(
            "seq".into(),
            int("publisher's sequence number (envelope; +1 per message, gaps = lost)"),
        );
        m.insert(
            "stamp_ns".into(),
            int("when the data was true (capture/sample), ns since the UNIX epoch; = the MCAP log time"),
        );
        m.insert(
            "sent_ns".into(),
            int("when the publisher sent it, ns since the UNIX epoch"),
        );
    }
    props
}

fn neck() -> Value {
    object(
        "neck angles (rad): yaw about +z (positive left), pitch about the yawed +y (positive down)",
        json!({"yaw": num("rad"), "pitch": num("rad")}),
    )
}

fn head_pose(desc: &str) -> Value {
    object(
        desc,
        json!({
            "orientation": nums(4, "unit quaternion [w, x, y, z], operator world frame (x forward, y left, z up at calibration)"),
            "position": nums(3, "m, operator world frame"),
        }),
    )
}

fn mode() -> Value {
    json!({"type": "string", "enum": ["Hold", "Teleop", "Policy"], "description": "who drives the robot"})
}

fn schema_doc(title: &str, body: Value) -> Value {
    let mut v = body;
    v["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    v["title"] = json!(title);
    v
}

/// The JSON Schema of a kubi JSON channel, by MCAP topic (`None` for the protobuf channels).
pub fn json_schema(topic: &str) -> Option<(&'static str, Value)> {
    use topics::*;
    let (name, body) = match topic {
        CAMERA_INFO => (
            "kubi.CameraInfo",
            object(
                "one stereo frame's camera data (the JPEGs are on /camera/left and /camera/right at the same log time and sequence)",
                envelope(json!({
                    "width": int("per-eye image width, pixels"),
                    "height": int("per-eye image height, pixels"),
                    "intrinsics": object("pinhole intrinsics in pixels, shared by both rectified eyes (u right, v down, top-left pixel centre at (0.5, 0.5))",
                        json!({"fx": num("px"), "fy": num("px"), "cx": num("px"), "cy": num("px")})),
                    "baseline_m": num("stereo baseline, m (the right eye sits this far along the camera's +x)"),
                    "neck": neck(),
                    "left_bytes": int("size of the left JPEG"),
                    "right_bytes": int("size of the right JPEG"),
                })),
            ),
        ),
        STATE => (
            "kubi.RobotState",
            object(
                "robot state at one control step",
                envelope(json!({
                    "step": int("control-loop step counter since the agent started"),
                    "joints": nums(6, "UR5 joint angles, rad, base → wrist 3"),
                    "joint_velocities": nums(6, "rad/s"),
                    "ee_pose": nums(10, "end effector (TCP), world frame: [x, y, z (m), r00, r10, r20, r01, r11, r21 (first two rotation columns), gripper]"),
                    "gripper": num("0 open … 1 closed"),
                    "neck": neck(),
                    "mode": mode(),
                    "faults": int("fault bits: 1 e-stop latched, 2 watchdog hold, 4 last command rejected, 8 last command clamped, 16 hardware, 32 policy stalled"),
                    "safety": object("running totals of the safety layer since the agent started", json!({
                        "non_finite": int("commands with NaN/inf (rejected)"),
                        "joint_limit": int("arm targets outside joint limits (rejected)"),
                        "velocity_clamped": int("arm targets that needed a velocity clamp"),
                        "neck_clamped": int("neck targets outside the neck's range (clamped)"),
                        "workspace": int("arm targets below the desk (rejected)"),
                        "watchdog_holds": int("times the watchdog switched to hold"),
                        "estop_refused": int("commands refused while the e-stop was latched"),
                        "malformed": int("payloads on the command keys that failed to decode"),
                    })),
                })),
            ),
        ),
        COMMAND => (
            "kubi.TeleopCommand",
            object(
                "operator → robot command; a null part keeps its previous target",
                envelope(json!({
                    "arm_joints": nullable(nums(6, "UR5 joint targets, rad (leader arm)")),
                    "gripper": nullable(num("gripper target, 0 open … 1 closed")),
                    "neck": {"anyOf": [neck(), {"type": "null"}], "description": "neck target"},
                })),
            ),
        ),
        GAZE => (
            "kubi.GazeSample",
            object(
                "operator gaze in image pixels (where each eye's ray meets its virtual plane; the paper's 4-D gaze)",
                envelope(json!({
                    "frame_seq": int("envelope seq of the stereo frame (see /camera/info seq) the gaze was intersected with"),
                    "left_px": nums(2, "[u, v] in the left image, pixels (may lie outside the image)"),
                    "right_px": nums(2, "[u, v] in the right image, pixels"),
                    "valid": {"type": "boolean", "description": "the tracker's own validity (blinks, lost pupils)"},
                    "head": head_pose("head pose at the same instant"),
                })),
            ),
        ),
        HEAD => ("kubi.HeadPose", {
            let mut h = head_pose("operator head pose (HMD tracker)");
            h["properties"] = envelope(h["properties"].take());
            h["required"] = json!(["orientation", "position", "seq", "stamp_ns", "sent_ns"]);
            h
        }),
        MODE => (
            "kubi.ModeRequest",
            object(
                "request to switch who drives the robot",
                envelope(json!({"mode": mode()})),
            ),
        ),
        ESTOP => (
            "kubi.EStop",
            object(
                "e-stop engage (stop and latch) or reset",
                envelope(json!({
                    "action": {"type": "string", "enum": ["Engage", "Reset"]},
                    "issuer": {"type": "string", "description": "who sent it"},
                    "reason": {"type": "string", "description": "why"},
                })),
            ),
        ),
        _ => return None,
    };
    Some((name, schema_doc(name, body)))
}

/// Every MCAP topic of a recording with its schema name and message encoding.
pub fn all_topics() -> [(&'static str, &'static str, &'static str); 10] {
    use topics::*;
    [
        (CAMERA_LEFT, COMPRESSED_IMAGE, "protobuf"),
        (CAMERA_RIGHT, COMPRESSED_IMAGE, "protobuf"),
        (CAMERA_INFO, "kubi.CameraInfo", "json"),
        (TF, FRAME_TRANSFORMS, "protobuf"),
        (STATE, "kubi.RobotState", "json"),
        (COMMAND, "kubi.TeleopCommand", "json"),
        (GAZE, "kubi.GazeSample", "json"),
        (HEAD, "kubi.HeadPose", "json"),
        (MODE, "kubi.ModeRequest", "json"),
        (ESTOP, "kubi.EStop", "json"),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (field number, wire type) of each top-level field of a protobuf message.
    fn wire_fields(mut b: &[u8]) -> Vec<(u64, u64)> {
        fn varint(b: &mut &[u8]) -> u64 {
            let mut v = 0u64;
            for i in 0..10 {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7f) << (7 * i);
                if byte & 0x80 == 0 {
                    break;
                }
            }
            v
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let key = varint(&mut b);
            let (num, wt) = (key >> 3, key & 7);
            match wt {
                0 => {
                    varint(&mut b);
                }
                1 => b = &b[8..],
                2 => {
                    let n = varint(&mut b) as usize;
                    b = &b[n..];
                }
                5 => b = &b[4..],
                _ => panic!("wire type {wt}"),
            }
            out.push((num, wt));
        }
        out
    }

    fn wire_type(t: i32) -> u64 {
        match Type::try_from(t).unwrap() {
            Type::Double => 1,
            Type::Int64 | Type::Int32 => 0,
            Type::String | Type::Bytes | Type::Message => 2,
            other => panic!("{other:?}"),
        }
    }

    /// The prost structs and the descriptor agree: every field the struct writes has the
    /// number and wire type the descriptor declares.
    fn check(descriptor: &[u8], message: &str, encoded: &[u8]) {
        let set = FileDescriptorSet::decode(descriptor).unwrap();
        let d = set
            .file
            .iter()
            .flat_map(|f| f.message_type.iter())
            .find(|m| m.name() == message)
            .unwrap();
        let fields = wire_fields(encoded);
        assert!(!fields.is_empty());
        for (num, wt) in fields {
            let f = d
                .field
                .iter()
                .find(|f| f.number() as u64 == num)
                .unwrap_or_else(|| panic!("{message}: field {num} not in the descriptor"));
            assert_eq!(wire_type(f.r#type.unwrap()), wt, "{message}.{}", f.name());
        }
    }

    #[test]
    fn prost_structs_match_their_descriptors() {
        let img = CompressedImage {
            timestamp: Some(Timestamp::from_ns(1_700_000_000_123_456_789)),
            frame_id: "camera_left".into(),
            data: vec![0xff, 0xd8, 1, 2],
            format: "jpeg".into(),
        };
        check(
            &compressed_image_descriptor(),
            "CompressedImage",
            &img.encode_to_vec(),
        );
        let t = FrameTransform {
            timestamp: Some(Timestamp::from_ns(5)),
            parent_frame_id: "world".into(),
            child_frame_id: "tool".into(),
            translation: Some(Vector3 {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            }),
            rotation: Some(Quaternion {
                x: 0.1,
                y: 0.2,
                z: 0.3,
                w: 0.9,
            }),
        };
        check(
            &frame_transforms_descriptor(),
            "FrameTransform",
            &t.encode_to_vec(),
        );
        check(
            &frame_transforms_descriptor(),
            "Vector3",
            &t.translation.unwrap().encode_to_vec(),
        );
        check(
            &frame_transforms_descriptor(),
            "Quaternion",
            &t.rotation.unwrap().encode_to_vec(),
        );
        check(
            &frame_transforms_descriptor(),
            "FrameTransforms",
            &FrameTransforms {
                transforms: vec![t.clone(), t],
            }
            .encode_to_vec(),
        );
        check(
            &frame_transforms_descriptor(),
            "Timestamp",
            &Timestamp::from_ns(15_000_000_005).encode_to_vec(),
        );
    }

    #[test]
    fn descriptor_sets_are_self_contained() {
        for data in [compressed_image_descriptor(), frame_transforms_descriptor()] {
            let set = FileDescriptorSet::decode(data.as_slice()).unwrap();
            let names: Vec<&str> = set.file.iter().map(|f| f.name()).collect();
            for f in &set.file {
                for dep in &f.dependency {
                    assert!(names.contains(&dep.as_str()), "{dep} missing");
                }
            }
        }
    }

    #[test]
    fn timestamps_round_trip() {
        for ns in [
            0u64,
            1,
            999_999_999,
            1_000_000_000,
            1_750_000_000_123_456_789,
        ] {
            assert_eq!(Timestamp::from_ns(ns).to_ns(), Some(ns));
        }
        assert_eq!(
            Timestamp {
                seconds: -1,
                nanos: 0
            }
            .to_ns(),
            None
        );
        assert_eq!(json_name("parent_frame_id"), "parentFrameId");
    }

    #[test]
    fn every_json_topic_has_a_schema() {
        for (topic, name, encoding) in all_topics() {
            match json_schema(topic) {
                Some((n, s)) => {
                    assert_eq!(encoding, "json");
                    assert_eq!(n, name);
                    assert_eq!(s["title"], name);
                    assert_eq!(s["type"], "object");
                }
                None => assert_eq!(encoding, "protobuf", "{topic}"),
            }
        }
    }
}
