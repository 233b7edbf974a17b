//! # kubi — the system's commands as library functions
//!
//! For: the commands that compose several crates into one run — `demo` (sim robot + operator
//! app + scripted expert), `collect` (scripted demonstrations → MCAP), `run` (the sim robot
//! under a served policy), `eval` (the paper's evaluation protocol: trials, classes, resumable
//! results), `serve` (the inference server), `robot` (the agent alone),
//! `link_check` — as functions that take the command's one `Args` struct and return a typed
//! report. The `kubi` binary (`src/main.rs`, `src/cli/`) parses arguments, calls these, and
//! prints the reports; tests call them directly and assert on the reports.
//!
//! Must not: print to stdout (progress reaches the caller through callbacks; the CLI prints),
//! install signal handlers (the caller passes a [`Stop`] flag), or hold logic a crate should own:
//! the control loop, safety, rendering, recording and inference are the crates' (see
//! `ARCHITECTURE.md`). A simulated robot is brought up only through
//! [`kubi_robot::sim::SimRobot`].

pub mod collect;
pub mod demo;
pub mod eval;
pub mod jsonl;
pub mod link_check;
pub mod oracle;
pub mod policy;
pub mod robot;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A flag the caller sets to end a long command early (the CLI sets it on Ctrl-C). Cloning
/// shares it.
#[derive(Debug, Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    pub fn new() -> Stop {
        Stop::default()
    }

    /// Ask the command to stop.
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// The software version written into recordings: this build's version and git commit.
/// Give the memory freed so far back to the OS (glibc's `malloc_trim(0)`; nothing elsewhere).
///
/// `kubi collect` and `kubi eval` make a robot (control, camera and policy threads, a MuJoCo
/// world, an EGL context) per episode or trial. glibc hands each new thread one of up to 8 ×
/// cores malloc arenas, and what a finished robot freed stayed resident in them: `kubi eval`
/// grew by ~33 MB per trial with nothing leaked (with `MALLOC_ARENA_MAX=2` it did not). So the
/// harness trims after each robot (docs/design/lockstep-collection.md, "Memory").
#[allow(unsafe_code)]
pub fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim takes no pointers and only walks the allocator's own free lists; it
    // is thread-safe (it locks each arena in turn).
    unsafe {
        libc::malloc_trim(0);
    }
}

pub fn software_version() -> String {
    let hash = env!("KUBI_GIT_HASH");
    if hash.is_empty() {
        format!("kubi {}", env!("CARGO_PKG_VERSION"))
    } else {
        format!("kubi {} (git {hash})", env!("CARGO_PKG_VERSION"))
    }
}

/// Parse a command's `Args` struct from command-line words (without the program name), with
/// the defaults the CLI has: for tests and for programs that drive kubi as a library.
pub fn parse_args<A: clap::Args>(words: &[&str]) -> Result<A, clap::Error> {
    #[derive(Debug, clap::Parser)]
    struct Wrap<A: clap::Args> {
        #[command(flatten)]
        inner: A,
    }
    let argv = std::iter::once("kubi").chain(words.iter().copied());
    <Wrap<A> as clap::Parser>::try_parse_from(argv).map(|w| w.inner)
}

/// The headless HMD the scripted expert's operator app renders (`demo`, `collect`).
#[derive(Debug, Clone, Copy, PartialEq, clap::Args)]
pub struct HmdArgs {
    /// HMD size per eye, rendered headless with the Vive Pro Eye's field of view. The real
    /// 1440×1600 is too slow for 90 Hz on lavapipe next to the simulator (docs/benchmarks.md);
    /// use it where a GPU is present.
    #[arg(long, default_value_t = 720)]
    pub hmd_width: u32,
    #[arg(long, default_value_t = 800)]
    pub hmd_height: u32,
    /// Display rate, Hz (the Vive Pro Eye: 90).
    #[arg(long, default_value_t = 90.0)]
    pub hz: f64,
}

impl HmdArgs {
    /// One eye's display at this size.
    pub fn display(&self) -> kubi_operator::projection::EyeDisplay {
        kubi_operator::projection::EyeDisplay::vive_pro_eye_sized(self.hmd_width, self.hmd_height)
    }
}

/// A run length: finite and positive.
pub(crate) fn check_seconds(what: &str, s: f64) -> anyhow::Result<()> {
    if !(s.is_finite() && s > 0.0) {
        anyhow::bail!("{what} must be a positive number of seconds, got {s}");
    }
    Ok(())
}
