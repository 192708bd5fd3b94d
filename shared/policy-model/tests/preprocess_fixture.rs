//! Frame preprocessing against tools/reference/clip_reference.py (torch interpolate, bilinear,
//! antialiased; centre crop; CLIP mean/std).

use policy_model::preprocess::{CLIP_MEAN, CLIP_STD, ImagePreprocess, PreprocessError};
use station_msgs::PixelFormat;

mod common;
use common::*;

/// (HWC RGB bytes, width, height) of a fixture frame.
fn frame(name: &str) -> (Vec<u8>, usize, usize) {
    let t = &load_fixture("clip", "frames.safetensors")[name];
    let (h, w, _) = t.dims3().unwrap();
    (t.flatten_all().unwrap().to_vec1::<u8>().unwrap(), w, h)
}

fn reference(key: &str) -> Vec<f32> {
    load_fixture("clip", "preprocessed.safetensors")[key]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
}

fn run(name: &str, out_size: usize, format: PixelFormat, bytes: &[u8], stride: usize) -> Vec<f32> {
    let (_, w, h) = frame(name);
    let pre = ImagePreprocess::clip(out_size);
    let mut out = vec![f32::NAN; pre.output_len()];
    pre.for_frame(w, h)
        .unwrap()
        .run(bytes, w, h, stride, format, &mut out)
        .unwrap();
    out
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn matches_the_reference_for_every_fixture() {
    for (name, out_size) in [
        ("a_224x224", 224),
        ("b_224x224", 224),
        ("small_160x120", 224), // enlarge 120 -> 224 (298 wide), crop columns
        ("small_160x120", 64),  // shrink with antialiasing, crop offset 10.5 rounds to even
        ("portrait_120x160", 64), // crop rows
    ] {
        let (bytes, w, _) = frame(name);
        let got = run(name, out_size, PixelFormat::Rgb8, &bytes, 3 * w);
        let err = max_abs_diff(&got, &reference(&format!("{name}@{out_size}")));
        assert!(err < 1e-5, "{name}@{out_size}: max abs error {err}");
    }
}

#[test]
fn a_frame_at_the_model_size_is_only_normalised() {
    let (bytes, w, h) = frame("a_224x224");
    let got = run("a_224x224", 224, PixelFormat::Rgb8, &bytes, 3 * w);
    let plane = w * h;
    for (i, px) in bytes.chunks(3).enumerate() {
        for c in 0..3 {
            let want = (px[c] as f32 / 255.0 - CLIP_MEAN[c]) / CLIP_STD[c];
            assert_eq!(got[c * plane + i], want, "pixel {i} channel {c}");
        }
    }
    // Bit for bit what torch computed, too.
    assert_eq!(got, reference("a_224x224@224"));
}

#[test]
fn bgr_with_padded_rows_equals_rgb() {
    for (name, out_size) in [
        ("small_160x120", 224),
        ("small_160x120", 64),
        ("a_224x224", 224),
    ] {
        let (rgb, w, h) = frame(name);
        let stride = 3 * w + 13;
        let mut bgr = vec![0xAB; stride * h];
        for y in 0..h {
            for x in 0..w {
                let s = &rgb[(y * w + x) * 3..][..3];
                bgr[y * stride + 3 * x..][..3].copy_from_slice(&[s[2], s[1], s[0]]);
            }
        }
        // The last row needs no padding after it.
        bgr.truncate(stride * (h - 1) + 3 * w);
        assert_eq!(
            run(name, out_size, PixelFormat::Bgr8, &bgr, stride),
            run(name, out_size, PixelFormat::Rgb8, &rgb, 3 * w),
            "{name}@{out_size}"
        );
    }
}

#[test]
fn gray_equals_rgb_with_equal_channels() {
    let (rgb, w, h) = frame("small_160x120");
    let gray: Vec<u8> = rgb.chunks(3).map(|p| p[1]).collect();
    let grey_rgb: Vec<u8> = gray.iter().flat_map(|&g| [g, g, g]).collect();
    for out_size in [224, 64] {
        let pre = ImagePreprocess::clip(out_size);
        let mut from_gray = vec![0.0; pre.output_len()];
        pre.preprocess(&gray, w, h, w, PixelFormat::Gray8, &mut from_gray)
            .unwrap();
        let mut from_rgb = vec![0.0; pre.output_len()];
        pre.preprocess(&grey_rgb, w, h, 3 * w, PixelFormat::Rgb8, &mut from_rgb)
            .unwrap();
        assert_eq!(from_gray, from_rgb);
    }
}

#[test]
fn bad_frames_and_buffers_are_refused() {
    let pre = ImagePreprocess::default();
    let p = pre.for_frame(160, 120).unwrap();
    let frame = vec![0u8; 160 * 120 * 3];
    let mut out = vec![0.0; pre.output_len()];
    assert_eq!(
        p.run(&frame, 160, 121, 480, PixelFormat::Rgb8, &mut out),
        Err(PreprocessError::FrameSize {
            width: 160,
            height: 121,
            expected_width: 160,
            expected_height: 120
        })
    );
    assert!(matches!(
        p.run(&frame, 160, 120, 479, PixelFormat::Rgb8, &mut out),
        Err(PreprocessError::Stride { .. })
    ));
    assert!(matches!(
        p.run(&frame[1..], 160, 120, 480, PixelFormat::Rgb8, &mut out),
        Err(PreprocessError::FrameTooShort { needed: 57600, .. })
    ));
    assert!(matches!(
        p.run(&frame, 160, 120, 480, PixelFormat::Rgb8, &mut out[1..]),
        Err(PreprocessError::OutputLen { .. })
    ));
    assert!(matches!(
        pre.for_frame(0, 120),
        Err(PreprocessError::ZeroSize { .. })
    ));
    // A gray frame of the same size is a third as long: fine.
    p.run(
        &frame[..160 * 120],
        160,
        120,
        160,
        PixelFormat::Gray8,
        &mut out,
    )
    .unwrap();
}
