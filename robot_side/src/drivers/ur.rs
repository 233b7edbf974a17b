//! The UR arm over RTDE: [`UrArm`] implements [`Arm`] for a Universal Robots controller
//! (CB3 ≥ 3.5 at 125 Hz, e-Series at 500 Hz).
//!
//! Start-up ([`UrArm::connect`]): RTDE on tcp 30004 (protocol version 2, the controller's
//! version read and checked), the output recipe ([`OUTPUTS`]: joints, modes, the program's
//! registers), the input recipe ([`INPUTS`]: setpoints, servoj parameters, sequence and mode),
//! the stream started, the first state read, the setpoint registers filled with the arm's
//! present joints in *hold* mode; then kubi's servo program ([`SERVO_SCRIPT`],
//! `robot_side/assets/ur/kubi_servo.script`) is sent over the secondary interface (tcp 30002),
//! and the driver waits for it to report running. Each [`Arm::set_target`] writes one package
//! (setpoints, a new sequence number, mode *servo*); the program follows with `servoj` and the
//! RTDE watchdog stops it when packages stop arriving for 0.1 s. Each [`Arm::read`] takes the
//! newest state package; a protective or emergency stop, a robot not running, or the program
//! not running is a [`HwError`] that names it (the agent then holds). The controller's text
//! messages (its log) go to `tracing` at their level; the newest error or exception is kept
//! ([`UrArm::last_alarm`]) and added to a fault's text, since it says why the arm stopped.
//!
//! Must not: limit or shape motion (the safety layer did, before `set_target`), reconnect on
//! its own, or send any program but [`SERVO_SCRIPT`]. **Never run against a real controller or
//! URSim**: it is tested against `kubi_rtde::fake` with an emulation of the servo program
//! (this module's tests).

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use kubi_rtde::codec::Level;
use kubi_rtde::modes::{
    ROBOT_MODE_RUNNING, RUNTIME_STATE_PLAYING, SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED,
    safety_mode_name,
};
use kubi_rtde::{ControllerVersion, Recipe, RtdeClient, RtdeError, TextMessage, Value};

use crate::hardware::{Arm, ArmReading, HwError};

/// kubi's servo program (URScript), sent at every start.
pub const SERVO_SCRIPT: &str = include_str!("../../assets/ur/kubi_servo.script");

/// What the driver reads, in this order.
pub const OUTPUTS: [&str; 8] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "output_int_register_24",
    "output_int_register_25",
];

/// What the driver writes, in this order (the register map of [`SERVO_SCRIPT`]).
pub const INPUTS: [&str; 10] = [
    "input_double_register_24",
    "input_double_register_25",
    "input_double_register_26",
    "input_double_register_27",
    "input_double_register_28",
    "input_double_register_29",
    "input_double_register_30",
    "input_double_register_31",
    "input_int_register_24",
    "input_int_register_25",
];

/// The program's modes (`input_int_register_25`).
pub const MODE_HOLD: i32 = 0;
pub const MODE_SERVO: i32 = 1;
pub const MODE_END: i32 = 2;
/// The program's state (`output_int_register_25`).
pub const PROGRAM_RUNNING: i32 = 1;
pub const PROGRAM_ENDED: i32 = 2;

/// How to reach and drive the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct UrConfig {
    /// The RTDE interface (port 30004).
    pub rtde: SocketAddr,
    /// The secondary client interface the program is sent to (port 30002).
    pub script: SocketAddr,
    /// The state rate asked for: 500 Hz e-Series, 125 Hz CB3.
    pub frequency: f64,
    /// servoj lookahead time (s, 0.03–0.2) and gain (100–2000).
    pub lookahead_s: f64,
    pub gain: f64,
    /// Each step of the start-up, and each read, waits at most this long.
    pub timeout: Duration,
}

impl UrConfig {
    /// The defaults for a controller at `host` (ports 30004 and 30002, 500 Hz, servoj 0.1 s /
    /// 300, 1 s).
    pub fn for_host(host: std::net::IpAddr) -> UrConfig {
        UrConfig {
            rtde: SocketAddr::new(host, kubi_rtde::RTDE_PORT),
            script: SocketAddr::new(host, 30002),
            frequency: 500.0,
            lookahead_s: 0.1,
            gain: 300.0,
            timeout: Duration::from_secs(1),
        }
    }
}

/// One state package, named.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrState {
    pub timestamp: f64,
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    /// The sequence number the program last acted on, and its state.
    pub acted_seq: i32,
    pub program: i32,
}

impl UrState {
    fn from_values(v: &[Value]) -> Option<UrState> {
        Some(UrState {
            timestamp: v.first()?.as_f64()?,
            q: v.get(1)?.as_vector6d()?,
            qd: v.get(2)?.as_vector6d()?,
            robot_mode: v.get(3)?.as_i32()?,
            safety_mode: v.get(4)?.as_i32()?,
            runtime_state: v.get(5)?.as_u32()?,
            acted_seq: v.get(6)?.as_i32()?,
            program: v.get(7)?.as_i32()?,
        })
    }

    /// What keeps the arm from following setpoints, if anything.
    pub fn fault(&self) -> Option<String> {
        if let Some(f) = self.arm_fault() {
            return Some(f);
        }
        if self.runtime_state != RUNTIME_STATE_PLAYING || self.program != PROGRAM_RUNNING {
            return Some(format!(
                "kubi's servo program is not running (runtime state {}, program state {}): \
                 the RTDE watchdog stops it when kubi is silent for 0.1 s; restart the driver",
                self.runtime_state, self.program
            ));
        }
        None
    }

    /// What keeps the arm itself from moving (a safety stop, not powered, brakes on), whatever
    /// program runs.
    pub fn arm_fault(&self) -> Option<String> {
        if !matches!(self.safety_mode, SAFETY_MODE_NORMAL | SAFETY_MODE_REDUCED) {
            return Some(format!(
                "safety mode {} ({}): clear it on the teach pendant",
                self.safety_mode,
                safety_mode_name(self.safety_mode)
            ));
        }
        if self.robot_mode != ROBOT_MODE_RUNNING {
            return Some(format!(
                "robot mode {} (not running: power on and release the brakes)",
                self.robot_mode
            ));
        }
        None
    }
}

/// Start-up failures.
#[derive(Debug, thiserror::Error)]
pub enum UrError {
    #[error("RTDE: {0}")]
    Rtde(#[from] RtdeError),
    #[error("the controller's version {0} is older than CB3 3.5 (RTDE protocol 2)")]
    TooOld(ControllerVersion),
    #[error("the state package does not have the recipe's fields")]
    BadState,
    #[error("sending the servo program to {addr}: {source}")]
    Script {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the servo program did not report running within {0:?} (is the controller in remote control?): last state {1:?}"
    )]
    NotRunning(Duration, Box<UrState>),
    #[error("{0}")]
    Fault(String),
    #[error("bad configuration: {0}")]
    Config(String),
}

/// What a controller tells [`probe`] without anything being sent to it but RTDE's set-up.
#[derive(Debug, Clone, PartialEq)]
pub struct UrProbe {
    pub version: ControllerVersion,
    /// The newest state package.
    pub state: UrState,
    /// Packages read, and their rate from the controller's own timestamps (Hz).
    pub packages: usize,
    pub rate_hz: f64,
    /// A safety stop, no power, brakes on (None: the arm could move).
    pub arm_fault: Option<String>,
    /// The text messages the controller sent while it was read (its log: why it stopped).
    pub messages: Vec<TextMessage>,
}

/// `kubi robot check`'s look at a controller: RTDE protocol 2, its version, the output recipe
/// started at `config.frequency`, `packages` state packages read (≥ 2) and their rate; no input
/// recipe, no program, nothing that moves the arm. The connection is closed at the end.
pub fn probe(config: &UrConfig, packages: usize) -> Result<UrProbe, UrError> {
    let mut client = RtdeClient::connect(config.rtde, config.timeout)?;
    let version = client.controller_version();
    if version.major < 3 || (version.major == 3 && version.minor < 5) {
        return Err(UrError::TooOld(version));
    }
    client.setup_outputs(&OUTPUTS, config.frequency)?;
    client.start()?;
    let n = packages.max(2);
    let mut first = None;
    let mut last = None;
    for _ in 0..n {
        let o = client.receive(config.timeout)?;
        let s = UrState::from_values(&o.values).ok_or(UrError::BadState)?;
        first.get_or_insert(s);
        last = Some(s);
    }
    let (first, state) = match (first, last) {
        (Some(f), Some(l)) => (f, l),
        _ => return Err(UrError::BadState),
    };
    let span = state.timestamp - first.timestamp;
    let rate_hz = if span > 0.0 {
        (n - 1) as f64 / span
    } else {
        0.0
    };
    let _ = client.pause();
    Ok(UrProbe {
        version,
        state,
        packages: n,
        rate_hz,
        arm_fault: state.arm_fault(),
        messages: client.take_messages(),
    })
}

/// The arm. See the module docs.
#[derive(Debug)]
pub struct UrArm {
    client: RtdeClient,
    inputs: Recipe,
    config: UrConfig,
    seq: i32,
    last: UrState,
    /// When the newest state package arrived.
    last_rx: Instant,
    /// The newest error or exception the controller reported in a text message.
    last_alarm: Option<TextMessage>,
}

/// A controller text message as one line: `level [source] message`.
pub fn message_line(t: &TextMessage) -> String {
    format!("{:?} [{}] {}", t.level, t.source, t.message)
}

impl UrArm {
    /// Connect, set up, hold at the present joints, start the servo program (module docs).
    pub fn connect(config: UrConfig) -> Result<UrArm, UrError> {
        if !(0.03..=0.2).contains(&config.lookahead_s) || !(100.0..=2000.0).contains(&config.gain) {
            return Err(UrError::Config(format!(
                "servoj lookahead {} s (0.03–0.2) and gain {} (100–2000)",
                config.lookahead_s, config.gain
            )));
        }
        let mut client = RtdeClient::connect(config.rtde, config.timeout)?;
        let v = client.controller_version();
        if v.major < 3 || (v.major == 3 && v.minor < 5) {
            return Err(UrError::TooOld(v));
        }
        client.setup_outputs(&OUTPUTS, config.frequency)?;
        let inputs = client.setup_inputs(&INPUTS)?;
        client.start()?;
        let first = client.receive(config.timeout)?;
        let last = UrState::from_values(&first.values).ok_or(UrError::BadState)?;
        // An arm that cannot move (a safety stop, no power, brakes) gets no program.
        if let Some(f) = last.arm_fault() {
            return Err(UrError::Fault(f));
        }
        let mut arm = UrArm {
            client,
            inputs,
            seq: last.acted_seq,
            config,
            last,
            last_rx: Instant::now(),
            last_alarm: None,
        };
        // Hold where the arm is before the program runs: its first servoj target is here.
        arm.write(&last.q, MODE_HOLD)?;
        arm.send_script()?;
        let deadline = Instant::now() + arm.config.timeout;
        loop {
            arm.write(&last.q, MODE_HOLD)?;
            let s = arm.receive()?;
            if s.program == PROGRAM_RUNNING && s.runtime_state == RUNTIME_STATE_PLAYING {
                break;
            }
            if Instant::now() > deadline {
                return Err(UrError::NotRunning(arm.config.timeout, Box::new(s)));
            }
        }
        if let Some(f) = arm.last.fault() {
            return Err(UrError::Fault(arm.fault_text(f)));
        }
        Ok(arm)
    }

    /// The newest state.
    pub fn state(&self) -> UrState {
        self.last
    }

    pub fn controller_version(&self) -> ControllerVersion {
        self.client.controller_version()
    }

    pub fn rtde_stats(&self) -> kubi_rtde::ClientStats {
        self.client.stats()
    }

    /// End the program (the arm decelerates and stays).
    pub fn stop(&mut self) -> Result<(), UrError> {
        let q = self.last.q;
        self.write(&q, MODE_END)
    }

    fn send_script(&self) -> Result<(), UrError> {
        let addr = self.config.script;
        let err = |source| UrError::Script { addr, source };
        let mut s = TcpStream::connect_timeout(&addr, self.config.timeout).map_err(err)?;
        s.set_write_timeout(Some(self.config.timeout))
            .map_err(err)?;
        s.write_all(SERVO_SCRIPT.as_bytes()).map_err(err)?;
        s.write_all(b"\n").map_err(err)?;
        s.flush().map_err(err)
    }

    fn write(&mut self, q: &[f64; 6], mode: i32) -> Result<(), UrError> {
        self.seq = self.seq.wrapping_add(1);
        let mut values: Vec<Value> = q.iter().map(|&x| Value::Double(x)).collect();
        values.push(Value::Double(self.config.lookahead_s));
        values.push(Value::Double(self.config.gain));
        values.push(Value::Int32(self.seq));
        values.push(Value::Int32(mode));
        Ok(self.client.send(&self.inputs, &values)?)
    }

    /// The newest error or exception the controller reported (a text message), if any.
    pub fn last_alarm(&self) -> Option<&TextMessage> {
        self.last_alarm.as_ref()
    }

    fn receive(&mut self) -> Result<UrState, UrError> {
        let o = self.client.receive(self.config.timeout);
        self.log_messages();
        self.accept(&o?)
    }

    /// A state package received now becomes the newest state.
    fn accept(&mut self, o: &kubi_rtde::Outputs) -> Result<UrState, UrError> {
        self.last = UrState::from_values(&o.values).ok_or(UrError::BadState)?;
        self.last_rx = Instant::now();
        Ok(self.last)
    }

    /// The controller's text messages go to the log whatever a read gave: they say why it
    /// stopped.
    fn log_messages(&mut self) {
        for t in self.client.take_messages() {
            match t.level {
                Level::Exception | Level::Error => {
                    tracing::error!(source = %t.source, "UR controller: {}", t.message);
                    self.last_alarm = Some(t);
                }
                Level::Warning => {
                    tracing::warn!(source = %t.source, "UR controller: {}", t.message)
                }
                _ => tracing::info!(source = %t.source, "UR controller: {}", t.message),
            }
        }
    }

    /// A fault's text, with the controller's newest alarm when it sent one.
    fn fault_text(&self, fault: String) -> String {
        match &self.last_alarm {
            Some(t) => format!("{fault}; the controller's last alarm: {}", message_line(t)),
            None => fault,
        }
    }
}

fn hw(e: impl std::fmt::Display) -> HwError {
    HwError::new("arm", e.to_string())
}

impl Arm for UrArm {
    /// The newest state package since the last read, or, when none has come since (the
    /// control loop and the controller run at about the same rate, out of phase), the last
    /// one — never waiting for the next: the loop keeps its own period. No package for longer
    /// than the config's timeout is an error (the controller is gone).
    fn read(&mut self) -> Result<ArmReading, HwError> {
        let newest = self.client.try_receive().map_err(hw);
        self.log_messages();
        let s = match newest? {
            Some(o) => self.accept(&o).map_err(hw)?,
            None if self.last_rx.elapsed() > self.config.timeout => {
                return Err(HwError::new(
                    "arm",
                    format!(
                        "no state package for {:?}: the controller is gone",
                        self.config.timeout
                    ),
                ));
            }
            None => self.last,
        };
        if let Some(f) = s.fault() {
            return Err(HwError::new("arm", self.fault_text(f)));
        }
        Ok(ArmReading { q: s.q, qd: s.qd })
    }

    fn set_target(&mut self, q: &[f64; 6]) -> Result<(), HwError> {
        if q.iter().any(|x| !x.is_finite()) {
            // The safety layer never passes one; hold rather than guess.
            let here = self.last.q;
            self.write(&here, MODE_HOLD).map_err(hw)?;
            return Err(HwError::new(
                "arm",
                format!("non-finite target {q:?}: holding"),
            ));
        }
        self.write(q, MODE_SERVO).map_err(hw)
    }
}

/// A UR arm that comes back after a fault ([`Arm::recover`], the operator's explicit reset):
/// the old connection is closed (its program ended) before a new one takes the same input
/// registers (a second writer would be `IN_USE`), then the start-up of [`UrArm::connect`] runs
/// again — holding the present joints, so the arm does not move to where it was told before
/// the fault. An arm still in a protective stop fails to recover, naming it.
#[derive(Debug)]
pub struct RecoverableUrArm {
    config: UrConfig,
    arm: Option<UrArm>,
}

impl RecoverableUrArm {
    pub fn connect(config: UrConfig) -> Result<Self, UrError> {
        let arm = UrArm::connect(config.clone())?;
        Ok(RecoverableUrArm {
            config,
            arm: Some(arm),
        })
    }

    fn arm(&mut self) -> Result<&mut UrArm, HwError> {
        self.arm.as_mut().ok_or_else(|| {
            HwError::new(
                "arm",
                "not connected (a recovery failed): clear the fault and reset again",
            )
        })
    }
}

impl Arm for RecoverableUrArm {
    fn read(&mut self) -> Result<ArmReading, HwError> {
        self.arm()?.read()
    }

    fn set_target(&mut self, q: &[f64; 6]) -> Result<(), HwError> {
        self.arm()?.set_target(q)
    }

    fn recover(&mut self) -> Result<(), HwError> {
        // Dropping ends the old program and closes its connection.
        self.arm = None;
        self.arm = Some(UrArm::connect(self.config.clone()).map_err(hw)?);
        Ok(())
    }
}

impl Drop for UrArm {
    fn drop(&mut self) {
        // Best effort: the watchdog stops the program anyway 0.1 s after the last package.
        let _ = self.stop();
    }
}

/// A fake UR controller for tests and benches (feature `test-support`): the RTDE fake
/// (`kubi_rtde::fake`) with an emulation of kubi's servo program, and a listener on the
/// secondary interface that starts the emulation when the program's text arrives.
#[cfg(any(test, feature = "test-support"))]
pub mod fake {
    use std::io::Read;
    use std::net::{SocketAddr, TcpListener};
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

    use kubi_rtde::Value;
    use kubi_rtde::fake::{FakeConfig, FakeController, Variables};
    use kubi_rtde::modes::{RUNTIME_STATE_PLAYING, RUNTIME_STATE_STOPPED, SAFETY_MODE_NORMAL};

    use super::{MODE_END, MODE_SERVO, PROGRAM_ENDED, PROGRAM_RUNNING, UrConfig};

    fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
        m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A fake UR: the RTDE fake with an emulation of [`SERVO_SCRIPT`], and a listener on the
    /// secondary interface that starts the emulation when the program text arrives.
    pub struct FakeUr {
        pub rtde: FakeController,
        pub script_addr: SocketAddr,
        /// Every program text received on the secondary interface.
        pub received: Arc<Mutex<Vec<String>>>,
    }

    impl std::fmt::Debug for FakeUr {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.debug_struct("FakeUr")
                .field("script_addr", &self.script_addr)
                .finish_non_exhaustive()
        }
    }

    /// Joint speed limit of the emulated servo (the UR5's 180°/s).
    pub const MAX_QD: f64 = std::f64::consts::PI;

    fn reg_f(v: &Variables, i: usize) -> f64 {
        v.get(&format!("input_double_register_{i}"))
            .and_then(Value::as_f64)
            .unwrap_or(0.0)
    }
    fn reg_i(v: &Variables, i: usize) -> i32 {
        v.get(&format!("input_int_register_{i}"))
            .and_then(Value::as_i32)
            .unwrap_or(0)
    }

    impl FakeUr {
        /// A fake UR at joints `q0`, its program not running until kubi sends it.
        pub fn spawn(q0: [f64; 6]) -> std::io::Result<FakeUr> {
            let rtde = FakeController::spawn(FakeConfig::default())?;
            rtde.set_var("actual_q", Value::Vector6d(q0));
            rtde.set_var("runtime_state", Value::Uint32(RUNTIME_STATE_STOPPED)); // stopped until the program comes
            let received = Arc::new(Mutex::new(Vec::<String>::new()));
            let listener = TcpListener::bind("127.0.0.1:0")?;
            let script_addr = listener.local_addr()?;
            let started = Arc::new(Mutex::new(false));
            {
                let (received, started) = (received.clone(), started.clone());
                std::thread::spawn(move || {
                    for s in listener.incoming() {
                        let Ok(mut s) = s else { return };
                        let mut text = String::new();
                        let _ = s.read_to_string(&mut text);
                        if text
                            .trim_start_matches(|c: char| c == '#' || c.is_whitespace())
                            .contains("def kubi_servo():")
                        {
                            *lock(&started) = true;
                        }
                        lock(&received).push(text);
                    }
                });
            }
            // The program's emulation: servo within MAX_QD, hold, end, and the watchdog.
            let mut running = false;
            let mut last_seq = None::<i32>;
            let mut silent_s = 0.0;
            rtde.set_script(Box::new(move |v, dt| {
                if !running && *lock(&started) {
                    *lock(&started) = false;
                    running = true;
                    silent_s = 0.0;
                    v.insert("runtime_state".into(), Value::Uint32(RUNTIME_STATE_PLAYING));
                    v.insert(
                        "output_int_register_25".into(),
                        Value::Int32(PROGRAM_RUNNING),
                    );
                }
                let safety = v.get("safety_mode").and_then(Value::as_i32);
                let mut qd = [0.0; 6];
                if running {
                    let seq = reg_i(v, 24);
                    if last_seq == Some(seq) {
                        silent_s += dt;
                    } else {
                        silent_s = 0.0;
                    }
                    last_seq = Some(seq);
                    let mode = reg_i(v, 25);
                    if silent_s > 0.1 || safety != Some(SAFETY_MODE_NORMAL) {
                        // rtde_set_watchdog(…, 10, "stop"), or a protective stop: the program
                        // stops, and with it the arm.
                        running = false;
                        v.insert("runtime_state".into(), Value::Uint32(RUNTIME_STATE_STOPPED));
                        v.insert("output_int_register_25".into(), Value::Int32(0));
                    } else if mode == MODE_END {
                        running = false;
                        v.insert("runtime_state".into(), Value::Uint32(RUNTIME_STATE_STOPPED));
                        v.insert("output_int_register_25".into(), Value::Int32(PROGRAM_ENDED));
                    } else if mode == MODE_SERVO
                        && let Some(Value::Vector6d(q)) = v.get("actual_q").copied()
                    {
                        let mut next = q;
                        for (j, n) in next.iter_mut().enumerate() {
                            let step = (reg_f(v, 24 + j) - q[j]).clamp(-MAX_QD * dt, MAX_QD * dt);
                            *n += step;
                            qd[j] = step / dt.max(1e-9);
                        }
                        v.insert("actual_q".into(), Value::Vector6d(next));
                    }
                    v.insert("output_int_register_24".into(), Value::Int32(seq));
                }
                v.insert("actual_qd".into(), Value::Vector6d(qd));
            }));
            Ok(FakeUr {
                rtde,
                script_addr,
                received,
            })
        }

        /// The driver's settings for this fake (500 Hz).
        pub fn config(&self) -> UrConfig {
            UrConfig {
                rtde: self.rtde.addr(),
                script: self.script_addr,
                frequency: 500.0,
                lookahead_s: 0.1,
                gain: 300.0,
                timeout: Duration::from_secs(2),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::net::TcpListener;

    use kubi_rtde::modes::{RUNTIME_STATE_STOPPED, SAFETY_MODE_PROTECTIVE_STOP};

    use super::fake::FakeUr;
    use super::*;

    const Q0: [f64; 6] = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];

    #[test]
    fn a_probe_reads_the_arm_without_sending_a_program_or_a_setpoint() {
        let f = FakeUr::spawn(Q0).unwrap();
        let p = probe(&f.config(), 20).unwrap();
        assert_eq!(p.state.q, Q0);
        assert_eq!(p.packages, 20);
        // The rate from the controller's timestamps: never above the 500 Hz asked for (a
        // loaded machine may stream slower; this is not a timing test).
        assert!(p.rate_hz > 0.0 && p.rate_hz <= 510.0, "{p:?}");
        assert_eq!(p.arm_fault, None);
        assert!(f.received.lock().unwrap().is_empty(), "no program sent");
        assert!(p.messages.is_empty(), "{p:?}");
        // A protective stop is reported with what the controller said, and the probe still
        // succeeds (it only looks).
        f.rtde.send_text(alarm());
        f.rtde
            .set_var("safety_mode", Value::Int32(SAFETY_MODE_PROTECTIVE_STOP));
        let p = probe(&f.config(), 2).unwrap();
        assert!(
            p.arm_fault.as_deref().unwrap_or("").contains("protective"),
            "{p:?}"
        );
        assert_eq!(p.messages, vec![alarm()]);
    }

    #[test]
    fn it_starts_the_program_holds_then_follows_a_trajectory() {
        let f = FakeUr::spawn(Q0).unwrap();
        let mut arm = UrArm::connect(f.config()).unwrap();
        // The repository's program went over the secondary interface, whole.
        let sent = f.received.lock().unwrap().clone();
        assert_eq!(sent.len(), 1);
        assert_eq!(sent[0].trim_end(), SERVO_SCRIPT.trim_end());
        let r = arm.read().unwrap();
        assert_eq!(r.q, Q0, "held where it was");
        // A 1 s sine on joint 0 (0.2 rad, slower than the speed limit), paced at 500 Hz as the
        // agent's control thread is (a read never waits for the controller's next package).
        let t0 = Instant::now();
        let pacer = crate::pacing::Pacer::starting_at(t0, Duration::from_millis(2), Duration::ZERO);
        let (mut lo, mut hi, mut n) = (0.0f64, 0.0f64, 0);
        while t0.elapsed() < Duration::from_secs(1) {
            n += 1;
            pacer.wait(n);
            let t = t0.elapsed().as_secs_f64();
            let mut q = Q0;
            q[0] = 0.2 * (2.0 * std::f64::consts::PI * t).sin();
            arm.set_target(&q).unwrap();
            let r = arm.read().unwrap();
            (lo, hi) = (lo.min(r.q[0]), hi.max(r.q[0]));
        }
        assert!(n > 50, "{n} cycles");
        // It followed both ways (the bound leaves room for the fake's scheduler under load)…
        assert!(lo < -0.15 && hi > 0.15, "joint 0 moved {lo}..{hi}");
        // …and settles exactly on a held setpoint.
        let mut q = Q0;
        q[3] += 0.1;
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            std::thread::sleep(Duration::from_millis(2));
            arm.set_target(&q).unwrap();
            if arm.read().unwrap().q == q {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "{:?} never reached {q:?}",
                arm.state().q
            );
        }
        assert_eq!(arm.rtde_stats().data_malformed, 0);
        arm.stop().unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        while arm.state().program != PROGRAM_ENDED {
            assert!(Instant::now() < deadline, "{:?}", arm.state());
            let _ = arm.receive();
        }
    }

    #[test]
    fn silence_stops_the_program_and_reads_become_a_fault() {
        let f = FakeUr::spawn(Q0).unwrap();
        let mut arm = UrArm::connect(f.config()).unwrap();
        let mut q = Q0;
        q[1] += 0.05;
        arm.set_target(&q).unwrap();
        arm.read().unwrap();
        // kubi goes silent for 0.3 s: the watchdog ends the program.
        std::thread::sleep(Duration::from_millis(300));
        let deadline = Instant::now() + Duration::from_secs(2);
        let err = loop {
            std::thread::sleep(Duration::from_millis(2));
            match arm.read() {
                Err(e) => break e,
                Ok(_) => assert!(Instant::now() < deadline, "the watchdog never fired"),
            }
        };
        assert!(err.detail.contains("servo program is not running"), "{err}");
        // A setpoint now moves nothing.
        let before = f.rtde.var("actual_q");
        q[1] += 0.2;
        arm.set_target(&q).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(f.rtde.var("actual_q"), before);
    }

    /// What a controller reports before a protective stop.
    fn alarm() -> TextMessage {
        TextMessage {
            message: "C153A1: Protective stop: collision detected".into(),
            source: "Controller".into(),
            level: Level::Error,
        }
    }

    #[test]
    fn a_protective_stop_is_a_fault_that_names_it_and_what_the_controller_said() {
        let f = FakeUr::spawn(Q0).unwrap();
        let mut arm = UrArm::connect(f.config()).unwrap();
        arm.read().unwrap();
        assert!(arm.last_alarm().is_none());
        // The controller's message goes out before the first state package of the stop.
        f.rtde.send_text(TextMessage {
            message: "speed scaling active".into(),
            source: "Controller".into(),
            level: Level::Info,
        });
        f.rtde.send_text(alarm());
        f.rtde
            .set_var("safety_mode", Value::Int32(SAFETY_MODE_PROTECTIVE_STOP));
        let deadline = Instant::now() + Duration::from_secs(2);
        let err = loop {
            std::thread::sleep(Duration::from_millis(2));
            arm.set_target(&Q0).unwrap();
            match arm.read() {
                Err(e) => break e,
                Ok(_) => assert!(Instant::now() < deadline),
            }
        };
        assert!(err.detail.contains("protective stop"), "{err}");
        assert!(
            err.detail
                .contains("C153A1: Protective stop: collision detected"),
            "{err}"
        );
        // An info message is logged, not kept as the alarm.
        assert_eq!(arm.last_alarm(), Some(&alarm()));
        // Non-finite targets never reach the controller as setpoints: the driver sends a hold
        // instead (a new sequence number in mode hold), and the registers stay finite once
        // the fake has that package.
        let seq_before = f.rtde.var("input_int_register_24");
        let mut bad = Q0;
        bad[2] = f64::NAN;
        assert!(arm.set_target(&bad).is_err());
        let deadline = Instant::now() + Duration::from_secs(2);
        while f.rtde.var("input_int_register_24") == seq_before {
            assert!(Instant::now() < deadline, "the hold package never arrived");
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(
            f.rtde.var("input_int_register_25"),
            Some(Value::Int32(MODE_HOLD))
        );
        assert!((0..6).all(|i| {
            f.rtde
                .var(&format!("input_double_register_{}", 24 + i))
                .and_then(|v| v.as_f64())
                .is_some_and(f64::is_finite)
        }));
    }

    /// Protective stop → fault → the operator's reset: refused while the stop is on, then,
    /// once it is cleared, the program is sent again and the arm holds where it stopped.
    #[test]
    fn after_a_protective_stop_an_explicit_recovery_restarts_the_program_holding() {
        let f = FakeUr::spawn(Q0).unwrap();
        let mut arm = RecoverableUrArm::connect(f.config()).unwrap();
        let mut q = Q0;
        q[0] += 0.05;
        arm.set_target(&q).unwrap();
        f.rtde
            .set_var("safety_mode", Value::Int32(SAFETY_MODE_PROTECTIVE_STOP));
        let deadline = Instant::now() + Duration::from_secs(2);
        let err = loop {
            std::thread::sleep(Duration::from_millis(2));
            match arm.read() {
                Err(e) => break e,
                Ok(_) => assert!(Instant::now() < deadline, "no fault"),
            }
        };
        assert!(err.detail.contains("protective stop"), "{err}");
        // Still stopped: the reset is refused, and the arm stays unusable until one works.
        let e = arm.recover().unwrap_err();
        assert!(e.detail.contains("protective"), "{e}");
        assert!(arm.read().unwrap_err().detail.contains("reset again"));
        // Cleared on the pendant: the program comes back, holding the present joints.
        f.rtde
            .set_var("safety_mode", Value::Int32(SAFETY_MODE_NORMAL));
        let stopped_at = match f.rtde.var("actual_q") {
            Some(Value::Vector6d(q)) => q,
            other => panic!("{other:?}"),
        };
        arm.recover().unwrap();
        let sent = f.received.lock().unwrap().len();
        assert!(sent >= 2, "the program was sent again ({sent} texts)");
        std::thread::sleep(Duration::from_millis(50));
        let r = arm.read().unwrap();
        assert_eq!(
            r.q, stopped_at,
            "held where it stopped, no jump to the old target"
        );
        assert_eq!(
            f.rtde.var("input_int_register_25"),
            Some(Value::Int32(MODE_HOLD))
        );
    }

    #[test]
    fn a_controller_without_the_program_is_a_clear_start_up_error() {
        let f = FakeUr::spawn(Q0).unwrap();
        // The secondary interface swallows the program but nothing runs it.
        let dead = TcpListener::bind("127.0.0.1:0").unwrap();
        let mut cfg = f.config();
        cfg.script = dead.local_addr().unwrap();
        cfg.timeout = Duration::from_millis(300);
        std::thread::spawn(move || {
            for s in dead.incoming().flatten() {
                let _ = std::io::copy(&mut &s, &mut std::io::sink());
            }
        });
        match UrArm::connect(cfg) {
            Err(UrError::NotRunning(_, s)) => assert_eq!(s.runtime_state, RUNTIME_STATE_STOPPED),
            other => panic!("{other:?}"),
        }
        let mut bad = f.config();
        bad.gain = 5000.0;
        assert!(matches!(UrArm::connect(bad), Err(UrError::Config(_))));
    }
}
