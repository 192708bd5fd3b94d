//! MJPEG decoding for V4L2 cameras: one JPEG per frame, decoded straight into the loaned
//! shared-memory sample.
//!
//! [`MjpegDecoder`] is made once per camera with everything it needs sized at open: the output
//! format, the decoder options, the buffer a table-less frame is completed in (a table-less frame
//! larger than it is refused, so it never grows). zune-jpeg itself cannot be kept across frames: its
//! `JpegDecoder` is bound to one image's bytes and has no way to take the next one (0.5.15, and
//! the 0.5.16 release candidates alike), so each frame builds one, and it allocates its per-image
//! state on the heap (17 blocks, about 72 KB at most, for a 640x480 4:2:2 frame), all freed before
//! `decode_into` returns. Our side adds no allocation; `tests/mjpeg_allocations.rs` holds both
//! to that.
//!
//! UVC cameras usually leave the Huffman tables out of their MJPEG frames (the format fixes them
//! to the "typical" tables of the JPEG standard, ITU-T T.81 Annex K.3). A decoder needs them, so a
//! frame without a DHT segment gets the standard tables inserted before it is decoded.

use station_msgs::PixelFormat;
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// The four DHT segments (DC/AC x luminance/chrominance) of T.81 Annex K.3, as libjpeg writes them.
pub const STANDARD_HUFFMAN_TABLES: [u8; 432] = [
    0xff, 0xc4, 0x00, 0x1f, 0x00, 0x00, 0x01, 0x05, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a,
    0x0b, 0xff, 0xc4, 0x00, 0xb5, 0x10, 0x00, 0x02, 0x01, 0x03, 0x03, 0x02, 0x04, 0x03, 0x05, 0x05,
    0x04, 0x04, 0x00, 0x00, 0x01, 0x7d, 0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31,
    0x41, 0x06, 0x13, 0x51, 0x61, 0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42,
    0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18,
    0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43,
    0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63,
    0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83,
    0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a,
    0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8,
    0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6,
    0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2,
    0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa, 0xff, 0xc4, 0x00, 0x1f, 0x01, 0x00, 0x03, 0x01,
    0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x02,
    0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0xff, 0xc4, 0x00, 0xb5, 0x11, 0x00, 0x02,
    0x01, 0x02, 0x04, 0x04, 0x03, 0x04, 0x07, 0x05, 0x04, 0x04, 0x00, 0x01, 0x02, 0x77, 0x00, 0x01,
    0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71, 0x13, 0x22,
    0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0, 0x15, 0x62,
    0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26, 0x27, 0x28,
    0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a,
    0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a,
    0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
    0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5,
    0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3,
    0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MjpegError {
    #[error("not a JPEG frame (no SOI marker)")]
    NotJpeg,
    #[error("truncated JPEG frame: {0}")]
    Truncated(&'static str),
    #[error("JPEG frame is {got_w}x{got_h}, the camera is configured for {want_w}x{want_h}")]
    WrongSize {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("output buffer holds {got} bytes, the frame needs {need}")]
    OutputSize { got: usize, need: usize },
    #[error("JPEG frame of {bytes} bytes without tables is larger than the {max} bytes sized for")]
    TooLarge { bytes: usize, max: usize },
    #[error("JPEG decode failed: {0}")]
    Decode(String),
}

/// True if the frame carries its own Huffman tables (a DHT marker before the scan).
pub fn has_huffman_tables(jpeg: &[u8]) -> Result<bool, MjpegError> {
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
        return Err(MjpegError::NotJpeg);
    }
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xFF {
            return Err(MjpegError::Truncated("marker expected"));
        }
        match jpeg[i + 1] {
            0xC4 => return Ok(true),
            0xDA => return Ok(false),
            // Fill bytes before a marker.
            0xFF => {
                i += 1;
                continue;
            }
            _ => {}
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        i += 2 + len;
    }
    Err(MjpegError::Truncated("no scan"))
}

/// Decodes camera MJPEG frames into a fixed output format, reusing one work buffer so a frame
/// without tables costs no allocation on our side.
pub struct MjpegDecoder {
    width: usize,
    height: usize,
    format: PixelFormat,
    options: DecoderOptions,
    max_frame_bytes: usize,
    with_tables: Vec<u8>,
}

impl MjpegDecoder {
    /// `max_frame_bytes` sizes the buffer used when tables must be inserted: a frame without
    /// tables larger than that is refused.
    pub fn new(width: usize, height: usize, format: PixelFormat, max_frame_bytes: usize) -> Self {
        let colorspace = match format {
            PixelFormat::Rgb8 => ColorSpace::RGB,
            PixelFormat::Bgr8 => ColorSpace::BGR,
            PixelFormat::Gray8 => ColorSpace::Luma,
        };
        Self {
            width,
            height,
            format,
            options: DecoderOptions::default().jpeg_set_out_colorspace(colorspace),
            max_frame_bytes,
            with_tables: Vec::with_capacity(max_frame_bytes + STANDARD_HUFFMAN_TABLES.len()),
        }
    }

    /// Decodes `jpeg` into `out` (`width * height * bytes_per_pixel` bytes, packed rows).
    pub fn decode_into(&mut self, jpeg: &[u8], out: &mut [u8]) -> Result<(), MjpegError> {
        let need = self.width * self.height * self.format.bytes_per_pixel();
        if out.len() != need {
            return Err(MjpegError::OutputSize {
                got: out.len(),
                need,
            });
        }
        let data: &[u8] = if has_huffman_tables(jpeg)? {
            jpeg
        } else {
            // Refused rather than grown: the buffer is sized once, at open.
            if jpeg.len() > self.max_frame_bytes {
                return Err(MjpegError::TooLarge {
                    bytes: jpeg.len(),
                    max: self.max_frame_bytes,
                });
            }
            // SOI, the standard tables, then the rest of the frame.
            self.with_tables.clear();
            self.with_tables.extend_from_slice(&jpeg[..2]);
            self.with_tables.extend_from_slice(&STANDARD_HUFFMAN_TABLES);
            self.with_tables.extend_from_slice(&jpeg[2..]);
            &self.with_tables
        };
        // Bound to this frame's bytes: zune-jpeg has no decoder that takes the next image.
        let mut decoder = JpegDecoder::new_with_options(ZCursor::new(data), self.options);
        decoder
            .decode_headers()
            .map_err(|e| MjpegError::Decode(format!("{e:?}")))?;
        let info = decoder
            .info()
            .ok_or(MjpegError::Truncated("no frame header"))?;
        let (got_w, got_h) = (info.width as usize, info.height as usize);
        if (got_w, got_h) != (self.width, self.height) {
            return Err(MjpegError::WrongSize {
                got_w,
                got_h,
                want_w: self.width,
                want_h: self.height,
            });
        }
        decoder
            .decode_into(out)
            .map_err(|e| MjpegError::Decode(format!("{e:?}")))
    }
}
