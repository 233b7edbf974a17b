//! Byte stuffing: a 0xFD after every `FF FF FD` inside a packet, so that the header cannot
//! appear there. Applied to the instruction and parameter fields (status packets: instruction,
//! error and parameters) before the CRC is computed, never to the CRC.
//!
//! Must not: look at packet structure (the caller decides which bytes are stuffed).

/// Insert a 0xFD after every `FF FF FD`.
pub fn stuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 3);
    for (i, &b) in data.iter().enumerate() {
        out.push(b);
        if b == 0xFD && i >= 2 && data[i - 1] == 0xFF && data[i - 2] == 0xFF {
            out.push(0xFD);
        }
    }
    out
}

/// Undo [`stuff`]: drop the 0xFD that follows each `FF FF FD`.
pub fn unstuff(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len());
    let mut i = 0;
    while i < data.len() {
        let b = data[i];
        out.push(b);
        if b == 0xFD
            && i >= 2
            && data[i - 1] == 0xFF
            && data[i - 2] == 0xFF
            && data.get(i + 1) == Some(&0xFD)
        {
            i += 2;
        } else {
            i += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::crc::crc16;
    use crate::packet::{HEADER, encode_status};
    use crate::parser::decode_packet;
    use proptest::prelude::*;

    #[test]
    fn stuffing_inserts_after_ff_ff_fd_and_counts_in_length_and_crc() {
        assert_eq!(stuff(&[0xFF, 0xFF, 0xFD]), vec![0xFF, 0xFF, 0xFD, 0xFD]);
        assert_eq!(
            stuff(&[0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD]),
            vec![0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD]
        );
        assert_eq!(stuff(&[0xFF, 0xFD, 0xFD]), vec![0xFF, 0xFD, 0xFD]);
        assert_eq!(
            unstuff(&[0xFF, 0xFF, 0xFD, 0xFD, 0xFD]),
            vec![0xFF, 0xFF, 0xFD, 0xFD]
        );
        // Present Position 0x00FDFFFF: bytes FF FF FD 00 — the header inside a reply.
        let position = i32::from_le_bytes([0xFF, 0xFF, 0xFD, 0x00]);
        let packet = encode_status(5, 0, &position.to_le_bytes()).unwrap();
        // Length = instruction + error + 4 data + 1 stuffing + 2 CRC = 9.
        assert_eq!(&packet[..7], &[0xFF, 0xFF, 0xFD, 0x00, 5, 9, 0]);
        assert_eq!(&packet[7..14], &[0x55, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x00]);
        assert_eq!(
            u16::from_le_bytes([packet[14], packet[15]]),
            crc16(&packet[..14])
        );
        let s = decode_packet(&packet).unwrap().into_status().unwrap();
        assert_eq!(s.i32_le().unwrap(), position);
    }

    proptest! {
        #[test]
        fn stuffing_round_trips(
            data in proptest::collection::vec(
                prop_oneof![Just(0xFFu8), Just(0xFDu8), Just(0x00u8), any::<u8>()], 0..200),
        ) {
            let stuffed = stuff(&data);
            prop_assert_eq!(unstuff(&stuffed), data);
            // No header can appear inside a stuffed body.
            prop_assert!(!stuffed.windows(4).any(|w| w == HEADER));
        }
    }
}
