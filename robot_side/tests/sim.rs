//! The MuJoCo scene against the Rust kinematics, and lockstep determinism.

use kubi_robot::sim::Sim;
use kubi_robot_model::scene;

/// Deterministic pseudo-random joint sets (SplitMix64).
fn joint_sets(n: usize) -> Vec<[f64; 6]> {
    let mut rng = kubi_protocol::rand::SplitMix64::new(0x1234_5678);
    let pi = std::f64::consts::PI;
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.range(-pi, pi)))
        .collect()
}

#[test]
fn forward_kinematics_matches_mujoco_sites() {
    let sim = Sim::load(0).unwrap();
    let ur5 = scene::arm();
    let mut worst = (0.0f64, 0.0f64);
    for q in joint_sets(500) {
        let mut w = sim.world();
        w.set_arm(&q);
        let mj = w.tcp_pose();
        let rust = ur5.fk_world(&q);
        worst.0 = worst
            .0
            .max((mj.translation.vector - rust.translation.vector).norm());
        worst.1 = worst.1.max(mj.rotation.angle_to(&rust.rotation));
    }
    assert!(
        worst.0 < 1e-6 && worst.1 < 1e-6,
        "worst error {} m, {} rad",
        worst.0,
        worst.1
    );
    // The model the sim derives from its own sites agrees with the scene constants.
    let derived = sim.arm_model();
    for q in joint_sets(20) {
        let d = derived.fk_world(&q).translation.vector - ur5.fk_world(&q).translation.vector;
        assert!(d.norm() < 1e-6);
    }
}

#[test]
fn inverse_kinematics_lands_the_mujoco_tcp_on_target() {
    let sim = Sim::load(0).unwrap();
    let ur5 = scene::arm();
    for cell in scene::GRID.iter().step_by(5) {
        let target = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(
                cell.apple_centre() + nalgebra::Vector3::new(0.0, 0.0, 0.1),
            ),
            scene::grasp_rotation(),
        );
        let q = ur5.ik_world(&target, &scene::HOME_Q).unwrap();
        let mut w = sim.world();
        w.set_arm(&q);
        let err = (w.tcp_pose().translation.vector - target.translation.vector).norm();
        assert!(err < 1e-6, "cell {:?}: {err} m", (cell.row, cell.column));
    }
}

#[test]
fn lockstep_physics_is_deterministic() {
    let run = || {
        let sim = Sim::load(0).unwrap();
        let mut w = sim.world();
        w.set_apple(scene::GRID[7].apple_centre());
        let mut q = scene::HOME_Q;
        q[0] += 0.3;
        w.set_arm(&q);
        w.step_for(2.0);
        (
            w.apple_position(),
            w.tcp_pose().translation.vector,
            w.time(),
        )
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    // And the apple settled on the desk.
    assert!(
        (a.0.z - (scene::DESK_TOP_Z + scene::APPLE_RADIUS)).abs() < 2e-3,
        "apple z {}",
        a.0.z
    );
}
