//! Protocol 2.0 packets as a servo sees them, written apart from the driver's crate so the fake
//! checks the driver rather than agreeing with it: header `FF FF FD 00`, id, length (little
//! endian: instruction/error + parameters + CRC), byte stuffing (an `FD` after every `FF FF FD`
//! in the parameters), CRC-16 (polynomial 0x8005, initial value 0, not reflected) over every
//! byte before it.

pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
pub const STATUS: u8 = 0x55;
pub const BROADCAST_ID: u8 = 0xFE;

/// Bit by bit (the driver's crate uses a table): CRC-16 of the Dynamixel e-manual.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bytes {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// `body` with an `FD` inserted after every `FF FF FD`.
pub fn stuff(body: &[u8], out: &mut Vec<u8>) {
    for (i, &b) in body.iter().enumerate() {
        out.push(b);
        if b == 0xFD && i >= 2 && body[i - 2] == 0xFF && body[i - 1] == 0xFF {
            out.push(0xFD);
        }
    }
}

/// Removes the `FD` that follows every `FF FF FD`.
pub fn unstuff(body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(body.len());
    let mut i = 0;
    while i < body.len() {
        out.push(body[i]);
        let n = out.len();
        if body[i] == 0xFD && n >= 3 && out[n - 3] == 0xFF && out[n - 2] == 0xFF {
            // Skip the stuffed FD (if the sender put one).
            if body.get(i + 1) == Some(&0xFD) {
                i += 1;
            }
        }
        i += 1;
    }
    out
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instruction {
    pub id: u8,
    pub instruction: u8,
    /// Unstuffed.
    pub params: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Parsed {
    /// Not a whole packet yet.
    Incomplete,
    /// Bytes before a header, to drop.
    Garbage(usize),
    Packet(Instruction, usize),
    /// A whole packet whose CRC does not match (a servo ignores it).
    BadCrc(usize),
}

/// The first instruction packet in `buf`.
pub fn parse_instruction(buf: &[u8]) -> Parsed {
    if buf.is_empty() {
        return Parsed::Incomplete;
    }
    let Some(start) = (0..buf.len()).find(|&i| {
        let n = HEADER.len().min(buf.len() - i);
        buf[i..i + n] == HEADER[..n]
    }) else {
        return Parsed::Garbage(buf.len());
    };
    if start > 0 {
        return Parsed::Garbage(start);
    }
    if buf.len() < 7 {
        return Parsed::Incomplete;
    }
    let length = usize::from(u16::from_le_bytes([buf[5], buf[6]]));
    let total = 7 + length;
    if length < 3 {
        return Parsed::Garbage(1);
    }
    if buf.len() < total {
        return Parsed::Incomplete;
    }
    let sent = u16::from_le_bytes([buf[total - 2], buf[total - 1]]);
    if crc16(&buf[..total - 2]) != sent {
        return Parsed::BadCrc(total);
    }
    Parsed::Packet(
        Instruction {
            id: buf[4],
            instruction: buf[7],
            params: unstuff(&buf[8..total - 2]),
        },
        total,
    )
}

/// A status packet from servo `id`, appended to `out`. With `corrupt_crc` its CRC is off by one.
pub fn status_packet(id: u8, error: u8, params: &[u8], corrupt_crc: bool, out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.extend_from_slice(&[0, 0]);
    out.push(STATUS);
    out.push(error);
    let body = out.len();
    stuff(params, out);
    let length = (out.len() - body + 4) as u16;
    out[start + 5..start + 7].copy_from_slice(&length.to_le_bytes());
    let crc = crc16(&out[start..]) ^ u16::from(corrupt_crc);
    out.extend_from_slice(&crc.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The e-manual's ping of servo 1: `FF FF FD 00 01 03 00 01 19 4E`.
    const PING_1: [u8; 10] = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E];

    #[test]
    fn the_crc_of_the_manuals_ping_is_its_last_two_bytes() {
        assert_eq!(crc16(&PING_1[..8]), 0x4E19);
        // The driver's crate agrees (a table, not our bit loop).
        assert_eq!(
            dynamixel2::checksum::calculate_checksum(0, &PING_1[..8]),
            0x4E19
        );
        assert_eq!(
            parse_instruction(&PING_1),
            Parsed::Packet(
                Instruction {
                    id: 1,
                    instruction: 0x01,
                    params: vec![]
                },
                10
            )
        );
    }

    #[test]
    fn the_manuals_ping_reply_is_what_a_servo_sends() {
        // The e-manual's status packet to that ping: model 1030 (0x0406), firmware 38.
        let mut out = Vec::new();
        status_packet(1, 0, &[0x06, 0x04, 0x26], false, &mut out);
        assert_eq!(
            out,
            [
                0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D
            ]
        );
    }

    #[test]
    fn stuffing_round_trips_and_a_flipped_bit_fails_the_crc() {
        let body = [1, 0xFF, 0xFF, 0xFD, 2, 0xFF, 0xFF, 0xFD];
        let mut stuffed = Vec::new();
        stuff(&body, &mut stuffed);
        assert_eq!(
            stuffed,
            [1, 0xFF, 0xFF, 0xFD, 0xFD, 2, 0xFF, 0xFF, 0xFD, 0xFD]
        );
        assert_eq!(unstuff(&stuffed), body);
        let mut ping = PING_1;
        ping[4] ^= 0x02;
        assert_eq!(parse_instruction(&ping), Parsed::BadCrc(10));
        assert_eq!(parse_instruction(&[0, 1, 0xFF]), Parsed::Garbage(2));
        assert_eq!(parse_instruction(&PING_1[..6]), Parsed::Incomplete);
    }
}
