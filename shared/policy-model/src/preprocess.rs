//! A camera frame in place -> the vision encoder's input (CHW f32), written into the caller's
//! buffer: this is the one copy of a frame on its way into the model tensor.
//!
//! The definition (tools/reference/clip_reference.py is the reference):
//! 0. optionally, a centre crop of `crop` of each side of the frame (the inference side of the
//!    training-time random crop; `FramePreprocessor::run_at` places the same crop elsewhere);
//! 1. pixel values / 255 (f32);
//! 2. resize so the shorter side is `out_size`, the longer side `int(out_size * long / short)`
//!    (truncated, as torchvision's `Resize(int)`): bilinear with half-pixel centres and
//!    antialiasing, exactly `torch.nn.functional.interpolate(mode="bilinear", align_corners=False,
//!    antialias=True)` (torchvision's default for tensors): when shrinking, the triangle filter is
//!    widened by the scale so every source pixel contributes; when enlarging it is plain bilinear.
//!    Chosen over plain bilinear because a 640x480 camera shrunk without it aliases;
//! 3. centre crop `out_size` x `out_size` at `round((resized - out_size) / 2)`, ties to even (Python's
//!    `round`, as torchvision's `center_crop`);
//! 4. `(x - mean) / std` per channel.
//!
//! A frame already `out_size` x `out_size` is a pure normalisation (every filter has one tap of
//! weight 1). Only the cropped output pixels are computed: the resized image never exists.

use serde::{Deserialize, Serialize};
use station_msgs::PixelFormat;
use thiserror::Error;

/// CLIP's per-channel mean (RGB), as in openai/clip-vit-base-patch16's preprocessor_config.json.
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
/// CLIP's per-channel standard deviation (RGB).
// The published digits, a few more than f32 holds.
#[allow(clippy::excessive_precision)]
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_58, 0.275_777_11];

#[derive(Debug, Error, PartialEq, Eq)]
pub enum PreprocessError {
    #[error("image preprocessing: {what} must be positive")]
    ZeroSize { what: &'static str },
    #[error(
        "image preprocessing: a {crop_width}x{crop_height} crop at ({x}, {y}) does not fit a {width}x{height} frame"
    )]
    CropOutside {
        x: usize,
        y: usize,
        crop_width: usize,
        crop_height: usize,
        width: usize,
        height: usize,
    },
    #[error(
        "image preprocessing: frame is {width}x{height}, this preprocessor was made for {expected_width}x{expected_height}"
    )]
    FrameSize {
        width: usize,
        height: usize,
        expected_width: usize,
        expected_height: usize,
    },
    #[error(
        "image preprocessing: stride {stride} bytes is less than a row of {width} {format:?} pixels"
    )]
    Stride {
        stride: usize,
        width: usize,
        format: PixelFormat,
    },
    #[error(
        "image preprocessing: frame has {len} bytes, {needed} needed for {height} rows of stride {stride}"
    )]
    FrameTooShort {
        len: usize,
        needed: usize,
        height: usize,
        stride: usize,
    },
    #[error(
        "image preprocessing: output slice has {len} floats, expected 3 x {out_size} x {out_size} = {expected}"
    )]
    OutputLen {
        len: usize,
        out_size: usize,
        expected: usize,
    },
}

/// Preprocessing settings (part of a policy's config).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ImagePreprocess {
    /// Side of the square model input (the vision config's image_size).
    pub out_size: usize,
    /// Per-channel mean, RGB order.
    pub mean: [f32; 3],
    /// Per-channel standard deviation, RGB order.
    pub std: [f32; 3],
    /// The centre crop (fraction of each side, torchvision's `CenterCrop` of `int(side * crop)`)
    /// taken before the resize. A policy trained on random crops of 95 % of each side is served the
    /// centre crop of the same size (UMI's evaluation), so that it sees the scale it learnt; 1 (the
    /// default, older checkpoints) is the whole frame.
    #[serde(default = "whole_frame")]
    pub crop: f64,
}

fn whole_frame() -> f64 {
    1.0
}

impl Default for ImagePreprocess {
    fn default() -> Self {
        Self::clip(224)
    }
}

impl ImagePreprocess {
    /// CLIP's mean and std at the given input size.
    pub fn clip(out_size: usize) -> Self {
        Self {
            out_size,
            mean: CLIP_MEAN,
            std: CLIP_STD,
            crop: 1.0,
        }
    }

    /// The same with a centre crop of `crop` of each side.
    pub fn with_crop(mut self, crop: f64) -> Self {
        self.crop = crop;
        self
    }

    /// The crop's size in a `width` x `height` frame: `int(side * crop)`, at least 1.
    pub fn crop_size(&self, width: usize, height: usize) -> (usize, usize) {
        let r = self.crop.clamp(0.0, 1.0);
        (
            ((width as f64 * r) as usize).clamp(1, width.max(1)),
            ((height as f64 * r) as usize).clamp(1, height.max(1)),
        )
    }

    /// Floats one preprocessed image takes: `3 * out_size * out_size`.
    pub fn output_len(&self) -> usize {
        3 * self.out_size * self.out_size
    }

    /// A preprocessor for frames of one size, its sampling tables computed here. Keep one per camera:
    /// [`FramePreprocessor::run`] then allocates nothing.
    pub fn for_frame(
        &self,
        width: usize,
        height: usize,
    ) -> Result<FramePreprocessor, PreprocessError> {
        FramePreprocessor::new(self, width, height)
    }

    /// One-off form of [`for_frame`](Self::for_frame) + [`FramePreprocessor::run`]; builds the
    /// sampling tables on every call (a few KB), so a stream of frames should keep a
    /// [`FramePreprocessor`] instead.
    pub fn preprocess(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        format: PixelFormat,
        out: &mut [f32],
    ) -> Result<(), PreprocessError> {
        self.for_frame(width, height)?
            .run(frame, width, height, stride, format, out)
    }
}

/// The filter taps of one output axis: output `o` reads source `start[o] .. start[o] + len[o]` with
/// `weights[o * max_len ..][.. len[o]]`.
#[derive(Clone, Debug)]
struct Taps {
    start: Vec<usize>,
    len: Vec<usize>,
    weights: Vec<f32>,
    max_len: usize,
}

impl Taps {
    /// Taps of the outputs `offset .. offset + count` of resizing `input` samples to `resized`,
    /// computed as PyTorch's antialiased bilinear kernel does (in f32, its opmath for f32 images).
    fn new(input: usize, resized: usize, offset: usize, count: usize) -> Self {
        let scale = input as f32 / resized as f32;
        let (support, inv_scale) = if scale >= 1.0 {
            (scale, 1.0 / scale)
        } else {
            (1.0, 1.0)
        };
        let triangle = |x: f32| (1.0 - x.abs()).max(0.0);
        let mut per_output: Vec<(usize, Vec<f32>)> = Vec::with_capacity(count);
        for o in offset..offset + count {
            let center = scale * (o as f32 + 0.5);
            // `as` truncates toward zero like the C++ cast it mirrors.
            let lo = ((center - support + 0.5) as i64).max(0) as usize;
            let hi = ((center + support + 0.5) as i64).min(input as i64) as usize;
            let mut w: Vec<f32> = (lo..hi)
                .map(|j| triangle((j as f32 - center + 0.5) * inv_scale))
                .collect();
            let total: f32 = w.iter().sum();
            if total != 0.0 {
                w.iter_mut().for_each(|v| *v /= total);
            }
            // Zero-weight taps at either end read nothing: drop them (this makes a same-size
            // "resize" one tap of weight 1).
            let first = w.iter().position(|&v| v != 0.0).unwrap_or(0);
            let last = w.iter().rposition(|&v| v != 0.0).map_or(first, |p| p + 1);
            per_output.push((lo + first, w[first..last.max(first)].to_vec()));
        }
        let max_len = per_output
            .iter()
            .map(|(_, w)| w.len())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut taps = Self {
            start: Vec::with_capacity(count),
            len: Vec::with_capacity(count),
            weights: vec![0.0; count * max_len],
            max_len,
        };
        for (o, (start, w)) in per_output.into_iter().enumerate() {
            taps.start.push(start);
            taps.len.push(w.len());
            taps.weights[o * max_len..o * max_len + w.len()].copy_from_slice(&w);
        }
        taps
    }

    fn get(&self, o: usize) -> (usize, &[f32]) {
        (
            self.start[o],
            &self.weights[o * self.max_len..o * self.max_len + self.len[o]],
        )
    }
}

/// Python's `round` (ties to even) of `x / 2` for a non-negative integer `x`.
fn half_round_even(x: usize) -> usize {
    let q = x / 2;
    if x % 2 == 1 && q % 2 == 1 { q + 1 } else { q }
}

/// [`ImagePreprocess`] for frames of one size, with the sampling tables precomputed.
#[derive(Clone, Debug)]
pub struct FramePreprocessor {
    width: usize,
    height: usize,
    /// The crop the taps resize (`ImagePreprocess::crop` of each side) and its centred place.
    crop_width: usize,
    crop_height: usize,
    crop_x: usize,
    crop_y: usize,
    out_size: usize,
    mean: [f32; 3],
    std: [f32; 3],
    cols: Taps,
    rows: Taps,
    /// `v as f32 / 255.0` for every byte value, the division done as the reference does it.
    unit: [f32; 256],
}

impl FramePreprocessor {
    pub fn new(
        cfg: &ImagePreprocess,
        width: usize,
        height: usize,
    ) -> Result<Self, PreprocessError> {
        for (what, v) in [
            ("out_size", cfg.out_size),
            ("frame width", width),
            ("frame height", height),
        ] {
            if v == 0 {
                return Err(PreprocessError::ZeroSize { what });
            }
        }
        let out = cfg.out_size;
        let (cw, ch) = cfg.crop_size(width, height);
        // Float division then truncation, as the reference's int(size * long / short).
        let (resized_w, resized_h) = if cw <= ch {
            (out, (out as f64 * ch as f64 / cw as f64) as usize)
        } else {
            ((out as f64 * cw as f64 / ch as f64) as usize, out)
        };
        let left = half_round_even(resized_w - out);
        let top = half_round_even(resized_h - out);
        let mut unit = [0f32; 256];
        for (v, u) in unit.iter_mut().enumerate() {
            *u = v as f32 / 255.0;
        }
        Ok(Self {
            width,
            height,
            crop_width: cw,
            crop_height: ch,
            // torchvision's CenterCrop: int(round((side - crop) / 2)), ties to even.
            crop_x: half_round_even(width - cw),
            crop_y: half_round_even(height - ch),
            out_size: out,
            mean: cfg.mean,
            std: cfg.std,
            cols: Taps::new(cw, resized_w, left, out),
            rows: Taps::new(ch, resized_h, top, out),
            unit,
        })
    }

    /// The crop's size (the whole frame unless the config crops).
    pub fn crop_size(&self) -> (usize, usize) {
        (self.crop_width, self.crop_height)
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn out_size(&self) -> usize {
        self.out_size
    }

    /// Floats one preprocessed image takes: `3 * out_size * out_size`.
    pub fn output_len(&self) -> usize {
        3 * self.out_size * self.out_size
    }

    /// Writes the CHW (RGB) model input of `frame` into `out` (`3 * out_size * out_size` floats).
    /// `frame` holds `height` rows of `stride` bytes (the last row may end after its pixels);
    /// `width` and `height` must be the ones this preprocessor was made for. Allocates nothing.
    pub fn run(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        format: PixelFormat,
        out: &mut [f32],
    ) -> Result<(), PreprocessError> {
        self.run_at(
            frame,
            width,
            height,
            stride,
            format,
            (self.crop_x, self.crop_y),
            out,
        )
    }

    /// [`run`](Self::run) with the crop's top-left corner at `at` instead of the centre (a
    /// training-time random crop of the same size).
    #[allow(clippy::too_many_arguments)]
    pub fn run_at(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        format: PixelFormat,
        at: (usize, usize),
        out: &mut [f32],
    ) -> Result<(), PreprocessError> {
        let (x0, y0) = at;
        if x0 + self.crop_width > self.width || y0 + self.crop_height > self.height {
            return Err(PreprocessError::CropOutside {
                x: x0,
                y: y0,
                crop_width: self.crop_width,
                crop_height: self.crop_height,
                width: self.width,
                height: self.height,
            });
        }
        if (width, height) != (self.width, self.height) {
            return Err(PreprocessError::FrameSize {
                width,
                height,
                expected_width: self.width,
                expected_height: self.height,
            });
        }
        let bpp = format.bytes_per_pixel();
        if stride < width * bpp {
            return Err(PreprocessError::Stride {
                stride,
                width,
                format,
            });
        }
        let needed = stride * (height - 1) + width * bpp;
        if frame.len() < needed {
            return Err(PreprocessError::FrameTooShort {
                len: frame.len(),
                needed,
                height,
                stride,
            });
        }
        let plane = self.out_size * self.out_size;
        if out.len() != 3 * plane {
            return Err(PreprocessError::OutputLen {
                len: out.len(),
                out_size: self.out_size,
                expected: 3 * plane,
            });
        }
        // Byte offset of R, G and B inside a pixel.
        let channel: [usize; 3] = match format {
            PixelFormat::Rgb8 => [0, 1, 2],
            PixelFormat::Bgr8 => [2, 1, 0],
            PixelFormat::Gray8 => [0, 0, 0],
        };
        let (r_out, rest) = out.split_at_mut(plane);
        let (g_out, b_out) = rest.split_at_mut(plane);
        for oy in 0..self.out_size {
            let (row0, wy) = self.rows.get(oy);
            for ox in 0..self.out_size {
                let (col0, wx) = self.cols.get(ox);
                let mut acc = [0f32; 3];
                for (i, &wyi) in wy.iter().enumerate() {
                    let row = &frame[(y0 + row0 + i) * stride + x0 * bpp..];
                    // Horizontal pass first, then vertical, as the reference's separable kernel.
                    let mut h = [0f32; 3];
                    for (j, &wxj) in wx.iter().enumerate() {
                        let px = &row[(col0 + j) * bpp..];
                        for c in 0..3 {
                            h[c] += wxj * self.unit[px[channel[c]] as usize];
                        }
                    }
                    for c in 0..3 {
                        acc[c] += wyi * h[c];
                    }
                }
                let at = oy * self.out_size + ox;
                r_out[at] = (acc[0] - self.mean[0]) / self.std[0];
                g_out[at] = (acc[1] - self.mean[1]) / self.std[1];
                b_out[at] = (acc[2] - self.mean[2]) / self.std[2];
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame with a distinct value in every byte.
    fn frame(w: usize, h: usize) -> Vec<u8> {
        (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect()
    }

    #[test]
    fn a_crop_resizes_the_cut_out_rectangle_as_a_whole_frame_of_its_size() {
        let (w, h) = (40, 30);
        let f = frame(w, h);
        let cropped = ImagePreprocess::clip(16).with_crop(0.8);
        let p = cropped.for_frame(w, h).unwrap();
        assert_eq!(p.crop_size(), (32, 24));
        let cut = |x0: usize, y0: usize| -> Vec<u8> {
            (y0..y0 + 24)
                .flat_map(|y| f[(y * w + x0) * 3..(y * w + x0 + 32) * 3].to_vec())
                .collect()
        };
        let whole = ImagePreprocess::clip(16).for_frame(32, 24).unwrap();
        let mut a = vec![0f32; p.output_len()];
        let mut b = vec![0f32; p.output_len()];
        // The centre: (40 - 32) / 2 = 4 and (30 - 24) / 2 = 3.
        p.run(&f, w, h, w * 3, PixelFormat::Rgb8, &mut a).unwrap();
        whole
            .run(&cut(4, 3), 32, 24, 32 * 3, PixelFormat::Rgb8, &mut b)
            .unwrap();
        assert_eq!(a, b);
        p.run_at(&f, w, h, w * 3, PixelFormat::Rgb8, (8, 0), &mut a)
            .unwrap();
        whole
            .run(&cut(8, 0), 32, 24, 32 * 3, PixelFormat::Rgb8, &mut b)
            .unwrap();
        assert_eq!(a, b);
        assert!(matches!(
            p.run_at(&f, w, h, w * 3, PixelFormat::Rgb8, (9, 0), &mut a),
            Err(PreprocessError::CropOutside { x: 9, .. })
        ));
    }

    #[test]
    fn the_centre_crop_rounds_ties_to_even_as_torchvision() {
        // (41 - 32) / 2 = 4.5 -> 4; (31 - 24) / 2 = 3.5 -> 4.
        let p = ImagePreprocess::clip(8).with_crop(0.79).for_frame(41, 31).unwrap();
        assert_eq!(p.crop_size(), (32, 24));
        assert_eq!((p.crop_x, p.crop_y), (4, 4));
    }
}
