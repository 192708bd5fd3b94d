//! The registers of the XM430/XH430 control table the driver uses (Protocol 2.0), and the
//! meaning of the error bits a servo reports.

use std::fmt;

pub const MODEL_NUMBER: u16 = 0;
/// Units of 2 us between an instruction and the servo's status packet (EEPROM).
pub const RETURN_DELAY_TIME: u16 = 9;
/// EEPROM: written only with the torque off.
pub const OPERATING_MODE: u16 = 11;
pub const TORQUE_ENABLE: u16 = 64;
pub const HARDWARE_ERROR_STATUS: u16 = 70;
pub const GOAL_CURRENT: u16 = 102;
pub const GOAL_POSITION: u16 = 116;
pub const PRESENT_CURRENT: u16 = 126;
pub const PRESENT_VELOCITY: u16 = 128;
pub const PRESENT_POSITION: u16 = 132;

/// Present current, velocity and position lie back to back: one sync read of 10 bytes.
pub const FEEDBACK_START: u16 = PRESENT_CURRENT;
pub const FEEDBACK_LEN: u16 = 10;

/// Operating mode 5: position control with the current limited to Goal Current (what the
/// Faive hand runs its tendons in: a finger that meets an object squeezes, it does not burn).
pub const CURRENT_BASED_POSITION_MODE: u8 = 5;

/// Present current, velocity and position from one servo's 10 feedback bytes.
pub fn decode_feedback(bytes: &[u8]) -> (i16, i32, i32) {
    let current = i16::from_le_bytes([bytes[0], bytes[1]]);
    let velocity = i32::from_le_bytes([bytes[2], bytes[3], bytes[4], bytes[5]]);
    let position = i32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]);
    (current, velocity, position)
}

/// The error number (low 7 bits) of a status packet's error byte.
pub fn status_error_name(error_byte: u8) -> &'static str {
    match error_byte & 0x7F {
        0 => "no error",
        1 => "result fail",
        2 => "instruction error",
        3 => "CRC error (the servo got a corrupted instruction)",
        4 => "data range error",
        5 => "data length error",
        6 => "data limit error",
        7 => "access error",
        _ => "unknown error number",
    }
}

/// The Hardware Error Status register's bits, named.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HardwareErrors(pub u8);

impl HardwareErrors {
    const NAMES: [(u8, &'static str); 5] = [
        (0x01, "input voltage"),
        (0x04, "overheating"),
        (0x08, "motor encoder"),
        (0x10, "electrical shock"),
        (0x20, "overload"),
    ];
}

impl fmt::Display for HardwareErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for (bit, name) in Self::NAMES {
            if self.0 & bit != 0 {
                write!(f, "{}{name}", if first { "" } else { ", " })?;
                first = false;
            }
        }
        if first {
            write!(f, "no known bit")?;
        }
        write!(f, " (status {:#04x})", self.0)
    }
}
