//! `kubi robot`: prints what `kubi::robot::run` reports.

use anyhow::{Result, bail};
use kubi::robot::{RobotAction, RobotArgs, RobotReady};

pub async fn run(a: RobotArgs) -> Result<()> {
    if let Some(RobotAction::Check { config }) = &a.action {
        return check(config);
    }
    let stop = super::ctrl_c_stop();
    let r = kubi::robot::run(&a, &stop, |ready: &RobotReady| {
        let c = &ready.config;
        // The first line names the real locator (tests and scripts read it).
        println!(
            "kubi robot: simulated robot {:?} on {} ({:?} time, camera {}×{} at {} Hz, state {} Hz). Ctrl-C stops.",
            c.robot,
            ready.locators.join(", "),
            c.time,
            c.width,
            c.height,
            c.camera_hz,
            c.state_hz
        );
    })
    .await?;
    println!(
        "stopped: {} ticks, {} states, {} frames published, {} camera errors, {} overruns",
        r.ticks, r.states_published, r.frames_published, r.camera_errors, r.overruns
    );
    Ok(())
}

fn check(config: &std::path::Path) -> Result<()> {
    let (cfg, r) = kubi::robot::check(config)?;
    let mut failed = 0;
    if let Some(arm) = &r.arm {
        match arm {
            Ok(p) => {
                let s = &p.state;
                println!(
                    "arm (UR over RTDE): controller {}.{}.{}.{}, {} state packages at {:.0} Hz",
                    p.version.major,
                    p.version.minor,
                    p.version.bugfix,
                    p.version.build,
                    p.packages,
                    p.rate_hz
                );
                println!(
                    "  joints (rad): {}",
                    s.q.map(|x| format!("{x:.4}")).join(" ")
                );
                println!(
                    "  robot mode {}, safety mode {}, runtime state {}",
                    s.robot_mode, s.safety_mode, s.runtime_state
                );
                for t in &p.messages {
                    println!(
                        "  controller said: {}",
                        kubi_robot::drivers::ur::message_line(t)
                    );
                }
                match &p.arm_fault {
                    Some(f) => {
                        failed += 1;
                        println!("  PROBLEM: {f}");
                    }
                    None => println!("  ok: the arm could move"),
                }
            }
            Err(e) => {
                failed += 1;
                println!("arm (UR over RTDE): FAILED: {e}");
            }
        }
    }
    if let Some(neck) = &r.neck {
        match (neck, &cfg.neck) {
            (Ok(servos), kubi_robot::config::NeckBackend::Dynamixel(n)) => {
                println!("neck (Dynamixel):");
                for (s, axis) in servos.iter().zip([&n.yaw, &n.pitch]) {
                    println!(
                        "  {} id {}: model {}, firmware {}, operating mode {}, torque {}, {} ticks = {:.4} rad",
                        s.axis,
                        s.id,
                        s.model,
                        s.firmware,
                        s.operating_mode,
                        if s.torque_on { "on" } else { "off" },
                        s.ticks,
                        s.angle_rad
                    );
                    if let Some(p) = s.problem(axis) {
                        failed += 1;
                        println!("    PROBLEM: {p}");
                    }
                }
            }
            (Err(e), _) => {
                failed += 1;
                println!("neck (Dynamixel): FAILED: {e}");
            }
            (Ok(_), _) => {}
        }
    }
    if let Some(g) = &r.gripper {
        match g {
            Ok(p) => {
                println!(
                    "gripper (Robotiq URCap): ACT {}, STA {} ({}), position {} of 255, OBJ {}, FLT {:#04x}",
                    p.act,
                    p.sta,
                    match p.sta {
                        0 => "reset: kubi robot activates it, and the fingers move",
                        1 => "activating",
                        3 => "active",
                        _ => "unknown",
                    },
                    p.pos,
                    p.obj,
                    p.flt
                );
                if p.flt != 0 {
                    failed += 1;
                    println!("  PROBLEM: fault {:#04x} (see the gripper's manual)", p.flt);
                }
            }
            Err(e) => {
                failed += 1;
                println!("gripper (Robotiq URCap): FAILED: {e}");
            }
        }
    }
    if let Some(c) = &r.camera {
        match c {
            Ok(d) => {
                println!(
                    "camera (UVC on V4L2): {} ({}, {}): capture {}, streaming {}",
                    d.card,
                    d.driver,
                    d.bus,
                    if d.capture { "yes" } else { "no" },
                    if d.streaming { "yes" } else { "no" }
                );
                if !(d.capture && d.streaming) {
                    failed += 1;
                    println!("  PROBLEM: kubi needs a capture device with mmap streaming");
                }
            }
            Err(e) => {
                failed += 1;
                println!("camera (UVC on V4L2): FAILED: {e}");
            }
        }
    }
    if failed > 0 {
        bail!("{failed} problem(s) found");
    }
    println!("every device answered; nothing was moved");
    Ok(())
}
