//! A moving test pattern: diagonal colour bands that shift every frame, with the frame number
//! drawn in the top-left corner. Rows are copied out of one precomputed strip, so a 640x480 RGB
//! frame costs a few hundred small `memcpy`s rather than a computation per pixel.

use crate::font::{GLYPH_H, GLYPH_W, digits, ink};
use crate::{FrameFormat, FrameSource, SourceError};
use station_msgs::PixelFormat;

/// Pixels each frame moves the pattern by.
const SHIFT_PER_FRAME: usize = 4;
/// Size of one font cell in pixels.
pub const DIGIT_SCALE: usize = 4;
/// Top-left corner of the counter.
pub const COUNTER_ORIGIN: (usize, usize) = (8, 8);

pub struct TestPattern {
    format: FrameFormat,
    /// Two periods of the band pattern, one row's worth of pixels each, so any shifted row is a
    /// contiguous slice.
    strip: Vec<u8>,
    period_px: usize,
}

impl TestPattern {
    pub fn new(format: FrameFormat) -> Self {
        let period_px = (format.width as usize).max(1);
        let bpp = format.pixel_format.bytes_per_pixel();
        let mut strip = Vec::with_capacity(2 * period_px * bpp);
        for x in 0..2 * period_px {
            let phase = (x % period_px) as f64 / period_px as f64;
            let rgb = band_colour(phase);
            match format.pixel_format {
                PixelFormat::Rgb8 => strip.extend_from_slice(&rgb),
                PixelFormat::Bgr8 => strip.extend_from_slice(&[rgb[2], rgb[1], rgb[0]]),
                PixelFormat::Gray8 => {
                    strip.push(((rgb[0] as u16 * 3 + rgb[1] as u16 * 6 + rgb[2] as u16) / 10) as u8)
                }
            }
        }
        Self {
            format,
            strip,
            period_px,
        }
    }

    fn draw_counter(&self, out: &mut [u8], seq: u64) {
        let bpp = self.format.pixel_format.bytes_per_pixel();
        let stride = self.format.stride as usize;
        let (w, h) = (self.format.width as usize, self.format.height as usize);
        let mut buf = [0u8; 20];
        let n = digits(seq, &mut buf);
        let (x0, y0) = COUNTER_ORIGIN;
        let cell = DIGIT_SCALE;
        // A black box behind white digits, one cell of margin around them.
        let box_w = (n * (GLYPH_W + 1) + 1) * cell;
        let box_h = (GLYPH_H + 2) * cell;
        for y in y0..(y0 + box_h).min(h) {
            for x in x0..(x0 + box_w).min(w) {
                let gx = (x - x0) / cell;
                let gy = (y - y0) / cell;
                let lit = (1..=GLYPH_H).contains(&gy) && gx >= 1 && {
                    let k = (gx - 1) / (GLYPH_W + 1);
                    let col = (gx - 1) % (GLYPH_W + 1);
                    k < n && col < GLYPH_W && ink(buf[k], col, gy - 1)
                };
                let v = if lit { 255 } else { 0 };
                out[y * stride + x * bpp..][..bpp].fill(v);
            }
        }
    }
}

/// A smooth hue wheel: red to green to blue and back.
fn band_colour(phase: f64) -> [u8; 3] {
    let c = |offset: f64| {
        let v = (std::f64::consts::TAU * (phase - offset)).cos() * 0.5 + 0.5;
        (v * 255.0).round() as u8
    };
    [c(0.0), c(1.0 / 3.0), c(2.0 / 3.0)]
}

impl FrameSource for TestPattern {
    fn format(&self) -> FrameFormat {
        self.format
    }

    fn fill(&mut self, out: &mut [u8], seq: u64, due_ns: u64) -> Result<u64, SourceError> {
        let bpp = self.format.pixel_format.bytes_per_pixel();
        let row_bytes = self.format.width as usize * bpp;
        let stride = self.format.stride as usize;
        let shift = seq as usize * SHIFT_PER_FRAME;
        for (y, row) in out
            .chunks_exact_mut(stride)
            .take(self.format.height as usize)
            .enumerate()
        {
            // Shifting each row by its index makes the bands diagonal.
            let start = ((shift + y) % self.period_px) * bpp;
            row[..row_bytes].copy_from_slice(&self.strip[start..start + row_bytes]);
            row[row_bytes..].fill(0);
        }
        self.draw_counter(out, seq);
        // A generated frame is "exposed" exactly when the grabber's timer asked for it.
        Ok(due_ns)
    }
}

/// Reads back the counter a [`TestPattern`] drew: what a test (or a person) uses to check which
/// frame arrived. None if the corner does not hold a counter.
pub fn read_counter(format: &FrameFormat, frame: &[u8]) -> Option<u64> {
    let bpp = format.pixel_format.bytes_per_pixel();
    let stride = format.stride as usize;
    let (x0, y0) = COUNTER_ORIGIN;
    let cell = DIGIT_SCALE;
    let lit = |gx: usize, gy: usize| {
        let (x, y) = (x0 + gx * cell + cell / 2, y0 + gy * cell + cell / 2);
        frame.get(y * stride + x * bpp).is_some_and(|&v| v > 127)
    };
    let mut value: u64 = 0;
    let mut any = false;
    for k in 0..20 {
        let gx0 = 1 + k * (GLYPH_W + 1);
        if (x0 + (gx0 + GLYPH_W) * cell) > format.width as usize {
            break;
        }
        let digit = (0..10u8).find(|&d| {
            (0..GLYPH_H).all(|r| (0..GLYPH_W).all(|c| ink(d, c, r) == lit(gx0 + c, 1 + r)))
        });
        match digit {
            Some(d) => {
                value = value.checked_mul(10)? + d as u64;
                any = true;
            }
            None => break,
        }
    }
    any.then_some(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(format: FrameFormat, seq: u64) -> Vec<u8> {
        let mut pattern = TestPattern::new(format);
        let mut frame = vec![7u8; format.frame_bytes()];
        assert_eq!(pattern.fill(&mut frame, seq, 123).unwrap(), 123);
        frame
    }

    #[test]
    fn counter_reads_back_in_every_format() {
        for pf in [PixelFormat::Rgb8, PixelFormat::Bgr8, PixelFormat::Gray8] {
            let format = FrameFormat::packed(320, 240, pf);
            for seq in [0, 7, 42, 123_456] {
                assert_eq!(
                    read_counter(&format, &render(format, seq)),
                    Some(seq),
                    "{pf:?} {seq}"
                );
            }
        }
    }

    #[test]
    fn the_pattern_moves_and_is_not_blank() {
        let format = FrameFormat::packed(64, 48, PixelFormat::Rgb8);
        let (a, b) = (render(format, 1), render(format, 2));
        assert_ne!(a, b);
        let distinct: std::collections::HashSet<u8> = a.iter().copied().collect();
        assert!(distinct.len() > 20, "pattern looks flat");
    }

    #[test]
    fn padding_bytes_of_a_wide_stride_are_written() {
        let format = FrameFormat {
            width: 30,
            height: 20,
            stride: 100,
            pixel_format: PixelFormat::Rgb8,
        };
        let frame = render(format, 3);
        assert!(
            frame
                .chunks(100)
                .all(|row| row[90..].iter().all(|&b| b == 0))
        );
    }
}
