//! A blocking RTDE client for one real-time thread.
//!
//! [`RtdeClient::connect`] opens the TCP connection (no Nagle), negotiates protocol version 2
//! and reads the controller's version; then the caller sets up its output recipe (what the
//! controller streams, at what rate) and input recipes (what it writes), starts the stream, and
//! loops: [`RtdeClient::receive`] the next state package, [`RtdeClient::send`] the setpoints.
//! Each request waits for the controller's answer of the same command until a deadline; data
//! packages that arrive meanwhile are kept (the newest), text messages are queued (bounded) and
//! counted, packages of unknown commands or over the size limit are counted and skipped.
//!
//! Must not: spawn threads, reconnect on its own (the driver decides), or interpret variables.
//! Blocking I/O is deliberate: the arm's control loop is one thread at the controller's rate,
//! and a socket timeout is the deadline.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::PROTOCOL_VERSION;
use crate::codec::{ClientPackage, CodecError, ControllerPackage, Framer, TextMessage};
use crate::types::{Recipe, RecipeError, Value};

/// Text messages kept for [`RtdeClient::take_messages`]; older ones are dropped (counted).
pub const MAX_QUEUED_MESSAGES: usize = 64;

/// Errors of the client.
#[derive(Debug, Error)]
pub enum RtdeError {
    #[error("RTDE connection to {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("RTDE I/O: {0}")]
    Io(#[source] std::io::Error),
    #[error("the controller closed the RTDE connection")]
    Closed,
    #[error("no answer to '{command}' within {waited:?}")]
    Timeout { command: char, waited: Duration },
    #[error("no data package within {0:?}")]
    NoData(Duration),
    #[error("the controller refused RTDE protocol version {0} (a controller older than CB3 3.5?)")]
    ProtocolRefused(u16),
    #[error("the controller refused to {0}")]
    Refused(&'static str),
    #[error("output frequency {0} Hz is not a positive finite rate")]
    BadFrequency(f64),
    #[error("no output recipe is set up")]
    NoOutputs,
    #[error("the stream is not started")]
    NotStarted,
    #[error(transparent)]
    Recipe(#[from] RecipeError),
    #[error(transparent)]
    Codec(#[from] CodecError),
}

/// The controller's software version (`get_controller_version`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// What the client has counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClientStats {
    pub data_received: u64,
    /// Data packages replaced by a newer one before [`RtdeClient::receive`] took them.
    pub data_skipped: u64,
    /// Data packages whose length or recipe did not match the output recipe.
    pub data_malformed: u64,
    pub sent: u64,
    pub messages: u64,
    pub messages_dropped: u64,
    /// Packages of a command the client does not expect, or that did not decode.
    pub unexpected: u64,
    pub oversized: u64,
}

/// One state package, decoded by the output recipe.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    pub values: Vec<Value>,
    /// When the client read it off the socket.
    pub received: Instant,
}

/// The client. See the module docs.
#[derive(Debug)]
pub struct RtdeClient {
    stream: TcpStream,
    framer: Framer,
    version: ControllerVersion,
    outputs: Option<Recipe>,
    started: bool,
    latest: Option<Outputs>,
    messages: VecDeque<TextMessage>,
    stats: ClientStats,
    timeout: Duration,
}

impl RtdeClient {
    /// Connect to `addr` (a controller's port 30004), negotiate protocol version 2 and read the
    /// controller's version, each step within `timeout`.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<RtdeClient, RtdeError> {
        let stream = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|source| RtdeError::Connect { addr, source })?;
        stream.set_nodelay(true).map_err(RtdeError::Io)?;
        let mut c = RtdeClient {
            stream,
            framer: Framer::default(),
            version: ControllerVersion {
                major: 0,
                minor: 0,
                bugfix: 0,
                build: 0,
            },
            outputs: None,
            started: false,
            latest: None,
            messages: VecDeque::new(),
            stats: ClientStats::default(),
            timeout,
        };
        match c.request(&ClientPackage::RequestProtocolVersion(PROTOCOL_VERSION))? {
            ControllerPackage::ProtocolVersionAccepted(true) => {}
            _ => return Err(RtdeError::ProtocolRefused(PROTOCOL_VERSION)),
        }
        if let ControllerPackage::UrcontrolVersion {
            major,
            minor,
            bugfix,
            build,
        } = c.request(&ClientPackage::GetUrcontrolVersion)?
        {
            c.version = ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            };
        }
        Ok(c)
    }

    pub fn controller_version(&self) -> ControllerVersion {
        self.version
    }

    pub fn stats(&self) -> ClientStats {
        let mut s = self.stats;
        s.oversized = self.framer.stats().oversized;
        s
    }

    /// The output recipe: `names` streamed at `frequency` Hz once started.
    pub fn setup_outputs(&mut self, names: &[&str], frequency: f64) -> Result<Recipe, RtdeError> {
        if !(frequency.is_finite() && frequency > 0.0) {
            return Err(RtdeError::BadFrequency(frequency));
        }
        let joined = Recipe::join_names(names)?;
        let reply = self.request(&ClientPackage::SetupOutputs {
            frequency,
            names: joined,
        })?;
        let ControllerPackage::SetupOutputs { id, types } = reply else {
            return Err(RtdeError::Refused("set up outputs"));
        };
        let recipe = Recipe::from_reply(names, id, &types)?;
        self.outputs = Some(recipe.clone());
        Ok(recipe)
    }

    /// An input recipe: the variables this client writes with [`RtdeClient::send`].
    pub fn setup_inputs(&mut self, names: &[&str]) -> Result<Recipe, RtdeError> {
        let joined = Recipe::join_names(names)?;
        let reply = self.request(&ClientPackage::SetupInputs { names: joined })?;
        let ControllerPackage::SetupInputs { id, types } = reply else {
            return Err(RtdeError::Refused("set up inputs"));
        };
        Ok(Recipe::from_reply(names, id, &types)?)
    }

    /// Start the stream of output packages.
    pub fn start(&mut self) -> Result<(), RtdeError> {
        if self.outputs.is_none() {
            return Err(RtdeError::NoOutputs);
        }
        match self.request(&ClientPackage::Start)? {
            ControllerPackage::StartAccepted(true) => {
                self.started = true;
                Ok(())
            }
            _ => Err(RtdeError::Refused("start the stream")),
        }
    }

    /// Pause the stream.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        match self.request(&ClientPackage::Pause)? {
            ControllerPackage::PauseAccepted(true) => {
                self.started = false;
                Ok(())
            }
            _ => Err(RtdeError::Refused("pause the stream")),
        }
    }

    /// Write an input package of `recipe`.
    pub fn send(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), RtdeError> {
        if !self.started {
            return Err(RtdeError::NotStarted);
        }
        let payload = recipe.encode(values)?;
        self.write(&ClientPackage::Data(payload))
    }

    /// Send a text message to the controller's log.
    pub fn send_text(&mut self, message: TextMessage) -> Result<(), RtdeError> {
        self.write(&ClientPackage::Text(message))
    }

    /// The newest state package: waits up to `timeout` for one if none is buffered; packages
    /// older than the newest buffered are skipped (counted).
    pub fn receive(&mut self, timeout: Duration) -> Result<Outputs, RtdeError> {
        if !self.started {
            return Err(RtdeError::NotStarted);
        }
        let deadline = Instant::now() + timeout;
        // What the socket holds now (the newest wins), then wait if nothing came.
        self.poll()?;
        self.pump(None, deadline)?;
        self.latest.take().ok_or(RtdeError::NoData(timeout))
    }

    /// The newest state package that arrived since the last one taken, without waiting
    /// (`None`: nothing new). For a loop paced by its own clock: it must not also wait for the
    /// controller's next package, or the two clocks add up.
    pub fn try_receive(&mut self) -> Result<Option<Outputs>, RtdeError> {
        if !self.started {
            return Err(RtdeError::NotStarted);
        }
        self.poll()?;
        self.drain_framer(None)?;
        Ok(self.latest.take())
    }

    /// Text messages received since the last call.
    pub fn take_messages(&mut self) -> Vec<TextMessage> {
        self.messages.drain(..).collect()
    }

    fn write(&mut self, p: &ClientPackage) -> Result<(), RtdeError> {
        let mut b = Vec::new();
        p.encode(&mut b)?;
        self.stream.write_all(&b).map_err(closed_or_io)?;
        self.stats.sent += 1;
        Ok(())
    }

    /// Send `p` and wait for the controller's package of the same command.
    fn request(&mut self, p: &ClientPackage) -> Result<ControllerPackage, RtdeError> {
        self.write(p)?;
        let want = p.command();
        let deadline = Instant::now() + self.timeout;
        self.pump(Some(want), deadline)?.ok_or(RtdeError::Timeout {
            command: want as char,
            waited: self.timeout,
        })
    }

    /// Read until a package of command `want` comes (returned), or with `want` `None` until a
    /// data package is filed, or until `deadline`.
    fn pump(
        &mut self,
        want: Option<u8>,
        deadline: Instant,
    ) -> Result<Option<ControllerPackage>, RtdeError> {
        loop {
            if let Some(p) = self.drain_framer(want)? {
                return Ok(Some(p));
            }
            if want.is_none() && self.latest.is_some() {
                return Ok(None);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.read_some(deadline - now)?;
        }
    }

    /// File every whole package buffered; return the first of command `want`.
    fn drain_framer(&mut self, want: Option<u8>) -> Result<Option<ControllerPackage>, RtdeError> {
        while let Some((cmd, payload)) = self.framer.next_package()? {
            let Ok(package) = ControllerPackage::decode(cmd, &payload) else {
                self.stats.unexpected += 1;
                continue;
            };
            match package {
                ControllerPackage::Data(d) => self.file_data(&d),
                ControllerPackage::Text(t) => {
                    self.stats.messages += 1;
                    if self.messages.len() >= MAX_QUEUED_MESSAGES {
                        self.messages.pop_front();
                        self.stats.messages_dropped += 1;
                    }
                    self.messages.push_back(t);
                }
                p if Some(p.command()) == want => return Ok(Some(p)),
                _ => self.stats.unexpected += 1,
            }
        }
        Ok(None)
    }

    /// One blocking read of at most `wait` into the framer (nothing on a timeout).
    fn read_some(&mut self, wait: Duration) -> Result<(), RtdeError> {
        let mut buf = [0u8; 4096];
        self.stream
            .set_read_timeout(Some(wait.max(Duration::from_micros(100))))
            .map_err(RtdeError::Io)?;
        match self.stream.read(&mut buf) {
            Ok(0) => Err(RtdeError::Closed),
            Ok(n) => {
                self.framer.push(&buf[..n]);
                Ok(())
            }
            Err(e) if is_timeout(&e) => Ok(()),
            Err(e) => Err(closed_or_io(e)),
        }
    }

    /// Everything the socket holds now, without waiting.
    fn poll(&mut self) -> Result<(), RtdeError> {
        let mut buf = [0u8; 4096];
        self.stream.set_nonblocking(true).map_err(RtdeError::Io)?;
        let r = loop {
            match self.stream.read(&mut buf) {
                Ok(0) => break Err(RtdeError::Closed),
                Ok(n) => self.framer.push(&buf[..n]),
                Err(e) if is_timeout(&e) => break Ok(()),
                Err(e) => break Err(closed_or_io(e)),
            }
        };
        self.stream.set_nonblocking(false).map_err(RtdeError::Io)?;
        r
    }

    fn file_data(&mut self, payload: &[u8]) {
        let Some(recipe) = &self.outputs else {
            self.stats.unexpected += 1;
            return;
        };
        match recipe.decode(payload) {
            Ok(values) => {
                self.stats.data_received += 1;
                if self.latest.is_some() {
                    self.stats.data_skipped += 1;
                }
                self.latest = Some(Outputs {
                    values,
                    received: Instant::now(),
                });
            }
            Err(_) => self.stats.data_malformed += 1,
        }
    }
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

fn closed_or_io(e: std::io::Error) -> RtdeError {
    match e.kind() {
        std::io::ErrorKind::BrokenPipe
        | std::io::ErrorKind::ConnectionReset
        | std::io::ErrorKind::ConnectionAborted
        | std::io::ErrorKind::UnexpectedEof => RtdeError::Closed,
        _ => RtdeError::Io(e),
    }
}
