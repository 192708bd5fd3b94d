//! Typed publishers and subscribers opened from a topic descriptor.

use crate::{Ipc, IpcError, Transport};
use core::fmt::Debug;
use core::mem::MaybeUninit;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use station_msgs::Topic;
use std::cell::Cell;
use std::time::Duration;

type RawPublisher<T, H> = iceoryx2::port::publisher::Publisher<Transport, T, H>;
type RawSubscriber<T, H> = iceoryx2::port::subscriber::Subscriber<Transport, T, H>;

fn topic_err(topic: &str, what: &str, e: impl Debug) -> IpcError {
    IpcError::Topic {
        topic: topic.to_string(),
        message: format!("{what}: {e:?}"),
    }
}

type PubSubBuilder<T, H> = iceoryx2::service::builder::publish_subscribe::Builder<T, H, Transport>;

/// Applies a topic's sizing with safe overflow, so a full reader queue drops its oldest sample
/// instead of blocking the writer.
fn configure<T, H>(builder: PubSubBuilder<T, H>, topic: &Topic<T, H>) -> PubSubBuilder<T, H>
where
    T: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
{
    let qos = topic.qos();
    builder
        .enable_safe_overflow(true)
        .history_size(qos.history)
        .subscriber_max_buffer_size(topic.deep_buffer())
        .subscriber_max_borrowed_samples(qos.buffer.max(1))
        .max_subscribers(qos.max_subscribers)
        .max_publishers(qos.max_publishers)
}

fn service_name<T: ?Sized, H>(topic: &Topic<T, H>) -> Result<ServiceName, IpcError> {
    ServiceName::new(topic.name()).map_err(|e| topic_err(topic.name(), "invalid service name", e))
}

// iceoryx2 opens fixed-size and slice services through two different impls, hence two functions.
fn open_service<T: Debug + ZeroCopySend>(
    ipc: &Ipc,
    topic: &Topic<T>,
) -> Result<PortFactory<Transport, T, ()>, IpcError> {
    let builder = ipc
        .node()
        .service_builder(&service_name(topic)?)
        .publish_subscribe::<T>();
    configure(builder, topic)
        .open_or_create()
        .map_err(|e| topic_err(topic.name(), "cannot open service", e))
}

fn open_slice_service<H: Debug + ZeroCopySend>(
    ipc: &Ipc,
    topic: &Topic<[u8], H>,
) -> Result<PortFactory<Transport, [u8], H>, IpcError> {
    let builder = ipc
        .node()
        .service_builder(&service_name(topic)?)
        .publish_subscribe::<[u8]>()
        .user_header::<H>();
    configure(builder, topic)
        .open_or_create()
        .map_err(|e| topic_err(topic.name(), "cannot open service", e))
}

fn open_event<T: ?Sized, H>(
    ipc: &Ipc,
    topic: &Topic<T, H>,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Transport>, IpcError> {
    let event_name = topic.event_name();
    let name = ServiceName::new(&event_name)
        .map_err(|e| topic_err(&event_name, "invalid service name", e))?;
    let qos = topic.qos();
    ipc.node()
        .service_builder(&name)
        .event()
        .max_notifiers(qos.max_publishers)
        .max_listeners(qos.max_subscribers)
        .open_or_create()
        .map_err(|e| topic_err(&event_name, "cannot open event service", e))
}

/// Why a sample was not published. `Copy` and allocation-free, so a loop can count and report it
/// without touching the heap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PublishError {
    #[error("loan failed: {0:?}")]
    Loan(iceoryx2::port::LoanError),
    #[error("send failed: {0:?}")]
    Send(iceoryx2::port::SendError),
    #[error("{requested} bytes exceed the {reserved} reserved per sample")]
    TooLarge { requested: usize, reserved: usize },
}

/// What a blocking wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// The writer signalled new data (there may be none left if another wake-up took it).
    Notified,
    TimedOut,
    /// A signal arrived: look at [`crate::shutdown::requested`].
    Interrupted,
}

/// Publisher of fixed-size messages.
pub struct Publisher<T: Debug + ZeroCopySend + 'static> {
    topic: String,
    publisher: RawPublisher<T, ()>,
    notifier: Notifier<Transport>,
    failures: Cell<u64>,
}

/// Alias kept for readers who look for the iceoryx2 term.
pub type SamplePublisher<T> = Publisher<T>;

impl<T: Debug + ZeroCopySend + Copy + 'static> Publisher<T> {
    pub(crate) fn open(ipc: &Ipc, topic: &Topic<T>) -> Result<Self, IpcError> {
        let service = open_service(ipc, topic)?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create publisher", e))?;
        let notifier = open_event(ipc, topic)?
            .notifier_builder()
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create notifier", e))?;
        crate::shutdown::reassert();
        Ok(Self {
            topic: topic.name().to_string(),
            publisher,
            notifier,
            failures: Cell::new(0),
        })
    }

    /// Writes `value` into a loaned sample, sends it and wakes sleeping readers. Never blocks;
    /// a failure is counted (see [`Self::failures`]) and returned.
    pub fn send(&self, value: &T) -> Result<usize, PublishError> {
        let result = self
            .publisher
            .loan_uninit()
            .map_err(PublishError::Loan)
            .and_then(|sample| {
                sample
                    .write_payload(*value)
                    .send()
                    .map_err(PublishError::Send)
            });
        match result {
            Ok(n) => {
                // A failed wake-up only delays readers that sleep; the sample is already delivered.
                let _ = self.notifier.notify();
                Ok(n)
            }
            Err(e) => {
                self.failures.set(self.failures.get() + 1);
                Err(e)
            }
        }
    }

    pub fn failures(&self) -> u64 {
        self.failures.get()
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Subscriber of fixed-size messages. Samples are read in place in shared memory.
pub struct Subscriber<T: Debug + ZeroCopySend + 'static> {
    topic: String,
    subscriber: RawSubscriber<T, ()>,
    listener: Option<Listener<Transport>>,
}

impl<T: Debug + ZeroCopySend + 'static> Subscriber<T> {
    pub(crate) fn open(ipc: &Ipc, topic: &Topic<T>, wakeup: bool) -> Result<Self, IpcError> {
        Self::open_with(ipc, topic, wakeup, topic.qos().buffer)
    }

    /// With a queue of `buffer` samples (at most the topic's [`Topic::deep_buffer`]).
    pub(crate) fn open_with(
        ipc: &Ipc,
        topic: &Topic<T>,
        wakeup: bool,
        buffer: usize,
    ) -> Result<Self, IpcError> {
        let service = open_service(ipc, topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create subscriber", e))?;
        let listener = if wakeup {
            Some(create_listener(ipc, topic)?)
        } else {
            None
        };
        crate::shutdown::reassert();
        Ok(Self {
            topic: topic.name().to_string(),
            subscriber,
            listener,
        })
    }

    /// The oldest queued sample, if any; it stays in shared memory until dropped.
    pub fn receive(&self) -> Result<Option<Sample<Transport, T, ()>>, IpcError> {
        self.subscriber
            .receive()
            .map_err(|e| topic_err(&self.topic, "receive failed", e))
    }

    /// Drains the queue and returns the newest sample only.
    pub fn latest(&self) -> Result<Option<Sample<Transport, T, ()>>, IpcError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(sample);
        }
        Ok(newest)
    }

    /// Sleeps until the writer signals or `timeout` passes. Needs a subscriber opened with a
    /// wake-up ([`Ipc::waiting_subscriber`]); without one it sleeps for the timeout.
    pub fn wait(&self, timeout: Duration) -> WaitOutcome {
        wait_on(self.listener.as_ref(), timeout)
    }

    /// The listener of the paired event service, for a [`crate::WaitSet`].
    pub(crate) fn wakeup(&self) -> Option<&Listener<Transport>> {
        self.listener.as_ref()
    }

    /// The newest sample, waiting up to `timeout` for one; `None` only when nothing came for the
    /// whole timeout (or a signal asks the process to stop). A wake-up may come with nothing to
    /// read: the event of a sample already taken (a loop that fell behind took the newest of
    /// several) stays pending, so a wake-up alone never ends the wait.
    pub fn wait_latest(
        &self,
        timeout: Duration,
    ) -> Result<Option<Sample<Transport, T, ()>>, IpcError> {
        let deadline_ns = station_msgs::monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            let now_ns = station_msgs::monotonic_ns();
            if let Some(sample) = self.latest()? {
                return Ok(Some(sample));
            }
            // Nothing had come by `now_ns` (read before looking): silent for the whole timeout.
            if now_ns >= deadline_ns {
                return Ok(None);
            }
            let left = Duration::from_nanos(deadline_ns - now_ns);
            if self.wait(left) == WaitOutcome::Interrupted && crate::shutdown::requested() {
                return Ok(None);
            }
        }
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

fn create_listener<T: ?Sized, H>(
    ipc: &Ipc,
    topic: &Topic<T, H>,
) -> Result<Listener<Transport>, IpcError> {
    open_event(ipc, topic)?
        .listener_builder()
        .create()
        .map_err(|e| topic_err(topic.name(), "cannot create listener", e))
}

pub(crate) fn wait_on(listener: Option<&Listener<Transport>>, timeout: Duration) -> WaitOutcome {
    match listener {
        Some(listener) => match listener.timed_wait(|_| {}, timeout) {
            Ok(0) => WaitOutcome::TimedOut,
            Ok(_) => WaitOutcome::Notified,
            Err(_) => WaitOutcome::Interrupted,
        },
        None => {
            if crate::shutdown::requested() {
                return WaitOutcome::Interrupted;
            }
            std::thread::sleep(timeout);
            WaitOutcome::TimedOut
        }
    }
}

/// Publisher of variable-size byte payloads behind a fixed header: camera frames.
pub struct SlicePublisher<H: Debug + ZeroCopySend + Default + 'static> {
    topic: String,
    publisher: RawPublisher<[u8], H>,
    notifier: Notifier<Transport>,
    max_len: usize,
    failures: Cell<u64>,
}

/// A loaned frame: write the header and the bytes in place, then [`SliceLoan::send`].
pub struct SliceLoan<'a, H: Debug + ZeroCopySend + Default + 'static> {
    sample: SampleMutUninit<Transport, [MaybeUninit<u8>], H>,
    owner: &'a SlicePublisher<H>,
}

impl<H: Debug + ZeroCopySend + Default + 'static> SlicePublisher<H> {
    /// `max_len` bytes per sample are reserved once, at creation (static allocation: the loop
    /// never asks iceoryx2 for more memory).
    pub(crate) fn open(
        ipc: &Ipc,
        topic: &Topic<[u8], H>,
        max_len: usize,
    ) -> Result<Self, IpcError> {
        let service = open_slice_service(ipc, topic)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create publisher", e))?;
        let notifier = open_event(ipc, topic)?
            .notifier_builder()
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create notifier", e))?;
        crate::shutdown::reassert();
        Ok(Self {
            topic: topic.name().to_string(),
            publisher,
            notifier,
            max_len,
            failures: Cell::new(0),
        })
    }

    /// Loans `len` bytes of shared memory. Fails (and counts it) when `len` exceeds the size
    /// reserved at creation or every sample is still held by readers.
    pub fn loan(&self, len: usize) -> Result<SliceLoan<'_, H>, PublishError> {
        if len > self.max_len {
            self.failures.set(self.failures.get() + 1);
            return Err(PublishError::TooLarge {
                requested: len,
                reserved: self.max_len,
            });
        }
        match self.publisher.loan_slice_uninit(len) {
            Ok(sample) => Ok(SliceLoan {
                sample,
                owner: self,
            }),
            Err(e) => {
                self.failures.set(self.failures.get() + 1);
                Err(PublishError::Loan(e))
            }
        }
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    pub fn failures(&self) -> u64 {
        self.failures.get()
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

impl<H: Debug + ZeroCopySend + Default + 'static> SliceLoan<'_, H> {
    pub fn header_mut(&mut self) -> &mut H {
        self.sample.user_header_mut()
    }

    /// The loaned bytes, to be overwritten in place.
    pub fn payload_mut(&mut self) -> &mut [u8] {
        let bytes = self.sample.payload_mut();
        // SAFETY: `MaybeUninit<u8>` and `u8` have one layout. The bytes are a mapping of a
        // shared-memory file, which the kernel zero-fills on creation and earlier samples
        // overwrote, so every byte holds a valid `u8`; a writer that reads before writing sees an
        // old frame, never an invalid value.
        unsafe { &mut *(bytes as *mut [MaybeUninit<u8>] as *mut [u8]) }
    }

    /// Sends the frame to every reader and wakes those that sleep. Never blocks.
    pub fn send(self) -> Result<usize, PublishError> {
        let owner = self.owner;
        // SAFETY: see `payload_mut`: the memory behind the sample always holds valid bytes.
        let sample = unsafe { self.sample.assume_init() };
        match sample.send() {
            Ok(n) => {
                let _ = owner.notifier.notify();
                Ok(n)
            }
            Err(e) => {
                owner.failures.set(owner.failures.get() + 1);
                Err(PublishError::Send(e))
            }
        }
    }
}

/// Subscriber of frames; [`SliceSample`] gives the header and the bytes in place.
pub struct SliceSubscriber<H: Debug + ZeroCopySend + Default + 'static> {
    topic: String,
    subscriber: RawSubscriber<[u8], H>,
    listener: Option<Listener<Transport>>,
}

pub type SliceSample<H> = Sample<Transport, [u8], H>;

impl<H: Debug + ZeroCopySend + Default + 'static> SliceSubscriber<H> {
    pub(crate) fn open(
        ipc: &Ipc,
        topic: &Topic<[u8], H>,
        wakeup: bool,
        buffer: usize,
    ) -> Result<Self, IpcError> {
        let service = open_slice_service(ipc, topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| topic_err(topic.name(), "cannot create subscriber", e))?;
        let listener = if wakeup {
            Some(create_listener(ipc, topic)?)
        } else {
            None
        };
        crate::shutdown::reassert();
        Ok(Self {
            topic: topic.name().to_string(),
            subscriber,
            listener,
        })
    }

    pub fn receive(&self) -> Result<Option<SliceSample<H>>, IpcError> {
        self.subscriber
            .receive()
            .map_err(|e| topic_err(&self.topic, "receive failed", e))
    }

    /// Drains the queue and returns the newest frame only.
    pub fn latest(&self) -> Result<Option<SliceSample<H>>, IpcError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(sample);
        }
        Ok(newest)
    }

    pub fn wait(&self, timeout: Duration) -> WaitOutcome {
        wait_on(self.listener.as_ref(), timeout)
    }

    /// The listener of the paired event service, for a [`crate::WaitSet`].
    pub(crate) fn wakeup(&self) -> Option<&Listener<Transport>> {
        self.listener.as_ref()
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

impl Ipc {
    pub fn publisher<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Publisher<T>, IpcError> {
        Publisher::open(self, topic)
    }

    /// A subscriber that is polled (`receive`, `latest`).
    pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, IpcError> {
        Subscriber::open(self, topic, false)
    }

    /// A subscriber with the topic's deep queue ([`Topic::deep_buffer`]): for a reader that must
    /// not lose samples when it falls behind for a moment (the recorder).
    pub fn deep_subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, IpcError> {
        Subscriber::open_with(self, topic, false, topic.deep_buffer())
    }

    /// A subscriber that can also sleep until data arrives (`wait`).
    pub fn waiting_subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, IpcError> {
        Subscriber::open(self, topic, true)
    }

    pub fn slice_publisher<H: Debug + ZeroCopySend + Default + 'static>(
        &self,
        topic: &Topic<[u8], H>,
        max_len: usize,
    ) -> Result<SlicePublisher<H>, IpcError> {
        SlicePublisher::open(self, topic, max_len)
    }

    pub fn slice_subscriber<H: Debug + ZeroCopySend + Default + 'static>(
        &self,
        topic: &Topic<[u8], H>,
    ) -> Result<SliceSubscriber<H>, IpcError> {
        SliceSubscriber::open(self, topic, false, topic.qos().buffer)
    }

    /// A slice subscriber with the topic's deep queue ([`Topic::deep_buffer`]): the recorder's
    /// camera frames, so a recorder starved of CPU for a moment loses no frame.
    pub fn deep_slice_subscriber<H: Debug + ZeroCopySend + Default + 'static>(
        &self,
        topic: &Topic<[u8], H>,
    ) -> Result<SliceSubscriber<H>, IpcError> {
        SliceSubscriber::open(self, topic, false, topic.deep_buffer())
    }

    pub fn waiting_slice_subscriber<H: Debug + ZeroCopySend + Default + 'static>(
        &self,
        topic: &Topic<[u8], H>,
    ) -> Result<SliceSubscriber<H>, IpcError> {
        SliceSubscriber::open(self, topic, true, topic.qos().buffer)
    }
}
