//! A Protocol 2.0 bus client over any `Read + Write` transport: send a request, collect the
//! status packets of the servos asked before a deadline, skipping garbage and an adapter's echo
//! of the request; ping, read, write, sync read and sync write on top; counters of what the bus
//! did.
//!
//! Must not: know what the servos drive (joints, calibration) or retry on its own: a failed
//! exchange is the caller's to judge.

use std::fmt;
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use crate::packet::{
    CodecError, Instruction, StatusError, StatusPacket, ping, read, sync_read, sync_write, write,
};
use crate::parser::PacketParser;

/// Why an exchange on the bus failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The transport (serial port) failed.
    #[error("bus I/O: {0}")]
    Io(#[from] io::Error),
    /// Not every servo asked answered in time.
    #[error("no reply from servo(s) {missing:?} within {waited:?}")]
    Timeout { missing: Vec<u8>, waited: Duration },
    /// Bytes on the bus did not form a valid packet (CRC, length, id, payload size), or a
    /// request could not be built.
    #[error("bad packet on the bus: {0}")]
    Packet(#[from] CodecError),
    /// A servo answered with an error in its status packet.
    #[error("servo {id} reports {status}")]
    ServoStatus { id: u8, status: StatusError },
    /// A bus setting is out of range.
    #[error("bus configuration: {0}")]
    Config(String),
}

/// Counters of what the bus did, for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Requests sent.
    pub transactions: u64,
    /// Status packets accepted from the servos asked.
    pub status_packets: u64,
    /// Bytes that looked like packets and were not (CRC, length, id).
    pub codec_errors: u64,
    /// Valid packets that were not status packets (an adapter echoing our own request).
    pub echoes: u64,
    /// Status packets from servos we did not ask, or without an error byte.
    pub unexpected: u64,
    /// Replies with the hardware alert bit set (accepted: the data is still valid).
    pub alerts: u64,
    /// Exchanges that did not complete in time.
    pub timeouts: u64,
    /// Bytes the parser dropped (garbage, skipped, stale).
    pub discarded_bytes: u64,
}

/// A servo's answer to Ping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingInfo {
    /// Model number (XL330-M288: 1200, XM430-W210: 1030).
    pub model: u16,
    /// Firmware version.
    pub firmware: u8,
}

/// A Protocol 2.0 bus on a transport `T`.
///
/// Each exchange sends one request and waits, up to the read timeout, for one status packet
/// from each servo asked. Garbage on the line and an adapter echoing the request are skipped; a
/// servo that answers with an error fails the exchange at once ([`BusError::ServoStatus`]); a
/// reply with only the hardware alert bit set is accepted and counted; a servo that does not
/// answer fails it at the timeout ([`BusError::Timeout`], or the last [`BusError::Packet`] if
/// corrupted bytes were seen).
///
/// `T`'s `read` should behave like a serial port's: return what has arrived, or fail with
/// `TimedOut`/`WouldBlock` after a short wait when nothing has; `Ok(0)` is taken as the port
/// being gone. **Never run on real servos** (see the crate docs).
pub struct Bus<T> {
    transport: T,
    parser: PacketParser,
    read_timeout: Duration,
    clear_input: Option<fn(&mut T) -> io::Result<()>>,
    stats: BusStats,
}

impl<T> fmt::Debug for Bus<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Bus")
            .field("read_timeout", &self.read_timeout)
            .field("max_reply_length", &self.parser.max_length())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl<T> Bus<T> {
    /// A bus on an open transport; `read_timeout` is the deadline of each exchange.
    pub fn new(transport: T, read_timeout: Duration) -> Result<Self, BusError> {
        if read_timeout.is_zero() {
            return Err(BusError::Config("read timeout is zero".into()));
        }
        Ok(Bus {
            transport,
            parser: PacketParser::new(),
            read_timeout,
            clear_input: None,
            stats: BusStats::default(),
        })
    }

    /// The largest length field accepted in a reply (default
    /// [`crate::packet::DEFAULT_MAX_LENGTH`]). A tight bound makes a false header in line noise
    /// cost little; it must leave room for the longest reply expected (data + error byte +
    /// instruction + CRC + stuffing).
    pub fn set_max_reply_length(&mut self, max_length: u16) {
        self.parser.set_max_length(max_length);
    }

    /// Flush the transport's input before each request (a serial port's input buffer), so
    /// that a late reply to an earlier request is not read as an answer to the new one.
    /// `serial::open` sets this for serial ports.
    pub fn set_input_flush(&mut self, flush: fn(&mut T) -> io::Result<()>) {
        self.clear_input = Some(flush);
    }

    /// The deadline of each exchange.
    pub fn read_timeout(&self) -> Duration {
        self.read_timeout
    }

    /// What the bus has done so far.
    pub fn stats(&self) -> BusStats {
        BusStats {
            discarded_bytes: self.parser.discarded_bytes(),
            ..self.stats
        }
    }

    /// The transport.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Give the transport back.
    pub fn into_inner(self) -> T {
        self.transport
    }
}

impl<T: Read + Write> Bus<T> {
    /// Ping one servo: is it there, and what is it.
    pub fn ping(&mut self, id: u8) -> Result<PingInfo, BusError> {
        let request = ping(id)?;
        let replies = self.exchange(&request, &[id])?;
        let reply = replies.first().ok_or(BusError::Timeout {
            missing: vec![id],
            waited: self.read_timeout,
        })?;
        match reply.params.as_slice() {
            &[lo, hi, firmware] => Ok(PingInfo {
                model: u16::from_le_bytes([lo, hi]),
                firmware,
            }),
            other => Err(CodecError::DataLength {
                id,
                expected: 3,
                got: other.len(),
            }
            .into()),
        }
    }

    /// Read `length` bytes of one servo's control table at `address`.
    pub fn read(&mut self, id: u8, address: u16, length: u16) -> Result<Vec<u8>, BusError> {
        let request = read(id, address, length)?;
        let mut replies = self.exchange(&request, &[id])?;
        let reply = replies.pop().ok_or(BusError::Timeout {
            missing: vec![id],
            waited: self.read_timeout,
        })?;
        check_length(&reply, length)?;
        Ok(reply.params)
    }

    /// Write `data` into one servo's control table at `address` and wait for its
    /// acknowledgement.
    pub fn write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<(), BusError> {
        let request = write(id, address, data)?;
        self.exchange(&request, &[id])?;
        Ok(())
    }

    /// Sync Read `length` bytes at `address` from each of `ids`: one request, one status
    /// packet per servo, returned in the order of `ids`, each checked to hold `length` bytes.
    pub fn sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
    ) -> Result<Vec<StatusPacket>, BusError> {
        let request = sync_read(address, length, ids)?;
        let replies = self.exchange(&request, ids)?;
        for reply in &replies {
            check_length(reply, length)?;
        }
        Ok(replies)
    }

    /// Sync Write the `length`-byte item at `address`, a value per servo. Broadcast: no servo
    /// answers, so nothing confirms it arrived (read the item back where that matters).
    pub fn sync_write(
        &mut self,
        address: u16,
        length: u16,
        data: &[(u8, &[u8])],
    ) -> Result<(), BusError> {
        let request = sync_write(address, length, data)?;
        self.send(&request)
    }

    /// Send a request no servo answers (a broadcast Sync Write, Action): flush, write, count.
    pub fn send(&mut self, request: &[u8]) -> Result<(), BusError> {
        self.start(request)
    }

    fn start(&mut self, request: &[u8]) -> Result<(), BusError> {
        if let Some(clear) = self.clear_input {
            clear(&mut self.transport)?;
        }
        self.parser.clear();
        self.stats.transactions += 1;
        self.transport.write_all(request)?;
        self.transport.flush()?;
        Ok(())
    }

    /// Send `request`, collect one status packet from each of `expected` (returned in that
    /// order) before the timeout.
    pub fn exchange(
        &mut self,
        request: &[u8],
        expected: &[u8],
    ) -> Result<Vec<StatusPacket>, BusError> {
        self.start(request)?;

        let start = Instant::now();
        let mut replies: Vec<Option<StatusPacket>> = vec![None; expected.len()];
        let mut missing = expected.len();
        let mut last_codec_error: Option<CodecError> = None;
        let mut chunk = [0u8; 256];
        loop {
            while let Some(next) = self.parser.next_packet() {
                let packet = match next {
                    Ok(p) => p,
                    Err(e) => {
                        self.stats.codec_errors += 1;
                        last_codec_error = Some(e);
                        continue;
                    }
                };
                if packet.instruction != Instruction::Status.code() {
                    self.stats.echoes += 1;
                    continue;
                }
                let Ok(status) = packet.into_status() else {
                    self.stats.unexpected += 1;
                    continue;
                };
                let Some(k) = expected.iter().position(|&id| id == status.id) else {
                    self.stats.unexpected += 1;
                    continue;
                };
                if !status.error.is_ok() {
                    return Err(BusError::ServoStatus {
                        id: status.id,
                        status: status.error,
                    });
                }
                if status.error.alert() {
                    self.stats.alerts += 1;
                }
                self.stats.status_packets += 1;
                if replies[k].is_none() {
                    missing -= 1;
                }
                replies[k] = Some(status);
            }
            if missing == 0 {
                return Ok(replies.into_iter().flatten().collect());
            }
            let waited = start.elapsed();
            if waited >= self.read_timeout {
                self.stats.timeouts += 1;
                if let Some(e) = last_codec_error {
                    return Err(BusError::Packet(e));
                }
                let missing = expected
                    .iter()
                    .zip(&replies)
                    .filter(|(_, r)| r.is_none())
                    .map(|(&id, _)| id)
                    .collect();
                return Err(BusError::Timeout { missing, waited });
            }
            match self.transport.read(&mut chunk) {
                Ok(0) => {
                    return Err(BusError::Io(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "the bus closed",
                    )));
                }
                Ok(n) => self.parser.push(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut
                            | io::ErrorKind::WouldBlock
                            | io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
}

fn check_length(reply: &StatusPacket, length: u16) -> Result<(), CodecError> {
    if reply.params.len() == usize::from(length) {
        Ok(())
    } else {
        Err(CodecError::DataLength {
            id: reply.id,
            expected: usize::from(length),
            got: reply.params.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control_table::{
        ADDR_GOAL_POSITION, ADDR_HARDWARE_ERROR_STATUS, ADDR_PRESENT_POSITION,
        ADDR_PROFILE_VELOCITY, ADDR_TORQUE_ENABLE, HardwareError, LEN_PRESENT_POSITION,
        sync_write_goal_position,
    };
    use crate::packet::StatusErrorKind;
    use crate::sim::SimBus;

    fn bus(sim: SimBus) -> Bus<SimBus> {
        Bus::new(sim, Duration::from_millis(30)).unwrap()
    }

    fn two_servos() -> SimBus {
        SimBus::with_positions(&[(1, 1000), (2, -300)]).unwrap()
    }

    #[test]
    fn ping_read_and_write_one_servo() {
        let mut b = bus(two_servos());
        assert_eq!(
            b.ping(1).unwrap(),
            PingInfo {
                model: 1200,
                firmware: 0x2E
            }
        );
        let raw = b.read(2, ADDR_PRESENT_POSITION, 4).unwrap();
        assert_eq!(i32::from_le_bytes(raw.try_into().unwrap()), -300);
        b.write(1, ADDR_PROFILE_VELOCITY, &77u32.to_le_bytes())
            .unwrap();
        assert_eq!(b.transport_mut().profile_velocity(1), Some(77));
        assert_eq!(b.stats().transactions, 3);
        assert_eq!(b.stats().status_packets, 3);
    }

    #[test]
    fn sync_read_returns_replies_in_the_order_asked() {
        let mut b = bus(two_servos());
        let replies = b
            .sync_read(ADDR_PRESENT_POSITION, LEN_PRESENT_POSITION, &[2, 1])
            .unwrap();
        let got: Vec<(u8, i32)> = replies
            .iter()
            .map(|r| (r.id, r.i32_le().unwrap()))
            .collect();
        assert_eq!(got, vec![(2, -300), (1, 1000)]);
    }

    #[test]
    fn sync_write_moves_goals_without_replies() {
        let mut sim = two_servos();
        sim.follow_goal = true;
        let mut b = bus(sim);
        b.write(1, ADDR_TORQUE_ENABLE, &[1]).unwrap();
        b.write(2, ADDR_TORQUE_ENABLE, &[1]).unwrap();
        let goals = [(1u8, 2048i32), (2, 1024)];
        let bytes = goals.map(|(id, g)| (id, g.to_le_bytes()));
        let data: Vec<(u8, &[u8])> = bytes.iter().map(|(id, v)| (*id, &v[..])).collect();
        b.sync_write(ADDR_GOAL_POSITION, 4, &data).unwrap();
        let sim = b.transport_mut();
        assert_eq!(sim.goal_position(1), Some(2048));
        assert_eq!(sim.goal_position(2), Some(1024));
        // Torque on and following: the servos are where they were told to be.
        assert_eq!(sim.present_position(2), Some(1024));
        assert_eq!(sim.pending_output(), 0);
        // The builder sends the same bytes as the generic call.
        let last = sim.requests().last().unwrap().clone();
        let p = crate::parser::decode_packet(&sync_write_goal_position(&goals).unwrap()).unwrap();
        assert_eq!(last, p);
    }

    #[test]
    fn servo_errors_and_hardware_alerts() {
        let mut sim = two_servos();
        sim.set_hardware_error(2, HardwareError::OVERHEATING);
        let mut b = bus(sim);
        // The alert bit alone is accepted and counted.
        let hw = b.read(2, ADDR_HARDWARE_ERROR_STATUS, 1).unwrap();
        assert_eq!(
            HardwareError(hw[0]),
            HardwareError(HardwareError::OVERHEATING)
        );
        assert_eq!(b.stats().alerts, 1);
        // EEPROM (Operating Mode, 11) while torque is on: the servo's access error.
        b.write(1, ADDR_TORQUE_ENABLE, &[1]).unwrap();
        match b.write(1, 11, &[3]) {
            Err(BusError::ServoStatus { id: 1, status }) => {
                assert_eq!(status.kind(), Some(StatusErrorKind::Access));
            }
            other => panic!("{other:?}"),
        }
        // Outside the control table, too.
        assert!(matches!(
            b.read(1, 2000, 4),
            Err(BusError::ServoStatus { id: 1, .. })
        ));
    }

    #[test]
    fn a_missing_servo_times_out_and_a_short_reply_is_a_packet_error() {
        let mut b = bus(two_servos());
        match b.sync_read(ADDR_PRESENT_POSITION, 4, &[1, 9]) {
            Err(BusError::Timeout { missing, waited }) => {
                assert_eq!(missing, vec![9]);
                assert!(waited >= Duration::from_millis(30));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(b.stats().timeouts, 1);
        // The servo answered 4 bytes where the caller expected another size.
        let request = crate::packet::read(1, ADDR_PRESENT_POSITION, 4).unwrap();
        let replies = b.exchange(&request, &[1]).unwrap();
        assert!(matches!(
            check_length(&replies[0], 2),
            Err(CodecError::DataLength { id: 1, .. })
        ));
        assert!(Bus::new(two_servos(), Duration::ZERO).is_err());
    }

    #[test]
    fn a_tight_reply_bound_skips_long_false_headers_quickly() {
        let mut sim = two_servos();
        // Line noise holding a header whose length field claims 4000 bytes.
        sim.noise = vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xA0, 0x0F];
        let mut b = bus(sim);
        b.set_max_reply_length(32);
        assert_eq!(b.read(1, ADDR_PRESENT_POSITION, 4).unwrap().len(), 4);
        assert_eq!(b.stats().codec_errors, 1);
    }
}
