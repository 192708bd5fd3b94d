//! One fake XM430: its control table (the registers the driver uses, with their EEPROM and
//! read-only rules), a motor that moves toward its goal at a fixed speed while the torque is on,
//! and the faults a test can give it.

use crate::control_table::{
    GOAL_CURRENT, GOAL_POSITION, HARDWARE_ERROR_STATUS, MODEL_NUMBER, OPERATING_MODE,
    PRESENT_CURRENT, PRESENT_POSITION, PRESENT_VELOCITY, RETURN_DELAY_TIME, TORQUE_ENABLE,
};

/// XM430-W350's model number.
pub const MODEL_XM430_W350: u16 = 1020;
/// The control table's size (the registers the driver uses end at 136).
const TABLE_LEN: usize = 256;
/// Status error numbers.
const ACCESS_ERROR: u8 = 7;
const DATA_LENGTH_ERROR: u8 = 5;
/// The alert bit of a status packet's error byte: see Hardware Error Status.
const ALERT: u8 = 0x80;

#[derive(Debug, Clone)]
pub struct FakeServo {
    pub id: u8,
    table: [u8; TABLE_LEN],
    /// Continuous position, counts.
    position: f64,
    /// How fast the motor reaches its goal, counts per second.
    speed_counts_s: f64,
    /// Answers nothing while set.
    pub silent: bool,
    /// Status packets still to send with a wrong CRC.
    pub corrupt_replies: u32,
    /// An error number put in every status packet's error byte while set (0: none).
    pub error_number: u8,
    /// Present Velocity as reported while set, whatever the motor does (an encoder's jitter).
    pub reported_velocity: Option<i32>,
}

impl FakeServo {
    pub fn new(id: u8, position_count: i32, speed_counts_s: f64) -> Self {
        let mut servo = Self {
            id,
            table: [0; TABLE_LEN],
            position: f64::from(position_count),
            speed_counts_s,
            silent: false,
            corrupt_replies: 0,
            error_number: 0,
            reported_velocity: None,
        };
        servo.put(MODEL_NUMBER, &MODEL_XM430_W350.to_le_bytes());
        servo.put(7, &[id]);
        // Set up as a fast bus needs it (no return delay; the factory's is 250 us), in the
        // factory's position control mode.
        servo.put(RETURN_DELAY_TIME, &[0]);
        servo.put(OPERATING_MODE, &[3]);
        servo.put(GOAL_POSITION, &position_count.to_le_bytes());
        servo.sync_present(0.0, 0.0);
        servo
    }

    fn put(&mut self, address: u16, bytes: &[u8]) {
        let a = usize::from(address);
        self.table[a..a + bytes.len()].copy_from_slice(bytes);
    }

    fn u8_at(&self, address: u16) -> u8 {
        self.table[usize::from(address)]
    }

    fn i32_at(&self, address: u16) -> i32 {
        let a = usize::from(address);
        i32::from_le_bytes([
            self.table[a],
            self.table[a + 1],
            self.table[a + 2],
            self.table[a + 3],
        ])
    }

    pub fn torque_on(&self) -> bool {
        self.u8_at(TORQUE_ENABLE) == 1
    }

    pub fn operating_mode(&self) -> u8 {
        self.u8_at(OPERATING_MODE)
    }

    pub fn goal_position(&self) -> i32 {
        self.i32_at(GOAL_POSITION)
    }

    pub fn goal_current(&self) -> u16 {
        let a = usize::from(GOAL_CURRENT);
        u16::from_le_bytes([self.table[a], self.table[a + 1]])
    }

    pub fn present_position(&self) -> i32 {
        self.i32_at(PRESENT_POSITION)
    }

    pub fn hardware_error(&self) -> u8 {
        self.u8_at(HARDWARE_ERROR_STATUS)
    }

    /// Moves the servo's output as a hand moving a finger would (torque off) or a stall would.
    pub fn set_position(&mut self, count: i32) {
        self.position = f64::from(count);
        self.sync_present(0.0, 0.0);
    }

    /// A hardware fault: the bits in Hardware Error Status, the torque off (as a servo does),
    /// and the alert bit in every status packet until reboot.
    pub fn set_hardware_error(&mut self, bits: u8) {
        self.put(HARDWARE_ERROR_STATUS, &[bits]);
        if bits != 0 {
            self.put(TORQUE_ENABLE, &[0]);
        }
    }

    /// The error byte of the next status packet.
    pub fn error_byte(&self) -> u8 {
        let alert = if self.hardware_error() != 0 { ALERT } else { 0 };
        alert | self.error_number
    }

    /// Advances the motor by `dt_s`: toward the goal at its speed while the torque is on.
    pub fn advance(&mut self, dt_s: f64) {
        if !self.torque_on() || dt_s <= 0.0 {
            self.sync_present(0.0, 0.0);
            return;
        }
        let error = f64::from(self.goal_position()) - self.position;
        let step = error.clamp(-self.speed_counts_s * dt_s, self.speed_counts_s * dt_s);
        self.position += step;
        // Current grows with the remaining error, up to the goal current.
        let limit = f64::from(self.goal_current());
        let current = (error * 0.5).clamp(-limit, limit);
        self.sync_present(step / dt_s, current);
    }

    fn sync_present(&mut self, counts_s: f64, current: f64) {
        // 4096 counts a turn; velocity in 0.229 rpm.
        let velocity = self
            .reported_velocity
            .unwrap_or((counts_s * 60.0 / 4096.0 / 0.229).round() as i32);
        self.put(PRESENT_CURRENT, &(current.round() as i16).to_le_bytes());
        self.put(PRESENT_VELOCITY, &velocity.to_le_bytes());
        self.put(
            PRESENT_POSITION,
            &(self.position.round() as i32).to_le_bytes(),
        );
    }

    /// A read of `len` bytes at `address`: the data, or the status error number.
    pub fn read(&self, address: u16, len: u16) -> Result<Vec<u8>, u8> {
        let (a, n) = (usize::from(address), usize::from(len));
        if n == 0 || a + n > TABLE_LEN {
            return Err(DATA_LENGTH_ERROR);
        }
        Ok(self.table[a..a + n].to_vec())
    }

    /// A write: refused (access error) in EEPROM while the torque is on, and on the read-only
    /// registers (hardware error status, the present values).
    pub fn write(&mut self, address: u16, data: &[u8]) -> Result<(), u8> {
        let (a, n) = (usize::from(address), data.len());
        if n == 0 || a + n > TABLE_LEN {
            return Err(DATA_LENGTH_ERROR);
        }
        let eeprom = a < usize::from(TORQUE_ENABLE);
        let read_only = |r: u16, len: usize| a < usize::from(r) + len && a + n > usize::from(r);
        if (eeprom && self.torque_on())
            || read_only(MODEL_NUMBER, 2)
            || read_only(HARDWARE_ERROR_STATUS, 1)
            || read_only(PRESENT_CURRENT, 10)
        {
            return Err(ACCESS_ERROR);
        }
        if a <= usize::from(TORQUE_ENABLE)
            && a + n > usize::from(TORQUE_ENABLE)
            && data[usize::from(TORQUE_ENABLE) - a] == 1
            && self.hardware_error() != 0
        {
            // A servo in a hardware error keeps its torque off until rebooted.
            return Err(ACCESS_ERROR);
        }
        self.table[a..a + n].copy_from_slice(data);
        Ok(())
    }
}
