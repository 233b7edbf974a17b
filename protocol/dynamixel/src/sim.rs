//! A simulated Dynamixel bus, for tests (feature `test-support`): X-series servos held in
//! memory, each with a control table, on a half-duplex line that is a `Read + Write`. It decodes
//! the instruction packets written to it with this crate's parser and answers Ping, Read,
//! Write, Sync Read and Sync Write with real Protocol 2.0 status packets, the way the servos'
//! firmware does; knobs make it misbehave (silent servos, error bytes, line noise, corrupted
//! replies, an echoing adapter, byte-by-byte arrival, a closed port).
//!
//! Must not: pass for a device. It is not one: no timing beyond a 1 ms wait when nothing is
//! pending, no motion except jumping to the goal when asked (`follow_goal`), no EEPROM that
//! outlives it, and only the control-table rules below (EEPROM writes refused while torque is on,
//! addresses past the table refused).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::{self, Read, Write};
use std::time::Duration;

use crate::control_table::{
    ADDR_FIRMWARE_VERSION, ADDR_GOAL_POSITION, ADDR_HARDWARE_ERROR_STATUS, ADDR_ID,
    ADDR_MODEL_NUMBER, ADDR_PRESENT_POSITION, ADDR_PROFILE_VELOCITY, ADDR_TORQUE_ENABLE,
    EEPROM_END, LEN_GOAL_POSITION,
};
use crate::packet::{
    BROADCAST_ID, CodecError, Instruction, MAX_ID, Packet, StatusErrorKind, encode_raw,
    encode_status,
};
use crate::parser::PacketParser;

/// Size of a simulated servo's control table in bytes (the X series' tables end before this).
pub const TABLE_LEN: usize = 1024;
/// Model number of the servos [`SimBus::with_positions`] makes (XL330-M288).
pub const XL330_M288: u16 = 1200;
/// Firmware version every simulated servo reports.
pub const SIM_FIRMWARE: u8 = 0x2E;

/// Simulated X-series servos on one bus. Public fields are knobs; change them between requests.
#[derive(Debug, Default)]
pub struct SimBus {
    tables: BTreeMap<u8, Vec<u8>>,
    /// Servos that never answer (they still carry out what they are told).
    pub silent: BTreeSet<u8>,
    /// The error byte a servo puts in its replies instead of its own (the data still follows).
    pub error: BTreeMap<u8, u8>,
    /// Bytes sent before the replies to each request (line noise).
    pub noise: Vec<u8>,
    /// Flip a bit in the replies of this servo (their CRC then fails).
    pub corrupt: Option<u8>,
    /// Send each request back first (an adapter without echo suppression).
    pub echo: bool,
    /// At most this many bytes per read (0: all there is).
    pub max_chunk: usize,
    /// The port is gone: reads return `Ok(0)`.
    pub closed: bool,
    /// A servo with torque on jumps to each Goal Position written (no dynamics).
    pub follow_goal: bool,
    requests: Vec<Packet>,
    inbox: PacketParser,
    outbox: VecDeque<u8>,
}

fn le_i32(bytes: &[u8]) -> Option<i32> {
    Some(i32::from_le_bytes(bytes.try_into().ok()?))
}

impl SimBus {
    /// An empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    /// XL330-M288 servos at these Present Positions (torque off, everything else zero).
    pub fn with_positions(positions: &[(u8, i32)]) -> Result<Self, CodecError> {
        let mut bus = Self::new();
        for &(id, position) in positions {
            bus.add_servo(id, XL330_M288)?;
            bus.set_present_position(id, position);
        }
        Ok(bus)
    }

    /// Put a servo of `model` on the bus (its table zeroed but for Model Number, Firmware
    /// Version and ID), replacing any with that id.
    pub fn add_servo(&mut self, id: u8, model: u16) -> Result<(), CodecError> {
        if id > MAX_ID {
            return Err(CodecError::BadId(id));
        }
        let mut table = vec![0u8; TABLE_LEN];
        let m = usize::from(ADDR_MODEL_NUMBER);
        table[m..m + 2].copy_from_slice(&model.to_le_bytes());
        table[usize::from(ADDR_FIRMWARE_VERSION)] = SIM_FIRMWARE;
        table[usize::from(ADDR_ID)] = id;
        self.tables.insert(id, table);
        Ok(())
    }

    /// The ids on the bus, ascending.
    pub fn ids(&self) -> Vec<u8> {
        self.tables.keys().copied().collect()
    }

    /// `len` bytes of a servo's table at `address`; `None` for no such servo or range.
    pub fn table(&self, id: u8, address: u16, len: usize) -> Option<&[u8]> {
        let start = usize::from(address);
        self.tables.get(&id)?.get(start..start.checked_add(len)?)
    }

    /// Set bytes of a servo's table directly (no firmware rules); false for no such servo or
    /// range.
    pub fn set_table(&mut self, id: u8, address: u16, bytes: &[u8]) -> bool {
        let start = usize::from(address);
        let Some(slot) = self
            .tables
            .get_mut(&id)
            .and_then(|t| t.get_mut(start..start + bytes.len()))
        else {
            return false;
        };
        slot.copy_from_slice(bytes);
        true
    }

    /// Move a servo (as a hand turning a passive leader does).
    pub fn set_present_position(&mut self, id: u8, position: i32) -> bool {
        self.set_table(id, ADDR_PRESENT_POSITION, &position.to_le_bytes())
    }

    /// A servo's Present Position.
    pub fn present_position(&self, id: u8) -> Option<i32> {
        le_i32(self.table(id, ADDR_PRESENT_POSITION, 4)?)
    }

    /// A servo's Goal Position.
    pub fn goal_position(&self, id: u8) -> Option<i32> {
        le_i32(self.table(id, ADDR_GOAL_POSITION, 4)?)
    }

    /// A servo's Profile Velocity.
    pub fn profile_velocity(&self, id: u8) -> Option<u32> {
        let bytes = self.table(id, ADDR_PROFILE_VELOCITY, 4)?;
        Some(u32::from_le_bytes(bytes.try_into().ok()?))
    }

    /// Whether a servo's torque is on.
    pub fn torque_enabled(&self, id: u8) -> Option<bool> {
        Some(self.table(id, ADDR_TORQUE_ENABLE, 1)?[0] != 0)
    }

    /// Latch Hardware Error Status bits (0 clears them); while any is set, every reply of the
    /// servo carries the alert bit.
    pub fn set_hardware_error(&mut self, id: u8, bits: u8) -> bool {
        self.set_table(id, ADDR_HARDWARE_ERROR_STATUS, &[bits])
    }

    /// Every instruction packet received so far, decoded.
    pub fn requests(&self) -> &[Packet] {
        &self.requests
    }

    /// Bytes waiting to be read.
    pub fn pending_output(&self) -> usize {
        self.outbox.len()
    }

    /// Drop the bytes waiting to be read (what flushing a serial port's input does).
    pub fn clear_input(&mut self) {
        self.outbox.clear();
    }

    fn reply(&mut self, id: u8, error: u8, params: &[u8]) {
        if self.silent.contains(&id) {
            return;
        }
        let Some(table) = self.tables.get(&id) else {
            return;
        };
        let alert = if table[usize::from(ADDR_HARDWARE_ERROR_STATUS)] != 0 {
            0x80
        } else {
            0
        };
        let error = self.error.get(&id).copied().unwrap_or(error | alert);
        let Ok(mut bytes) = encode_status(id, error, params) else {
            return;
        };
        if self.corrupt == Some(id) {
            bytes[8] ^= 0x10;
        }
        self.outbox.extend(bytes);
    }

    /// What the firmware does with a read: the bytes, or an access error past the table.
    fn read_item(&self, id: u8, address: u16, len: u16) -> (u8, Vec<u8>) {
        match self.table(id, address, usize::from(len)) {
            Some(b) => (0, b.to_vec()),
            None => (StatusErrorKind::Access.number(), Vec::new()),
        }
    }

    /// What the firmware does with a write: the error number (0: done).
    fn write_item(&mut self, id: u8, address: u16, data: &[u8]) -> u8 {
        let access = StatusErrorKind::Access.number();
        let torque = self.torque_enabled(id) == Some(true);
        if address < EEPROM_END && torque {
            return access;
        }
        if !self.set_table(id, address, data) {
            return access;
        }
        let goal =
            usize::from(ADDR_GOAL_POSITION)..usize::from(ADDR_GOAL_POSITION + LEN_GOAL_POSITION);
        let start = usize::from(address);
        let touches_goal = start < goal.end && start + data.len() > goal.start;
        if self.follow_goal
            && torque
            && touches_goal
            && let Some(g) = self.goal_position(id)
        {
            self.set_present_position(id, g);
        }
        0
    }

    fn handle(&mut self, p: Packet, raw: &[u8]) {
        if self.echo {
            self.outbox.extend(raw.iter().copied());
        }
        self.outbox.extend(self.noise.clone());
        let broadcast = p.id == BROADCAST_ID;
        let addressed: Vec<u8> = if broadcast {
            self.ids()
        } else if self.tables.contains_key(&p.id) {
            vec![p.id]
        } else {
            Vec::new()
        };
        let u16_at = |k: usize| -> Option<u16> {
            Some(u16::from_le_bytes([
                *p.payload.get(k)?,
                *p.payload.get(k + 1)?,
            ]))
        };
        let data_length = StatusErrorKind::DataLength.number();
        match Instruction::from_code(p.instruction) {
            Some(Instruction::Ping) => {
                for id in addressed {
                    let model = self
                        .table(id, ADDR_MODEL_NUMBER, 2)
                        .map_or([0, 0], |b| [b[0], b[1]]);
                    let firmware = self.table(id, ADDR_FIRMWARE_VERSION, 1).map_or(0, |b| b[0]);
                    self.reply(id, 0, &[model[0], model[1], firmware]);
                }
            }
            Some(Instruction::Read) if !broadcast => {
                for id in addressed {
                    match (u16_at(0), u16_at(2), p.payload.len()) {
                        (Some(address), Some(len), 4) => {
                            let (error, data) = self.read_item(id, address, len);
                            self.reply(id, error, &data);
                        }
                        _ => self.reply(id, data_length, &[]),
                    }
                }
            }
            Some(Instruction::Write) => {
                for id in addressed {
                    let error = match u16_at(0) {
                        Some(address) if p.payload.len() > 2 => {
                            self.write_item(id, address, &p.payload[2..])
                        }
                        _ => data_length,
                    };
                    if !broadcast {
                        self.reply(id, error, &[]);
                    }
                }
            }
            Some(Instruction::SyncRead) if broadcast => {
                if let (Some(address), Some(len)) = (u16_at(0), u16_at(2)) {
                    for &id in p.payload.get(4..).unwrap_or_default() {
                        if self.tables.contains_key(&id) {
                            let (error, data) = self.read_item(id, address, len);
                            self.reply(id, error, &data);
                        }
                    }
                }
            }
            Some(Instruction::SyncWrite) if broadcast => {
                if let (Some(address), Some(len)) = (u16_at(0), u16_at(2)) {
                    let len = usize::from(len);
                    let body = p.payload.get(4..).unwrap_or_default();
                    if len > 0 && body.len() % (1 + len) == 0 {
                        for entry in body.chunks_exact(1 + len) {
                            if self.tables.contains_key(&entry[0]) {
                                self.write_item(entry[0], address, &entry[1..]);
                            }
                        }
                    }
                }
            }
            // Anything else: an instruction error from a servo addressed alone, silence on a
            // broadcast.
            _ => {
                if !broadcast {
                    for id in addressed {
                        self.reply(id, StatusErrorKind::Instruction.number(), &[]);
                    }
                }
            }
        }
        self.requests.push(p);
    }
}

impl Write for SimBus {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.inbox.push(buf);
        while let Some(r) = self.inbox.next_packet() {
            let p = r.map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
            let raw = encode_raw(p.id, p.instruction, &p.payload)
                .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
            self.handle(p, &raw);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Read for SimBus {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.closed {
            return Ok(0);
        }
        if self.outbox.is_empty() {
            // What a serial port does when nothing arrives within its timeout.
            std::thread::sleep(Duration::from_millis(1));
            return Err(io::Error::new(io::ErrorKind::TimedOut, "no data"));
        }
        let cap = if self.max_chunk == 0 {
            buf.len()
        } else {
            self.max_chunk.min(buf.len())
        };
        let n = cap.min(self.outbox.len());
        for (slot, byte) in buf[..n].iter_mut().zip(self.outbox.drain(..n)) {
            *slot = byte;
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control_table::{sync_read_present_position, torque_enable};
    use crate::packet::{StatusError, ping, read, write};

    fn replies(bus: &mut SimBus) -> Vec<crate::packet::StatusPacket> {
        let mut parser = PacketParser::new();
        let mut buf = [0u8; 512];
        while bus.pending_output() > 0 {
            let n = bus.read(&mut buf).unwrap();
            parser.push(&buf[..n]);
        }
        std::iter::from_fn(|| parser.next_status())
            .map(Result::unwrap)
            .collect()
    }

    #[test]
    fn it_answers_like_the_firmware() {
        let mut bus = SimBus::with_positions(&[(1, 166), (2, 2079)]).unwrap();
        assert_eq!(bus.ids(), vec![1, 2]);
        // The e-Manual's Sync Read example and its two replies, byte for byte.
        bus.write_all(&sync_read_present_position(&[1, 2]).unwrap())
            .unwrap();
        let mut out = vec![0u8; bus.pending_output()];
        bus.read_exact(&mut out).unwrap();
        let id1 = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0, 0, 0, 0x8C, 0xC0,
        ];
        let id2 = [
            0xFF, 0xFF, 0xFD, 0x00, 0x02, 0x08, 0x00, 0x55, 0x00, 0x1F, 0x08, 0, 0, 0xBA, 0xBE,
        ];
        assert_eq!(out, [id1, id2].concat());
        // Broadcast ping: every servo answers, in id order.
        bus.write_all(&ping(BROADCAST_ID).unwrap()).unwrap();
        let r = replies(&mut bus);
        assert_eq!(r.iter().map(|s| s.id).collect::<Vec<_>>(), vec![1, 2]);
        assert_eq!(r[0].params, vec![0xB0, 0x04, SIM_FIRMWARE]);
        // Unknown id: silence. Unsupported instruction: instruction error.
        bus.write_all(&read(9, ADDR_PRESENT_POSITION, 4).unwrap())
            .unwrap();
        assert_eq!(bus.pending_output(), 0);
        bus.write_all(&crate::packet::encode_instruction(1, Instruction::Reboot, &[]).unwrap())
            .unwrap();
        assert_eq!(
            replies(&mut bus)[0].error.kind(),
            Some(StatusErrorKind::Instruction)
        );
        assert_eq!(bus.requests().len(), 4);
    }

    #[test]
    fn writes_follow_the_control_table_rules() {
        let mut bus = SimBus::with_positions(&[(3, 0)]).unwrap();
        // EEPROM (Return Delay Time, address 9) is writable while torque is off …
        bus.write_all(&write(3, 9, &[10]).unwrap()).unwrap();
        assert!(replies(&mut bus)[0].error.is_ok());
        assert_eq!(bus.table(3, 9, 1), Some(&[10u8][..]));
        // … not while it is on.
        bus.write_all(&torque_enable(3, true).unwrap()).unwrap();
        assert!(replies(&mut bus)[0].error.is_ok());
        assert_eq!(bus.torque_enabled(3), Some(true));
        bus.write_all(&write(3, 9, &[20]).unwrap()).unwrap();
        assert_eq!(
            replies(&mut bus)[0].error.kind(),
            Some(StatusErrorKind::Access)
        );
        assert_eq!(bus.table(3, 9, 1), Some(&[10u8][..]));
        // Past the table: access error, no data.
        bus.write_all(&read(3, 1020, 8).unwrap()).unwrap();
        let r = replies(&mut bus);
        assert_eq!(r[0].error.kind(), Some(StatusErrorKind::Access));
        assert!(r[0].params.is_empty());
        // Goals are stored; the servo moves only when following.
        bus.write_all(&crate::control_table::write_goal_position(3, 500).unwrap())
            .unwrap();
        replies(&mut bus);
        assert_eq!(
            (bus.goal_position(3), bus.present_position(3)),
            (Some(500), Some(0))
        );
        bus.follow_goal = true;
        bus.write_all(&crate::control_table::write_goal_position(3, 600).unwrap())
            .unwrap();
        replies(&mut bus);
        assert_eq!(bus.present_position(3), Some(600));
    }

    #[test]
    fn knobs_make_it_misbehave() {
        let mut bus = SimBus::with_positions(&[(1, 5)]).unwrap();
        bus.set_hardware_error(1, 0x20);
        bus.write_all(&read(1, ADDR_PRESENT_POSITION, 4).unwrap())
            .unwrap();
        let r = replies(&mut bus);
        assert_eq!(r[0].error, StatusError(0x80));
        assert_eq!(r[0].i32_le().unwrap(), 5);
        bus.error.insert(1, 0x01);
        bus.write_all(&read(1, ADDR_PRESENT_POSITION, 4).unwrap())
            .unwrap();
        assert_eq!(replies(&mut bus)[0].error, StatusError(0x01));
        bus.error.clear();
        bus.silent.insert(1);
        bus.write_all(&torque_enable(1, true).unwrap()).unwrap();
        assert_eq!(bus.pending_output(), 0);
        assert_eq!(bus.torque_enabled(1), Some(true)); // carried out all the same
        bus.silent.clear();
        bus.echo = true;
        bus.noise = vec![0x13, 0x37];
        let request = read(1, ADDR_PRESENT_POSITION, 4).unwrap();
        bus.write_all(&request).unwrap();
        let mut out = vec![0u8; bus.pending_output()];
        bus.read_exact(&mut out).unwrap();
        assert_eq!(&out[..request.len()], &request[..]);
        assert_eq!(&out[request.len()..request.len() + 2], &[0x13, 0x37]);
        bus.max_chunk = 1;
        bus.write_all(&request).unwrap();
        assert_eq!(bus.read(&mut [0u8; 64]).unwrap(), 1);
        bus.clear_input();
        assert!(bus.read(&mut [0u8; 64]).is_err()); // nothing pending: a port's timeout
        bus.closed = true;
        assert_eq!(bus.read(&mut [0u8; 64]).unwrap(), 0);
        assert!(SimBus::with_positions(&[(253, 0)]).is_err());
    }
}
