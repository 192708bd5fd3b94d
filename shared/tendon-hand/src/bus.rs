//! The servo bus: Dynamixel Protocol 2.0. The `dynamixel2` crate opens the port and writes the
//! instructions (framing, byte stuffing, CRC-16); status packets are read here, on a clone of
//! its port, with our own deadlines (the crate's default waits 34 ms per reply) and errors that
//! say which servo failed and how. Sync reads call back per reply and sync writes take an
//! iterator: neither allocates.
//!
//! Why not the crate's reader: dynamixel2 0.9.1 un-stuffs `FF FF FF FD FD` wrongly (its matcher
//! restarts after a third `FF` without counting it as a first), so a servo reporting a velocity
//! of -1 and a position whose low byte is `FD` arrives one byte long. Its CRC table is used.

use crate::control_table::{HARDWARE_ERROR_STATUS, HardwareErrors, status_error_name};
use dynamixel2::checksum::calculate_checksum;
use dynamixel2::instructions::{SyncWriteData, instruction_id, packet_id};
use dynamixel2::serial2::SerialPort;
use dynamixel2::{Bus, WriteError};
use std::path::Path;
use std::time::{Duration, Instant};

/// What one servo did wrong.
#[derive(Debug, thiserror::Error)]
pub enum ServoFault {
    #[error("no status packet within {waited_us} us (it stopped answering: power, cable, id?)")]
    Silent { waited_us: u64 },
    #[error("no status packet (servo {next}, after it in the sync read, answered instead)")]
    Skipped { next: u8 },
    #[error("status packet from servo {actual} where this one was due")]
    WrongId { actual: u8 },
    #[error("status packet with a bad CRC (packet says {sent:#06x}, bytes give {computed:#06x})")]
    BadCrc { sent: u16, computed: u16 },
    #[error("refused the instruction: {} (error byte {raw:#04x})", status_error_name(*raw))]
    Refused { raw: u8 },
    #[error("hardware error: {0}; the servo turned its torque off (power-cycle or reboot it)")]
    Hardware(HardwareErrors),
    #[error("malformed status packet: {0}")]
    Malformed(String),
    #[error("reading its status packet: {0}")]
    Io(std::io::Error),
}

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("servo {id}: {fault}")]
    Servo { id: u8, fault: ServoFault },
    #[error("writing an instruction: {0}")]
    Write(WriteError),
}

/// How long a single-servo exchange at start-up may take.
const STARTUP_REPLY: Duration = Duration::from_millis(100);

pub struct ServoBus {
    bus: Bus<Vec<u8>, Vec<u8>>,
    replies: StatusReader,
}

impl ServoBus {
    /// Opens `port` (8N1, raw) with buffers sized for a sync write to `servos` servos.
    pub fn open(port: &Path, baud_rate: u32, servos: usize) -> std::io::Result<Self> {
        // Header, address, length, then id + 4 bytes per servo; doubled for byte stuffing.
        let write_len = 2 * (14 + 5 * servos);
        let bus = Bus::open_with_buffers(port, baud_rate, vec![0; 16], vec![0; write_len])?;
        let replies = StatusReader::new(bus.serial_port().try_clone()?);
        Ok(Self { bus, replies })
    }

    /// Sends an instruction; the replies to an earlier one are dropped (the crate discards the
    /// port's input before it writes).
    fn send(
        &mut self,
        id: u8,
        instruction: u8,
        params: usize,
        encode: impl FnOnce(&mut [u8]),
    ) -> Result<(), BusError> {
        self.replies.clear();
        self.bus
            .write_instruction(id, instruction, params, encode)
            .map_err(BusError::Write)
    }

    /// Sync read of `count` bytes at `address` from each of `ids`; `on_reply(k, bytes)` for
    /// `ids[k]`'s reply, in order. Every reply must arrive by `deadline`. A reply with the alert
    /// bit set is followed by a read of that servo's Hardware Error Status, returned as the error.
    pub fn sync_read(
        &mut self,
        ids: &[u8],
        address: u16,
        count: u16,
        deadline: Instant,
        mut on_reply: impl FnMut(usize, &[u8]),
    ) -> Result<(), BusError> {
        let started = Instant::now();
        self.send(
            packet_id::BROADCAST,
            instruction_id::SYNC_READ,
            4 + ids.len(),
            |params| {
                params[0..2].copy_from_slice(&address.to_le_bytes());
                params[2..4].copy_from_slice(&count.to_le_bytes());
                params[4..].copy_from_slice(ids);
            },
        )?;
        let mut alert = None;
        for (k, &id) in ids.iter().enumerate() {
            let fault = match self.replies.next(deadline, started) {
                Ok(reply) if reply.id != id => Some(if ids[k + 1..].contains(&reply.id) {
                    ServoFault::Skipped { next: reply.id }
                } else {
                    ServoFault::WrongId { actual: reply.id }
                }),
                Ok(reply) if reply.error & 0x7F != 0 => {
                    Some(ServoFault::Refused { raw: reply.error })
                }
                Ok(reply) if reply.params.len() != usize::from(count) => {
                    Some(ServoFault::Malformed(format!(
                        "{} data bytes, {count} asked for",
                        reply.params.len()
                    )))
                }
                Ok(reply) => {
                    if reply.error & ALERT != 0 && alert.is_none() {
                        alert = Some(id);
                    }
                    on_reply(k, reply.params);
                    None
                }
                Err(fault) => Some(fault),
            };
            if let Some(fault) = fault {
                return Err(BusError::Servo { id, fault });
            }
        }
        match alert {
            Some(id) => Err(BusError::Servo {
                id,
                fault: ServoFault::Hardware(HardwareErrors(
                    self.read_u8(id, HARDWARE_ERROR_STATUS)?,
                )),
            }),
            None => Ok(()),
        }
    }

    /// Sync write of `N` bytes at `address` to each of `ids`, `data(k)` for `ids[k]`. Servos do
    /// not answer a sync write.
    pub fn sync_write<const N: usize>(
        &mut self,
        ids: &[u8],
        address: u16,
        data: impl Fn(usize) -> [u8; N],
    ) -> Result<(), BusError> {
        let writes = ids.iter().enumerate().map(|(k, &motor_id)| SyncWriteData {
            motor_id,
            data: data(k),
        });
        self.bus
            .sync_write(address, N as u16, writes)
            .map_err(BusError::Write)
    }

    /// One byte to one servo, which answers.
    pub fn write_u8(&mut self, id: u8, address: u16, value: u8) -> Result<(), BusError> {
        self.single(
            id,
            instruction_id::WRITE,
            &[address.to_le_bytes()[0], address.to_le_bytes()[1], value],
            0,
        )
        .map(drop)
    }

    /// One byte from one servo.
    pub fn read_u8(&mut self, id: u8, address: u16) -> Result<u8, BusError> {
        let a = address.to_le_bytes();
        self.single(id, instruction_id::READ, &[a[0], a[1], 1, 0], 1)
    }

    /// An instruction to one servo and its reply (`want` data bytes; the first returned).
    fn single(
        &mut self,
        id: u8,
        instruction: u8,
        params: &[u8],
        want: usize,
    ) -> Result<u8, BusError> {
        let started = Instant::now();
        self.send(id, instruction, params.len(), |p| p.copy_from_slice(params))?;
        let servo = |fault| BusError::Servo { id, fault };
        let reply = self
            .replies
            .next(started + STARTUP_REPLY, started)
            .map_err(servo)?;
        if reply.id != id {
            return Err(servo(ServoFault::WrongId { actual: reply.id }));
        }
        if reply.error & 0x7F != 0 {
            return Err(servo(ServoFault::Refused { raw: reply.error }));
        }
        if reply.params.len() != want {
            let got = reply.params.len();
            return Err(servo(ServoFault::Malformed(format!(
                "{got} data bytes, {want} asked for"
            ))));
        }
        Ok(reply.params.first().copied().unwrap_or(0))
    }
}

/// The alert bit of a status packet's error byte: see Hardware Error Status.
const ALERT: u8 = 0x80;
const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
const STATUS: u8 = 0x55;

/// One status packet, its parameters un-stuffed.
struct Reply<'a> {
    id: u8,
    error: u8,
    params: &'a [u8],
}

/// Reads status packets from the bus into fixed buffers.
struct StatusReader {
    port: SerialPort,
    buf: Vec<u8>,
    len: usize,
    params: Vec<u8>,
}

impl StatusReader {
    fn new(port: SerialPort) -> Self {
        Self {
            port,
            buf: vec![0; 2048],
            len: 0,
            params: vec![0; 1024],
        }
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    /// The next status packet, by `deadline` (`started` dates a timeout's wait).
    fn next(&mut self, deadline: Instant, started: Instant) -> Result<Reply<'_>, ServoFault> {
        loop {
            // Drop bytes before a header (or the start of one at the end).
            let start = (0..self.len)
                .find(|&i| {
                    let n = HEADER.len().min(self.len - i);
                    self.buf[i..i + n] == HEADER[..n]
                })
                .unwrap_or(self.len);
            self.consume(start);
            if self.len >= 9 {
                let total = 7 + usize::from(u16::from_le_bytes([self.buf[5], self.buf[6]]));
                if total < 11 || total > self.buf.len() {
                    // Not a packet a servo sends: skip this header.
                    self.consume(1);
                    continue;
                }
                if self.len >= total {
                    return self.take(total);
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(ServoFault::Silent {
                    waited_us: (now - started).as_micros() as u64,
                });
            }
            self.port
                .set_read_timeout(deadline - now)
                .map_err(ServoFault::Io)?;
            match self.port.read(&mut self.buf[self.len..]) {
                Ok(n) => self.len += n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(ServoFault::Io(e)),
            }
        }
    }

    /// The whole packet of `total` bytes at the front: CRC, then un-stuffing.
    fn take(&mut self, total: usize) -> Result<Reply<'_>, ServoFault> {
        let sent = u16::from_le_bytes([self.buf[total - 2], self.buf[total - 1]]);
        let computed = calculate_checksum(0, &self.buf[..total - 2]);
        let (id, instruction, error) = (self.buf[4], self.buf[7], self.buf[8]);
        // Un-stuff: drop the FD the sender put after each FF FF FD it sent (matched on the
        // output, so a run of FFs of any length is handled, and a data FD after a dropped one is
        // kept).
        let mut n = 0;
        let mut after_pattern = false;
        for i in 9..total - 2 {
            let b = self.buf[i];
            if after_pattern && b == 0xFD {
                after_pattern = false;
                continue;
            }
            self.params[n] = b;
            n += 1;
            after_pattern = b == 0xFD && n >= 3 && self.params[n - 3..n - 1] == [0xFF, 0xFF];
        }
        self.consume(total);
        if sent != computed {
            return Err(ServoFault::BadCrc { sent, computed });
        }
        if instruction != STATUS {
            return Err(ServoFault::Malformed(format!(
                "instruction {instruction:#04x} where a status packet was due"
            )));
        }
        Ok(Reply {
            id,
            error,
            params: &self.params[..n],
        })
    }
}
