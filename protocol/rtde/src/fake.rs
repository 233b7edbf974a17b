//! A fake UR controller's RTDE server, in process on loopback, for tests.
//!
//! It speaks what a controller speaks on port 30004 (protocol version 2): the version
//! handshake, output recipes (`NOT_FOUND` for names it does not have, refused above its rate or
//! while streaming), input recipes (`NOT_FOUND`, `IN_USE` for names marked as written by
//! another client), start/pause, a stream of output packages at the recipe's rate, input
//! packages written into its variables, and text messages both ways. Its variables are a
//! controller's standard ones (`timestamp`, `actual_q`, `robot_mode`, `safety_mode`,
//! `runtime_state`, the 48 input/output int and double registers, …). What a program on the
//! controller would do with them — kubi's servoj script — is a [`Script`] the test supplies:
//! called every tick with the variables and the tick's length. Faults to inject: drop the
//! connection, stall the stream, set any variable (a protective stop is `safety_mode` 3).
//!
//! Must not: be used outside tests, listen anywhere but 127.0.0.1, or claim more than the
//! published protocol: it is not URSim, and the URScript side is only what the [`Script`] says.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::codec::{ClientPackage, ControllerPackage, Framer, TextMessage};
use crate::types::{FieldType, Recipe, Value};

pub use crate::modes::{
    ROBOT_MODE_RUNNING, RUNTIME_STATE_PLAYING, SAFETY_MODE_NORMAL, SAFETY_MODE_PROTECTIVE_STOP,
};

/// The controller program's part: each tick, with the variables and the tick's seconds.
pub type Script = Box<dyn FnMut(&mut Variables, f64) + Send>;

/// The controller's variables by name.
pub type Variables = BTreeMap<String, Value>;

/// How the fake behaves.
#[derive(Debug, Clone)]
pub struct FakeConfig {
    /// The version it reports (an e-Series 5.11 by default).
    pub version: (u32, u32, u32, u32),
    /// The highest output rate it streams (500 Hz e-Series, 125 Hz CB3).
    pub max_frequency: f64,
    /// Input variables another client already writes (set up → `IN_USE`).
    pub in_use: BTreeSet<String>,
}

impl Default for FakeConfig {
    fn default() -> Self {
        FakeConfig {
            version: (5, 11, 1, 108_318),
            max_frequency: 500.0,
            in_use: BTreeSet::new(),
        }
    }
}

/// What the fake has seen, for tests to assert on.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FakeStats {
    pub connections: u64,
    pub data_sent: u64,
    pub inputs_received: u64,
    /// Input packages of no recipe, or of the wrong length.
    pub inputs_rejected: u64,
    pub messages: Vec<TextMessage>,
    /// Packages it could not decode, or did not expect.
    pub bad_packages: u64,
}

struct Shared {
    vars: Variables,
    outputs: BTreeSet<String>,
    inputs: BTreeSet<String>,
    script: Option<Script>,
    stats: FakeStats,
    /// Faults.
    stalled: bool,
    drop_now: bool,
    /// Text messages to send the client, in order, on its next tick.
    outbox: Vec<TextMessage>,
}

/// The fake controller: a thread serving one client at a time on `127.0.0.1:0`.
pub struct FakeController {
    addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for FakeController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeController")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

fn standard_variables() -> (Variables, BTreeSet<String>, BTreeSet<String>) {
    let mut vars = Variables::new();
    let mut outputs = BTreeSet::new();
    let mut inputs = BTreeSet::new();
    let mut out = |name: String, v: Value| {
        outputs.insert(name.clone());
        vars.insert(name, v);
    };
    out("timestamp".into(), Value::Double(0.0));
    for n in [
        "actual_q",
        "actual_qd",
        "target_q",
        "target_qd",
        "actual_TCP_pose",
        "target_TCP_pose",
        "actual_current",
    ] {
        out(n.into(), Value::Vector6d([0.0; 6]));
    }
    out("robot_mode".into(), Value::Int32(ROBOT_MODE_RUNNING));
    out("safety_mode".into(), Value::Int32(SAFETY_MODE_NORMAL));
    out("runtime_state".into(), Value::Uint32(RUNTIME_STATE_PLAYING));
    out("speed_scaling".into(), Value::Double(1.0));
    out("output_bit_registers0_to_31".into(), Value::Uint32(0));
    for i in 0..48 {
        out(format!("output_int_register_{i}"), Value::Int32(0));
        out(format!("output_double_register_{i}"), Value::Double(0.0));
    }
    let mut input = |name: String, v: Value| {
        inputs.insert(name.clone());
        vars.insert(name, v);
    };
    input("input_bit_registers0_to_31".into(), Value::Uint32(0));
    input("speed_slider_mask".into(), Value::Uint32(0));
    input("speed_slider_fraction".into(), Value::Double(1.0));
    for i in 0..48 {
        input(format!("input_int_register_{i}"), Value::Int32(0));
        input(format!("input_double_register_{i}"), Value::Double(0.0));
    }
    (vars, outputs, inputs)
}

impl FakeController {
    /// Start serving on `127.0.0.1:0`.
    pub fn spawn(config: FakeConfig) -> std::io::Result<FakeController> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let (vars, outputs, inputs) = standard_variables();
        let shared = Arc::new(Mutex::new(Shared {
            vars,
            outputs,
            inputs,
            script: None,
            stats: FakeStats::default(),
            stalled: false,
            drop_now: false,
            outbox: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            std::thread::Builder::new()
                .name("fake-ur-rtde".into())
                .spawn(move || serve(listener, config, shared, stop))?
        };
        Ok(FakeController {
            addr,
            shared,
            stop,
            thread: Some(thread),
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    fn lock(&self) -> MutexGuard<'_, Shared> {
        lock(&self.shared)
    }

    /// Install the controller program's emulation.
    pub fn set_script(&self, script: Script) {
        self.lock().script = Some(script);
    }

    pub fn var(&self, name: &str) -> Option<Value> {
        self.lock().vars.get(name).copied()
    }

    /// Set a variable (it keeps its type: a value of another type is refused, `false`).
    pub fn set_var(&self, name: &str, value: Value) -> bool {
        let mut s = self.lock();
        match s.vars.get_mut(name) {
            Some(v) if v.field_type() == value.field_type() => {
                *v = value;
                true
            }
            _ => false,
        }
    }

    /// Stop (or resume) streaming output packages, as a stalled controller would.
    pub fn stall(&self, stalled: bool) {
        self.lock().stalled = stalled;
    }

    /// Close the current client's connection (the next client is served again).
    pub fn drop_connection(&self) {
        self.lock().drop_now = true;
    }

    pub fn stats(&self) -> FakeStats {
        self.lock().stats.clone()
    }

    /// Send the client a text message (as a controller reports a protective stop's cause),
    /// on its session's next tick.
    pub fn send_text(&self, message: TextMessage) {
        self.lock().outbox.push(message);
    }
}

impl Drop for FakeController {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn serve(
    listener: TcpListener,
    config: FakeConfig,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
) {
    while !stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                lock(&shared).stats.connections += 1;
                lock(&shared).drop_now = false;
                // A client's I/O error ends its session; the fake serves the next one.
                let _ = Session::new(stream, &config).run(&shared, &stop);
            }
            Err(_) => std::thread::sleep(Duration::from_millis(2)),
        }
    }
}

/// One client's session.
struct Session<'a> {
    stream: TcpStream,
    config: &'a FakeConfig,
    framer: Framer,
    outputs: Option<(Recipe, f64)>,
    inputs: BTreeMap<u8, Recipe>,
    next_input_id: u8,
    started: bool,
}

impl<'a> Session<'a> {
    fn new(stream: TcpStream, config: &'a FakeConfig) -> Session<'a> {
        Session {
            stream,
            config,
            framer: Framer::default(),
            outputs: None,
            inputs: BTreeMap::new(),
            next_input_id: 1,
            started: false,
        }
    }

    fn send(&mut self, p: &ControllerPackage) -> std::io::Result<()> {
        let mut b = Vec::new();
        p.encode(&mut b)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        self.stream.write_all(&b)
    }

    fn run(mut self, shared: &Mutex<Shared>, stop: &AtomicBool) -> std::io::Result<()> {
        self.stream.set_nonblocking(true)?;
        self.stream.set_nodelay(true)?;
        let start = Instant::now();
        let mut last_tick = Instant::now();
        let mut next_send = Instant::now();
        let tick = Duration::from_secs_f64(1.0 / self.config.max_frequency.max(1.0));
        let mut buf = [0u8; 4096];
        while !stop.load(Ordering::SeqCst) {
            if lock(shared).drop_now {
                return Ok(());
            }
            // Read what the client sent.
            loop {
                match self.stream.read(&mut buf) {
                    Ok(0) => return Ok(()),
                    Ok(n) => self.framer.push(&buf[..n]),
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) => return Err(e),
                }
            }
            loop {
                let (cmd, payload) = match self.framer.next_package() {
                    Ok(Some(p)) => p,
                    Ok(None) => break,
                    Err(_) => return Ok(()), // corrupt stream: hang up, as a controller would
                };
                match ClientPackage::decode(cmd, &payload) {
                    Ok(p) => self.handle(p, shared)?,
                    Err(_) => lock(shared).stats.bad_packages += 1,
                }
            }
            // The controller's tick: the program runs, then the stream if due.
            let now = Instant::now();
            let dt = (now - last_tick).as_secs_f64();
            if dt >= tick.as_secs_f64() {
                last_tick = now;
                let mut s = lock(shared);
                let Shared { vars, script, .. } = &mut *s;
                vars.insert(
                    "timestamp".into(),
                    Value::Double((now - start).as_secs_f64()),
                );
                if let Some(script) = script.as_mut() {
                    script(vars, dt);
                }
                let stalled = s.stalled;
                let outbox = std::mem::take(&mut s.outbox);
                drop(s);
                for t in outbox {
                    self.send(&ControllerPackage::Text(t))?;
                }
                if self.started
                    && !stalled
                    && now >= next_send
                    && let Some((recipe, freq)) = &self.outputs
                {
                    {
                        // One period from this package: the fake never bursts to catch up.
                        next_send = now + Duration::from_secs_f64(1.0 / freq);
                        let payload = {
                            let s = lock(shared);
                            let values: Vec<Value> = recipe
                                .names
                                .iter()
                                .zip(&recipe.types)
                                .map(|(n, t)| s.vars.get(n).copied().unwrap_or(t.zero()))
                                .collect();
                            recipe.encode(&values)
                        };
                        if let Ok(p) = payload {
                            self.send(&ControllerPackage::Data(p))?;
                            lock(shared).stats.data_sent += 1;
                        }
                    }
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }

    fn handle(&mut self, p: ClientPackage, shared: &Mutex<Shared>) -> std::io::Result<()> {
        match p {
            ClientPackage::RequestProtocolVersion(v) => self.send(
                &ControllerPackage::ProtocolVersionAccepted(v == 2 || v == 1),
            ),
            ClientPackage::GetUrcontrolVersion => {
                let (major, minor, bugfix, build) = self.config.version;
                self.send(&ControllerPackage::UrcontrolVersion {
                    major,
                    minor,
                    bugfix,
                    build,
                })
            }
            ClientPackage::SetupOutputs { frequency, names } => {
                let (id, types) = {
                    let s = lock(shared);
                    let list: Vec<&str> = names.split(',').collect();
                    let types = type_list(&list, |n| {
                        s.outputs
                            .contains(n)
                            .then(|| s.vars.get(n).map(Value::field_type))?
                    });
                    let ok = !self.started
                        && frequency.is_finite()
                        && frequency > 0.0
                        && frequency <= self.config.max_frequency
                        && !types.contains("NOT_FOUND");
                    if ok {
                        let recipe = Recipe::from_reply(&list, 1, &types).ok();
                        self.outputs = recipe.map(|r| (r, frequency));
                    }
                    (u8::from(ok && self.outputs.is_some()), types)
                };
                self.send(&ControllerPackage::SetupOutputs { id, types })
            }
            ClientPackage::SetupInputs { names } => {
                let (id, types) = {
                    let s = lock(shared);
                    let list: Vec<&str> = names.split(',').collect();
                    let mut types = type_list(&list, |n| {
                        s.inputs
                            .contains(n)
                            .then(|| s.vars.get(n).map(Value::field_type))?
                    });
                    let taken: BTreeSet<&str> = self
                        .inputs
                        .values()
                        .flat_map(|r| r.names.iter().map(String::as_str))
                        .collect();
                    types = list
                        .iter()
                        .zip(types.split(','))
                        .map(|(n, t)| {
                            if t != "NOT_FOUND"
                                && (self.config.in_use.contains(*n) || taken.contains(n))
                            {
                                "IN_USE"
                            } else {
                                t
                            }
                        })
                        .collect::<Vec<_>>()
                        .join(",");
                    let ok =
                        !self.started && !types.contains("NOT_FOUND") && !types.contains("IN_USE");
                    let id = if ok { self.next_input_id } else { 0 };
                    if ok && let Ok(r) = Recipe::from_reply(&list, id, &types) {
                        self.inputs.insert(id, r);
                        self.next_input_id = self.next_input_id.saturating_add(1);
                    }
                    (id, types)
                };
                self.send(&ControllerPackage::SetupInputs { id, types })
            }
            ClientPackage::Start => {
                self.started = self.outputs.is_some();
                self.send(&ControllerPackage::StartAccepted(self.started))
            }
            ClientPackage::Pause => {
                self.started = false;
                self.send(&ControllerPackage::PauseAccepted(true))
            }
            ClientPackage::Data(d) => {
                let mut s = lock(shared);
                let recipe = d.first().and_then(|id| self.inputs.get(id));
                match recipe.map(|r| (r, r.decode(&d))) {
                    Some((r, Ok(values))) => {
                        for (n, v) in r.names.iter().zip(values) {
                            s.vars.insert(n.clone(), v);
                        }
                        s.stats.inputs_received += 1;
                    }
                    _ => s.stats.inputs_rejected += 1,
                }
                Ok(())
            }
            ClientPackage::Text(t) => {
                lock(shared).stats.messages.push(t);
                Ok(())
            }
        }
    }
}

/// The reply's type list for `names`: each one's type, or `NOT_FOUND`.
fn type_list(names: &[&str], type_of: impl Fn(&str) -> Option<FieldType>) -> String {
    names
        .iter()
        .map(|n| type_of(n).map_or("NOT_FOUND", FieldType::name))
        .collect::<Vec<_>>()
        .join(",")
}
