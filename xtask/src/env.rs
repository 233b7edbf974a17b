//! Absolute paths of the repository and the environment that builds and runs need.
//!
//! The same variables are set for plain `cargo` commands by `.cargo/config.toml` `[env]`
//! (checked against this file by [`check_cargo_config`]); xtask sets them explicitly on
//! the commands it runs and prints them for shells with `cargo xtask env`.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

use crate::pins;

/// Variables that `.cargo/config.toml` `[env]` must set, with their repo-relative values.
pub const CARGO_CONFIG_ENV: &[(&str, &str)] = &[
    ("ORT_DYLIB_PATH", pins::ORT_LIB),
    ("MUJOCO_DYNAMIC_LINK_DIR", pins::MUJOCO_DIR),
    ("XDG_RUNTIME_DIR", pins::XDG_RUNTIME_DIR),
];

/// Absolute paths, all derived from the repository root.
#[derive(Debug, Clone)]
pub struct Layout {
    pub root: PathBuf,
}

impl Layout {
    /// The workspace root: the parent of this crate's folder.
    pub fn from_build() -> Result<Self> {
        let manifest_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let root = manifest_dir
            .parent()
            .with_context(|| format!("{} has no parent folder", manifest_dir.display()))?;
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    pub fn ort_lib(&self) -> PathBuf {
        self.path(pins::ORT_LIB)
    }

    pub fn mujoco_dir(&self) -> PathBuf {
        self.path(pins::MUJOCO_DIR)
    }

    pub fn xdg_runtime_dir(&self) -> PathBuf {
        self.path(pins::XDG_RUNTIME_DIR)
    }

    /// Set the project's environment on a command that xtask runs.
    ///
    /// `XDG_RUNTIME_DIR` is kept when the caller already has one (a desktop session);
    /// `LD_LIBRARY_PATH` gets the MuJoCo folder in front so that binaries linked against
    /// libmujoco find it without an rpath.
    pub fn apply(&self, cmd: &mut Command) {
        cmd.env("ORT_DYLIB_PATH", self.ort_lib());
        cmd.env("MUJOCO_DYNAMIC_LINK_DIR", self.mujoco_dir());
        if std::env::var_os("XDG_RUNTIME_DIR").is_none_or(|v| v.is_empty()) {
            cmd.env("XDG_RUNTIME_DIR", self.xdg_runtime_dir());
        }
        cmd.env(
            "LD_LIBRARY_PATH",
            prepend_path(&self.mujoco_dir(), std::env::var_os("LD_LIBRARY_PATH")),
        );
    }

    /// `export` lines for `eval "$(cargo xtask env)"`.
    pub fn shell_exports(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!(
            "export ORT_DYLIB_PATH={}\n",
            sh_single(&self.ort_lib().to_string_lossy())
        ));
        out.push_str(&format!(
            "export MUJOCO_DYNAMIC_LINK_DIR={}\n",
            sh_single(&self.mujoco_dir().to_string_lossy())
        ));
        out.push_str(&format!(
            "export XDG_RUNTIME_DIR=\"${{XDG_RUNTIME_DIR:-{}}}\"\n",
            sh_double_inner(&self.xdg_runtime_dir().to_string_lossy())
        ));
        out.push_str(&format!(
            "export LD_LIBRARY_PATH=\"{}${{LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}}\"\n",
            sh_double_inner(&self.mujoco_dir().to_string_lossy())
        ));
        out
    }
}

/// `dir` in front of an existing `PATH`-like value, unless it is already first.
fn prepend_path(dir: &Path, existing: Option<OsString>) -> OsString {
    let mut paths = vec![dir.to_path_buf()];
    if let Some(existing) = existing {
        paths.extend(
            std::env::split_paths(&existing).filter(|p| p != dir && !p.as_os_str().is_empty()),
        );
    }
    // join_paths only fails on a ':' inside one entry; fall back to the folder alone.
    std::env::join_paths(&paths).unwrap_or_else(|_| dir.as_os_str().to_owned())
}

/// `'text'` for a POSIX shell.
fn sh_single(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The inside of a double-quoted POSIX shell string.
fn sh_double_inner(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if matches!(c, '"' | '\\' | '$' | '`') {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

/// Check that `.cargo/config.toml` `[env]` sets each variable of [`CARGO_CONFIG_ENV`] to
/// the same repo-relative path with `relative = true`, so that plain `cargo` and xtask agree.
pub fn check_cargo_config(layout: &Layout) -> Result<()> {
    let path = layout.path(".cargo/config.toml");
    let text = fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    check_cargo_config_text(&text).with_context(|| {
        format!(
            "{} [env] does not match xtask/src/pins.rs; expected:\n{}",
            path.display(),
            expected_env_section()
        )
    })
}

pub fn expected_env_section() -> String {
    let mut s = String::from("[env]\n");
    for (name, value) in CARGO_CONFIG_ENV {
        s.push_str(&format!(
            "{name} = {{ value = \"{value}\", relative = true }}\n"
        ));
    }
    s
}

fn check_cargo_config_text(text: &str) -> Result<()> {
    let mut in_env = false;
    let mut found: Vec<(String, String)> = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_env = line == "[env]";
            continue;
        }
        if !in_env || line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some((key, rest)) = line.split_once('=') {
            found.push((key.trim().to_string(), rest.trim().to_string()));
        }
    }
    for (name, value) in CARGO_CONFIG_ENV {
        let Some((_, rest)) = found.iter().find(|(k, _)| k == name) else {
            bail!("{name} is not set in [env]");
        };
        let compact: String = rest.chars().filter(|c| !c.is_whitespace()).collect();
        if !compact.contains(&format!("value=\"{value}\"")) {
            bail!("{name} = {rest}: expected value \"{value}\"");
        }
        if !compact.contains("relative=true") {
            bail!("{name} = {rest}: expected relative = true");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repo_cargo_config_matches_pins() {
        let layout = Layout::from_build().expect("layout");
        check_cargo_config(&layout).expect(".cargo/config.toml [env]");
    }

    /// Cargo's `[env]` reaches test processes: plain `cargo test` sees the same paths
    /// that xtask computes (forced, so a stale shell export cannot win).
    #[test]
    fn cargo_env_reaches_tests() {
        let layout = Layout::from_build().expect("layout");
        let ort = std::env::var_os("ORT_DYLIB_PATH").expect("ORT_DYLIB_PATH set by cargo [env]");
        assert_eq!(PathBuf::from(ort), layout.ort_lib());
        let mj = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR").expect("MUJOCO_DYNAMIC_LINK_DIR set");
        assert_eq!(PathBuf::from(mj), layout.mujoco_dir());
        assert!(std::env::var_os("XDG_RUNTIME_DIR").is_some());
    }

    #[test]
    fn config_check_catches_drift() {
        let good = expected_env_section();
        check_cargo_config_text(&good).expect("generated section is accepted");
        let stale = good.replace(pins::ORT_VERSION, "1.0.0");
        assert!(check_cargo_config_text(&stale).is_err());
        let absolute = good.replace("relative = true", "relative = false");
        assert!(check_cargo_config_text(&absolute).is_err());
        assert!(check_cargo_config_text("[build]\njobs = 2\n").is_err());
    }

    #[test]
    fn requirements_pin_the_same_onnxruntime() {
        let layout = Layout::from_build().expect("layout");
        let path = layout.path(pins::REQUIREMENTS);
        let text = fs::read_to_string(&path).expect("requirements.txt");
        let want = format!("onnxruntime=={}", pins::ORT_VERSION);
        assert!(
            text.lines().any(|l| l.trim() == want),
            "{} must contain `{want}`",
            path.display()
        );
    }

    #[test]
    fn shell_quoting() {
        assert_eq!(sh_single("/a b/it's"), r"'/a b/it'\''s'");
        assert_eq!(sh_double_inner(r#"/a"$`\b"#), r#"/a\"\$\`\\b"#);
    }

    #[test]
    fn ld_library_path_prepends_once() {
        let dir = Path::new("/x/mujoco");
        assert_eq!(prepend_path(dir, None), OsString::from("/x/mujoco"));
        assert_eq!(
            prepend_path(dir, Some("/usr/lib:/x/mujoco:/opt".into())),
            OsString::from("/x/mujoco:/usr/lib:/opt")
        );
        assert_eq!(
            prepend_path(dir, Some("".into())),
            OsString::from("/x/mujoco")
        );
    }
}
