//! The V4L2 frame path on real MJPEG bytes, without a device: one `BufferDecoder` made at open
//! takes frame after frame (640x480 4:2:2 from jpeg-encoder, their Huffman tables cut out as UVC
//! cameras send them, and the libjpeg fixture), stamps them from their buffer's flags and time,
//! and allocates nothing of its own after warm-up: what is left is zune-jpeg's per-image state
//! (its decoder is bound to one image and cannot be kept), exactly what a bare zune-jpeg decode of
//! the same frames allocates, all freed again.

use camera::frame_stamp::{StampFallback, TIMESTAMP_MONOTONIC};
use camera::mjpeg::{MjpegDecoder, MjpegError};
use camera::v4l2_buffer::{BufferDecoder, BufferError};
use station_msgs::PixelFormat;
use v4l::buffer::{Flags, Metadata};
use v4l::timestamp::Timestamp;
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

const W: usize = 640;
const H: usize = 480;
const FIXTURE: &[u8] = include_bytes!("fixtures/pattern_64x48.jpg");

/// A 4:2:2 JPEG of a pattern that moves with `k`, as a UVC camera encodes its frames.
fn frame(k: usize) -> Vec<u8> {
    let rgb: Vec<u8> = (0..W * H)
        .flat_map(|i| {
            let (x, y) = (i % W + 7 * k, i / W + 3 * k);
            [
                (x % 256) as u8,
                (y % 256) as u8,
                ((x / 8 + y / 8) % 2 * 200) as u8,
            ]
        })
        .collect();
    let mut jpeg = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut jpeg, 85);
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_2);
    encoder
        .encode(&rgb, W as u16, H as u16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    jpeg
}

/// The frame with its DHT segments cut out, as UVC cameras send MJPEG.
fn without_tables(jpeg: &[u8]) -> Vec<u8> {
    let mut out = jpeg[..2].to_vec();
    let mut i = 2;
    loop {
        let marker = jpeg[i + 1];
        if marker == 0xDA {
            out.extend_from_slice(&jpeg[i..]);
            return out;
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if marker != 0xC4 {
            out.extend_from_slice(&jpeg[i..i + 2 + len]);
        }
        i += 2 + len;
    }
}

/// A UVC camera's buffer: mapped, done, CLOCK_MONOTONIC, stamped at the start of exposure.
fn meta(jpeg: &[u8], stamp_ns: u64, sequence: u32) -> Metadata {
    Metadata {
        bytesused: jpeg.len() as u32,
        flags: Flags::MAPPED | Flags::DONE | Flags::TIMESTAMP_MONOTONIC | Flags::TSTAMP_SRC_SOE,
        field: 1,
        timestamp: Timestamp::new(
            (stamp_ns / 1_000_000_000) as i64,
            (stamp_ns % 1_000_000_000 / 1_000) as i64,
        ),
        sequence,
    }
}

fn bare_zune_decode(jpeg: &[u8], out: &mut [u8]) {
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    JpegDecoder::new_with_options(ZCursor::new(jpeg), options)
        .decode_into(out)
        .unwrap();
}

#[test]
fn the_frame_loop_adds_no_allocation_to_zune_jpegs_own() {
    let frames: Vec<Vec<u8>> = (0..4).map(frame).collect();
    let bare: Vec<Vec<u8>> = frames.iter().map(|f| without_tables(f)).collect();
    assert!(bare.iter().all(|f| f.len() < W * H * 3 / 2));
    let mut buffers = BufferDecoder::new(W, H, PixelFormat::Rgb8, W * H * 3 / 2);
    // The loaned shared-memory sample of the real loop.
    let mut sample = vec![0u8; W * H * 3];
    let t0 = 1_000_000_000_000;
    for (k, jpeg) in bare.iter().enumerate() {
        buffers
            .frame(jpeg, &meta(jpeg, t0, k as u32), t0 + 1_000_000, &mut sample)
            .unwrap();
    }

    const ROUNDS: usize = 15;
    let mut scratch = vec![0u8; W * H * 3];
    let zune_alone = allocation_counter::measure(|| {
        for _ in 0..ROUNDS {
            for jpeg in &frames {
                bare_zune_decode(jpeg, &mut scratch);
            }
        }
    });
    let mut stamps = Vec::with_capacity(ROUNDS * bare.len());
    let ours = allocation_counter::measure(|| {
        for round in 0..ROUNDS {
            for (k, jpeg) in bare.iter().enumerate() {
                let n = round * bare.len() + k;
                let exposure = t0 + n as u64 * 33_333_333;
                let stamp = buffers
                    .frame(
                        jpeg,
                        &meta(jpeg, exposure, n as u32),
                        exposure + 4_000_000,
                        &mut sample,
                    )
                    .unwrap();
                stamps.push(stamp);
            }
        }
    });
    let frames_decoded = ROUNDS * bare.len();
    eprintln!(
        "{frames_decoded} frames of {W}x{H} 4:2:2: ours {ours:?}, zune-jpeg alone {zune_alone:?} \
         ({} allocations a frame)",
        zune_alone.count_total / frames_decoded as u64
    );
    assert_eq!(ours.count_total, zune_alone.count_total, "{ours:?}");
    assert!(ours.bytes_max <= zune_alone.bytes_max, "{ours:?}");
    assert_eq!(
        (ours.count_current, ours.bytes_current),
        (0, 0),
        "nothing is kept"
    );
    // Every frame carries its buffer's time, not the dequeue time.
    assert!(
        stamps
            .iter()
            .enumerate()
            .all(|(n, &s)| s == t0 + n as u64 * 33_333_333 / 1000 * 1000)
    );
    assert_eq!(buffers.stamp_fallbacks(), 0);
    assert_eq!(buffers.take_notice(), None);
}

#[test]
fn one_decoder_reused_decodes_each_frame_as_a_fresh_one_would() {
    let frames: Vec<Vec<u8>> = [0, 1, 0, 2]
        .iter()
        .map(|&k| without_tables(&frame(k)))
        .collect();
    let mut reused = BufferDecoder::new(W, H, PixelFormat::Rgb8, W * H);
    for (n, jpeg) in frames.iter().enumerate() {
        let mut a = vec![0u8; W * H * 3];
        let mut b = vec![0u8; W * H * 3];
        reused
            .frame(jpeg, &meta(jpeg, 5_000, n as u32), 6_000, &mut a)
            .unwrap();
        MjpegDecoder::new(W, H, PixelFormat::Rgb8, W * H)
            .decode_into(jpeg, &mut b)
            .unwrap();
        assert!(a == b, "frame {n} differs from a fresh decode");
    }
    // The libjpeg fixture through a reused one too (real tables, another size).
    let mut small = BufferDecoder::new(64, 48, PixelFormat::Rgb8, FIXTURE.len());
    let (mut first, mut again) = (vec![0u8; 64 * 48 * 3], vec![0u8; 64 * 48 * 3]);
    for out in [&mut first, &mut again] {
        small
            .frame(FIXTURE, &meta(FIXTURE, 5_000, 0), 6_000, out)
            .unwrap();
    }
    assert_eq!(first, again);
}

#[test]
fn a_stamp_not_on_our_clock_gives_the_dequeue_time_and_one_notice() {
    let jpeg = FIXTURE;
    let mut buffers = BufferDecoder::new(64, 48, PixelFormat::Rgb8, jpeg.len());
    let mut out = vec![0u8; 64 * 48 * 3];
    let mut copied = meta(jpeg, 5_000_000, 0);
    copied.flags = Flags::MAPPED | Flags::DONE | Flags::TIMESTAMP_COPY;
    assert_eq!(
        buffers.frame(jpeg, &copied, 9_000_000, &mut out).unwrap(),
        9_000_000
    );
    assert_eq!(
        buffers.frame(jpeg, &copied, 9_500_000, &mut out).unwrap(),
        9_500_000
    );
    let notice = buffers.take_notice().expect("said once");
    assert!(matches!(notice, StampFallback::NotMonotonic { flags } if flags & 0xe000 == 0x4000));
    assert!(
        notice.to_string().contains("not CLOCK_MONOTONIC"),
        "{notice}"
    );
    assert_eq!(buffers.take_notice(), None);
    // Back on the monotonic clock: the buffer's time again.
    let good = meta(jpeg, 9_800_000, 2);
    assert_eq!(good.flags.bits() & 0xe000, TIMESTAMP_MONOTONIC);
    assert_eq!(
        buffers.frame(jpeg, &good, 10_000_000, &mut out).unwrap(),
        9_800_000
    );
    assert_eq!(buffers.stamp_fallbacks(), 2);
}

#[test]
fn corrupt_and_oversized_buffers_are_refused() {
    let jpeg = &without_tables(FIXTURE)[..];
    let mut buffers = BufferDecoder::new(64, 48, PixelFormat::Rgb8, jpeg.len() - 1);
    let mut out = vec![0u8; 64 * 48 * 3];
    let mut corrupt = meta(jpeg, 5_000, 3);
    corrupt.flags |= Flags::ERROR;
    assert_eq!(
        buffers.frame(jpeg, &corrupt, 6_000, &mut out),
        Err(BufferError::Corrupt { sequence: 3 })
    );
    // Larger than the decoder was sized for at open: refused, so its buffer never grows.
    assert!(matches!(
        buffers.frame(jpeg, &meta(jpeg, 5_000, 4), 6_000, &mut out),
        Err(BufferError::Decode(MjpegError::TooLarge { .. }))
    ));
    // Only `bytesused` bytes of the buffer are the frame.
    let mut padded = jpeg.to_vec();
    padded.resize(jpeg.len() + 100, 0);
    let mut roomy = BufferDecoder::new(64, 48, PixelFormat::Rgb8, jpeg.len());
    roomy
        .frame(&padded, &meta(jpeg, 5_000, 5), 6_000, &mut out)
        .unwrap();
}
