//! The MJPEG path on real JPEG bytes (tools/reference/make_mjpeg_fixture.py made them with
//! Pillow / libjpeg, which is also the reference decode).

use camera::mjpeg::{MjpegDecoder, MjpegError, STANDARD_HUFFMAN_TABLES, has_huffman_tables};
use station_msgs::PixelFormat;

const JPEG: &[u8] = include_bytes!("fixtures/pattern_64x48.jpg");
const REFERENCE_RGB: &[u8] = include_bytes!("fixtures/pattern_64x48.rgb");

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

fn max_abs_diff(a: &[u8], b: &[u8]) -> u8 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

#[test]
fn decodes_like_libjpeg_within_idct_rounding() {
    let mut decoder = MjpegDecoder::new(64, 48, PixelFormat::Rgb8, JPEG.len());
    let mut out = vec![0u8; 64 * 48 * 3];
    decoder.decode_into(JPEG, &mut out).unwrap();
    // Two decoders of one JPEG differ only by IDCT and upsampling rounding.
    let diff = max_abs_diff(&out, REFERENCE_RGB);
    assert!(diff <= 8, "max difference to libjpeg {diff}");
    let mean: f64 = out
        .iter()
        .zip(REFERENCE_RGB)
        .map(|(a, b)| a.abs_diff(*b) as f64)
        .sum::<f64>()
        / out.len() as f64;
    assert!(mean < 1.5, "mean difference to libjpeg {mean}");
}

#[test]
fn a_frame_without_huffman_tables_decodes_with_the_standard_ones() {
    let bare = without_tables(JPEG);
    assert!(!has_huffman_tables(&bare).unwrap());
    assert!(has_huffman_tables(JPEG).unwrap());
    let mut decoder = MjpegDecoder::new(64, 48, PixelFormat::Rgb8, bare.len());
    let (mut a, mut b) = (vec![0u8; 64 * 48 * 3], vec![0u8; 64 * 48 * 3]);
    decoder.decode_into(&bare, &mut a).unwrap();
    decoder.decode_into(JPEG, &mut b).unwrap();
    assert_eq!(a, b, "inserted tables must equal the ones libjpeg wrote");
}

#[test]
fn the_standard_tables_are_the_ones_libjpeg_writes() {
    // The fixture's four DHT segments, in order, are T.81 Annex K.3.
    let bare = without_tables(JPEG);
    let tables_len = JPEG.len() - bare.len();
    assert_eq!(tables_len, STANDARD_HUFFMAN_TABLES.len());
    assert!(
        JPEG.windows(tables_len)
            .any(|w| w == STANDARD_HUFFMAN_TABLES)
    );
}

#[test]
fn gray_and_bgr_outputs() {
    let mut bgr = vec![0u8; 64 * 48 * 3];
    MjpegDecoder::new(64, 48, PixelFormat::Bgr8, JPEG.len())
        .decode_into(JPEG, &mut bgr)
        .unwrap();
    let swapped: Vec<u8> = REFERENCE_RGB
        .chunks(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    assert!(max_abs_diff(&bgr, &swapped) <= 8);
    let mut gray = vec![0u8; 64 * 48];
    MjpegDecoder::new(64, 48, PixelFormat::Gray8, JPEG.len())
        .decode_into(JPEG, &mut gray)
        .unwrap();
    assert!(gray.iter().any(|&g| g > 200) && gray.iter().any(|&g| g < 60));
}

#[test]
fn bad_frames_are_named_errors() {
    let mut decoder = MjpegDecoder::new(64, 48, PixelFormat::Rgb8, JPEG.len());
    let mut out = vec![0u8; 64 * 48 * 3];
    assert_eq!(
        decoder.decode_into(b"not a jpeg", &mut out),
        Err(MjpegError::NotJpeg)
    );
    assert!(matches!(
        decoder.decode_into(&JPEG[..40], &mut out),
        Err(MjpegError::Truncated(_) | MjpegError::Decode(_))
    ));
    let mut wrong = MjpegDecoder::new(640, 480, PixelFormat::Rgb8, JPEG.len());
    let mut big = vec![0u8; 640 * 480 * 3];
    assert!(matches!(
        wrong.decode_into(JPEG, &mut big),
        Err(MjpegError::WrongSize {
            got_w: 64,
            got_h: 48,
            ..
        })
    ));
    assert!(matches!(
        decoder.decode_into(JPEG, &mut out[..10]),
        Err(MjpegError::OutputSize { .. })
    ));
}
