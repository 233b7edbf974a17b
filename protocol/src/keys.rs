//! Zenoh key expressions of kubi, and validation of robot and policy names.
//!
//! ```text
//! kubi/<robot>/camera/stereo      StereoFrame      robot → *
//! kubi/<robot>/state              RobotState       robot → *
//! kubi/<robot>/command            TeleopCommand    operator → robot
//! kubi/<robot>/estop              EStop            anyone → robot
//! kubi/<robot>/mode               ModeRequest      operator → robot
//! kubi/<robot>/operator/gaze      GazeSample       operator → recorder
//! kubi/<robot>/operator/head      HeadPose         operator → recorder
//! kubi/<robot>/record/control     RecordControl    operator, scripts → recorder
//! kubi/<robot>/alive              liveliness token of the robot agent
//! kubi/<robot>/operator/alive     liveliness token of the operator app
//! kubi/policy/<name>              queryable: Observation → PolicyOutput
//! kubi/policy/<name>/alive        liveliness token of a served policy
//! ```
//!
//! Names are 1–64 characters of `[a-z0-9_-]`, starting with a letter or digit, so they can
//! never inject key-expression syntax (`/ * $ ? #`) or collide with the `policy` namespace.

/// The root of every kubi key.
pub const ROOT: &str = "kubi";
/// Longest robot or policy name.
pub const MAX_NAME_LEN: usize = 64;

/// Why a robot or policy name is not acceptable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("name is empty")]
    Empty,
    #[error("name is {0} characters long, at most {MAX_NAME_LEN} allowed")]
    TooLong(usize),
    #[error("name {name:?} has {bad:?} at position {at}: only a-z, 0-9, '_' and '-' are allowed")]
    BadChar { name: String, bad: char, at: usize },
    #[error("name {0:?} must start with a letter or digit")]
    BadStart(String),
    #[error("{0:?} is reserved")]
    Reserved(String),
}

/// Check a robot or policy name.
pub fn validate_name(name: &str) -> Result<(), NameError> {
    if name.is_empty() {
        return Err(NameError::Empty);
    }
    let chars = name.chars().count();
    if chars > MAX_NAME_LEN {
        return Err(NameError::TooLong(chars));
    }
    if let Some((at, bad)) = name
        .chars()
        .enumerate()
        .find(|(_, c)| !(c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_' || *c == '-'))
    {
        return Err(NameError::BadChar {
            name: name.to_owned(),
            bad,
            at,
        });
    }
    if name.starts_with(['_', '-']) {
        return Err(NameError::BadStart(name.to_owned()));
    }
    if name == "policy" {
        return Err(NameError::Reserved(name.to_owned()));
    }
    Ok(())
}

/// The keys of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotKeys {
    robot: String,
}

impl RobotKeys {
    pub fn new(robot: &str) -> Result<Self, NameError> {
        validate_name(robot)?;
        Ok(RobotKeys {
            robot: robot.to_owned(),
        })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    fn key(&self, suffix: &str) -> String {
        format!("{ROOT}/{}/{suffix}", self.robot)
    }

    pub fn stereo(&self) -> String {
        self.key("camera/stereo")
    }
    pub fn state(&self) -> String {
        self.key("state")
    }
    pub fn command(&self) -> String {
        self.key("command")
    }
    pub fn estop(&self) -> String {
        self.key("estop")
    }
    pub fn mode(&self) -> String {
        self.key("mode")
    }
    pub fn gaze(&self) -> String {
        self.key("operator/gaze")
    }
    pub fn head(&self) -> String {
        self.key("operator/head")
    }
    /// Episode start/stop for the recorder of this robot.
    pub fn record_control(&self) -> String {
        self.key("record/control")
    }
    pub fn alive(&self) -> String {
        self.key("alive")
    }
    pub fn operator_alive(&self) -> String {
        self.key("operator/alive")
    }
    /// Everything under this robot (for recorders).
    pub fn all(&self) -> String {
        self.key("**")
    }
}

/// The keys of one served policy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolicyKeys {
    name: String,
}

impl PolicyKeys {
    pub fn new(name: &str) -> Result<Self, NameError> {
        validate_name(name)?;
        Ok(PolicyKeys {
            name: name.to_owned(),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    /// The queryable: Observation in, PolicyOutput out.
    pub fn query(&self) -> String {
        format!("{ROOT}/policy/{}", self.name)
    }
    pub fn alive(&self) -> String {
        format!("{ROOT}/policy/{}/alive", self.name)
    }
}

/// Liveliness keys of every robot agent (`kubi/*/alive`).
pub fn all_robots_alive() -> String {
    format!("{ROOT}/*/alive")
}

/// Liveliness keys of every served policy.
pub fn all_policies_alive() -> String {
    format!("{ROOT}/policy/*/alive")
}

/// The robot name of a key under `kubi/<robot>/…`, if it is one (and not the policy space).
pub fn robot_of_key(key: &str) -> Option<&str> {
    let mut parts = key.split('/');
    if parts.next()? != ROOT {
        return None;
    }
    let robot = parts.next()?;
    parts.next()?;
    validate_name(robot).ok().map(|_| robot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn builds_the_documented_keys() {
        let k = RobotKeys::new("ur5-left_2").unwrap();
        assert_eq!(k.stereo(), "kubi/ur5-left_2/camera/stereo");
        assert_eq!(k.state(), "kubi/ur5-left_2/state");
        assert_eq!(k.command(), "kubi/ur5-left_2/command");
        assert_eq!(k.estop(), "kubi/ur5-left_2/estop");
        assert_eq!(k.gaze(), "kubi/ur5-left_2/operator/gaze");
        assert_eq!(k.alive(), "kubi/ur5-left_2/alive");
        assert_eq!(k.record_control(), "kubi/ur5-left_2/record/control");
        let p = PolicyKeys::new("act-neck").unwrap();
        assert_eq!(p.query(), "kubi/policy/act-neck");
        assert_eq!(p.alive(), "kubi/policy/act-neck/alive");
        assert_eq!(robot_of_key(&k.state()), Some("ur5-left_2"));
        assert_eq!(robot_of_key("kubi/policy/x"), None);
        assert_eq!(robot_of_key("other/a/b"), None);
    }

    #[test]
    fn rejects_bad_names() {
        assert_eq!(validate_name(""), Err(NameError::Empty));
        assert!(matches!(
            validate_name("a/b"),
            Err(NameError::BadChar { bad: '/', .. })
        ));
        assert!(matches!(
            validate_name("**"),
            Err(NameError::BadChar { .. })
        ));
        assert!(matches!(
            validate_name("robot$"),
            Err(NameError::BadChar { .. })
        ));
        assert!(matches!(
            validate_name("Robot"),
            Err(NameError::BadChar { .. })
        ));
        assert!(matches!(
            validate_name("ロボ"),
            Err(NameError::BadChar { .. })
        ));
        assert!(matches!(validate_name("-x"), Err(NameError::BadStart(_))));
        assert!(matches!(
            validate_name("policy"),
            Err(NameError::Reserved(_))
        ));
        assert_eq!(validate_name(&"a".repeat(65)), Err(NameError::TooLong(65)));
        assert!(validate_name(&"a".repeat(64)).is_ok());
    }

    proptest! {
        #[test]
        fn any_string_validates_or_errors_and_valid_names_make_clean_keys(s in "\\PC{0,80}") {
            if validate_name(&s).is_ok() {
                let k = RobotKeys::new(&s).unwrap();
                prop_assert_eq!(k.state().matches('/').count(), 2);
                prop_assert!(!k.state().contains(['*', '$', '?', '#']));
            }
        }
    }
}
