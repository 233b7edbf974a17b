//! Protocol 2.0 packets: the layout (header `FF FF FD 00`, ID, little-endian length, instruction,
//! stuffed parameters, CRC), the instruction codes, building instruction packets (Ping, Read,
//! Write, Sync Read, Sync Write, any other by code) and status packets (as a servo sends them),
//! and a decoded packet's status fields (the error byte and its meaning).
//!
//! Must not: do I/O, or know any control table address (that is [`crate::control_table`]).

use std::fmt;

use crate::crc::crc16;
use crate::stuffing::stuff;

/// Every Protocol 2.0 packet starts with these four bytes (three header bytes and the reserved
/// 0x00).
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Packet ID that addresses every servo (Sync Read and Sync Write use it).
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest ID a servo can have (253 and 255 would collide with the header).
pub const MAX_ID: u8 = 252;
/// Bytes before the instruction: header (4), ID (1), length (2).
pub const PREFIX_LEN: usize = 7;
/// Largest length field the parser accepts by default (a status packet of ~1 KiB).
pub const DEFAULT_MAX_LENGTH: u16 = 1024;

/// Instruction codes (the e-Manual's table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Instruction {
    Ping = 0x01,
    Read = 0x02,
    Write = 0x03,
    RegWrite = 0x04,
    Action = 0x05,
    FactoryReset = 0x06,
    Reboot = 0x08,
    Clear = 0x10,
    /// The instruction byte of every status packet.
    Status = 0x55,
    SyncRead = 0x82,
    SyncWrite = 0x83,
    BulkRead = 0x92,
    BulkWrite = 0x93,
}

impl Instruction {
    /// The byte on the wire.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The instruction for a byte, if it is one.
    pub fn from_code(code: u8) -> Option<Self> {
        use Instruction::*;
        Some(match code {
            0x01 => Ping,
            0x02 => Read,
            0x03 => Write,
            0x04 => RegWrite,
            0x05 => Action,
            0x06 => FactoryReset,
            0x08 => Reboot,
            0x10 => Clear,
            0x55 => Status,
            0x82 => SyncRead,
            0x83 => SyncWrite,
            0x92 => BulkRead,
            0x93 => BulkWrite,
            _ => return None,
        })
    }
}

/// What can be wrong with bytes on the bus, or with a packet we were asked to build.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("CRC mismatch (packet says {received:#06x}, bytes give {computed:#06x})")]
    Crc { received: u16, computed: u16 },
    #[error("length field {0} is outside the accepted range")]
    BadLength(u16),
    #[error("packet id {0:#04x} is not a valid id")]
    BadId(u8),
    #[error("status packet has no error byte")]
    MissingErrorByte,
    #[error("expected a status packet (0x55), got instruction {0:#04x}")]
    NotStatus(u8),
    #[error("servo {id} sent {got} data bytes, expected {expected}")]
    DataLength { id: u8, expected: usize, got: usize },
    #[error("packet would be {0} bytes long after stuffing (the length field holds 65535)")]
    TooLong(usize),
    #[error("sync read and sync write need 1 ..= 253 distinct servo ids ≤ 252")]
    BadIdList,
    #[error("not exactly one complete packet")]
    Incomplete,
}

fn check_target(id: u8) -> Result<(), CodecError> {
    if id <= MAX_ID || id == BROADCAST_ID {
        Ok(())
    } else {
        Err(CodecError::BadId(id))
    }
}

fn check_id_list(ids: impl IntoIterator<Item = u8>) -> Result<(), CodecError> {
    let list: Vec<u8> = ids.into_iter().collect();
    let distinct = list
        .iter()
        .enumerate()
        .all(|(k, id)| !list[..k].contains(id));
    if list.is_empty() || list.iter().any(|&id| id > MAX_ID) || !distinct {
        return Err(CodecError::BadIdList);
    }
    Ok(())
}

/// Any packet from its parts: stuffs `instruction` + `payload`, fills in the length and the CRC.
/// The ID is not checked (the parser's round-trip test and the simulated bus rebuild packets
/// they accepted).
pub(crate) fn encode_raw(id: u8, instruction: u8, payload: &[u8]) -> Result<Vec<u8>, CodecError> {
    let mut body = Vec::with_capacity(1 + payload.len());
    body.push(instruction);
    body.extend_from_slice(payload);
    let body = stuff(&body);
    let length = body.len() + 2; // + CRC
    let length16 = u16::try_from(length).map_err(|_| CodecError::TooLong(length))?;
    let mut out = Vec::with_capacity(PREFIX_LEN + length);
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.extend_from_slice(&length16.to_le_bytes());
    out.extend_from_slice(&body);
    let crc = crc16(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// An instruction packet: header, ID, length, instruction, stuffed parameters, CRC.
pub fn encode_instruction(
    id: u8,
    instruction: Instruction,
    params: &[u8],
) -> Result<Vec<u8>, CodecError> {
    check_target(id)?;
    encode_raw(id, instruction.code(), params)
}

/// A status packet as a servo sends it (for simulated buses and tests).
pub fn encode_status(id: u8, error: u8, params: &[u8]) -> Result<Vec<u8>, CodecError> {
    if id > MAX_ID {
        return Err(CodecError::BadId(id));
    }
    let mut payload = Vec::with_capacity(1 + params.len());
    payload.push(error);
    payload.extend_from_slice(params);
    encode_raw(id, Instruction::Status.code(), &payload)
}

/// Ping one servo (or all, with [`BROADCAST_ID`]).
pub fn ping(id: u8) -> Result<Vec<u8>, CodecError> {
    encode_instruction(id, Instruction::Ping, &[])
}

/// Read `length` bytes of the control table from `address`.
pub fn read(id: u8, address: u16, length: u16) -> Result<Vec<u8>, CodecError> {
    let [a0, a1] = address.to_le_bytes();
    let [l0, l1] = length.to_le_bytes();
    encode_instruction(id, Instruction::Read, &[a0, a1, l0, l1])
}

/// Write `data` into the control table at `address`.
pub fn write(id: u8, address: u16, data: &[u8]) -> Result<Vec<u8>, CodecError> {
    let mut params = Vec::with_capacity(2 + data.len());
    params.extend_from_slice(&address.to_le_bytes());
    params.extend_from_slice(data);
    encode_instruction(id, Instruction::Write, &params)
}

/// Sync Read `length` bytes at `address` from each of `ids` (sent to the broadcast ID; each
/// servo answers with its own status packet, in the order of `ids`).
pub fn sync_read(address: u16, length: u16, ids: &[u8]) -> Result<Vec<u8>, CodecError> {
    check_id_list(ids.iter().copied())?;
    let mut params = Vec::with_capacity(4 + ids.len());
    params.extend_from_slice(&address.to_le_bytes());
    params.extend_from_slice(&length.to_le_bytes());
    params.extend_from_slice(ids);
    encode_instruction(BROADCAST_ID, Instruction::SyncRead, &params)
}

/// Sync Write: the same `length`-byte item at `address`, a value of its own for each servo, in
/// one broadcast packet (no servo answers). Every value must be exactly `length` bytes.
pub fn sync_write(address: u16, length: u16, data: &[(u8, &[u8])]) -> Result<Vec<u8>, CodecError> {
    check_id_list(data.iter().map(|&(id, _)| id))?;
    let mut params = Vec::with_capacity(4 + data.len() * (1 + usize::from(length)));
    params.extend_from_slice(&address.to_le_bytes());
    params.extend_from_slice(&length.to_le_bytes());
    for &(id, value) in data {
        if value.len() != usize::from(length) {
            return Err(CodecError::DataLength {
                id,
                expected: usize::from(length),
                got: value.len(),
            });
        }
        params.push(id);
        params.extend_from_slice(value);
    }
    encode_instruction(BROADCAST_ID, Instruction::SyncWrite, &params)
}

/// A packet with a valid CRC, stuffing removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    pub id: u8,
    /// The instruction byte ([`Instruction::Status`] for replies).
    pub instruction: u8,
    /// Everything between the instruction and the CRC, unstuffed (for a status packet: the
    /// error byte, then the parameters).
    pub payload: Vec<u8>,
}

impl Packet {
    /// A status packet, or why this is not one.
    pub fn into_status(self) -> Result<StatusPacket, CodecError> {
        if self.instruction != Instruction::Status.code() {
            return Err(CodecError::NotStatus(self.instruction));
        }
        let Some((&error, params)) = self.payload.split_first() else {
            return Err(CodecError::MissingErrorByte);
        };
        Ok(StatusPacket {
            id: self.id,
            error: StatusError(error),
            params: params.to_vec(),
        })
    }
}

/// A servo's reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusPacket {
    pub id: u8,
    pub error: StatusError,
    pub params: Vec<u8>,
}

impl StatusPacket {
    /// The parameters as a little-endian `i32` (Present Position and other 4-byte items).
    pub fn i32_le(&self) -> Result<i32, CodecError> {
        let bytes: [u8; 4] =
            self.params
                .as_slice()
                .try_into()
                .map_err(|_| CodecError::DataLength {
                    id: self.id,
                    expected: 4,
                    got: self.params.len(),
                })?;
        Ok(i32::from_le_bytes(bytes))
    }
}

/// The status packet's error byte: bit 7 is the hardware alert (look at Hardware Error Status,
/// address 70), bits 0–6 the result of processing the instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StatusError(pub u8);

/// The error number in bits 0–6 of [`StatusError`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StatusErrorKind {
    /// 0x01: failed to process the instruction.
    ResultFail,
    /// 0x02: undefined instruction, or Action without Reg Write.
    Instruction,
    /// 0x03: the servo saw a bad CRC in our packet.
    Crc,
    /// 0x04: value outside the item's range.
    DataRange,
    /// 0x05: data shorter than the item.
    DataLength,
    /// 0x06: value outside the item's limit.
    DataLimit,
    /// 0x07: read-only, write-only, undefined address, or EEPROM while torque is on.
    Access,
    /// Any other number.
    Other(u8),
}

impl StatusErrorKind {
    /// The error number of this kind (bits 0–6 of the error byte).
    pub fn number(self) -> u8 {
        use StatusErrorKind::*;
        match self {
            ResultFail => 1,
            Instruction => 2,
            Crc => 3,
            DataRange => 4,
            DataLength => 5,
            DataLimit => 6,
            Access => 7,
            Other(n) => n & 0x7F,
        }
    }
}

impl StatusError {
    /// The hardware alert bit (bit 7): the servo has a hardware error latched. The data in the
    /// packet is still what the servo read.
    pub fn alert(self) -> bool {
        self.0 & 0x80 != 0
    }

    /// The error number (bits 0–6); 0 means the instruction was processed.
    pub fn number(self) -> u8 {
        self.0 & 0x7F
    }

    /// The instruction was processed (the alert bit aside).
    pub fn is_ok(self) -> bool {
        self.number() == 0
    }

    /// What the error number means, `None` when it is 0.
    pub fn kind(self) -> Option<StatusErrorKind> {
        use StatusErrorKind::*;
        Some(match self.number() {
            0 => return None,
            1 => ResultFail,
            2 => Instruction,
            3 => Crc,
            4 => DataRange,
            5 => DataLength,
            6 => DataLimit,
            7 => Access,
            n => Other(n),
        })
    }
}

impl fmt::Display for StatusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use StatusErrorKind::*;
        let what = match self.kind() {
            None => "no error".to_string(),
            Some(ResultFail) => "result fail".into(),
            Some(Instruction) => "instruction error".into(),
            Some(Crc) => "CRC error (in our packet)".into(),
            Some(DataRange) => "data range error".into(),
            Some(DataLength) => "data length error".into(),
            Some(DataLimit) => "data limit error".into(),
            Some(Access) => "access error".into(),
            Some(Other(n)) => format!("error number {n:#04x}"),
        };
        if self.alert() {
            write!(f, "{what}, hardware alert set")
        } else {
            f.write_str(&what)
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::control_table::{ADDR_PRESENT_POSITION, sync_read_present_position, torque_enable};
    use crate::parser::{PacketParser, decode_packet};

    /// `"FF FF FD 00"` → bytes (the e-Manual prints packets this way).
    pub(crate) fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    // --- the e-Manual's example packets (Protocol 2.0 page) ---------------------------------

    #[test]
    fn ping_matches_the_e_manual() {
        assert_eq!(ping(1).unwrap(), hex("FF FF FD 00 01 03 00 01 19 4E"));
        assert_eq!(
            ping(BROADCAST_ID).unwrap(),
            hex("FF FF FD 00 FE 03 00 01 31 42")
        );
        // XM430-W210 replies: model 1030 (0x0406), firmware 38.
        let id1 = hex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D");
        let id2 = hex("FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D");
        assert_eq!(encode_status(1, 0, &[0x06, 0x04, 0x26]).unwrap(), id1);
        assert_eq!(encode_status(2, 0, &[0x06, 0x04, 0x26]).unwrap(), id2);
        let s = decode_packet(&id2).unwrap().into_status().unwrap();
        assert_eq!(
            (s.id, s.error, s.params),
            (2, StatusError(0), vec![6, 4, 0x26])
        );
    }

    #[test]
    fn read_matches_the_e_manual() {
        assert_eq!(
            read(1, ADDR_PRESENT_POSITION, 4).unwrap(),
            hex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
        );
        let reply = hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0");
        let s = decode_packet(&reply).unwrap().into_status().unwrap();
        assert_eq!(s.id, 1);
        assert!(s.error.is_ok());
        assert_eq!(s.i32_le().unwrap(), 166);
    }

    #[test]
    fn write_matches_the_e_manual() {
        // Goal Position (116) = 512 on ID 1, and its acknowledgement.
        assert_eq!(
            write(1, 116, &512i32.to_le_bytes()).unwrap(),
            hex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")
        );
        let ack = hex("FF FF FD 00 01 04 00 55 00 A1 0C");
        assert_eq!(encode_status(1, 0, &[]).unwrap(), ack);
        let s = decode_packet(&ack).unwrap().into_status().unwrap();
        assert!(s.params.is_empty() && s.error.is_ok());
        // Torque Enable is the same instruction at address 64, one byte.
        let p = decode_packet(&torque_enable(3, true).unwrap()).unwrap();
        assert_eq!((p.id, p.instruction, p.payload), (3, 0x03, vec![64, 0, 1]));
    }

    #[test]
    fn sync_read_matches_the_e_manual() {
        assert_eq!(
            sync_read_present_position(&[1, 2]).unwrap(),
            hex("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
        );
        let id1 = hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0");
        let id2 = hex("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE");
        assert_eq!(encode_status(1, 0, &166i32.to_le_bytes()).unwrap(), id1);
        assert_eq!(encode_status(2, 0, &2079i32.to_le_bytes()).unwrap(), id2);
        let mut parser = PacketParser::new();
        parser.push(&[id1, id2].concat());
        let a = parser.next_status().unwrap().unwrap();
        let b = parser.next_status().unwrap().unwrap();
        assert!(parser.next_status().is_none());
        assert_eq!((a.id, a.i32_le().unwrap()), (1, 166));
        assert_eq!((b.id, b.i32_le().unwrap()), (2, 2079));
    }

    #[test]
    fn sync_write_matches_the_e_manual() {
        // Goal Position (116, 4 bytes): ID 1 ← 150, ID 2 ← 170.
        let want = hex("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87");
        let (a, b) = (150i32.to_le_bytes(), 170i32.to_le_bytes());
        assert_eq!(sync_write(116, 4, &[(1, &a), (2, &b)]).unwrap(), want);
        // Every value must have the item's size; the ids are a sync list.
        assert_eq!(
            sync_write(116, 4, &[(1, &a), (2, &[0xAA, 0, 0])]),
            Err(CodecError::DataLength {
                id: 2,
                expected: 4,
                got: 3
            })
        );
        assert_eq!(sync_write(116, 4, &[]), Err(CodecError::BadIdList));
        assert_eq!(
            sync_write(116, 4, &[(1, &a), (1, &b)]),
            Err(CodecError::BadIdList)
        );
    }

    #[test]
    fn other_e_manual_packets_have_the_right_crc() {
        let cases: [(&str, Instruction, u8, &[u8]); 5] = [
            ("FF FF FD 00 01 03 00 05 02 CE", Instruction::Action, 1, &[]),
            ("FF FF FD 00 01 03 00 08 2F 4E", Instruction::Reboot, 1, &[]),
            (
                "FF FF FD 00 01 04 00 06 01 A1 E6",
                Instruction::FactoryReset,
                1,
                &[1],
            ),
            (
                "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC",
                Instruction::Clear,
                1,
                &[0x01, 0x44, 0x58, 0x4C, 0x22],
            ),
            (
                "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
                Instruction::SyncWrite,
                BROADCAST_ID,
                &[0x74, 0, 4, 0, 1, 0x96, 0, 0, 0, 2, 0xAA, 0, 0, 0],
            ),
        ];
        for (bytes, instruction, id, params) in cases {
            assert_eq!(
                encode_instruction(id, instruction, params).unwrap(),
                hex(bytes)
            );
        }
        // Bulk Read replies (2 bytes and 1 byte of data).
        let v = decode_packet(&hex("FF FF FD 00 01 06 00 55 00 77 00 C3 69")).unwrap();
        assert_eq!(v.payload, vec![0, 0x77, 0]);
        let t = decode_packet(&hex("FF FF FD 00 02 05 00 55 00 24 8B A9")).unwrap();
        assert_eq!(t.payload, vec![0, 0x24]);
    }

    #[test]
    fn status_packets_and_errors_decode() {
        assert!(matches!(
            decode_packet(&ping(1).unwrap()).unwrap().into_status(),
            Err(CodecError::NotStatus(0x01))
        ));
        let e = StatusError(0x80 | 0x03);
        assert!(e.alert() && !e.is_ok());
        assert_eq!(e.kind(), Some(StatusErrorKind::Crc));
        assert_eq!(
            e.to_string(),
            "CRC error (in our packet), hardware alert set"
        );
        let alert_only = StatusError(0x80);
        assert!(alert_only.is_ok() && alert_only.alert() && alert_only.kind().is_none());
        assert_eq!(StatusError(0x07).kind(), Some(StatusErrorKind::Access));
        assert_eq!(StatusError(0x1A).kind(), Some(StatusErrorKind::Other(0x1A)));
        for n in 1..0x80 {
            assert_eq!(StatusError(n).kind().map(StatusErrorKind::number), Some(n));
        }
        let short = StatusPacket {
            id: 4,
            error: StatusError(0),
            params: vec![1, 2],
        };
        assert_eq!(
            short.i32_le(),
            Err(CodecError::DataLength {
                id: 4,
                expected: 4,
                got: 2
            })
        );
    }

    #[test]
    fn encoder_rejects_bad_ids_and_lists() {
        assert_eq!(ping(0xFD), Err(CodecError::BadId(0xFD)));
        assert_eq!(
            encode_status(BROADCAST_ID, 0, &[]),
            Err(CodecError::BadId(0xFE))
        );
        assert_eq!(sync_read_present_position(&[]), Err(CodecError::BadIdList));
        assert_eq!(
            sync_read_present_position(&[1, 1]),
            Err(CodecError::BadIdList)
        );
        assert_eq!(
            sync_read_present_position(&[1, 253]),
            Err(CodecError::BadIdList)
        );
        assert!(matches!(
            write(1, 0, &vec![0u8; 70_000]),
            Err(CodecError::TooLong(_))
        ));
        assert!(Instruction::from_code(0x55) == Some(Instruction::Status));
        assert!(Instruction::from_code(0x07).is_none());
    }
}
