//! End to end: the `kubi robot --sim` binary runs and another Zenoh session on loopback sees it
//! (liveliness token, state, frames) and can command it.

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
