//! Frames and masks are decoded within a dimension cap, and only from regular files.

use nti_seg::source::{decode_image, read_gray_limited, read_rgb, read_rgb_limited, FrameLimits};
use nti_seg::{FrameSource, ImageSequence, SegError};

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// A PNG whose header declares `width`×`height` 8-bit RGB pixels, with one tiny IDAT
/// (whatever follows the header is never reached when the size is refused).
fn png_declaring(width: u32, height: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    // An empty zlib stream (stored block of length 0, final).
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x01, 0x01, 0x00, 0x00, 0xff, 0xff, 0, 0, 0, 1],
    );
    chunk(&mut png, b"IEND", &[]);
    png
}

fn small_png(width: u32, height: u32) -> Vec<u8> {
    let img = image::RgbImage::from_pixel(width, height, image::Rgb([10, 200, 30]));
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .unwrap();
    bytes
}

#[test]
fn a_png_declaring_20000_by_20000_is_refused_before_decoding() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.png");
    std::fs::write(&path, png_declaring(20_000, 20_000)).unwrap();
    let err = read_rgb(&path).unwrap_err().to_string();
    assert!(
        err.contains("20000x20000") && err.contains("limit") && err.contains("huge.png"),
        "{err}"
    );
    let err = read_gray_limited(&path, &FrameLimits::DEFAULT)
        .unwrap_err()
        .to_string();
    assert!(err.contains("20000x20000"), "{err}");
}

#[test]
fn the_cap_is_configurable() {
    let bytes = small_png(100, 50);
    let tight = FrameLimits {
        max_width_px: 64,
        ..FrameLimits::DEFAULT
    };
    let err = decode_image(&bytes, "frame.png", &tight)
        .unwrap_err()
        .to_string();
    assert!(err.contains("100x50") && err.contains("64x4096"), "{err}");
    let img = decode_image(&bytes, "frame.png", &FrameLimits::DEFAULT).unwrap();
    assert_eq!((img.width(), img.height()), (100, 50));
    let tiny_files = FrameLimits {
        max_file_bytes: 10,
        ..FrameLimits::DEFAULT
    };
    let err = decode_image(&bytes, "frame.png", &tiny_files)
        .unwrap_err()
        .to_string();
    assert!(err.contains("over the limit"), "{err}");
}

#[test]
fn an_image_sequence_applies_its_limits() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("000.png"), small_png(100, 50)).unwrap();
    let mut seq = ImageSequence::from_dir(dir.path(), 10.0)
        .unwrap()
        .with_limits(FrameLimits {
            max_height_px: 40,
            ..FrameLimits::DEFAULT
        });
    assert!(matches!(seq.next_frame(), Err(SegError::Image { .. })));
    let mut seq = ImageSequence::from_dir(dir.path(), 10.0).unwrap();
    assert!(seq.next_frame().unwrap().is_some());
}

#[test]
fn garbage_and_empty_files_are_errors_not_panics() {
    for bytes in [
        &b""[..],
        b"\x89PNG\r\n\x1a\n",
        b"not an image at all",
        &[0xff, 0xd8, 0xff],
    ] {
        assert!(decode_image(bytes, "x", &FrameLimits::DEFAULT).is_err());
    }
    let zero = png_declaring(0, 5);
    assert!(decode_image(&zero, "x", &FrameLimits::DEFAULT).is_err());
}

#[cfg(unix)]
#[test]
fn a_fifo_in_place_of_a_frame_is_refused_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.png");
    let status = std::process::Command::new("mkfifo")
        .arg(&path)
        .status()
        .unwrap();
    assert!(status.success());
    let err = read_rgb_limited(&path, &FrameLimits::DEFAULT)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a regular file"), "{err}");
}
