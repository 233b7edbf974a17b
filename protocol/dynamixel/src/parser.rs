//! The streaming packet parser: feed it bytes as they arrive from the bus, take checked,
//! unstuffed packets out; and [`decode_packet`] for exactly one packet.
//!
//! Must not: panic on any input, or hold more than one packet's worth of bytes plus what it has
//! not looked at yet.

use crate::crc::crc16;
use crate::packet::{CodecError, DEFAULT_MAX_LENGTH, HEADER, PREFIX_LEN, Packet, StatusPacket};
use crate::stuffing::unstuff;

/// A streaming packet parser: feed it bytes as they arrive, take packets out.
///
/// It looks for the header `FF FF FD 00`, drops whatever came before it, waits until the whole
/// packet is there, checks the CRC and removes the stuffing. A bad ID, an implausible length or a
/// bad CRC is reported once and the parser moves one byte on, so that a real header hidden behind
/// a false one is still found. No input makes it panic, and it holds at most one packet's worth
/// of bytes plus what has not been looked at yet.
#[derive(Debug, Clone)]
pub struct PacketParser {
    buf: Vec<u8>,
    max_length: u16,
    discarded: u64,
}

impl Default for PacketParser {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketParser {
    /// A parser accepting length fields up to [`DEFAULT_MAX_LENGTH`].
    pub fn new() -> Self {
        Self::with_max_length(DEFAULT_MAX_LENGTH)
    }

    /// A parser accepting length fields up to `max_length` (a tight bound makes a false header
    /// in line noise cost little: the parser waits for at most that many bytes behind it).
    pub fn with_max_length(max_length: u16) -> Self {
        PacketParser {
            buf: Vec::new(),
            max_length: max_length.max(3),
            discarded: 0,
        }
    }

    /// Change the largest accepted length field (at least 3); what is buffered stays.
    pub fn set_max_length(&mut self, max_length: u16) {
        self.max_length = max_length.max(3);
    }

    /// The largest accepted length field.
    pub fn max_length(&self) -> u16 {
        self.max_length
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Forget everything buffered (before a new request, so that a late reply to an old one
    /// is not taken for a new one).
    pub fn clear(&mut self) {
        self.discarded += self.buf.len() as u64;
        self.buf.clear();
    }

    /// Bytes waiting in the buffer.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Bytes dropped so far (garbage before headers, bytes skipped after errors, cleared).
    pub fn discarded_bytes(&self) -> u64 {
        self.discarded
    }

    fn drop_front(&mut self, n: usize) {
        let n = n.min(self.buf.len());
        self.buf.drain(..n);
        self.discarded += n as u64;
    }

    /// The next packet, an error for bytes that looked like one and were not, or `None` when
    /// more bytes are needed.
    pub fn next_packet(&mut self) -> Option<Result<Packet, CodecError>> {
        match self.buf.windows(HEADER.len()).position(|w| w == HEADER) {
            Some(start) => self.drop_front(start),
            None => {
                // Keep a tail that may be the start of a header.
                let keep = self.buf.len().min(HEADER.len() - 1);
                self.drop_front(self.buf.len() - keep);
                return None;
            }
        }
        if self.buf.len() < PREFIX_LEN {
            return None;
        }
        let id = self.buf[4];
        if id == 0xFD || id == 0xFF {
            self.drop_front(1);
            return Some(Err(CodecError::BadId(id)));
        }
        let length = u16::from_le_bytes([self.buf[5], self.buf[6]]);
        if length < 3 || length > self.max_length {
            self.drop_front(1);
            return Some(Err(CodecError::BadLength(length)));
        }
        let total = PREFIX_LEN + usize::from(length);
        if self.buf.len() < total {
            return None;
        }
        let computed = crc16(&self.buf[..total - 2]);
        let received = u16::from_le_bytes([self.buf[total - 2], self.buf[total - 1]]);
        if computed != received {
            self.drop_front(1);
            return Some(Err(CodecError::Crc { received, computed }));
        }
        let body = unstuff(&self.buf[PREFIX_LEN..total - 2]);
        self.buf.drain(..total);
        let Some((&instruction, payload)) = body.split_first() else {
            return Some(Err(CodecError::BadLength(length)));
        };
        Some(Ok(Packet {
            id,
            instruction,
            payload: payload.to_vec(),
        }))
    }

    /// Like [`PacketParser::next_packet`], for status packets only (anything else is an error).
    pub fn next_status(&mut self) -> Option<Result<StatusPacket, CodecError>> {
        self.next_packet().map(|r| r.and_then(Packet::into_status))
    }
}

/// Decode exactly one complete packet (no bytes before or after it).
pub fn decode_packet(bytes: &[u8]) -> Result<Packet, CodecError> {
    let mut parser = PacketParser::with_max_length(u16::MAX);
    parser.push(bytes);
    match parser.next_packet() {
        Some(Ok(p)) if parser.buffered() == 0 && parser.discarded_bytes() == 0 => Ok(p),
        Some(Err(e)) => Err(e),
        _ => Err(CodecError::Incomplete),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packet::tests::hex;
    use crate::packet::{BROADCAST_ID, MAX_ID, StatusError, encode_raw, encode_status, ping};
    use proptest::prelude::*;

    #[test]
    fn parser_skips_garbage_and_waits_for_partial_packets() {
        let packet = hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0");
        let mut parser = PacketParser::new();
        parser.push(&[0x00, 0x13, 0xFF, 0xFF, 0xFD]); // garbage, then a partial header
        assert!(parser.next_packet().is_none());
        parser.push(&[0x00]); // a false header: FF FF FD 00 then our real one
        parser.push(&packet[..9]);
        // False header "FF FF FD 00 FF FF FD": id 0xFF is rejected, parser moves on.
        assert_eq!(parser.next_packet(), Some(Err(CodecError::BadId(0xFF))));
        assert!(parser.next_packet().is_none()); // real packet not complete yet
        parser.push(&packet[9..]);
        let s = parser.next_status().unwrap().unwrap();
        assert_eq!(s.i32_le().unwrap(), 166);
        assert!(parser.next_packet().is_none());
        assert_eq!(parser.buffered(), 0);
    }

    #[test]
    fn parser_reports_bad_crc_and_length_then_resyncs() {
        let good = hex("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE");
        let mut bad_crc = hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0");
        bad_crc[9] ^= 0x01;
        let bad_len = hex("FF FF FD 00 01 01 00");
        let mut parser = PacketParser::with_max_length(64);
        parser.push(&[bad_crc.clone(), bad_len, good.clone()].concat());
        assert!(matches!(
            parser.next_packet(),
            Some(Err(CodecError::Crc { .. }))
        ));
        assert_eq!(parser.next_packet(), Some(Err(CodecError::BadLength(1))));
        let s = parser.next_status().unwrap().unwrap();
        assert_eq!((s.id, s.i32_le().unwrap()), (2, 2079));
        assert!(parser.next_packet().is_none());
        // Too long for the bound.
        let mut parser = PacketParser::with_max_length(16);
        parser.push(&hex("FF FF FD 00 01 00 10"));
        assert_eq!(parser.next_packet(), Some(Err(CodecError::BadLength(4096))));
        // A bound set later applies to what is buffered.
        parser.set_max_length(u16::MAX);
        assert_eq!(parser.max_length(), u16::MAX);
        parser.push(&hex("FF FF FD 00 01 00 10"));
        assert!(parser.next_packet().is_none()); // now it waits for 4096 bytes
    }

    #[test]
    fn decode_packet_wants_exactly_one_packet() {
        let p = ping(1).unwrap();
        assert_eq!(decode_packet(&p).unwrap().instruction, 0x01);
        assert_eq!(decode_packet(&p[..9]), Err(CodecError::Incomplete));
        assert_eq!(
            decode_packet(&[p.clone(), vec![0]].concat()),
            Err(CodecError::Incomplete)
        );
        assert_eq!(
            decode_packet(&[vec![0], p].concat()),
            Err(CodecError::Incomplete)
        );
    }

    fn status_strategy() -> impl Strategy<Value = (u8, u8, Vec<u8>)> {
        // Bytes drawn often from FF/FD/00 so that stuffing happens.
        let byte = prop_oneof![Just(0xFFu8), Just(0xFDu8), Just(0x00u8), any::<u8>()];
        (
            0u8..=MAX_ID,
            any::<u8>(),
            proptest::collection::vec(byte, 0..40),
        )
    }

    proptest! {
        #[test]
        fn parser_never_panics_on_random_bytes(
            bytes in proptest::collection::vec(any::<u8>(), 0..2048),
            chunk in 1usize..64,
            max_length in 0u16..2048,
        ) {
            let mut parser = PacketParser::with_max_length(max_length);
            for part in bytes.chunks(chunk) {
                parser.push(part);
                while let Some(r) = parser.next_packet() {
                    if let Ok(p) = r {
                        // Whatever it accepts re-encodes to a packet it accepts again.
                        if p.id <= MAX_ID || p.id == BROADCAST_ID {
                            let again = encode_raw(p.id, p.instruction, &p.payload).unwrap();
                            prop_assert_eq!(decode_packet(&again).unwrap(), p);
                        }
                    }
                }
                // Bounded: at most one packet's worth is left waiting.
                prop_assert!(parser.buffered() < PREFIX_LEN + usize::from(max_length.max(3)) + 1);
            }
        }

        #[test]
        fn status_packets_survive_garbage_and_chunking(
            packets in proptest::collection::vec(status_strategy(), 1..8),
            // Garbage without 0xFD cannot hold a header.
            garbage in proptest::collection::vec(
                proptest::collection::vec(any::<u8>().prop_filter("no FD", |b| *b != 0xFD), 0..20),
                8),
            chunk in 1usize..32,
        ) {
            let mut stream = Vec::new();
            for (k, (id, err, params)) in packets.iter().enumerate() {
                stream.extend_from_slice(&garbage[k]);
                stream.extend(encode_status(*id, *err, params).unwrap());
            }
            stream.extend_from_slice(&garbage[7]);
            let mut parser = PacketParser::new();
            let mut got = Vec::new();
            for part in stream.chunks(chunk) {
                parser.push(part);
                while let Some(r) = parser.next_status() {
                    got.push(r.unwrap());
                }
            }
            let want: Vec<StatusPacket> = packets
                .into_iter()
                .map(|(id, err, params)| StatusPacket { id, error: StatusError(err), params })
                .collect();
            prop_assert_eq!(got, want);
        }
    }
}
