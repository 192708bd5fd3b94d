//! (c) A Unix domain stream socket that copies the bytes. A frame is an 8-byte length, then the
//! [`StampHeader`] (24 bytes), then the payload; the receiver reads the whole frame into its own
//! buffer before it stamps.

use crate::transport::{Arrival, Job, Kind, Mode, Receiver, Sender, StampHeader, WAIT};
use anyhow::{Context, Result};
use station_rt::monotonic_ns;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const LEN: usize = 8;
const HEADER: usize = size_of::<StampHeader>();

pub fn socket_path(root: &Path, job: &Job) -> PathBuf {
    root.join(format!(
        "{}.sock",
        job.lane_name(Kind::Uds).replace('/', "_")
    ))
}

fn put(buf: &mut [u8], at: usize, value: u64) {
    buf[at..at + 8].copy_from_slice(&value.to_ne_bytes());
}

fn get(buf: &[u8], at: usize) -> u64 {
    // Eight bytes by construction of the range.
    u64::from_ne_bytes(buf[at..at + 8].try_into().expect("8-byte range"))
}

pub struct UdsSender {
    stream: UnixStream,
    /// Prefilled once: only the header bytes change per message.
    frame: Vec<u8>,
}

impl UdsSender {
    pub fn open(root: &Path, job: &Job) -> Result<Self> {
        let path = socket_path(root, job);
        let stream =
            UnixStream::connect(&path).with_context(|| format!("connect {}", path.display()))?;
        let mut frame = vec![0xA5u8; LEN + HEADER + job.payload];
        put(&mut frame, 0, (HEADER + job.payload) as u64);
        Ok(Self { stream, frame })
    }
}

impl Sender for UdsSender {
    fn send(&mut self, seq: u64, flags: u64) -> Result<u64> {
        put(&mut self.frame, LEN, seq);
        put(&mut self.frame, LEN + 8, flags);
        let stamp = monotonic_ns();
        put(&mut self.frame, LEN + 16, stamp);
        self.stream.write_all(&self.frame).context("socket write")?;
        Ok(stamp)
    }
}

pub struct UdsReceiver {
    listener: UnixListener,
    stream: Option<UnixStream>,
    blocking: bool,
    buf: Vec<u8>,
    /// Bytes of the current frame read so far.
    filled: usize,
}

impl UdsReceiver {
    /// Binds now; accepts in [`Receiver::start`], after the parent was told to connect.
    pub fn open(root: &Path, job: &Job) -> Result<Self> {
        let path = socket_path(root, job);
        let _ = std::fs::remove_file(&path);
        let listener =
            UnixListener::bind(&path).with_context(|| format!("bind {}", path.display()))?;
        let blocking = job.mode == Mode::Blocking;
        Ok(Self {
            listener,
            stream: None,
            blocking,
            buf: vec![0; LEN + HEADER + job.payload],
            filled: 0,
        })
    }
}

impl Receiver for UdsReceiver {
    fn start(&mut self) -> Result<()> {
        // Non-blocking accept with a deadline, so a parent that never connects cannot hang us.
        self.listener.set_nonblocking(true)?;
        let until = Instant::now() + Duration::from_secs(10);
        let stream = loop {
            match self.listener.accept() {
                Ok((s, _)) => break s,
                Err(e) if e.kind() == ErrorKind::WouldBlock && Instant::now() < until => {
                    std::thread::sleep(Duration::from_micros(200))
                }
                Err(e) => return Err(e).context("accept"),
            }
        };
        if self.blocking {
            stream.set_nonblocking(false)?;
            stream.set_read_timeout(Some(WAIT))?;
        } else {
            stream.set_nonblocking(true)?;
        }
        self.stream = Some(stream);
        Ok(())
    }

    fn recv(&mut self) -> Result<Option<Arrival>> {
        let stream = self.stream.as_mut().context("recv before start")?;
        loop {
            // The length first, then the frame it announces.
            let wanted = if self.filled < LEN {
                LEN
            } else {
                LEN + get(&self.buf, 0) as usize
            };
            anyhow::ensure!(
                wanted <= self.buf.len(),
                "frame of {wanted} bytes exceeds the buffer"
            );
            // Never read past the current frame, so no bytes of the next one need carrying over.
            match stream.read(&mut self.buf[self.filled..wanted]) {
                Ok(0) => anyhow::bail!("sender closed the socket"),
                Ok(n) => {
                    self.filled += n;
                    if self.filled == wanted && wanted > LEN {
                        let recv_ns = monotonic_ns();
                        self.filled = 0;
                        let header = StampHeader {
                            seq: get(&self.buf, LEN),
                            flags: get(&self.buf, LEN + 8),
                            send_ns: get(&self.buf, LEN + 16),
                        };
                        return Ok(Some(Arrival { header, recv_ns }));
                    }
                }
                // Nothing yet: busy mode returns to spin; a frame already begun is finished first.
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    if self.filled == 0 {
                        return Ok(None);
                    }
                }
                Err(e) => return Err(e).context("socket read"),
            }
        }
    }
}
