//! Fusion primitives from the outside, as a user runs them: image metrics of a grey image
//! stored as RGB, WAV files holding NaN, LZF-compressed PCD, box fusion and estimation
//! against their independent references, and record fusion on the paper's own table.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-fusion-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> Output {
    roadctx().args(args).output().unwrap()
}

fn stdout_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn en_of_a_grey_image_stored_as_rgb_equals_en_of_the_grey_image() {
    let d = scratch("en");
    // every grey level 0..255 once: EN is exactly 8 bits
    let grey = image::GrayImage::from_fn(16, 16, |x, y| image::Luma([(y * 16 + x) as u8]));
    let rgb = image::RgbImage::from_fn(16, 16, |x, y| {
        let v = (y * 16 + x) as u8;
        image::Rgb([v, v, v])
    });
    let (g, c) = (d.join("grey.png"), d.join("rgb.png"));
    grey.save(&g).unwrap();
    rgb.save(&c).unwrap();
    let metrics = |p: &Path| {
        let p = p.to_str().unwrap();
        stdout_json(&run(&[
            "metrics", "image", "--fused", p, "--a", p, "--b", p, "--format", "json",
        ]))
    };
    let (mg, mc) = (metrics(&g), metrics(&c));
    assert!(
        (mg["en_bits"].as_f64().unwrap() - 8.0).abs() < 1e-12,
        "{mg}"
    );
    assert_eq!(mg["en_bits"], mc["en_bits"], "grey {mg}\nrgb {mc}");
    assert_eq!(mg, mc, "every metric of the twins is equal");
}
