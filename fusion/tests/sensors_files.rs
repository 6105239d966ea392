//! Readers on committed files: PCD written by `fixtures/make_pcd.py` (Python `struct`, from the
//! PCL spec), the KITTI fixtures, and corrupted copies of them (errors, never panics).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use std::path::{Path, PathBuf};

use roadctx_fusion::sensors::kitti::{parse_calib, parse_labels, read_calib};
use roadctx_fusion::sensors::lidar::{parse_kitti_bin, parse_pcd, read_pcd};
use roadctx_fusion::sensors::{detect_kind, FileKind};
use serde_json::Value;

fn fx(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(p)
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fx("pcd/expected.json")).unwrap()).unwrap()
}

#[test]
fn pcd_ascii_and_binary_match_the_writer() {
    let e = expected();
    let xyz: Vec<[f64; 3]> = serde_json::from_value(e["xyz"].clone()).unwrap();
    for (file, key) in [
        ("pcd/mixed_ascii.pcd", "intensity_u1"),
        ("pcd/mixed_binary.pcd", "intensity_u1"),
        ("pcd/xyzi16_binary.pcd", "intensity_u2"),
    ] {
        let inten: Vec<f64> = serde_json::from_value(e[key].clone()).unwrap();
        let (h, c) = read_pcd(&fx(file)).unwrap();
        assert_eq!(h.points, 50, "{file}");
        assert_eq!(c.len(), 50, "{file}");
        for i in 0..50 {
            for (k, want) in xyz[i].iter().enumerate() {
                // the writer stored float32; compare there (serde_json may misround the last f64 digit)
                assert_eq!(c.xyz[i][k], *want as f32, "{file} point {i} axis {k}");
            }
            assert_eq!(f64::from(c.intensity[i]), inten[i], "{file} intensity {i}");
        }
    }
}

#[test]
fn truncated_files_are_errors_not_panics() {
    for file in [
        "pcd/mixed_ascii.pcd",
        "pcd/mixed_binary.pcd",
        "pcd/xyzi16_binary.pcd",
    ] {
        let bytes = std::fs::read(fx(file)).unwrap();
        for cut in (0..bytes.len()).step_by(37) {
            let r = parse_pcd(&bytes[..cut], Path::new(file));
            assert!(r.is_err(), "{file} cut at {cut} accepted");
        }
        // flipping bytes never panics
        let mut b = bytes.clone();
        for i in (0..b.len()).step_by(13) {
            b[i] ^= 0x5a;
            let _ = parse_pcd(&b, Path::new(file));
        }
    }
    let bin = std::fs::read(fx("kitti/cloud.bin")).unwrap();
    assert!(parse_kitti_bin(&bin[..bin.len() - 3], Path::new("c.bin")).is_err());
    let calib = std::fs::read_to_string(fx("kitti/calib.txt")).unwrap();
    for cut in (0..calib.len()).step_by(29) {
        // every prefix either parses (P2, R0_rect and Tr complete) or says what is missing
        if let Err(e) = parse_calib(&calib[..cut], Path::new("calib.txt")) {
            assert!(
                e.to_string().starts_with("kitti calibration `calib.txt`"),
                "{e}"
            );
        }
    }
    let _ = parse_labels("Car 1 2\n\u{0}\u{ffff}", Path::new("l"));
}

#[test]
fn calib_fixture_reads() {
    let c = read_calib(&fx("kitti/calib.txt")).unwrap();
    assert!(c.p.iter().all(Option::is_some));
    assert!(c.tr_imu_to_velo.is_some());
    assert!((c.p2()[(0, 0)] - 710.0).abs() < 1e-9);
}

#[test]
fn kinds_are_detected() {
    let head = |p: &str| std::fs::read(fx(p)).unwrap();
    assert_eq!(
        detect_kind(&fx("gpsd/bu353s4.log"), &head("gpsd/bu353s4.log")),
        FileKind::Nmea
    );
    assert_eq!(
        detect_kind(&fx("kitti/calib.txt"), &head("kitti/calib.txt")),
        FileKind::KittiCalib
    );
    assert_eq!(detect_kind(&fx("kitti/cloud.bin"), &[]), FileKind::KittiBin);
    assert_eq!(
        detect_kind(Path::new("x.dat"), b"# .PCD v0.7\nVERSION 0.7\n"),
        FileKind::Pcd
    );
    assert_eq!(
        detect_kind(
            Path::new("000001.txt"),
            b"Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
        ),
        FileKind::KittiLabel
    );
    assert_eq!(
        detect_kind(Path::new("t.csv"), b"time,temp_c\n1,2\n"),
        FileKind::ThermalPoints
    );
    assert_eq!(
        detect_kind(Path::new("f.csv"), b"20,21\n22,23\n"),
        FileKind::ThermalFrameCsv
    );
    assert_eq!(detect_kind(Path::new("x.xyz"), b"hello"), FileKind::Unknown);
}
