//! The recorded robot's body from a file: a TOML file in [`RobotModel`]'s layout, for the
//! recorder's `/tf` (`kubi record --robot-model FILE`).
//!
//! ```toml
//! [arm]
//! base_position = [0.25, -0.51, 0.97]   # m, world frame
//! base_yaw = 3.141592653589793          # rad about world z
//! tool_length = 0.145                   # m, flange → TCP
//! [head]
//! neck_pivot = [0.0, 0.0, 1.27]         # m, world frame
//! camera_offset = [0.06, 0.0, 0.08]     # m, head frame (x forward, y left, z up)
//! stereo_baseline_m = 0.063
//! ```
//!
//! Must not: fill in missing fields or accept unknown ones (a typo would silently give the
//! sim's numbers), or read anything but the one file.

use std::path::Path;

use kubi_robot_model::RobotModel;

use crate::RecordError;

/// Read a robot model from the TOML file at `path` (every field required, unknown keys
/// refused).
pub fn read_robot_model(path: &Path) -> Result<RobotModel, RecordError> {
    let text = std::fs::read_to_string(path).map_err(|e| RecordError::io(path, e))?;
    toml::from_str(&text).map_err(|source| RecordError::RobotModel {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    /// The example file in this module's header.
    fn documented_file() -> String {
        include_str!("robot_model.rs")
            .lines()
            .skip_while(|l| !l.starts_with("//! ```toml"))
            .skip(1)
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| l.trim_start_matches("//!").trim_start())
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_documented_file_is_the_desk_model_and_typos_are_refused() {
        let desk_file = documented_file();
        assert!(desk_file.contains("[head]"), "{desk_file}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot-model.toml");
        std::fs::write(&path, &desk_file).unwrap();
        let model = read_robot_model(&path).unwrap();
        let desk = RobotModel::desk();
        assert_eq!(model.head, desk.head);
        assert_eq!(model.arm.base_yaw, desk.arm.base_yaw);
        assert_eq!(model.arm.tool_length, desk.arm.tool_length);
        for (a, b) in model.arm.base_position.iter().zip(desk.arm.base_position) {
            assert!((a - b).abs() < 1e-12);
        }

        std::fs::write(&path, desk_file.replace("neck_pivot", "neck_pivto")).unwrap();
        let e = read_robot_model(&path).unwrap_err();
        assert!(matches!(e, RecordError::RobotModel { .. }));
        assert!(e.to_string().contains("robot-model.toml"), "{e}");
        assert!(e.source().unwrap().to_string().contains("neck_pivto"));

        std::fs::write(&path, desk_file.replace("tool_length = 0.145", "")).unwrap();
        assert!(matches!(
            read_robot_model(&path),
            Err(RecordError::RobotModel { .. })
        ));

        assert!(matches!(
            read_robot_model(&dir.path().join("missing.toml")),
            Err(RecordError::Io { .. })
        ));
    }
}
