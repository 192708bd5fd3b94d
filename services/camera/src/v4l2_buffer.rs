//! One dequeued V4L2 buffer made into a frame: its stamp from the buffer's flags and time, its
//! pixels from its MJPEG bytes. Everything the capture loop does once the driver has handed a
//! buffer over, apart from the device, so it runs in tests on real JPEG bytes; it allocates
//! nothing of its own (see [`crate::mjpeg`] for the decoder's share).

use crate::frame_stamp::{FrameStamper, StampFallback};
use crate::mjpeg::{MjpegDecoder, MjpegError};
use station_msgs::PixelFormat;
use v4l::buffer::{Flags, Metadata};

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BufferError {
    #[error("frame {sequence} marked corrupt by the driver")]
    Corrupt { sequence: u32 },
    #[error(transparent)]
    Decode(#[from] MjpegError),
}

pub struct BufferDecoder {
    decoder: MjpegDecoder,
    stamper: FrameStamper,
}

impl BufferDecoder {
    /// Frames of `width` x `height` in `format`, from JPEGs of at most `max_jpeg_bytes`.
    pub fn new(width: usize, height: usize, format: PixelFormat, max_jpeg_bytes: usize) -> Self {
        Self {
            decoder: MjpegDecoder::new(width, height, format, max_jpeg_bytes),
            stamper: FrameStamper::default(),
        }
    }

    /// Decodes the buffer's `bytesused` bytes of `jpeg` into `out` and returns the frame's time
    /// (CLOCK_MONOTONIC ns) for a buffer dequeued at `dequeued_ns`.
    pub fn frame(
        &mut self,
        jpeg: &[u8],
        meta: &Metadata,
        dequeued_ns: u64,
        out: &mut [u8],
    ) -> Result<u64, BufferError> {
        if meta.flags.contains(Flags::ERROR) {
            return Err(BufferError::Corrupt {
                sequence: meta.sequence,
            });
        }
        let stamp_ns = self.stamper.exposure_ns(
            meta.flags.bits(),
            meta.timestamp.sec,
            meta.timestamp.usec,
            dequeued_ns,
        );
        let used = (meta.bytesused as usize).min(jpeg.len());
        self.decoder.decode_into(&jpeg[..used], out)?;
        Ok(stamp_ns)
    }

    /// The first time the frames fell back to their dequeue time, once.
    pub fn take_notice(&mut self) -> Option<StampFallback> {
        self.stamper.take_notice()
    }

    pub fn stamp_fallbacks(&self) -> u64 {
        self.stamper.fallbacks()
    }
}
