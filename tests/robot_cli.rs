//! End to end: the `kubi robot --sim` binary runs and another Zenoh session on loopback sees it
//! (liveliness token, state, frames) and can command it; `kubi robot check` probes a (fake) UR
//! controller on loopback and names what it cannot reach; a config naming real devices is
//! refused by `kubi robot --sim`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use kubi_link::{Delivery, Link, LinkConfig};
use kubi_protocol::keys::{self, RobotKeys};
use kubi_protocol::messages::{RobotState, StereoFrame};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kubi_robot_sim_is_visible_on_loopback() {
    let dir = std::env::temp_dir().join(format!("kubi-robot-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("robot.toml");
    std::fs::write(
        &config,
        "robot = \"cli-test\"\nwidth = 64\nheight = 36\n[link]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args(["robot", "--sim", "--duration", "20", "--config"])
        .arg(&config)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // The first line names the real locator.
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let locator = first
        .split_whitespace()
        .find(|w| w.starts_with("tcp/127.0.0.1:"))
        .unwrap_or_else(|| panic!("no locator in {first:?}"))
        .trim_end_matches([',', '(', ')'])
        .to_owned();

    let link = Link::open(&LinkConfig::loopback_connect(&[locator]))
        .await
        .unwrap();
    assert!(link.wait_for_peers(1, Duration::from_secs(10)).await);
    let robot = RobotKeys::new("cli-test").unwrap();
    // A liveliness query with nothing alive answers at once: poll with a deadline.
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let mut alive = Vec::new();
    while std::time::Instant::now() < deadline {
        alive = link
            .alive(&keys::all_robots_alive(), Duration::from_millis(200))
            .await
            .unwrap();
        if !alive.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(alive, vec![robot.alive()]);
    let states = link
        .subscribe::<RobotState>(&robot.state(), Delivery::Fifo(64))
        .await
        .unwrap();
    let frames = link
        .subscribe::<StereoFrame>(&robot.stereo(), Delivery::Latest)
        .await
        .unwrap();
    let s = tokio::time::timeout(Duration::from_secs(10), states.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(s.msg.mode, kubi_protocol::messages::Mode::Hold);
    let f = tokio::time::timeout(Duration::from_secs(10), frames.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!((f.msg.width, f.msg.height), (64, 36));
    child.kill().unwrap();
    child.wait().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

fn write_config(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("kubi-robot-check-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let path = dir.join("robot.toml");
    std::fs::write(&path, text).expect("writing robot.toml");
    path
}

fn kubi(args: &[&str], config: &std::path::Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args(args)
        .arg(config)
        .output()
        .expect("running kubi");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn kubi_robot_check_reads_a_ur_controller_and_names_what_it_cannot_reach() {
    use kubi_rtde::Value;
    use kubi_rtde::fake::{FakeConfig, FakeController};

    let fake = FakeController::spawn(FakeConfig::default()).unwrap();
    let q = [0.1, -1.5, 1.4, -1.2, -1.57, 0.3];
    fake.set_var("actual_q", Value::Vector6d(q));
    let port = fake.addr().port();
    let arm = format!("[arm]\nbackend = \"ur\"\nhost = \"127.0.0.1\"\nrtde_port = {port}\n");
    let (ok, text) = kubi(&["robot", "check", "--config"], &write_config("ur", &arm));
    assert!(ok, "{text}");
    assert!(text.contains("arm (UR over RTDE): controller"), "{text}");
    assert!(
        text.contains("joints (rad): 0.1000 -1.5000 1.4000 -1.2000 -1.5700 0.3000"),
        "{text}"
    );
    assert!(text.contains("nothing was moved"), "{text}");

    // A neck this build cannot open (no serial ports in the test build) and a controller that
    // is not there: both named, and the command fails.
    drop(fake);
    let both = format!(
        "{arm}[neck]\nbackend = \"dynamixel\"\nbus = {{ port = \"/dev/ttyKUBI9\" }}\n\
         yaw = {{ id = 1, zero_ticks = 2048, min_rad = -1.2, max_rad = 1.2 }}\n\
         pitch = {{ id = 2, zero_ticks = 2048, min_rad = 0.0, max_rad = 1.2 }}\n"
    );
    let config = write_config("both", &both);
    let (ok, text) = kubi(&["robot", "check", "--config"], &config);
    assert!(!ok, "{text}");
    assert!(text.contains("arm (UR over RTDE): FAILED"), "{text}");
    assert!(text.contains("neck (Dynamixel): FAILED"), "{text}");
    assert!(text.contains("/dev/ttyKUBI9"), "{text}");

    // Real devices with --sim: refused, saying how to run them.
    let (ok, text) = kubi(&["robot", "--sim", "--duration", "1", "--config"], &config);
    assert!(!ok, "{text}");
    assert!(text.contains("without --sim"), "{text}");
}

/// `kubi robot --config FILE` with every device real brings them up camera first: a camera
/// that is not a V4L2 device (`/dev/null`) stops start-up before anything can move — the fake
/// UR got no program, the fake gripper no `SET` — and the error names the camera. A mix of
/// simulated and real devices, and a real robot without `desk_top_z`, are refused.
#[test]
fn kubi_robot_brings_real_devices_up_camera_first_and_stops_at_a_missing_one() {
    use kubi_robot::drivers::robotiq::fake::FakeGripper;
    use kubi_robot::drivers::ur::fake::FakeUr;

    let ur = FakeUr::spawn([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]).unwrap();
    let gripper = FakeGripper::start(0, 5.0).unwrap();
    let all = format!(
        "desk_top_z = 0.75
         [arm]
backend = \"ur\"
host = \"127.0.0.1\"
rtde_port = {}
script_port = {}
         [gripper]
backend = \"robotiq\"
host = \"127.0.0.1\"
port = {}
         [neck]
backend = \"dynamixel\"
bus = {{ port = \"/dev/ttyKUBI9\" }}
         yaw = {{ id = 1, zero_ticks = 2048, min_rad = -1.2, max_rad = 1.2 }}
         pitch = {{ id = 2, zero_ticks = 2048, min_rad = 0.0, max_rad = 1.2 }}
         [camera]
backend = \"uvc\"
device = \"/dev/null\"
         [link]
listen = [\"tcp/127.0.0.1:0\"]
",
        ur.rtde.addr().port(),
        ur.script_addr.port(),
        gripper.addr.port()
    );
    let config = write_config("real", &all);
    let (ok, text) = kubi(&["robot", "--duration", "1", "--config"], &config);
    assert!(!ok, "{text}");
    assert!(
        text.contains("camera") && text.contains("not a V4L2 device"),
        "{text}"
    );
    assert!(
        ur.received.lock().unwrap().is_empty(),
        "no program was sent"
    );
    assert!(
        gripper.snapshot().log.iter().all(|l| !l.starts_with("SET")),
        "{:?}",
        gripper.snapshot().log
    );

    let no_desk = all.replacen(
        "desk_top_z = 0.75
",
        "",
        1,
    );
    let (ok, text) = kubi(&["robot", "--config"], &write_config("no-desk", &no_desk));
    assert!(!ok && text.contains("desk_top_z"), "{text}");
    let mixed = "[arm]
backend = \"ur\"
host = \"127.0.0.1\"
";
    let (ok, text) = kubi(&["robot", "--config"], &write_config("mixed", mixed));
    assert!(
        !ok && text.contains("simulated in this file: [gripper], [neck], [camera]"),
        "{text}"
    );
}

/// `kubi robot check` reads a Robotiq gripper behind a (fake) URCap socket on loopback: its
/// registers are printed, nothing is set (every line the fake saw is a `GET`); a gripper in
/// fault is named and the command fails.
#[test]
fn kubi_robot_check_reads_the_gripper_and_sets_nothing() {
    use kubi_robot::drivers::robotiq::fake::{FakeGripper, Faults};

    let fake = FakeGripper::start(17, 5.0).unwrap();
    let port = fake.addr.port();
    let gripper =
        format!("[gripper]\nbackend = \"robotiq\"\nhost = \"127.0.0.1\"\nport = {port}\n");
    let config = write_config("gripper", &gripper);
    let (ok, text) = kubi(&["robot", "check", "--config"], &config);
    assert!(ok, "{text}");
    assert!(
        text.contains("gripper (Robotiq URCap): ACT 0, STA 0 (reset"),
        "{text}"
    );
    assert!(text.contains("position 17 of 255"), "{text}");
    let log = fake.snapshot().log;
    assert!(
        !log.is_empty() && log.iter().all(|l| l.starts_with("GET ")),
        "{log:?}"
    );

    fake.set_faults(Faults {
        flt: 0x0e,
        ..Faults::default()
    });
    let (ok, text) = kubi(&["robot", "check", "--config"], &config);
    assert!(!ok, "{text}");
    assert!(text.contains("PROBLEM: fault 0x0e"), "{text}");
}

/// `kubi robot check` on a `[camera] backend = "uvc"` that is not a video device (`/dev/null`:
/// the kernel refuses V4L2's VIDIOC_QUERYCAP) names it and fails; this machine has no V4L2
/// device, so the capture itself is tested only on its error paths.
#[test]
fn kubi_robot_check_names_a_camera_device_that_is_not_v4l2() {
    let camera = "[camera]\nbackend = \"uvc\"\ndevice = \"/dev/null\"\n";
    let (ok, text) = kubi(
        &["robot", "check", "--config"],
        &write_config("camera", camera),
    );
    assert!(!ok, "{text}");
    assert!(
        text.contains("camera (UVC on V4L2): FAILED: /dev/null is not a V4L2 device"),
        "{text}"
    );
}
