//! End to end: `kubi demo` (the README's main job) completes a pick-and-place with the active
//! neck from an out-of-view apple, and writes the operator's frames.
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn demo_puts_the_apple_on_the_plate() {
    let out = std::env::temp_dir().join(format!("kubi-demo-{}", std::process::id()));
    let run = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args([
            "demo",
            "--position",
            "1",
            "--width",
            "160",
            "--height",
            "90",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("OUT of view"), "{stdout}");
    assert!(stdout.contains("apple ON THE PLATE"), "{stdout}");
    let pngs = std::fs::read_dir(&out).unwrap().count();
    assert!(pngs >= 5, "only {pngs} frames written");
    let _ = std::fs::remove_dir_all(&out);
}
