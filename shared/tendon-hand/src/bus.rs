//! The servo bus: Dynamixel Protocol 2.0 through the `dynamixel2` crate (packet framing, byte
//! stuffing, CRC-16), with our own deadlines (the crate's default waits 34 ms per reply) and
//! errors that say which servo failed and how. Sync reads call back per reply and sync writes
//! take an iterator, so neither allocates.

use crate::control_table::{HARDWARE_ERROR_STATUS, HardwareErrors, status_error_name};
use dynamixel2::instructions::{SyncWriteData, instruction_id, packet_id};
use dynamixel2::{Bus, InvalidMessage, ReadError, TransferError, WriteError};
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
}

impl ServoBus {
    /// Opens `port` (8N1, raw) with buffers sized for a sync write to `servos` servos.
    pub fn open(port: &Path, baud_rate: u32, servos: usize) -> std::io::Result<Self> {
        // Header, address, length, then id + 4 bytes per servo; doubled for byte stuffing.
        let write_len = 2 * (14 + 5 * servos);
        let bus = Bus::open_with_buffers(port, baud_rate, vec![0; 1024], vec![0; write_len])?;
        Ok(Self { bus })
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
        self.bus
            .write_instruction(
                packet_id::BROADCAST,
                instruction_id::SYNC_READ,
                4 + ids.len(),
                |params| {
                    params[0..2].copy_from_slice(&address.to_le_bytes());
                    params[2..4].copy_from_slice(&count.to_le_bytes());
                    params[4..].copy_from_slice(ids);
                },
            )
            .map_err(BusError::Write)?;
        let mut alert = None;
        for (k, &id) in ids.iter().enumerate() {
            let fault = match self.bus.read_status_response_deadline(deadline) {
                Ok(reply) if reply.packet_id() != id => {
                    let actual = reply.packet_id();
                    Some(if ids[k + 1..].contains(&actual) {
                        ServoFault::Skipped { next: actual }
                    } else {
                        ServoFault::WrongId { actual }
                    })
                }
                Ok(reply) if reply.parameters().len() != usize::from(count) => {
                    Some(ServoFault::Malformed(format!(
                        "{} data bytes, {count} asked for",
                        reply.parameters().len()
                    )))
                }
                Ok(reply) => {
                    if reply.alert() && alert.is_none() {
                        alert = Some(id);
                    }
                    on_reply(k, reply.parameters());
                    None
                }
                Err(e) => Some(fault_of(e, started)),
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
        let started = Instant::now();
        self.bus
            .write_instruction(id, instruction_id::WRITE, 3, |params| {
                params[0..2].copy_from_slice(&address.to_le_bytes());
                params[2] = value;
            })
            .map_err(BusError::Write)?;
        self.bus
            .read_status_response_deadline(started + STARTUP_REPLY)
            .map(drop)
            .map_err(|e| BusError::Servo {
                id,
                fault: fault_of(e, started),
            })
    }

    /// One byte from one servo.
    pub fn read_u8(&mut self, id: u8, address: u16) -> Result<u8, BusError> {
        let started = Instant::now();
        let servo = |fault| BusError::Servo { id, fault };
        let reply = self.bus.read_u8(id, address).map_err(|e| match e {
            TransferError::WriteError(e) => BusError::Write(e),
            TransferError::ReadError(e) => servo(fault_of(e, started)),
        })?;
        Ok(reply.data)
    }
}

fn fault_of(e: ReadError, started: Instant) -> ServoFault {
    match e {
        ReadError::Io(e) if e.kind() == std::io::ErrorKind::TimedOut => ServoFault::Silent {
            waited_us: started.elapsed().as_micros() as u64,
        },
        ReadError::Io(e) => ServoFault::Io(e),
        ReadError::InvalidMessage(InvalidMessage::InvalidChecksum(c)) => ServoFault::BadCrc {
            sent: c.message,
            computed: c.computed,
        },
        ReadError::InvalidMessage(InvalidMessage::InvalidPacketId(p)) => {
            ServoFault::WrongId { actual: p.actual }
        }
        ReadError::MotorError(e) => ServoFault::Refused { raw: e.raw },
        other => ServoFault::Malformed(other.to_string()),
    }
}
