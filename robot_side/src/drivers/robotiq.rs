//! A Robotiq adaptive gripper (2F-85, 2F-140, Hand-E) through the **Robotiq Gripper URCap's
//! socket**: the URCap, installed on the UR controller, listens on tcp 63352 and takes ASCII
//! commands, one per line — `SET <VAR> <n> [<VAR> <n> …]` answered `ack`, `GET <VAR>` answered
//! `<VAR> <n>` — on the gripper's registers: `ACT` (activate), `GTO` (go to), `POS` (position
//! request, 0 open … 255 closed), `SPE`, `FOR` (speed, force, 0–255), `STA` (0 reset, 1
//! activating, 3 active), `OBJ` (0 moving, 1 stopped by contact while opening, 2 while
//! closing: an object held, 3 at the requested position), `FLT` (fault code, 0 none), `PRE`
//! (the position request echoed). The protocol is the one the Robotiq URCap's clients use
//! (Robotiq's own `robotiq_gripper.py` example and its ports); its line terminator is not
//! published, so replies are accepted with or without one.
//!
//! [`RobotiqGripper`] implements [`Gripper`]: a worker thread owns the socket, sends a new
//! `SET POS` only when the target moves by at least one count, and polls `POS` and `FLT` at
//! [`RobotiqConfig::poll_hz`]; the control loop only reads and writes shared values, so a slow
//! controller never stalls it. A fault (`FLT` ≠ 0), a reply that is not what was asked, an
//! oversized reply, or a lost connection makes every later call an error (the agent then flags
//! a hardware fault and the safety layer holds); nothing here panics on what the socket sends.
//!
//! Start-up ([`RobotiqGripper::connect`]): `GET STA`; if the gripper is not active it is
//! reset (`SET ACT 0 ATR 0`) and activated (`SET ACT 1`), waiting for `STA 3`. **Activation
//! moves the fingers** (the gripper opens and closes fully to calibrate): the arm does not move,
//! but keep hands clear. Then speed and force, the request set to the present position, and
//! `GTO 1` — so nothing moves until the first target. [`probe`] (`kubi robot check`) only reads.
//!
//! [`fake`] is a gripper behind a fake URCap socket on loopback, for tests: it speaks the same
//! lines, activates in a few polls, moves the fingers at a finite speed, and can be told to
//! fault, to drop the connection, or to answer garbage.
//!
//! **Never run against a real gripper or URCap** (none here): built from the protocol as its
//! clients use it and tested against [`fake`].
//!
//! Must not: move the arm, or decide how far the gripper closes (the safety layer's target is
//! forwarded as it is).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::hardware::{Gripper, HwError};

/// The Robotiq Gripper URCap's port on the UR controller.
pub const URCAP_PORT: u16 = 63352;

/// The longest reply line accepted (`FLT 255` is 7 bytes; anything near this is not a reply).
pub const MAX_REPLY: usize = 64;

const DEVICE: &str = "gripper";

/// How to reach and drive the gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotiqConfig {
    /// The URCap's socket: the UR controller's address, port [`URCAP_PORT`].
    pub addr: SocketAddr,
    /// Finger speed and grip force, 0–255 (the gripper's own units).
    pub speed: u8,
    pub force: u8,
    /// The position counts that kubi's 0 (open) and 1 (closed) map onto (a calibrated 2F-85
    /// reports about 3 … 230; 0 … 255 asks for the extremes).
    pub open_count: u8,
    pub closed_count: u8,
    /// How often the worker reads the position and the fault register.
    pub poll_hz: f64,
    /// Connect, reply and activation timeouts.
    pub timeout: Duration,
    /// The longest activation may take (the fingers calibrate: ~2 s on a 2F-85).
    pub activation_timeout: Duration,
}

impl RobotiqConfig {
    /// The defaults for a gripper on the controller at `addr`.
    pub fn new(addr: SocketAddr) -> Self {
        RobotiqConfig {
            addr,
            speed: 255,
            force: 100,
            open_count: 0,
            closed_count: 255,
            poll_hz: 50.0,
            timeout: Duration::from_secs(1),
            activation_timeout: Duration::from_secs(5),
        }
    }

    /// The settings a driver can use (open and closed counts apart, a sane poll rate).
    pub fn validate(&self) -> Result<(), String> {
        if self.open_count == self.closed_count {
            return Err(format!(
                "open_count and closed_count are both {}",
                self.open_count
            ));
        }
        if !(self.poll_hz.is_finite() && (1.0..=500.0).contains(&self.poll_hz)) {
            return Err(format!("poll_hz {} out of 1–500", self.poll_hz));
        }
        if self.timeout.is_zero() || self.activation_timeout.is_zero() {
            return Err("timeouts must be > 0".into());
        }
        Ok(())
    }

    /// kubi's 0 (open) … 1 (closed) as a position request.
    pub fn count(&self, closed: f64) -> u8 {
        let (o, c) = (f64::from(self.open_count), f64::from(self.closed_count));
        (o + closed.clamp(0.0, 1.0) * (c - o))
            .round()
            .clamp(0.0, 255.0) as u8
    }

    /// A reported position as kubi's 0 … 1 (outside the mapped range: clamped).
    pub fn fraction(&self, count: u8) -> f64 {
        let (o, c) = (f64::from(self.open_count), f64::from(self.closed_count));
        ((f64::from(count) - o) / (c - o)).clamp(0.0, 1.0)
    }
}

/// Why a command failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GripperError {
    #[error("connecting to the gripper URCap at {addr}: {detail}")]
    Connect { addr: SocketAddr, detail: String },
    #[error("the gripper's socket: {0}")]
    Io(String),
    #[error("the gripper answered {got:?} to {sent:?}")]
    Reply { sent: String, got: String },
    #[error("the gripper's reply is longer than {MAX_REPLY} bytes")]
    Oversized,
    #[error("the gripper did not become active (STA {sta}) within {secs:.1} s")]
    Activation { sta: u8, secs: f64 },
    #[error("the gripper reports fault {0:#04x} (FLT; docs/hardware.md lists the codes)")]
    Fault(u8),
}

/// One connection to the URCap's socket: a line out, a reply back.
#[derive(Debug)]
pub struct UrcapSocket {
    stream: TcpStream,
    timeout: Duration,
    buf: Vec<u8>,
}

impl UrcapSocket {
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, GripperError> {
        let err = |e: std::io::Error| GripperError::Connect {
            addr,
            detail: e.to_string(),
        };
        let stream = TcpStream::connect_timeout(&addr, timeout).map_err(err)?;
        stream.set_read_timeout(Some(timeout)).map_err(err)?;
        stream.set_write_timeout(Some(timeout)).map_err(err)?;
        stream.set_nodelay(true).map_err(err)?;
        Ok(UrcapSocket {
            stream,
            timeout,
            buf: Vec::with_capacity(MAX_REPLY),
        })
    }

    /// Send one command line, return the reply (trimmed).
    fn exchange(&mut self, line: &str) -> Result<String, GripperError> {
        let io = |e: std::io::Error| GripperError::Io(e.to_string());
        self.stream
            .write_all(format!("{line}\n").as_bytes())
            .map_err(io)?;
        self.buf.clear();
        let mut chunk = [0u8; MAX_REPLY];
        loop {
            let n = self.stream.read(&mut chunk).map_err(io)?;
            if n == 0 {
                return Err(GripperError::Io("the URCap closed the connection".into()));
            }
            self.buf.extend_from_slice(&chunk[..n]);
            if self.buf.len() > MAX_REPLY {
                return Err(GripperError::Oversized);
            }
            if self.buf.contains(&b'\n') {
                break;
            }
            if certainly_whole(&self.buf) {
                break;
            }
            if complete(&self.buf) {
                // Whole without a terminator, but more digits could follow (`POS 1` of
                // `POS 123`): take what follows at once, else it is the reply.
                self.stream
                    .set_read_timeout(Some(Duration::from_millis(5)))
                    .map_err(io)?;
                let more = self.stream.read(&mut chunk);
                self.stream
                    .set_read_timeout(Some(self.timeout))
                    .map_err(io)?;
                match more {
                    Ok(0) => break,
                    Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) =>
                    {
                        break;
                    }
                    Err(e) => return Err(io(e)),
                }
                if self.buf.len() > MAX_REPLY {
                    return Err(GripperError::Oversized);
                }
                if self.buf.contains(&b'\n') {
                    break;
                }
            }
        }
        let text = String::from_utf8_lossy(&self.buf);
        let first = text.split('\n').next().unwrap_or("").trim();
        Ok(first.to_owned())
    }

    /// `SET VAR n …`, expecting `ack`.
    pub fn set(&mut self, vars: &[(&str, u8)]) -> Result<(), GripperError> {
        let mut line = String::from("SET");
        for (var, value) in vars {
            line.push_str(&format!(" {var} {value}"));
        }
        let reply = self.exchange(&line)?;
        if reply.eq_ignore_ascii_case("ack") {
            Ok(())
        } else {
            Err(GripperError::Reply {
                sent: line,
                got: reply,
            })
        }
    }

    /// `GET VAR`, expecting `VAR n` with n in 0–255.
    pub fn get(&mut self, var: &str) -> Result<u8, GripperError> {
        let line = format!("GET {var}");
        let reply = self.exchange(&line)?;
        let mut words = reply.split_whitespace();
        match (
            words.next(),
            words.next().map(str::parse::<u8>),
            words.next(),
        ) {
            (Some(v), Some(Ok(n)), None) if v == var => Ok(n),
            _ => Err(GripperError::Reply {
                sent: line,
                got: reply,
            }),
        }
    }
}

/// A reply nothing can extend: `ack`, or a value of three digits (the most a register has).
fn certainly_whole(buf: &[u8]) -> bool {
    let text = String::from_utf8_lossy(buf);
    let t = text.trim();
    t.eq_ignore_ascii_case("ack")
        || matches!(t.split_whitespace().nth(1), Some(n) if n.len() == 3 && n.parse::<u8>().is_ok())
}

/// A reply that needs no terminator to be whole: `ack`, or `VAR n` followed by nothing more
/// (replies come in one segment in practice; a split one is read on until it parses).
fn complete(buf: &[u8]) -> bool {
    let text = String::from_utf8_lossy(buf);
    let t = text.trim();
    if t.eq_ignore_ascii_case("ack") {
        return true;
    }
    let mut w = t.split_whitespace();
    matches!(
        (w.next(), w.next(), w.next()),
        (Some(v), Some(n), None) if v.len() == 3 && n.parse::<u8>().is_ok() && !text.ends_with(' ')
    )
}

/// What `kubi robot check` reads from the gripper (nothing is set).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotiqProbe {
    pub act: u8,
    pub sta: u8,
    pub pos: u8,
    pub obj: u8,
    pub flt: u8,
}

/// Read the gripper's registers without setting any.
pub fn probe(cfg: &RobotiqConfig) -> Result<RobotiqProbe, GripperError> {
    let mut s = UrcapSocket::connect(cfg.addr, cfg.timeout)?;
    Ok(RobotiqProbe {
        act: s.get("ACT")?,
        sta: s.get("STA")?,
        pos: s.get("POS")?,
        obj: s.get("OBJ")?,
        flt: s.get("FLT")?,
    })
}

/// What the driver has done.
#[derive(Debug, Default)]
pub struct RobotiqStats {
    /// Position requests sent.
    pub requests: AtomicU64,
}

#[derive(Debug)]
struct Shared {
    /// The requested count (`None`: no target yet) and the last reported one.
    target: Mutex<Option<u8>>,
    position: Mutex<u8>,
    error: Mutex<Option<GripperError>>,
    stop: AtomicBool,
    stats: RobotiqStats,
}

/// The gripper, driven from a worker thread.
#[derive(Debug)]
pub struct RobotiqGripper {
    cfg: RobotiqConfig,
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl RobotiqGripper {
    /// Connect, activate if needed (the fingers move: see the module's docs), set speed and
    /// force, hold the present position, and start the worker.
    pub fn connect(cfg: RobotiqConfig) -> Result<Self, GripperError> {
        cfg.validate().map_err(GripperError::Io)?;
        let mut s = UrcapSocket::connect(cfg.addr, cfg.timeout)?;
        if s.get("STA")? != 3 {
            s.set(&[("ACT", 0), ("ATR", 0)])?;
            let reset_by = Instant::now() + cfg.activation_timeout;
            while s.get("STA")? != 0 {
                if Instant::now() > reset_by {
                    return Err(GripperError::Activation {
                        sta: s.get("STA")?,
                        secs: cfg.activation_timeout.as_secs_f64(),
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            s.set(&[("ACT", 1)])?;
            let active_by = Instant::now() + cfg.activation_timeout;
            loop {
                let sta = s.get("STA")?;
                if sta == 3 {
                    break;
                }
                if Instant::now() > active_by {
                    return Err(GripperError::Activation {
                        sta,
                        secs: cfg.activation_timeout.as_secs_f64(),
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let flt = s.get("FLT")?;
        if flt != 0 {
            return Err(GripperError::Fault(flt));
        }
        let pos = s.get("POS")?;
        s.set(&[("SPE", cfg.speed), ("FOR", cfg.force), ("POS", pos)])?;
        s.set(&[("GTO", 1)])?;
        let shared = Arc::new(Shared {
            target: Mutex::new(None),
            position: Mutex::new(pos),
            error: Mutex::new(None),
            stop: AtomicBool::new(false),
            stats: RobotiqStats::default(),
        });
        let w = shared.clone();
        let worker = std::thread::Builder::new()
            .name("kubi-gripper".into())
            .spawn(move || work(s, cfg, &w, pos))
            .map_err(|e| GripperError::Io(e.to_string()))?;
        Ok(RobotiqGripper {
            cfg,
            shared,
            worker: Some(worker),
        })
    }

    pub fn stats(&self) -> &RobotiqStats {
        &self.shared.stats
    }

    fn failed(&self) -> Result<(), HwError> {
        match &*lock(&self.shared.error) {
            Some(e) => Err(HwError::new(DEVICE, e.to_string())),
            None => Ok(()),
        }
    }
}

fn work(s: UrcapSocket, cfg: RobotiqConfig, sh: &Shared, start: u8) {
    if let Err(e) = drive(s, cfg, sh, start) {
        tracing::error!(error = %e, "gripper stopped");
        *lock(&sh.error) = Some(e);
    }
}

/// The worker's loop: new requests out, the position and fault register in, until stopped or
/// an error.
fn drive(
    mut s: UrcapSocket,
    cfg: RobotiqConfig,
    sh: &Shared,
    start: u8,
) -> Result<(), GripperError> {
    let period = Duration::from_secs_f64(1.0 / cfg.poll_hz);
    let mut sent = start;
    let mut next_poll = Instant::now();
    while !sh.stop.load(Ordering::Relaxed) {
        let want = *lock(&sh.target);
        if let Some(t) = want
            && t != sent
        {
            s.set(&[("POS", t)])?;
            sent = t;
            sh.stats.requests.fetch_add(1, Ordering::Relaxed);
        }
        if Instant::now() >= next_poll {
            next_poll += period;
            let pos = s.get("POS")?;
            let flt = s.get("FLT")?;
            *lock(&sh.position) = pos;
            if flt != 0 {
                return Err(GripperError::Fault(flt));
            }
        }
        std::thread::sleep(Duration::from_millis(2).min(period));
    }
    Ok(())
}

impl Gripper for RobotiqGripper {
    fn read(&mut self) -> Result<f64, HwError> {
        self.failed()?;
        Ok(self.cfg.fraction(*lock(&self.shared.position)))
    }

    fn set_target(&mut self, closed: f64) -> Result<(), HwError> {
        self.failed()?;
        if !closed.is_finite() {
            return Err(HwError::new(
                DEVICE,
                format!("target {closed} is not finite"),
            ));
        }
        *lock(&self.shared.target) = Some(self.cfg.count(closed));
        Ok(())
    }
}

impl Drop for RobotiqGripper {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// A Robotiq gripper behind a fake URCap socket, on loopback, for tests (feature
/// `test-support`).
#[cfg(any(test, feature = "test-support"))]
pub mod fake {
    use std::collections::BTreeMap;
    use std::io::{BufRead, BufReader, Write};
    use std::net::{SocketAddr, TcpListener};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    use std::thread::JoinHandle;
    use std::time::Duration;

    use super::lock;

    /// What the fake does wrong on request.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub struct Faults {
        /// `FLT` reads this (0: none).
        pub flt: u8,
        /// Close the connection at the next command.
        pub drop_connection: bool,
        /// Answer the next command with this many bytes of junk.
        pub garbage: usize,
    }

    /// The registers and the finger position (counts, fractional while moving).
    #[derive(Debug, Clone, PartialEq)]
    pub struct FakeState {
        pub regs: BTreeMap<String, u8>,
        pub finger: f64,
        /// Commands seen, in order (every line).
        pub log: Vec<String>,
        pub faults: Faults,
        /// Polls left until an `ACT 1` makes `STA` 3.
        activating: u32,
    }

    /// A fake gripper: fingers move at `counts_per_poll` towards `POS` while `GTO` is 1 (one
    /// "poll" is one command received, so tests need no clock).
    #[derive(Debug)]
    pub struct FakeGripper {
        pub addr: SocketAddr,
        pub state: Arc<Mutex<FakeState>>,
        stop: Arc<AtomicBool>,
        thread: Option<JoinHandle<()>>,
    }

    impl FakeGripper {
        /// Listen on 127.0.0.1:0, the gripper reset (not active), fingers at `start` counts.
        pub fn start(start: u8, counts_per_poll: f64) -> std::io::Result<Self> {
            let listener = TcpListener::bind("127.0.0.1:0")?;
            listener.set_nonblocking(true)?;
            let addr = listener.local_addr()?;
            let mut regs = BTreeMap::new();
            for r in [
                "ACT", "GTO", "ATR", "SPE", "FOR", "STA", "OBJ", "FLT", "PRE",
            ] {
                regs.insert(r.to_owned(), 0);
            }
            regs.insert("POS".to_owned(), start);
            let state = Arc::new(Mutex::new(FakeState {
                regs,
                finger: f64::from(start),
                log: Vec::new(),
                faults: Faults::default(),
                activating: 0,
            }));
            let stop = Arc::new(AtomicBool::new(false));
            let (st, sp) = (state.clone(), stop.clone());
            let thread = std::thread::spawn(move || {
                while !sp.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((stream, _)) => serve(stream, &st, &sp, counts_per_poll),
                        Err(_) => std::thread::sleep(Duration::from_millis(5)),
                    }
                }
            });
            Ok(FakeGripper {
                addr,
                state,
                stop,
                thread: Some(thread),
            })
        }

        pub fn set_faults(&self, f: Faults) {
            lock(&self.state).faults = f;
        }

        pub fn snapshot(&self) -> FakeState {
            lock(&self.state).clone()
        }
    }

    impl Drop for FakeGripper {
        fn drop(&mut self) {
            self.stop.store(true, Ordering::Relaxed);
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }

    fn serve(stream: std::net::TcpStream, st: &Mutex<FakeState>, stop: &AtomicBool, speed: f64) {
        let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
        let Ok(mut out) = stream.try_clone() else {
            return;
        };
        let mut lines = BufReader::new(stream);
        let mut line = String::new();
        while !stop.load(Ordering::Relaxed) {
            line.clear();
            match lines.read_line(&mut line) {
                Ok(0) => return,
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(_) => return,
            }
            let reply = {
                let mut s = lock(st);
                s.log.push(line.trim().to_owned());
                if s.faults.drop_connection {
                    s.faults.drop_connection = false;
                    return;
                }
                if s.faults.garbage > 0 {
                    let n = std::mem::take(&mut s.faults.garbage);
                    "x".repeat(n)
                } else {
                    step(&mut s, speed);
                    answer(&mut s, line.trim())
                }
            };
            if out.write_all(format!("{reply}\n").as_bytes()).is_err() {
                return;
            }
        }
    }

    /// One poll of the fake's physics: activation, finger motion, OBJ.
    fn step(s: &mut FakeState, speed: f64) {
        if s.regs["ACT"] == 1 && s.regs["STA"] != 3 {
            if s.activating == 0 {
                s.regs.insert("STA".into(), 3);
            } else {
                s.activating -= 1;
                s.regs.insert("STA".into(), 1);
            }
        }
        let flt = s.faults.flt;
        s.regs.insert("FLT".into(), flt);
        let target = f64::from(s.regs["PRE"]);
        if s.regs["STA"] == 3 && s.regs["GTO"] == 1 {
            let d = target - s.finger;
            s.finger += d.clamp(-speed, speed);
            let obj = if (s.finger - target).abs() < 0.5 {
                3
            } else {
                0
            };
            s.regs.insert("OBJ".into(), obj);
        }
        s.regs.insert("POS".into(), s.finger.round() as u8);
    }

    fn answer(s: &mut FakeState, line: &str) -> String {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("GET") => match w.next() {
                Some(v) if s.regs.contains_key(v) => format!("{v} {}", s.regs[v]),
                _ => "?".into(),
            },
            Some("SET") => {
                let words: Vec<&str> = w.collect();
                if words.is_empty() || !words.len().is_multiple_of(2) {
                    return "?".into();
                }
                for pair in words.chunks(2) {
                    let (Some(&var), Some(Ok(n))) =
                        (pair.first(), pair.get(1).map(|n| n.parse::<u8>()))
                    else {
                        return "?".into();
                    };
                    match var {
                        // The request: `POS` written sets `PRE`; the fingers follow it.
                        "POS" => {
                            s.regs.insert("PRE".into(), n);
                        }
                        "ACT" => {
                            s.regs.insert("ACT".into(), n);
                            if n == 0 {
                                s.regs.insert("STA".into(), 0);
                                s.regs.insert("GTO".into(), 0);
                            } else {
                                s.activating = 3;
                            }
                        }
                        "GTO" | "ATR" | "SPE" | "FOR" => {
                            s.regs.insert(var.into(), n);
                        }
                        _ => return "?".into(),
                    }
                }
                "ack".into()
            }
            _ => "?".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::fake::{FakeGripper, Faults};
    use super::*;

    fn cfg(addr: SocketAddr) -> RobotiqConfig {
        RobotiqConfig {
            timeout: Duration::from_millis(500),
            poll_hz: 200.0,
            ..RobotiqConfig::new(addr)
        }
    }

    fn until(what: &str, mut f: impl FnMut() -> bool) {
        let by = Instant::now() + Duration::from_secs(5);
        while !f() {
            assert!(Instant::now() < by, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn activates_then_holds_the_present_position_then_follows_targets() {
        let fake = FakeGripper::start(40, 8.0).unwrap();
        // The probe reads a reset gripper and sets nothing.
        let p = probe(&cfg(fake.addr)).unwrap();
        assert_eq!((p.act, p.sta, p.pos, p.flt), (0, 0, 40, 0));
        assert!(fake.snapshot().log.iter().all(|l| l.starts_with("GET")));

        let mut g = RobotiqGripper::connect(cfg(fake.addr)).unwrap();
        let s = fake.snapshot();
        assert_eq!(s.regs["STA"], 3, "{:?}", s.log);
        assert_eq!((s.regs["SPE"], s.regs["FOR"], s.regs["GTO"]), (255, 100, 1));
        // The request was the present position: nothing moved at start.
        assert_eq!(s.regs["PRE"], 40);
        assert!((g.read().unwrap() - 40.0 / 255.0).abs() < 1e-9);

        g.set_target(1.0).unwrap();
        until("closed", || g.read().unwrap() > 0.999);
        let s = fake.snapshot();
        assert_eq!((s.regs["PRE"], s.regs["OBJ"]), (255, 3));
        // The same target again sends nothing new.
        let sent = g.stats().requests.load(Ordering::Relaxed);
        for _ in 0..10 {
            g.set_target(1.0).unwrap();
        }
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(g.stats().requests.load(Ordering::Relaxed), sent);
        g.set_target(0.5).unwrap();
        until("half", || (g.read().unwrap() - 128.0 / 255.0).abs() < 1e-9);
        assert!(g.set_target(f64::NAN).is_err());
        assert!(g.read().is_ok(), "a refused target is not a fault");
    }

    #[test]
    fn a_fault_a_garbage_reply_and_a_dropped_connection_become_errors() {
        for fault in [
            Faults {
                flt: 0x0b,
                ..Faults::default()
            },
            Faults {
                garbage: 2 * MAX_REPLY,
                ..Faults::default()
            },
            Faults {
                garbage: 5,
                ..Faults::default()
            },
            Faults {
                drop_connection: true,
                ..Faults::default()
            },
        ] {
            let fake = FakeGripper::start(0, 50.0).unwrap();
            let mut g = RobotiqGripper::connect(cfg(fake.addr)).unwrap();
            fake.set_faults(fault);
            until("the error", || g.read().is_err());
            let e = g.read().unwrap_err();
            assert_eq!(e.device, "gripper");
            if fault.flt != 0 {
                assert!(e.detail.contains("0x0b"), "{e}");
            }
            assert!(g.set_target(1.0).is_err(), "{fault:?}");
        }
        // A gripper already faulted refuses to start.
        let fake = FakeGripper::start(0, 50.0).unwrap();
        fake.set_faults(Faults {
            flt: 0x05,
            ..Faults::default()
        });
        assert_eq!(
            RobotiqGripper::connect(cfg(fake.addr)).unwrap_err(),
            GripperError::Fault(0x05)
        );
    }

    #[test]
    fn nobody_listening_is_a_clear_connect_error_and_the_mapping_is_linear() {
        let addr: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let e = RobotiqGripper::connect(cfg(addr)).unwrap_err();
        assert!(matches!(e, GripperError::Connect { .. }), "{e}");
        let c = RobotiqConfig {
            open_count: 3,
            closed_count: 230,
            ..RobotiqConfig::new(addr)
        };
        assert_eq!((c.count(0.0), c.count(1.0), c.count(2.0)), (3, 230, 230));
        assert!((c.fraction(230) - 1.0).abs() < 1e-12 && c.fraction(0) == 0.0);
        assert!(
            RobotiqConfig {
                closed_count: 3,
                ..c
            }
            .validate()
            .is_err()
        );
    }
}
