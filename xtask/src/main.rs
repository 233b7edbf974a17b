//! `cargo xtask`: kubi's one entry point for preparing a machine and driving the workspace.
//!
//! `setup` fetches the pinned native libraries (ONNX Runtime and MuJoCo, taken from their
//! PyPI wheels and checked against sha256 values pinned in `pins.rs`) into the git-ignored
//! `.cache/kubi/`, installs Mesa's software Vulkan/EGL from Debian when missing, and builds
//! the Python environment for `models/train`. `env` prints the matching environment for a
//! shell; `test`, `demo` and `bench` run setup and then the usual cargo commands with that
//! environment. Everything that needs the network happens in `setup`.
//!
//! What this crate must not do: pull in heavy or async dependencies (no tokio, no HTTP
//! client; downloads go through `python3 -m pip download`, system packages through
//! `apt-get`), download anything outside `setup`, accept a download whose sha256 differs
//! from its pin, write outside the repository except through apt-get, or ask the user to
//! export variables by hand for ordinary `cargo build/test/run` (`.cargo/config.toml`
//! `[env]` sets them).

mod env;
mod experiment;
mod pins;
mod run;
mod setup;
mod sys;

use std::path::PathBuf;
use std::process::{Command, ExitCode};

use anyhow::Result;
use clap::{Parser, Subcommand};

use crate::env::Layout;
use crate::run::Timer;

/// Cargo's parallelism on the project's 2-core machines.
const JOBS: &str = "2";
const TEST_THREADS: &str = "2";

#[derive(Debug, Parser)]
#[command(
    name = "cargo xtask",
    bin_name = "cargo xtask",
    about = "kubi's setup, test, demo and bench driver",
    disable_version_flag = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Fetch pinned native libraries, install missing system packages, build the Python
    /// environment. Idempotent; quick when everything is in place.
    Setup {
        /// Redo the wheel extraction and the pip install even when up to date.
        #[arg(long)]
        force: bool,
        /// Also install PyTorch for training and ONNX export
        /// (models/train/requirements-train.txt; ~3.5 GB download). `cargo xtask test` installs
        /// it for its training steps; plain `cargo test --workspace` does without it.
        #[arg(long)]
        train: bool,
    },
    /// Print `export` lines for a shell: eval "$(cargo xtask env)".
    Env,
    /// Setup (with PyTorch), then cargo fmt --check, clippy -D warnings (with the optional
    /// hardware backends), cargo test --workspace, the OpenXR module's tests (feature `openxr`),
    /// the Python tests of models/train, and the end-to-end training loop (tests/e2e_loop.rs:
    /// collect → train → export → serve → act).
    Test {
        /// Skip fmt and clippy.
        #[arg(long)]
        no_lint: bool,
        /// Skip PyTorch's install, the Python tests and the end-to-end training loop.
        #[arg(long)]
        no_train: bool,
        /// Passed to `cargo test` (a `-p`/`--package` replaces `--workspace`); put test
        /// binary arguments after a second `--`.
        #[arg(last = true)]
        args: Vec<String>,
    },
    /// Setup, then cargo run --bin kubi -- demo ARGS (dev profile: dependencies are optimised, and
    /// the build is shared with `cargo xtask test`).
    Demo {
        /// Passed to `kubi demo`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Setup (with PyTorch), build `kubi`, then the paper's experiment (issue #12) into DIR:
    /// collect with and without neck → train and export both models → evaluate them and the
    /// scripted expert → DIR/report.md. Resumable: rerun the same command to go on where it
    /// stopped (per episode, training checkpoint and trial). See docs/experiment.md.
    Experiment {
        /// The experiment's folder.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// cpu: sized for a 2-core machine (448×252, small backbones); full: the paper's
        /// sizes (1280×720, ResNet18 / ViT-S/14) on a CUDA GPU.
        #[arg(long, default_value = "cpu")]
        profile: String,
        /// Simulators at once in the evaluation (default: the machine's cores); with 2 or more
        /// the two collections run at once, and so do the two trainings.
        #[arg(long)]
        jobs: Option<usize>,
        /// Only these stages (comma-separated: collect, train, eval, report).
        #[arg(long, value_delimiter = ',')]
        stages: Vec<String>,
        /// Evaluation modes (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "deterministic,deployed")]
        modes: Vec<String>,
        /// Evaluate only these grid positions (default: all 44).
        #[arg(long)]
        positions: Option<String>,
        /// Evaluation seeds (default: kubi eval's 1001,1002).
        #[arg(long)]
        seeds: Option<String>,
        /// Trials per position and seed (default: kubi eval's 2).
        #[arg(long)]
        trials: Option<u32>,
        /// Training steps instead of the profile's.
        #[arg(long)]
        steps: Option<u32>,
        /// Episodes per collection instead of the profile's (a smoke run of the pipeline; a
        /// model from a few episodes is not the experiment).
        #[arg(long)]
        episodes: Option<usize>,
        /// Only these rows (comma-separated: neck, no_neck, expert; default all three), e.g.
        /// one a session where the machine has time for one collection and training, or one
        /// model's deployed-mode row (75 min here) without the expert's. Collection and
        /// training concern neck and no_neck; the scripted expert is only evaluated.
        #[arg(long, value_delimiter = ',', value_parser = ["neck", "no_neck", "expert"])]
        variants: Vec<String>,
    },
    /// Setup (plus libturbojpeg), then cargo bench -p kubi-protocol --features bench-turbojpeg.
    Bench {
        /// Only run benchmarks whose name contains this (cargo bench's BENCHNAME).
        name: Option<String>,
        /// Passed to the bench binaries.
        #[arg(last = true)]
        args: Vec<String>,
    },
}

/// Features that default builds leave out (hardware backends, OpenXR); clippy checks them.
const OPTIONAL_FEATURES: &str = "kubi-operator/dynamixel,kubi-robot/dynamixel,kubi-operator/openxr";
/// The features `cargo test` builds with: one feature set for every test step, so no crate is
/// compiled twice. A separate `-p kubi-operator --features openxr` step recompiled ~half the
/// workspace with other feature unification (548 s of a 2350 s run, session 9); the e2e loop's
/// own feature (until session 14) rebuilt the `kubi` crate and its test binaries for that one
/// step (34 s of a clean run), so the loop is now an `#[ignore]`d test run with `--ignored`.
const TEST_FEATURES: &str = "kubi-operator/openxr";

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.cmd) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("xtask: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cmd: Cmd) -> Result<ExitCode> {
    let layout = Layout::from_build()?;
    match cmd {
        Cmd::Setup { force, train } => {
            setup::setup(&layout, setup::Options { force, train })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Env => {
            pins::current()?;
            print!("{}", layout.shell_exports());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Test {
            no_lint,
            no_train,
            args,
        } => test(&layout, no_lint, !no_train, &args),
        Cmd::Demo { args } => {
            setup::setup(&layout, setup::Options::default())?;
            let mut cmd = cargo(&layout, &["run", "--bin", "kubi"]);
            cmd.arg("--").arg("demo").args(&args);
            Ok(exit_code(run::status(&mut cmd)?))
        }
        Cmd::Experiment {
            out,
            profile,
            jobs,
            stages,
            modes,
            positions,
            seeds,
            trials,
            steps,
            episodes,
            variants,
        } => {
            let mut profile = experiment::Profile::named(&profile)?;
            if let Some(e) = episodes {
                profile.episodes_neck = e;
                profile.episodes_no_neck = e;
            }
            setup::setup(
                &layout,
                setup::Options {
                    train: true,
                    ..Default::default()
                },
            )?;
            run::checked(&mut cargo(&layout, &["build", "--bin", "kubi"]))?;
            let jobs = jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
            });
            let o = experiment::Options {
                out,
                profile,
                jobs,
                stages,
                modes,
                positions,
                seeds,
                trials,
                steps,
                variants,
            };
            experiment::run(&layout, &layout.path("target/debug/kubi"), &o)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Bench { name, args } => {
            setup::setup(&layout, setup::Options::default())?;
            setup::ensure_turbojpeg(pins::current()?)?;
            let mut cmd = cargo(
                &layout,
                &[
                    "bench",
                    "-p",
                    "kubi-protocol",
                    "--features",
                    "bench-turbojpeg",
                ],
            );
            cmd.args(name.as_slice());
            if !args.is_empty() {
                cmd.arg("--").args(&args);
            }
            Ok(exit_code(run::status(&mut cmd)?))
        }
    }
}

fn exit_code(success: bool) -> ExitCode {
    if success {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// `cargo <args> --jobs 2` in the repository root with the project's environment.
fn cargo(layout: &Layout, args: &[&str]) -> Command {
    let mut cmd = run::cargo();
    cmd.current_dir(&layout.root)
        .args(args)
        .args(["--jobs", JOBS]);
    layout.apply(&mut cmd);
    cmd
}

#[derive(Debug)]
struct StepResult {
    name: &'static str,
    ok: bool,
    secs: String,
}

fn test(layout: &Layout, no_lint: bool, train: bool, extra: &[String]) -> Result<ExitCode> {
    let mut results: Vec<StepResult> = Vec::new();
    let mut test_failures = run::FailureNotes::default();
    let mut step = |name: &'static str, f: &mut dyn FnMut() -> Result<bool>| -> bool {
        println!("\n==> {name}");
        let timer = Timer::start();
        let ok = match f() {
            Ok(ok) => ok,
            Err(err) => {
                eprintln!("xtask: error: {err:#}");
                false
            }
        };
        let secs = run::secs(timer.elapsed());
        println!("<== {name}: {} in {secs}", if ok { "ok" } else { "FAILED" });
        results.push(StepResult { name, ok, secs });
        ok
    };

    // Nothing else can work without setup.
    let setup_ok = step("setup", &mut || {
        setup::setup(
            layout,
            setup::Options {
                train,
                ..Default::default()
            },
        )
        .map(|()| true)
    });
    if setup_ok {
        if !no_lint {
            step("cargo fmt --check", &mut || {
                let mut cmd = run::cargo();
                cmd.current_dir(&layout.root)
                    .args(["fmt", "--all", "--", "--check"]);
                run::status(&mut cmd)
            });
            step("cargo clippy", &mut || {
                let mut cmd = cargo(layout, &["clippy", "--workspace", "--all-targets"]);
                // The hardware backends that default builds leave out are linted too.
                cmd.args(["--features", OPTIONAL_FEATURES]);
                cmd.args(["--", "-D", "warnings"]);
                run::status(&mut cmd)
            });
        }
        step("cargo test", &mut || {
            // Every test binary runs even after one fails, so one CI run names every failure.
            let mut cmd = cargo(layout, &["test", "--no-fail-fast"]);
            if !names_package(extra) {
                // The OpenXR path's frame conversions and its Vulkan interop (run on lavapipe
                // with plain Vulkan standing in for the runtime) only build with the feature;
                // in the same build as everything else, so nothing compiles twice.
                cmd.args(["--workspace", "--features", TEST_FEATURES]);
            }
            if !names_targets(extra) {
                // Libraries, binaries and integration tests, as `cargo test` would, less the
                // examples (which clippy `--all-targets` has already compiled: building them
                // again cost 59 s of a clean run's CPU) and the doc tests (there are none:
                // code in the docs is `text`).
                cmd.arg("--tests");
            }
            cmd.args(extra);
            // The recorder's Python cross-check must run here (the venv was just built): a
            // caller's KUBI_SKIP_PYTHON cannot turn it into a skip.
            cmd.env_remove("KUBI_SKIP_PYTHON");
            match std::env::var("RUST_TEST_THREADS") {
                Ok(n) => println!("(RUST_TEST_THREADS={n}, from the caller)"),
                Err(_) => {
                    cmd.env("RUST_TEST_THREADS", TEST_THREADS);
                    println!("(RUST_TEST_THREADS={TEST_THREADS})");
                }
            }
            run::status_noting_failures(&mut cmd, &mut test_failures)
        });
        if train && !names_package(extra) {
            step("python tests", &mut || {
                let mut cmd = Command::new(layout.path(pins::VENV_DIR).join("bin/python"));
                cmd.current_dir(layout.path("models/train"))
                    .args(["-m", "unittest", "discover", "-s", "tests", "-v"]);
                layout.apply(&mut cmd);
                run::status(&mut cmd)
            });
            step("e2e training loop", &mut || {
                // `--workspace` and the same features keep the build `cargo test` made (with
                // `-p kubi` half the workspace would be rebuilt with other features); the loop
                // is `#[ignore]`d in plain runs (it needs PyTorch).
                let mut cmd = cargo(
                    layout,
                    &[
                        "test",
                        "--workspace",
                        "--features",
                        TEST_FEATURES,
                        "--test",
                        "e2e_loop",
                    ],
                );
                cmd.args(["--", "--ignored", "--nocapture"]);
                cmd.env("RUST_TEST_THREADS", TEST_THREADS);
                run::status_noting_failures(&mut cmd, &mut test_failures)
            });
        }
    }

    println!("\nxtask test summary:");
    for r in &results {
        println!(
            "  {:<20} {:<6} {:>9}",
            r.name,
            if r.ok { "ok" } else { "FAILED" },
            r.secs
        );
    }
    if !test_failures.lines.is_empty() {
        // Last, so a log cut to its tail still names them.
        println!("\nfailed tests (the lines that named them above):");
        for line in &test_failures.lines {
            println!("  {line}");
        }
        if test_failures.dropped > 0 {
            println!("  … and {} more such lines", test_failures.dropped);
        }
    }
    let failed: Vec<&str> = results.iter().filter(|r| !r.ok).map(|r| r.name).collect();
    if failed.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("xtask: failed: {}", failed.join(", "));
        Ok(ExitCode::FAILURE)
    }
}

/// Whether cargo arguments (before a `--`) select packages themselves.
fn names_package(args: &[String]) -> bool {
    args.iter()
        .take_while(|a| *a != "--")
        .any(|a| a.starts_with("-p") || a.starts_with("--package"))
}

/// Whether the arguments for `cargo test` choose their own targets (`--test NAME`, `--lib`, …).
fn names_targets(args: &[String]) -> bool {
    const SELECT: [&str; 10] = [
        "--lib",
        "--bin",
        "--bins",
        "--test",
        "--tests",
        "--example",
        "--examples",
        "--bench",
        "--benches",
        "--doc",
    ];
    args.iter().take_while(|a| *a != "--").any(|a| {
        a == "--all-targets"
            || SELECT.iter().any(|s| {
                a.strip_prefix(s)
                    .is_some_and(|r| r.is_empty() || r.starts_with('='))
            })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn passthrough_args() {
        let cli = Cli::try_parse_from(["xtask", "test", "--no-lint", "--", "-p", "kubi-protocol"])
            .expect("parses");
        match cli.cmd {
            Cmd::Test {
                no_lint,
                no_train,
                args,
            } => {
                assert!(no_lint);
                assert!(!no_train);
                assert_eq!(args, ["-p", "kubi-protocol"]);
            }
            other => panic!("parsed as {other:?}"),
        }
        let cli = Cli::try_parse_from(["xtask", "demo", "--seconds", "3"]).expect("parses");
        match cli.cmd {
            Cmd::Demo { args } => assert_eq!(args, ["--seconds", "3"]),
            other => panic!("parsed as {other:?}"),
        }
        let cli =
            Cli::try_parse_from(["xtask", "bench", "decode", "--", "--quick"]).expect("parses");
        match cli.cmd {
            Cmd::Bench { name, args } => {
                assert_eq!(name.as_deref(), Some("decode"));
                assert_eq!(args, ["--quick"]);
            }
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn package_selection() {
        let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert!(names_package(&args(&["-p", "kubi-protocol"])));
        assert!(names_package(&args(&["--package=kubi-link"])));
        assert!(!names_package(&args(&["codec", "--", "-p"])));
        assert!(!names_package(&[]));
    }

    #[test]
    fn target_selection() {
        let args = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert!(names_targets(&args(&["--test", "policy_cli"])));
        assert!(names_targets(&args(&["-p", "kubi", "--lib"])));
        assert!(names_targets(&args(&["--bin=kubi"])));
        assert!(names_targets(&args(&["--doc"])));
        assert!(!names_targets(&args(&[
            "-p",
            "kubi-link",
            "--",
            "--test-threads",
            "1"
        ])));
        assert!(!names_targets(&args(&["codec", "--", "--lib"])));
        assert!(!names_targets(&args(&["--tests-are-not-a-flag"])));
        assert!(!names_targets(&[]));
    }
}
