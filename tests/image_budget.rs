//! Images are decoded within a pixel budget checked from the header: a small PNG, JPEG or
//! TIFF whose header declares a huge image is refused with a clear message before anything
//! is decoded, by every verb that reads images, and the budget is configurable.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-img-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn encode(w: u32, h: u32, format: image::ImageFormat) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 128]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// A 16-bit grey PNG whose IHDR declares `w` × `h` (its data is that of an 8 × 8 image).
fn png_declaring(w: u32, h: u32) -> Vec<u8> {
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(8, 8, image::Luma([29_315]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    let mut b = out.into_inner();
    assert_eq!(&b[12..16], b"IHDR");
    b[16..20].copy_from_slice(&w.to_be_bytes());
    b[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32fast::hash(&b[12..29]);
    b[29..33].copy_from_slice(&crc.to_be_bytes());
    b
}

/// A baseline JPEG whose SOF0 declares `w` × `h`.
fn jpeg_declaring(w: u16, h: u16) -> Vec<u8> {
    let mut b = encode(16, 16, image::ImageFormat::Jpeg);
    let sof = b
        .windows(2)
        .position(|m| m == [0xff, 0xc0])
        .expect("a SOF0 marker");
    b[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    b[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    b
}

/// A TIFF whose first IFD declares `w` × `h`.
fn tiff_declaring(w: u32, h: u32) -> Vec<u8> {
    let mut b = encode(16, 16, image::ImageFormat::Tiff);
    assert_eq!(&b[..2], b"II");
    let ifd = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(b[ifd..ifd + 2].try_into().unwrap()) as usize;
    let mut patched = 0;
    for e in 0..n {
        let at = ifd + 2 + 12 * e;
        let tag = u16::from_le_bytes(b[at..at + 2].try_into().unwrap());
        let v = match tag {
            256 => w,
            257 => h,
            _ => continue,
        };
        let ty = u16::from_le_bytes(b[at + 2..at + 4].try_into().unwrap());
        if ty == 3 {
            b[at + 8..at + 10].copy_from_slice(&(v as u16).to_le_bytes());
        } else {
            b[at + 8..at + 12].copy_from_slice(&v.to_le_bytes());
        }
        patched += 1;
    }
    assert_eq!(patched, 2, "width and length tags");
    b
}

fn roadctx(args: &[&str], budget: Option<&str>) -> (Option<i32>, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_roadctx"));
    c.args(args).env_remove("ROADCTX_MAX_IMAGE_PIXELS");
    if let Some(b) = budget {
        c.env("ROADCTX_MAX_IMAGE_PIXELS", b);
    }
    let out = c.output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code(), text)
}

fn assert_over_budget(args: &[&str], file: &Path, declared: &str) {
    let (code, text) = roadctx(args, None);
    assert_eq!(code, Some(1), "`roadctx {}`: {text}", args.join(" "));
    let name = file.file_name().unwrap().to_string_lossy();
    assert!(text.contains(name.as_ref()), "names the file: {text}");
    assert!(
        text.contains(declared),
        "says what the header declares: {text}"
    );
    assert!(text.contains("more than the budget of 67108864"), "{text}");
    assert!(!text.contains("panicked"), "{text}");
}

#[test]
fn headers_declaring_huge_images_are_refused_before_decoding() {
    let d = scratch("huge");
    let png = d.join("huge16.png");
    std::fs::write(&png, png_declaring(15_000, 15_000)).unwrap();
    let jpg = d.join("huge.jpg");
    std::fs::write(&jpg, jpeg_declaring(20_000, 20_000)).unwrap();
    let tif = d.join("huge.tif");
    std::fs::write(&tif, tiff_declaring(20_000, 20_000)).unwrap();
    assert!(std::fs::metadata(&jpg).unwrap().len() < 4096);
    let (p, j, t) = (
        png.display().to_string(),
        jpg.display().to_string(),
        tif.display().to_string(),
    );
    assert_over_budget(&["inspect", &p], &png, "15000 × 15000 = 225000000 pixels");
    assert_over_budget(&["inspect", &j], &jpg, "20000 × 20000 = 400000000 pixels");
    assert_over_budget(&["inspect", &t], &tif, "20000 × 20000 = 400000000 pixels");
    // the image-fusion and detection readers go through the same budget
    assert_over_budget(
        &["metrics", "image", "--fused", &j, "--a", &j, "--b", &j],
        &jpg,
        "20000 × 20000",
    );
    let out = d.join("det").display().to_string();
    let (_, text) = roadctx(&["detect", "--detector", "edge", &p, "--out", &out], None);
    assert!(text.contains("more than the budget"), "{text}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn the_budget_is_configurable() {
    let d = scratch("budget");
    let png = d.join("small.png");
    std::fs::write(&png, encode(300, 200, image::ImageFormat::Png)).unwrap();
    let p = png.display().to_string();
    let (code, text) = roadctx(&["inspect", &p], None);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("image: 300 × 200"), "{text}");
    let (code, text) = roadctx(&["inspect", &p], Some("50000"));
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("300 × 200 = 60000 pixels, more than the budget of 50000"),
        "{text}"
    );
    let (code, text) = roadctx(&["inspect", &p], Some("60000"));
    assert_eq!(code, Some(0), "{text}");
    let _ = std::fs::remove_dir_all(&d);
}
