//! System packages from Debian's archive, installed with `apt-get` when missing.
//!
//! Presence is decided by looking for files (fast, no package database query); what is
//! missing is installed in one `apt-get update` + `apt-get install` as root, or printed as a
//! command to run and reported as an error otherwise.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

use crate::pins::ArchPins;
use crate::run;

/// A group of Debian packages and the files that tell whether they are installed.
#[derive(Debug)]
pub struct Requirement {
    pub what: &'static str,
    pub packages: &'static [&'static str],
    /// Missing files, empty when the requirement is met.
    pub missing: Vec<String>,
}

impl Requirement {
    pub fn is_met(&self) -> bool {
        self.missing.is_empty()
    }
}

fn missing_files(paths: &[PathBuf]) -> Vec<String> {
    paths
        .iter()
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect()
}

/// Mesa's software renderers: lavapipe (Vulkan) and llvmpipe behind EGL / GLES, for wgpu
/// and MuJoCo's offscreen rendering on machines without a GPU.
pub fn mesa(pins: &ArchPins) -> Requirement {
    let lib = Path::new("/usr/lib").join(pins.multiarch);
    let mut missing = missing_files(&[
        lib.join("libvulkan.so.1"),
        lib.join("libEGL.so.1"),
        lib.join("libEGL_mesa.so.0"),
        lib.join("libGLESv2.so.2"),
        lib.join("dri/swrast_dri.so"),
        PathBuf::from("/usr/share/glvnd/egl_vendor.d/50_mesa.json"),
    ]);
    // The lavapipe ICD manifest is named after the architecture: lvp_icd.x86_64.json.
    let icd_dir = Path::new("/usr/share/vulkan/icd.d");
    let has_lvp = fs::read_dir(icd_dir).is_ok_and(|entries| {
        entries.filter_map(|e| e.ok()).any(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            name.starts_with("lvp_icd.") && name.ends_with(".json")
        })
    });
    if !has_lvp {
        missing.push(format!("{}/lvp_icd.*.json", icd_dir.display()));
    }
    Requirement {
        what: "Mesa software Vulkan (lavapipe) and EGL/GLES (llvmpipe)",
        packages: &[
            "mesa-vulkan-drivers",
            "libvulkan1",
            "libegl1",
            "libegl-mesa0",
            "libgl1-mesa-dri",
            "libgles2",
        ],
        missing,
    }
}

/// libturbojpeg with its pkg-config file: the JPEG encoder of the camera stream links it.
pub fn turbojpeg(pins: &ArchPins) -> Requirement {
    let mut missing = missing_files(&[
        PathBuf::from("/usr/include/turbojpeg.h"),
        Path::new("/usr/lib")
            .join(pins.multiarch)
            .join("pkgconfig/libturbojpeg.pc"),
    ]);
    if !run::succeeds(Command::new("pkg-config").arg("--version")) {
        missing.push("pkg-config (command)".into());
    }
    Requirement {
        what: "libturbojpeg (development files) and pkg-config",
        packages: &["libturbojpeg0-dev", "pkg-config"],
        missing,
    }
}

/// `python3 -m venv` with pip. Debian's own python3 needs `python3-venv` for that; other
/// interpreters (pyenv, python.org builds) ship it.
pub fn python_venv() -> Result<Requirement> {
    let works = run::succeeds(Command::new("python3").args(["-c", "import venv, ensurepip"]));
    let mut missing = Vec::new();
    if !works {
        let prefix = run::capture(
            Command::new("python3").args(["-c", "import sys; print(sys.base_prefix)"]),
        )
        .context("python3 is needed (3.11 with pip); is it installed and on PATH?")?;
        if prefix.trim() != "/usr" {
            bail!(
                "`python3 -m venv` does not work with {} (python3 from {}): this interpreter \
                 lacks the venv/ensurepip modules and is not Debian's, so apt cannot fix it; \
                 install a complete Python 3.11",
                which("python3").unwrap_or_else(|| "python3".into()),
                prefix.trim()
            );
        }
        missing.push("python3 modules venv + ensurepip".into());
    }
    Ok(Requirement {
        what: "python3 -m venv",
        packages: &["python3-venv"],
        missing,
    })
}

fn which(program: &str) -> Option<String> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
        .map(|p| p.display().to_string())
}

/// Effective uid 0, read from /proc (no libc call: the workspace denies unsafe code).
pub fn is_root() -> Result<bool> {
    let status = fs::read_to_string("/proc/self/status").context("reading /proc/self/status")?;
    let uid_line = status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .context("/proc/self/status has no Uid: line")?;
    // Real, effective, saved, filesystem.
    let euid = uid_line
        .split_whitespace()
        .nth(1)
        .context("/proc/self/status Uid: line has no effective uid")?;
    Ok(euid == "0")
}

/// Install what the requirements from `check` lack, in one apt-get run, then check again.
/// Prints what it checked and did.
pub fn ensure(check: &dyn Fn() -> Result<Vec<Requirement>>) -> Result<()> {
    let reqs = check()?;
    let mut packages: Vec<&str> = Vec::new();
    for r in &reqs {
        if r.is_met() {
            println!("  {}: present", r.what);
        } else {
            println!(
                "  {}: missing ({}); needs {}",
                r.what,
                r.missing.join(", "),
                r.packages.join(" ")
            );
            for p in r.packages {
                if !packages.contains(p) {
                    packages.push(p);
                }
            }
        }
    }
    if packages.is_empty() {
        return Ok(());
    }
    let install_line = format!(
        "apt-get update && apt-get install -y --no-install-recommends {}",
        packages.join(" ")
    );
    if !is_root()? {
        bail!(
            "system packages are missing and xtask is not running as root; run:\n\n    \
             sudo sh -c '{install_line}'\n\nthen run the xtask command again"
        );
    }
    if !run::succeeds(Command::new("apt-get").arg("--version")) {
        bail!(
            "system packages are missing ({}) and apt-get is not available: \
             install the equivalent packages of your distribution by hand",
            packages.join(" ")
        );
    }
    println!("  installing with apt-get: {}", packages.join(" "));
    let apt = |args: &[&str]| {
        let mut cmd = Command::new("apt-get");
        cmd.env("DEBIAN_FRONTEND", "noninteractive")
            // Wait for another apt/dpkg instead of failing at once on its lock.
            .args(["-o", "DPkg::Lock::Timeout=300"])
            .args(args);
        cmd
    };
    run::checked(&mut apt(&["update"])).context("apt-get update")?;
    let mut install = apt(&["install", "-y", "--no-install-recommends"]);
    install.args(&packages);
    run::checked(&mut install).context("apt-get install")?;
    // A package that installs but lacks the file we look for is a bug in this table.
    for r in check()? {
        if !r.is_met() {
            bail!(
                "{} still missing after installing {}: {}",
                r.what,
                r.packages.join(" "),
                r.missing.join(", ")
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn root_check_reads_proc() {
        // Works as any user; on this project's machines it is root.
        is_root().expect("/proc/self/status is readable");
    }
}
