//! Running child processes: echo the command line, report failures with context.

use std::ffi::OsStr;
use std::fmt::Write as _;
use std::io::{BufRead as _, BufReader, Write as _};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// The command line as a shell would show it (environment changes not included).
pub fn display(cmd: &Command) -> String {
    let mut s = quote(cmd.get_program());
    for arg in cmd.get_args() {
        s.push(' ');
        s.push_str(&quote(arg));
    }
    s
}

fn quote(s: &OsStr) -> String {
    let s = s.to_string_lossy();
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%^".contains(c));
    if plain {
        s.into_owned()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// Run with inherited stdio; `Ok(true)` when it exited with status 0.
pub fn status(cmd: &mut Command) -> Result<bool> {
    println!("$ {}", display(cmd));
    let status = cmd
        .status()
        .with_context(|| format!("could not start `{}`", display(cmd)))?;
    Ok(status.success())
}

/// Run a test command with inherited stderr, echoing its stdout line by line and keeping
/// what says which tests failed (see [`FailureNotes`]); `Ok(true)` when it exited with 0.
///
/// A log that keeps only its tail (CI's) otherwise loses the failing test's name: the summary
/// prints these notes last.
pub fn status_noting_failures(cmd: &mut Command, notes: &mut FailureNotes) -> Result<bool> {
    println!("$ {}", display(cmd));
    let mut child = cmd
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| format!("could not start `{}`", display(cmd)))?;
    if let Some(out) = child.stdout.take() {
        let mut stdout = std::io::stdout();
        for line in BufReader::new(out).split(b'\n') {
            let Ok(line) = line else { break };
            // Echo the bytes as they came, and go on even where the console is gone.
            let _ = stdout.write_all(&line);
            let _ = stdout.write_all(b"\n");
            let _ = stdout.flush();
            notes.see(&String::from_utf8_lossy(&line));
        }
    }
    let status = child
        .wait()
        .with_context(|| format!("waiting for `{}`", display(cmd)))?;
    Ok(status.success())
}

/// The lines of a libtest run that say what failed: `test NAME ... FAILED`, each
/// `thread 'NAME' panicked at FILE:LINE:COL:` with the message line after it, and the
/// `test result: FAILED` counts. At most [`FailureNotes::MAX`] lines are kept.
#[derive(Debug, Default)]
pub struct FailureNotes {
    pub lines: Vec<String>,
    /// The previous line was a panic's location: its message comes next.
    after_panic: bool,
    pub dropped: usize,
}

impl FailureNotes {
    pub const MAX: usize = 60;

    pub fn see(&mut self, line: &str) {
        let line = line.trim_end();
        let message = std::mem::take(&mut self.after_panic);
        let panic = line.starts_with("thread '") && line.contains("' panicked at ");
        self.after_panic = panic;
        let keep = message
            || panic
            || (line.starts_with("test ") && line.ends_with(" FAILED"))
            || line.starts_with("test result: FAILED");
        if keep {
            if self.lines.len() < Self::MAX {
                self.lines.push(line.to_owned());
            } else {
                self.dropped += 1;
            }
        }
    }
}

/// Run with inherited stdio and fail unless it exits with status 0.
pub fn checked(cmd: &mut Command) -> Result<()> {
    if !status(cmd)? {
        bail!("`{}` failed", display(cmd));
    }
    Ok(())
}

/// Run quietly and return stdout; on failure the error carries stderr.
pub fn capture(cmd: &mut Command) -> Result<String> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("could not start `{}`", display(cmd)))?;
    if !out.status.success() {
        let mut msg = format!("`{}` failed ({})", display(cmd), out.status);
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !stderr.trim().is_empty() {
            let _ = write!(msg, ":\n{}", stderr.trim_end());
        }
        bail!(msg);
    }
    String::from_utf8(out.stdout).with_context(|| format!("`{}` printed non-UTF-8", display(cmd)))
}

/// Whether a command can be started and exits with status 0, output discarded.
pub fn succeeds(cmd: &mut Command) -> bool {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

pub fn secs(d: Duration) -> String {
    format!("{:.2}s", d.as_secs_f64())
}

/// A named step with a start time, for "what ran and how long" reports.
#[derive(Debug)]
pub struct Timer {
    start: Instant,
}

impl Timer {
    pub fn start() -> Self {
        Self {
            start: Instant::now(),
        }
    }

    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }
}

/// The cargo that runs us (rustup's real binary), or `cargo` from PATH.
pub fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failure_notes_keep_the_failing_tests_and_their_panics_only() {
        let mut notes = FailureNotes::default();
        for line in [
            "running 3 tests",
            "test a_passing_one ... ok",
            "test lockstep_collection ... FAILED",
            "---- lockstep_collection stdout ----",
            "thread 'lockstep_collection' panicked at tests/record.rs:812:5:",
            "assertion `left == right` failed: states",
            "  left: 501",
            "note: run with `RUST_BACKTRACE=1`",
            "test result: FAILED. 2 passed; 1 failed; 0 ignored",
        ] {
            notes.see(line);
        }
        assert_eq!(
            notes.lines,
            [
                "test lockstep_collection ... FAILED",
                "thread 'lockstep_collection' panicked at tests/record.rs:812:5:",
                "assertion `left == right` failed: states",
                "test result: FAILED. 2 passed; 1 failed; 0 ignored",
            ]
        );
        for _ in 0..FailureNotes::MAX + 5 {
            notes.see("test another ... FAILED");
        }
        assert_eq!(notes.lines.len(), FailureNotes::MAX);
        assert_eq!(notes.dropped, 9);
    }

    #[test]
    fn display_quotes_only_when_needed() {
        let mut cmd = Command::new("cargo");
        cmd.args(["test", "--jobs", "2", "a b", "it's"]);
        assert_eq!(display(&cmd), r"cargo test --jobs 2 'a b' 'it'\''s'");
    }
}
