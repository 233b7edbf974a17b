//! Embed an rpath to the MuJoCo library that `cargo xtask setup` fetched, so the tests and
//! examples of this crate find `libmujoco.so.3.17.0` without LD_LIBRARY_PATH.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
