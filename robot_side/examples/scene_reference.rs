//! Prints, as JSON, the Rust side's numbers that `tools/mujoco_check.py` compares with MuJoCo
//! 3.17 running `assets/kubi_desk.xml`: forward kinematics of the flange and the TCP (world
//! frame) for a fixed list of joint vectors, both eyes' optical poses at the neck's rest pose,
//! the pixels where marker points project with kubi's pinhole model, and the evaluation grid
//! with what is out of view at rest.
//!
//! ```sh
//! cargo run -p kubi-robot --example scene_reference > /tmp/scene_reference.json
//! ```

use kubi_robot_model::kinematics::{IkError, forward, ik_nearest};
use kubi_robot_model::scene::{self, Eye};
use nalgebra::{Isometry3, Point2, Vector3};
use serde_json::{Value, json};

fn pose_json(p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation;
    json!({ "pos": [t.x, t.y, t.z], "quat_wxyz": [q.w, q.i, q.j, q.k] })
}

/// The joint list is the same on every run (SplitMix64 from a fixed seed).
fn joint_list(n: usize) -> Vec<[f64; 6]> {
    let mut rng = kubi_protocol::rand::SplitMix64::new(0x6b75_6269_5f6d_6a63);
    let pi = std::f64::consts::PI;
    let mut out = vec![[0.0; 6], scene::HOME_Q];
    for _ in 0..n {
        out.push(std::array::from_fn(|_| rng.range(-pi, pi)));
    }
    out
}

fn main() {
    let arm = scene::arm();
    let fk: Vec<Value> = joint_list(100)
        .iter()
        .map(|q| {
            json!({
                "q": q,
                "flange": pose_json(&(arm.base * forward(q))),
                "tcp": pose_json(&arm.fk_world(q)),
            })
        })
        .collect();

    let rest = scene::NECK_REST;
    let k_full = scene::intrinsics();
    let cameras: Vec<Value> = Eye::BOTH
        .iter()
        .map(|&e| json!({ "eye": format!("{e:?}"), "optical": pose_json(&scene::camera_pose(&rest, e)) }))
        .collect();

    // Marker points: the left eye's rays through a 3×3 pattern of pixels, 0.35 m deep.
    let cam = scene::camera_pose(&rest, Eye::Left);
    let mut markers = Vec::new();
    for fu in [0.2, 0.5, 0.8] {
        for fv in [0.2, 0.5, 0.8] {
            let ray = k_full.unproject(&Point2::new(fu * 1280.0, fv * 720.0));
            let p = cam * nalgebra::Point3::from(ray * 0.35);
            let w = Vector3::new(p.x, p.y, p.z);
            let mut px = serde_json::Map::new();
            for &eye in &Eye::BOTH {
                for (name, w_px, h_px) in [("1280x720", 1280u32, 720u32), ("640x360", 640, 360)] {
                    let k = k_full.scaled(f64::from(w_px) / 1280.0, f64::from(h_px) / 720.0);
                    let uv = scene::project(&w, &rest, eye, &k).map(|p| [p.x, p.y]);
                    px.insert(format!("{eye:?}_{name}"), json!(uv));
                }
            }
            markers.push(json!({ "world": [w.x, w.y, w.z], "pixels": px }));
        }
    }

    let out_of_view = scene::out_of_view(&rest);
    let k_small = k_full.scaled(0.5, 0.5);
    let px_small =
        |c: &Vector3<f64>| scene::project(c, &rest, Eye::Left, &k_small).map(|p| [p.x, p.y]);
    let grid: Vec<Value> = scene::GRID
        .iter()
        .enumerate()
        .map(|(i, g)| {
            json!({ "row": g.row, "column": g.column, "x": g.x, "y": g.y,
                    "in_view_at_rest": !out_of_view.contains(&i),
                    "left_px_640x360": px_small(&g.apple_centre()) })
        })
        .collect();
    let mut excluded = Vec::new();
    for row in 0..scene::GRID_ROWS {
        for column in 0..scene::GRID_COLUMNS {
            let [x, y] = scene::cell_centre(row, column);
            if scene::overlaps_arm_at_home(x, y) {
                excluded.push(json!({ "row": row, "column": column, "x": x, "y": y,
                                      "left_px_640x360": px_small(&scene::apple_centre(x, y)) }));
            }
        }
    }

    // Joint targets of a top-down pick at every grid position and a place on the plate, each
    // solved from the previous one (nearest solution inside the task limits).
    let limits = scene::task_limits().unwrap_or(arm.limits);
    let solve = |p: Vector3<f64>, from: &[f64; 6]| -> Result<[f64; 6], IkError> {
        let pose = Isometry3::from_parts(nalgebra::Translation3::from(p), scene::grasp_rotation());
        ik_nearest(&arm.flange_target(&pose), from, &limits)
    };
    let up = |h: f64| Vector3::new(0.0, 0.0, h);
    let plate_apple = Vector3::new(
        scene::PLATE_CENTRE[0],
        scene::PLATE_CENTRE[1],
        scene::DESK_TOP_Z + scene::PLATE_THICKNESS + scene::APPLE_RADIUS + 0.01,
    );
    let mut picks = Vec::new();
    for g in &scene::GRID {
        let c = g.apple_centre();
        let chain = (|| -> Result<Value, IkError> {
            let pre = solve(c + up(0.15), &scene::HOME_Q)?;
            let grasp = solve(c, &pre)?;
            let lift = solve(c + up(0.20), &grasp)?;
            let above_plate = solve(plate_apple + up(0.15), &lift)?;
            let place = solve(plate_apple, &above_plate)?;
            Ok(json!({ "pre": pre, "grasp": grasp, "lift": lift,
                       "above_plate": above_plate, "place": place }))
        })();
        picks.push(chain.unwrap_or_else(|e| json!({ "error": e.to_string() })));
    }

    let doc = json!({
        "picks": picks,
        "home_q": scene::HOME_Q,
        "neck_rest": [rest.yaw, rest.pitch],
        "intrinsics_1280x720": [k_full.fx, k_full.fy, k_full.cx, k_full.cy],
        "fk": fk,
        "cameras": cameras,
        "markers": markers,
        "grid": grid,
        "excluded": excluded,
        "view_centre_left": scene::view_centre_on_desk(&rest, Eye::Left).map(|c| [c.x, c.y, c.z]),
    });
    println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
}
