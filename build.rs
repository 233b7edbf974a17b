//! Embed an rpath to the MuJoCo library that `cargo xtask setup` fetched, so the kubi binary
//! and its tests find `libmujoco.so.3.17.0` without LD_LIBRARY_PATH; and the git commit, for
//! the software version that recordings carry (`KUBI_GIT_HASH`, empty outside a git checkout,
//! `-dirty` after it when the Rust sources differ from the commit).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
    // A local `git` only (no network); rerun when HEAD or a branch moves.
    for p in [".git/HEAD", ".git/refs/heads", ".git/packed-refs"] {
        if std::path::Path::new(p).exists() {
            println!("cargo::rerun-if-changed={p}");
        }
    }
    let hash = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_default();
    // A build from uncommitted Rust sources says so ("-dirty"), so a result it produced is not
    // taken for the commit's. Rerun when they change (directories are scanned recursively; the
    // Python trainer and its virtual environment are left out: they do not go into the binary).
    let sources = [
        "src",
        "protocol",
        "robot_side",
        "operator_side",
        "models/src",
        "xtask",
    ];
    for p in sources {
        if std::path::Path::new(p).exists() {
            println!("cargo::rerun-if-changed={p}");
        }
    }
    let dirty = !hash.is_empty()
        && std::process::Command::new("git")
            .args(["status", "--porcelain", "--untracked-files=no", "--"])
            .args(sources)
            .args(["Cargo.toml", "Cargo.lock", "build.rs"])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .is_some_and(|o| !o.stdout.is_empty());
    let hash = if dirty { format!("{hash}-dirty") } else { hash };
    println!("cargo::rustc-env=KUBI_GIT_HASH={hash}");
}
