//! Socket plumbing shared by the client and the fake server: waiting with sub-millisecond
//! timeouts, and splitting the TCP byte stream into whole command messages.

use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::os::fd::AsFd;
use std::time::{Duration, Instant};

use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;

use crate::wire::COMMAND_HEADER_SIZE;

/// Waits until `socket` is readable or `timeout` passes; `Ok(false)` on timeout. ppoll rather
/// than poll because poll's millisecond timeout is as long as a whole control tick.
pub(crate) fn wait_readable(socket: &impl AsFd, timeout: Duration) -> io::Result<bool> {
    let mut fds = [PollFd::new(socket.as_fd(), PollFlags::POLLIN)];
    match ppoll(&mut fds, Some(TimeSpec::from_duration(timeout)), None) {
        Ok(ready) => Ok(ready > 0),
        // A signal is not an error for the caller; it re-checks its deadline.
        Err(nix::errno::Errno::EINTR) => Ok(false),
        Err(errno) => Err(io::Error::from(errno)),
    }
}

pub(crate) fn remaining(deadline: Instant) -> Duration {
    deadline.saturating_duration_since(Instant::now())
}

/// One complete TCP message: the raw header fields and all its bytes (header included).
#[derive(Debug, Clone)]
pub(crate) struct RawMessage {
    pub(crate) raw_command: u32,
    pub(crate) command_id: u32,
    pub(crate) bytes: Vec<u8>,
}

/// Errors of the message stream itself (not of a message's content).
#[derive(Debug, thiserror::Error)]
pub enum CommandChannelError {
    #[error("TCP {what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("TCP message header says size {size}, less than the 12-byte header itself")]
    SizeBelowHeader { size: u32 },
    #[error("TCP connection closed by peer")]
    Closed,
}

/// A non-blocking TCP stream with an inbox that collects bytes until whole messages are there.
/// Reading when nothing is pending is one failed `recv`, cheap enough to do every tick.
pub(crate) struct MessageStream {
    stream: TcpStream,
    inbox: Vec<u8>,
}

impl MessageStream {
    pub(crate) fn new(stream: TcpStream) -> io::Result<Self> {
        stream.set_nonblocking(true)?;
        stream.set_nodelay(true)?;
        Ok(Self {
            stream,
            // Responses are tens of bytes; this capacity means no growth in normal use.
            inbox: Vec::with_capacity(4096),
        })
    }

    pub(crate) fn stream(&self) -> &TcpStream {
        &self.stream
    }

    /// Writes a whole message. The messages are tiny, so the send buffer is never full for long.
    pub(crate) fn send(&mut self, bytes: &[u8]) -> Result<(), CommandChannelError> {
        let mut written = 0;
        while written < bytes.len() {
            match self.stream.write(&bytes[written..]) {
                Ok(0) => return Err(CommandChannelError::Closed),
                Ok(n) => written += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_micros(100));
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                // The peer has hung up: a send after its close is answered by a reset.
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset
                    ) =>
                {
                    return Err(CommandChannelError::Closed);
                }
                Err(source) => {
                    return Err(CommandChannelError::Io {
                        what: "send",
                        source,
                    });
                }
            }
        }
        Ok(())
    }

    /// Reads whatever has arrived without blocking. `Closed` when the peer has hung up.
    pub(crate) fn read_available(&mut self) -> Result<(), CommandChannelError> {
        let mut chunk = [0u8; 1024];
        loop {
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(CommandChannelError::Closed),
                Ok(n) => self.inbox.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(CommandChannelError::Io {
                        what: "receive",
                        source,
                    });
                }
            }
        }
    }

    /// Takes the next complete message out of the inbox, if one is there.
    pub(crate) fn pop_message(&mut self) -> Result<Option<RawMessage>, CommandChannelError> {
        if self.inbox.len() < COMMAND_HEADER_SIZE {
            return Ok(None);
        }
        let word = |at: usize| {
            let mut b = [0u8; 4];
            b.copy_from_slice(&self.inbox[at..at + 4]);
            u32::from_le_bytes(b)
        };
        let (raw_command, command_id, size) = (word(0), word(4), word(8));
        if (size as usize) < COMMAND_HEADER_SIZE {
            // The stream cannot be re-synchronised after this; libfranka gives up too.
            return Err(CommandChannelError::SizeBelowHeader { size });
        }
        if self.inbox.len() < size as usize {
            return Ok(None);
        }
        let bytes: Vec<u8> = self.inbox.drain(..size as usize).collect();
        Ok(Some(RawMessage {
            raw_command,
            command_id,
            bytes,
        }))
    }

    pub(crate) fn shutdown(&self) {
        // Best effort: the peer may already be gone, which is what shutting down wants anyway.
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}
