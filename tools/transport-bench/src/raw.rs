//! (b) iceoryx2 used directly, with the settings our typed layer applies: safe overflow,
//! history / buffer from [`QOS`], `DiscardData`, static allocation of `initial_max_slice_len`, one
//! loan. The paired event service exists only in blocking mode: a raw user who polls would not
//! pay for `notify()` (our layer always notifies; the send-call column shows what that costs).
//!
//! Generic over the service type: `raw` runs on the stock `ipc::Service` (the bar's baseline,
//! whose loans allocate), `rawstation` on the station's service type, which differs only in where
//! a loan's bookkeeping lives. Between them they split our layer's cost into its two parts.

use crate::transport::{Arrival, Job, Kind, Mode, QOS, Receiver, Sender, StampHeader, WAIT, iox};
use anyhow::Result;
use core::mem::MaybeUninit;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use station_rt::monotonic_ns;
use std::sync::atomic::{Ordering, compiler_fence};

fn open_service<S: Service>(
    node: &Node<S>,
    job: &Job,
    kind: Kind,
) -> Result<PortFactory<S, [u8], StampHeader>> {
    node.service_builder(&ServiceName::new(&job.lane_name(kind)).map_err(iox("service name"))?)
        .publish_subscribe::<[u8]>()
        .user_header::<StampHeader>()
        .enable_safe_overflow(true)
        .history_size(QOS.history)
        .subscriber_max_buffer_size(QOS.buffer)
        .subscriber_max_borrowed_samples(QOS.buffer.max(1))
        .max_subscribers(QOS.max_subscribers)
        .max_publishers(QOS.max_publishers)
        .open_or_create()
        .map_err(iox("open service"))
}

fn open_event<S: Service>(
    node: &Node<S>,
    job: &Job,
    kind: Kind,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<S>> {
    node.service_builder(
        &ServiceName::new(&format!("{}/event", job.lane_name(kind))).map_err(iox("event name"))?,
    )
    .event()
    .max_notifiers(QOS.max_publishers)
    .max_listeners(QOS.max_subscribers)
    .open_or_create()
    .map_err(iox("open event service"))
}

pub struct RawSender<S: Service> {
    publisher: Publisher<S, [u8], StampHeader>,
    notifier: Option<Notifier<S>>,
    len: usize,
}

impl<S: Service> RawSender<S> {
    /// `kind` names the lane: [`Kind::Raw`] or [`Kind::RawStation`].
    pub fn open(node: &Node<S>, job: &Job, kind: Kind) -> Result<Self> {
        let publisher = open_service(node, job, kind)?
            .publisher_builder()
            .initial_max_slice_len(job.payload)
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .max_loaned_samples(1)
            .create()
            .map_err(iox("create publisher"))?;
        let notifier = match job.mode {
            Mode::Blocking => Some(
                open_event(node, job, kind)?
                    .notifier_builder()
                    .create()
                    .map_err(iox("create notifier"))?,
            ),
            Mode::Busy => None,
        };
        Ok(Self {
            publisher,
            notifier,
            len: job.payload,
        })
    }
}

impl<S: Service> Sender for RawSender<S> {
    fn send(&mut self, seq: u64, flags: u64) -> Result<u64> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(self.len)
            .map_err(iox("loan"))?;
        sample.payload_mut().fill(MaybeUninit::new(seq as u8));
        let header = sample.user_header_mut();
        header.seq = seq;
        header.flags = flags;
        compiler_fence(Ordering::SeqCst);
        let stamp = monotonic_ns();
        header.send_ns = stamp;
        // SAFETY: every payload byte was written by the fill above.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(iox("send"))?;
        if let Some(notifier) = &self.notifier {
            notifier.notify().map_err(iox("notify"))?;
        }
        Ok(stamp)
    }
}

pub struct RawReceiver<S: Service> {
    subscriber: Subscriber<S, [u8], StampHeader>,
    listener: Option<Listener<S>>,
}

impl<S: Service> RawReceiver<S> {
    pub fn open(node: &Node<S>, job: &Job, kind: Kind) -> Result<Self> {
        let subscriber = open_service(node, job, kind)?
            .subscriber_builder()
            .create()
            .map_err(iox("create subscriber"))?;
        let listener = match job.mode {
            Mode::Blocking => Some(
                open_event(node, job, kind)?
                    .listener_builder()
                    .create()
                    .map_err(iox("create listener"))?,
            ),
            Mode::Busy => None,
        };
        Ok(Self {
            subscriber,
            listener,
        })
    }

    fn take(&self) -> Result<Option<Arrival>> {
        Ok(self
            .subscriber
            .receive()
            .map_err(iox("receive"))?
            .map(|sample| {
                let recv_ns = monotonic_ns();
                Arrival {
                    header: *sample.user_header(),
                    recv_ns,
                }
            }))
    }
}

impl<S: Service> Receiver for RawReceiver<S> {
    fn poll(&mut self) -> Result<Option<Arrival>> {
        self.take()
    }

    fn recv(&mut self) -> Result<Option<Arrival>> {
        if let Some(a) = self.take()? {
            return Ok(Some(a));
        }
        if let Some(listener) = &self.listener {
            // A wake-up may report zero events or be cut by a signal: just look again.
            let _ = listener.timed_wait(|_| {}, WAIT);
            return self.take();
        }
        Ok(None)
    }
}
