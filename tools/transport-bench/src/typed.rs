//! (a) Our typed layer: station_ipc's SlicePublisher / SliceSubscriber.

use crate::transport::{Arrival, Job, Kind, Mode, QOS, Receiver, Sender, StampHeader, WAIT};
use anyhow::Result;
use station_ipc::{Ipc, SlicePublisher, SliceSubscriber};
use station_msgs::Topic;
use station_rt::monotonic_ns;
use std::sync::atomic::{Ordering, compiler_fence};

fn topic(job: &Job) -> Topic<[u8], StampHeader> {
    Topic::new(job.lane_name(Kind::Typed), QOS)
}

pub struct TypedSender {
    publisher: SlicePublisher<StampHeader>,
    len: usize,
}

impl TypedSender {
    pub fn open(ipc: &Ipc, job: &Job) -> Result<Self> {
        Ok(Self {
            publisher: ipc.slice_publisher(&topic(job), job.payload)?,
            len: job.payload,
        })
    }
}

impl Sender for TypedSender {
    fn send(&mut self, seq: u64, flags: u64) -> Result<u64> {
        let mut loan = self.publisher.loan(self.len)?;
        loan.payload_mut().fill(seq as u8);
        let header = loan.header_mut();
        header.seq = seq;
        header.flags = flags;
        // The stamp must follow the payload writes, or the copy would not be inside the latency.
        compiler_fence(Ordering::SeqCst);
        let stamp = monotonic_ns();
        header.send_ns = stamp;
        loan.send()?;
        Ok(stamp)
    }
}

pub struct TypedReceiver {
    subscriber: SliceSubscriber<StampHeader>,
    blocking: bool,
}

impl TypedReceiver {
    pub fn open(ipc: &Ipc, job: &Job) -> Result<Self> {
        let blocking = job.mode == Mode::Blocking;
        let topic = topic(job);
        let subscriber = if blocking {
            ipc.waiting_slice_subscriber(&topic)?
        } else {
            ipc.slice_subscriber(&topic)?
        };
        Ok(Self {
            subscriber,
            blocking,
        })
    }

    fn take(&self) -> Result<Option<Arrival>> {
        Ok(self.subscriber.receive()?.map(|sample| {
            let recv_ns = monotonic_ns();
            // Read in place: only the header is touched, the payload stays in shared memory.
            Arrival {
                header: *sample.user_header(),
                recv_ns,
            }
        }))
    }
}

impl Receiver for TypedReceiver {
    fn poll(&mut self) -> Result<Option<Arrival>> {
        self.take()
    }

    fn recv(&mut self) -> Result<Option<Arrival>> {
        if let Some(a) = self.take()? {
            return Ok(Some(a));
        }
        if self.blocking {
            // Notified, timed out or interrupted: in every case look again; the caller checks
            // its deadline and the shutdown flag when nothing came.
            let _ = self.subscriber.wait(WAIT);
            return self.take();
        }
        Ok(None)
    }
}
