//! CRC-16 of Protocol 2.0: polynomial x¹⁶ + x¹⁵ + x² + 1 (0x8005), MSB first, initial value 0,
//! no final XOR — the table-driven `update_crc` of ROBOTIS's e-Manual (the catalogue's
//! CRC-16/UMTS).
//!
//! Must not: know where a packet starts or ends (that is [`crate::packet`]).

/// The e-Manual's CRC table. Built at compile time; the tests compare it with the e-Manual's
/// printed values.
pub static CRC_TABLE: [u16; 256] = crc_table();

const fn crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// Continue a CRC over more bytes (the e-Manual's `update_crc`).
pub fn crc16_update(mut crc: u16, data: &[u8]) -> u16 {
    for &byte in data {
        let i = usize::from(((crc >> 8) as u8) ^ byte);
        crc = (crc << 8) ^ CRC_TABLE[i];
    }
    crc
}

/// CRC of a whole packet prefix (header through the last parameter), initial value 0.
pub fn crc16(data: &[u8]) -> u16 {
    crc16_update(0, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_table_matches_the_e_manual() {
        // The first 14 rows of the table printed with `update_crc` in the e-Manual.
        let printed: [u16; 112] = [
            0x0000, 0x8005, 0x800F, 0x000A, 0x801B, 0x001E, 0x0014, 0x8011, //
            0x8033, 0x0036, 0x003C, 0x8039, 0x0028, 0x802D, 0x8027, 0x0022, //
            0x8063, 0x0066, 0x006C, 0x8069, 0x0078, 0x807D, 0x8077, 0x0072, //
            0x0050, 0x8055, 0x805F, 0x005A, 0x804B, 0x004E, 0x0044, 0x8041, //
            0x80C3, 0x00C6, 0x00CC, 0x80C9, 0x00D8, 0x80DD, 0x80D7, 0x00D2, //
            0x00F0, 0x80F5, 0x80FF, 0x00FA, 0x80EB, 0x00EE, 0x00E4, 0x80E1, //
            0x00A0, 0x80A5, 0x80AF, 0x00AA, 0x80BB, 0x00BE, 0x00B4, 0x80B1, //
            0x8093, 0x0096, 0x009C, 0x8099, 0x0088, 0x808D, 0x8087, 0x0082, //
            0x8183, 0x0186, 0x018C, 0x8189, 0x0198, 0x819D, 0x8197, 0x0192, //
            0x01B0, 0x81B5, 0x81BF, 0x01BA, 0x81AB, 0x01AE, 0x01A4, 0x81A1, //
            0x01E0, 0x81E5, 0x81EF, 0x01EA, 0x81FB, 0x01FE, 0x01F4, 0x81F1, //
            0x81D3, 0x01D6, 0x01DC, 0x81D9, 0x01C8, 0x81CD, 0x81C7, 0x01C2, //
            0x0140, 0x8145, 0x814F, 0x014A, 0x815B, 0x015E, 0x0154, 0x8151, //
            0x8173, 0x0176, 0x017C, 0x8179, 0x0168, 0x816D, 0x8167, 0x0162, //
        ];
        assert_eq!(&CRC_TABLE[..112], &printed[..]);
        // The catalogue check value of this CRC (CRC-16/UMTS, a.k.a. BUYPASS).
        assert_eq!(crc16(b"123456789"), 0xFEE8);
    }

    #[test]
    fn update_continues_where_a_prefix_left_off() {
        // The e-Manual's Read of Present Position on ID 1 ends in CRC bytes `1D 15`.
        let data = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00,
        ];
        assert_eq!(crc16(&data), 0x151D);
        let (a, b) = data.split_at(5);
        assert_eq!(crc16_update(crc16(a), b), crc16(&data));
        assert_eq!(crc16(&[]), 0);
    }
}
