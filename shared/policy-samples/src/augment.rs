//! Training-time image augmentation, as the recipe's encoder pipeline (UMI's, which mimic-one
//! follows) has it: a random crop of 95 % of each side, then colour jitter (brightness 0.3,
//! contrast 0.4, saturation 0.5, hue 0.08) in a random order. Never at inference.
//!
//! The crop is a rectangle of the camera frame: the policy's image preprocessing then resizes
//! that view as it resizes a whole frame, so the crop costs no copy. The jitter works on an
//! image of [0, 1] floats, channels first (the preprocessing's output before its mean/std
//! normalisation), with torchvision's definitions of each adjustment for float tensors
//! (`tools/reference/augment_reference.py` checks them): every result is clamped to [0, 1].

use rand_core::RngCore;

/// The part of a frame a sample sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropBox {
    pub x: usize,
    pub y: usize,
    pub width: usize,
    pub height: usize,
}

impl CropBox {
    /// Byte offset of the box's first pixel in an RGB8 frame `frame_width` wide.
    pub fn offset_rgb8(&self, frame_width: usize) -> usize {
        (self.y * frame_width + self.x) * 3
    }
}

/// A uniform draw in `[0, 1)` from the generator's top 53 bits.
pub fn uniform(rng: &mut impl RngCore) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A draw in `0 ..= n - 1`.
fn below(rng: &mut impl RngCore, n: usize) -> usize {
    ((uniform(rng) * n as f64) as usize).min(n - 1)
}

/// A box of `ratio` of each side (truncated, as torchvision's `int(size * ratio)`), placed
/// uniformly in the frame (torchvision's `RandomCrop`: every offset equally likely).
pub fn random_crop(width: usize, height: usize, ratio: f64, rng: &mut impl RngCore) -> CropBox {
    let (w, h) = crop_size(width, height, ratio);
    CropBox {
        x: below(rng, width - w + 1),
        y: below(rng, height - h + 1),
        width: w,
        height: h,
    }
}

/// The box of the same size in the frame's centre (torchvision's `CenterCrop`:
/// `int(round((side - crop) / 2))`, Python's round, ties to even).
pub fn center_crop(width: usize, height: usize, ratio: f64) -> CropBox {
    let (w, h) = crop_size(width, height, ratio);
    let half_even = |x: usize| {
        let q = x / 2;
        if x % 2 == 1 && q % 2 == 1 { q + 1 } else { q }
    };
    CropBox {
        x: half_even(width - w),
        y: half_even(height - h),
        width: w,
        height: h,
    }
}

fn crop_size(width: usize, height: usize, ratio: f64) -> (usize, usize) {
    let r = ratio.clamp(0.0, 1.0);
    (
        ((width as f64 * r) as usize).clamp(1, width.max(1)),
        ((height as f64 * r) as usize).clamp(1, height.max(1)),
    )
}

/// torchvision's `ColorJitter` strengths: each factor is drawn from `[1 - s, 1 + s]` (hue: a
/// shift drawn from `[-s, s]`, at most 0.5).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorJitter {
    pub brightness: f64,
    pub contrast: f64,
    pub saturation: f64,
    pub hue: f64,
}

impl ColorJitter {
    /// The recipe's (UMI's training transforms).
    pub const RECIPE: ColorJitter = ColorJitter {
        brightness: 0.3,
        contrast: 0.4,
        saturation: 0.5,
        hue: 0.08,
    };

    /// One draw: the order of the four adjustments and their factors.
    pub fn draw(&self, rng: &mut impl RngCore) -> JitterDraw {
        let mut order = [
            Adjustment::Brightness,
            Adjustment::Contrast,
            Adjustment::Saturation,
            Adjustment::Hue,
        ];
        // Fisher-Yates: every order equally likely, as torch.randperm(4).
        for i in (1..order.len()).rev() {
            order.swap(i, below(rng, i + 1));
        }
        let brightness = factor(self.brightness, rng);
        let contrast = factor(self.contrast, rng);
        let saturation = factor(self.saturation, rng);
        let h = self.hue.clamp(0.0, 0.5);
        let hue = -h + uniform(rng) * 2.0 * h;
        JitterDraw {
            order,
            brightness: brightness as f32,
            contrast: contrast as f32,
            saturation: saturation as f32,
            hue: hue as f32,
        }
    }
}

/// A factor from `[max(0, 1 - s), 1 + s]` (torchvision's range for strength `s`).
fn factor(s: f64, rng: &mut impl RngCore) -> f64 {
    let s = s.max(0.0);
    let lo = (1.0 - s).max(0.0);
    lo + uniform(rng) * (1.0 + s - lo)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Adjustment {
    Brightness,
    Contrast,
    Saturation,
    Hue,
}

/// One jitter: apply [`JitterDraw::apply`] to every image of a sample (the same draw for the
/// cameras of one sample keeps them consistent, as one transform call on a stacked tensor does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterDraw {
    pub order: [Adjustment; 4],
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
}

impl JitterDraw {
    /// Adjusts `chw` (3 planes of `pixels` floats in [0, 1]) in place.
    pub fn apply(&self, chw: &mut [f32], pixels: usize) {
        debug_assert_eq!(chw.len(), 3 * pixels);
        for a in self.order {
            match a {
                Adjustment::Brightness => adjust_brightness(chw, self.brightness),
                Adjustment::Contrast => adjust_contrast(chw, pixels, self.contrast),
                Adjustment::Saturation => adjust_saturation(chw, pixels, self.saturation),
                Adjustment::Hue => adjust_hue(chw, pixels, self.hue),
            }
        }
    }
}

/// torchvision's `_blend`: `(f * a + (1 - f) * b)` clamped to [0, 1].
fn blend(a: f32, b: f32, f: f32) -> f32 {
    (f * a + (1.0 - f) * b).clamp(0.0, 1.0)
}

/// torchvision's `rgb_to_grayscale` weights.
fn gray(r: f32, g: f32, b: f32) -> f32 {
    0.2989 * r + 0.587 * g + 0.114 * b
}

pub fn adjust_brightness(chw: &mut [f32], f: f32) {
    chw.iter_mut().for_each(|v| *v = blend(*v, 0.0, f));
}

/// Blends toward the image's mean grey level.
pub fn adjust_contrast(chw: &mut [f32], pixels: usize, f: f32) {
    let (r, rest) = chw.split_at(pixels);
    let (g, b) = rest.split_at(pixels);
    let sum: f32 = (0..pixels).map(|i| gray(r[i], g[i], b[i])).sum();
    let mean = sum / pixels as f32;
    chw.iter_mut().for_each(|v| *v = blend(*v, mean, f));
}

/// Blends each pixel toward its own grey level.
pub fn adjust_saturation(chw: &mut [f32], pixels: usize, f: f32) {
    for i in 0..pixels {
        let y = gray(chw[i], chw[pixels + i], chw[2 * pixels + i]);
        for c in 0..3 {
            let v = &mut chw[c * pixels + i];
            *v = blend(*v, y, f);
        }
    }
}

/// Turns the hue by `shift` (a fraction of the circle), through torchvision's HSV conversion.
pub fn adjust_hue(chw: &mut [f32], pixels: usize, shift: f32) {
    for i in 0..pixels {
        let (r, g, b) = (chw[i], chw[pixels + i], chw[2 * pixels + i]);
        let (h, s, v) = rgb_to_hsv(r, g, b);
        let h = (h + shift).rem_euclid(1.0);
        let (r, g, b) = hsv_to_rgb(h, s, v);
        chw[i] = r;
        chw[pixels + i] = g;
        chw[2 * pixels + i] = b;
    }
}

/// torchvision's `_rgb2hsv` for float tensors, one pixel.
fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let maxc = r.max(g).max(b);
    let minc = r.min(g).min(b);
    let eqc = maxc == minc;
    let cr = maxc - minc;
    let ones = 1.0;
    let s = cr / if eqc { ones } else { maxc };
    let cr_divisor = if eqc { ones } else { cr };
    let rc = (maxc - r) / cr_divisor;
    let gc = (maxc - g) / cr_divisor;
    let bc = (maxc - b) / cr_divisor;
    let hr = if maxc == r { bc - gc } else { 0.0 };
    let hg = if maxc == g && maxc != r {
        2.0 + rc - bc
    } else {
        0.0
    };
    let hb = if maxc != g && maxc != r {
        4.0 + gc - rc
    } else {
        0.0
    };
    let h = hr + hg + hb;
    let h = (h / 6.0 + 1.0).rem_euclid(1.0);
    (h, s, maxc)
}

/// torchvision's `_hsv2rgb`, one pixel.
fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let i = (i as i64).rem_euclid(6);
    let p = (v * (1.0 - s)).clamp(0.0, 1.0);
    let q = (v * (1.0 - s * f)).clamp(0.0, 1.0);
    let t = (v * (1.0 - s * (1.0 - f))).clamp(0.0, 1.0);
    match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn crops_keep_95_percent_and_cover_every_offset() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let mut seen_x = [false; 33];
        for _ in 0..2000 {
            let b = random_crop(640, 480, 0.95, &mut rng);
            assert_eq!((b.width, b.height), (608, 456));
            assert!(b.x + b.width <= 640 && b.y + b.height <= 480);
            seen_x[b.x] = true;
        }
        assert!(seen_x.iter().all(|s| *s), "every x offset 0..=32 drawn");
        assert_eq!(
            center_crop(640, 480, 0.95),
            CropBox {
                x: 16,
                y: 12,
                width: 608,
                height: 456
            }
        );
        assert_eq!(
            CropBox {
                x: 2,
                y: 1,
                width: 1,
                height: 1
            }
            .offset_rgb8(10),
            36
        );
    }

    #[test]
    fn draws_stay_in_their_ranges_and_every_order_comes() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        let mut orders = std::collections::BTreeSet::new();
        for _ in 0..3000 {
            let d = ColorJitter::RECIPE.draw(&mut rng);
            assert!((0.7..=1.3).contains(&d.brightness));
            assert!((0.6..=1.4).contains(&d.contrast));
            assert!((0.5..=1.5).contains(&d.saturation));
            assert!((-0.08..=0.08).contains(&d.hue));
            orders.insert(format!("{:?}", d.order));
        }
        assert_eq!(orders.len(), 24);
    }

    #[test]
    fn a_grey_image_keeps_its_hue_and_saturation_and_values_stay_in_range() {
        let mut img = vec![0.5f32; 12];
        adjust_hue(&mut img, 4, 0.3);
        adjust_saturation(&mut img, 4, 1.5);
        // torchvision's grey weights sum to 0.9999, so saturation moves grey by 2.5e-5.
        assert!(img.iter().all(|v| (v - 0.5).abs() < 1e-4), "{img:?}");
        adjust_brightness(&mut img, 3.0);
        assert!(img.iter().all(|v| *v == 1.0));
    }
}
