//! A fake servo bus on a pseudo-terminal, for tests in this and other crates (and a test that
//! starts a whole station against it): a thread answers on the pty's master as Dynamixel XM430s
//! on one bus would (ping, read, write, sync read, sync write; status packets with byte stuffing
//! and CRC; error numbers, the alert bit and Hardware Error Status), moves each servo toward its
//! goal while its torque is on, and logs every instruction. The driver opens the pty's other end
//! by its path, as it would open `/dev/ttyUSB0`.
//!
//! ```no_run
//! use tendon_hand::fake::{FakeBusConfig, FakeServoBus};
//! use tendon_hand::HandModel;
//! let model = HandModel::load("configs/hands/tendon_hand/tendon_hand.toml".as_ref()).unwrap();
//! let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
//! // [service.hand] backend = "tendon", port = bus.port_path(), hand_file = ...
//! bus.with_servo(5, |s| s.silent = true); // servo 5 stops answering
//! bus.stop();
//! ```

mod packet;
mod servo;

pub use packet::{Instruction, crc16};
pub use servo::{FakeServo, MODEL_XM430_W350};

use crate::hand_file::HandModel;
use nix::fcntl::OFlag;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::pty::{PtyMaster, grantpt, posix_openpt, ptsname_r, unlockpt};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use packet::{BROADCAST_ID, Parsed, parse_instruction, status_packet};
use std::fs::File;
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

const PING: u8 = 0x01;
const READ: u8 = 0x02;
const WRITE: u8 = 0x03;
const SYNC_READ: u8 = 0x82;
const SYNC_WRITE: u8 = 0x83;
const INSTRUCTION_ERROR: u8 = 2;
/// The log keeps this many instructions (a station test runs minutes at hundreds of cycles a
/// second); later ones are counted.
pub const MAX_LOGGED: usize = 200_000;

#[derive(Debug, Clone)]
pub struct FakeBusConfig {
    /// The servos on the bus: id and starting position (counts).
    pub servos: Vec<(u8, i32)>,
    /// How fast each motor reaches its goal, counts per second.
    pub speed_counts_s: f64,
}

impl FakeBusConfig {
    /// The servos of a hand file, each at its calibrated zero (the hand at its zero pose).
    pub fn at_zero(model: &HandModel) -> Self {
        Self {
            servos: model.servos.iter().map(|s| (s.id, s.zero_count)).collect(),
            // About 15 rad/s at the servo: a finger crosses its range in a fraction of a second.
            speed_counts_s: 10_000.0,
        }
    }
}

/// One instruction the bus saw.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent {
    Ping {
        id: u8,
    },
    Read {
        id: u8,
        address: u16,
        len: u16,
    },
    Write {
        id: u8,
        address: u16,
        data: Vec<u8>,
    },
    SyncRead {
        address: u16,
        len: u16,
        ids: Vec<u8>,
    },
    SyncWrite {
        address: u16,
        writes: Vec<(u8, Vec<u8>)>,
    },
    /// An instruction packet with a bad CRC (ignored, as a servo does).
    BadCrc,
    Unknown {
        instruction: u8,
    },
}

#[derive(Debug, Default)]
pub struct BusLog {
    pub events: Vec<BusEvent>,
    /// Instructions past [`MAX_LOGGED`].
    pub dropped: u64,
}

struct Shared {
    stop: AtomicBool,
    servos: Mutex<Vec<FakeServo>>,
    log: Mutex<BusLog>,
}

pub struct FakeServoBus {
    path: PathBuf,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A test that panicked while holding the lock has failed already; its data is still good.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl FakeServoBus {
    /// Opens a pseudo-terminal and answers on it until [`Self::stop`] or drop.
    pub fn start(config: FakeBusConfig) -> std::io::Result<Self> {
        let master = posix_openpt(OFlag::O_RDWR | OFlag::O_NOCTTY)?;
        grantpt(&master)?;
        unlockpt(&master)?;
        let path = PathBuf::from(ptsname_r(&master)?);
        // Raw from the start, and kept open here: the line settings hold while the driver is
        // away (a service restart), and the master never reads a hang-up.
        let slave = File::options().read(true).write(true).open(&path)?;
        let mut termios = tcgetattr(slave.as_fd())?;
        cfmakeraw(&mut termios);
        tcsetattr(slave.as_fd(), SetArg::TCSANOW, &termios)?;
        let servos = config
            .servos
            .iter()
            .map(|&(id, count)| FakeServo::new(id, count, config.speed_counts_s))
            .collect();
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            servos: Mutex::new(servos),
            log: Mutex::new(BusLog::default()),
        });
        let thread = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("fake-servo-bus".into())
                .spawn(move || serve(master, slave, &shared))?
        };
        Ok(Self {
            path,
            shared,
            thread: Some(thread),
        })
    }

    /// The pty the driver opens (`/dev/pts/N`): the station file's `port`.
    pub fn port_path(&self) -> &Path {
        &self.path
    }

    /// A copy of servo `id` as it is now.
    ///
    /// # Panics
    /// If there is no such servo on the bus (a test's mistake).
    pub fn servo(&self, id: u8) -> FakeServo {
        self.with_servo(id, |s| s.clone())
    }

    /// Changes servo `id` (faults, positions) between two instructions.
    ///
    /// # Panics
    /// If there is no such servo on the bus (a test's mistake).
    pub fn with_servo<R>(&self, id: u8, f: impl FnOnce(&mut FakeServo) -> R) -> R {
        let mut servos = lock(&self.shared.servos);
        let servo = servos
            .iter_mut()
            .find(|s| s.id == id)
            .unwrap_or_else(|| panic!("no servo {id} on the fake bus"));
        f(servo)
    }

    pub fn servos(&self) -> Vec<FakeServo> {
        lock(&self.shared.servos).clone()
    }

    /// The instructions so far.
    pub fn events(&self) -> Vec<BusEvent> {
        lock(&self.shared.log).events.clone()
    }

    /// Stops answering and closes the pty.
    pub fn stop(mut self) {
        self.stop_thread();
    }

    fn stop_thread(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FakeServoBus {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

fn serve(master: PtyMaster, _slave: File, shared: &Shared) {
    let mut inbox: Vec<u8> = Vec::with_capacity(4096);
    let mut chunk = [0u8; 4096];
    let mut reply = Vec::with_capacity(4096);
    let mut last = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let mut fds = [PollFd::new(master.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(10u16)) {
            Ok(0) | Err(nix::errno::Errno::EINTR) => continue,
            Ok(_) => {}
            Err(_) => return,
        }
        let n = match nix::unistd::read(&master, &mut chunk) {
            Ok(n) => n,
            Err(nix::errno::Errno::EAGAIN | nix::errno::Errno::EINTR) => continue,
            // EIO: no one has the other end open (we do, so this is the end).
            Err(_) => return,
        };
        inbox.extend_from_slice(&chunk[..n]);
        loop {
            match parse_instruction(&inbox) {
                Parsed::Incomplete => break,
                Parsed::Garbage(k) => {
                    inbox.drain(..k);
                }
                Parsed::BadCrc(k) => {
                    inbox.drain(..k);
                    record(shared, BusEvent::BadCrc);
                }
                Parsed::Packet(instruction, k) => {
                    inbox.drain(..k);
                    let now = Instant::now();
                    let mut servos = lock(&shared.servos);
                    for s in servos.iter_mut() {
                        s.advance((now - last).as_secs_f64());
                    }
                    last = now;
                    reply.clear();
                    let event = answer(&instruction, &mut servos, &mut reply);
                    drop(servos);
                    record(shared, event);
                    if !reply.is_empty() && write_all(&master, &reply).is_err() {
                        return;
                    }
                }
            }
        }
    }
}

fn write_all(master: &PtyMaster, mut bytes: &[u8]) -> nix::Result<()> {
    while !bytes.is_empty() {
        match nix::unistd::write(master, bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(nix::errno::Errno::EINTR | nix::errno::Errno::EAGAIN) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

fn record(shared: &Shared, event: BusEvent) {
    let mut log = lock(&shared.log);
    if log.events.len() < MAX_LOGGED {
        log.events.push(event);
    } else {
        log.dropped += 1;
    }
}

fn u16_at(p: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([p[i], p[i + 1]])
}

/// A status packet from `servo` unless it is silent, with its faults applied.
fn reply_from(servo: &mut FakeServo, error: u8, params: &[u8], out: &mut Vec<u8>) {
    if servo.silent {
        return;
    }
    let corrupt = servo.corrupt_replies > 0;
    servo.corrupt_replies = servo.corrupt_replies.saturating_sub(1);
    status_packet(servo.id, servo.error_byte() | error, params, corrupt, out);
}

fn answer(ins: &Instruction, servos: &mut [FakeServo], out: &mut Vec<u8>) -> BusEvent {
    let p = &ins.params;
    let find = |servos: &mut [FakeServo], id: u8| servos.iter().position(|s| s.id == id);
    match ins.instruction {
        PING => {
            if let Some(k) = find(servos, ins.id) {
                let model = MODEL_XM430_W350.to_le_bytes();
                reply_from(&mut servos[k], 0, &[model[0], model[1], 46], out);
            }
            BusEvent::Ping { id: ins.id }
        }
        READ if p.len() == 4 => {
            let (address, len) = (u16_at(p, 0), u16_at(p, 2));
            if let Some(k) = find(servos, ins.id) {
                match servos[k].read(address, len) {
                    Ok(data) => reply_from(&mut servos[k], 0, &data, out),
                    Err(e) => reply_from(&mut servos[k], e, &[], out),
                }
            }
            BusEvent::Read {
                id: ins.id,
                address,
                len,
            }
        }
        WRITE if p.len() > 2 => {
            let address = u16_at(p, 0);
            if let Some(k) = find(servos, ins.id).filter(|&k| !servos[k].silent) {
                let error = servos[k].write(address, &p[2..]).err().unwrap_or(0);
                if ins.id != BROADCAST_ID {
                    reply_from(&mut servos[k], error, &[], out);
                }
            }
            BusEvent::Write {
                id: ins.id,
                address,
                data: p[2..].to_vec(),
            }
        }
        SYNC_READ if p.len() >= 4 => {
            let (address, len) = (u16_at(p, 0), u16_at(p, 2));
            let ids = p[4..].to_vec();
            // Each servo answers in the order of the list.
            for &id in &ids {
                if let Some(k) = find(servos, id) {
                    match servos[k].read(address, len) {
                        Ok(data) => reply_from(&mut servos[k], 0, &data, out),
                        Err(e) => reply_from(&mut servos[k], e, &[], out),
                    }
                }
            }
            BusEvent::SyncRead { address, len, ids }
        }
        SYNC_WRITE if p.len() >= 4 => {
            let (address, len) = (u16_at(p, 0), usize::from(u16_at(p, 2)));
            let writes: Vec<(u8, Vec<u8>)> = p[4..]
                .chunks(1 + len)
                .filter(|c| c.len() == 1 + len)
                .map(|c| (c[0], c[1..].to_vec()))
                .collect();
            // No status packets to a sync write; a refused write is simply not done, and a
            // silent servo (no power, no cable) hears nothing.
            for (id, data) in &writes {
                if let Some(k) = find(servos, *id).filter(|&k| !servos[k].silent) {
                    let _ = servos[k].write(address, data);
                }
            }
            BusEvent::SyncWrite { address, writes }
        }
        other => {
            if let Some(k) = find(servos, ins.id) {
                reply_from(&mut servos[k], INSTRUCTION_ERROR, &[], out);
            }
            BusEvent::Unknown { instruction: other }
        }
    }
}
