//! Readers on committed files: PCD written by `fixtures/make_pcd.py` (Python `struct`, from the
//! PCL spec) and by PCL itself (`fixtures/pcd/make_compressed.sh`, `binary_compressed`), the
//! KITTI fixtures, and corrupted copies of them (errors, never panics). One test drives PCL's
//! `pcl_convert_pcd_ascii_binary` (Debian `pcl-tools`) live and fails without it.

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

/// The offset just past the compressed data of a `binary_compressed` PCD (PCL pads the
/// file to a page after it).
fn compressed_end(bytes: &[u8]) -> usize {
    let key = b"DATA binary_compressed\n";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len();
    let packed = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    at + 8 + packed
}

#[test]
fn pcd_binary_compressed_written_by_pcl_reads_as_its_ascii_original() {
    let (ha, a) = read_pcd(&fx("pcd/compressed_ascii.pcd")).unwrap();
    let (hc, c) = read_pcd(&fx("pcd/compressed.pcd")).unwrap();
    assert_eq!(ha.data, "ascii");
    assert_eq!(hc.data, "binary_compressed");
    assert_eq!(hc.fields, ["x", "y", "z", "intensity", "time"]);
    assert_eq!(c.len(), 40);
    // exact: every value is a multiple of 1/64, and intensity a 16-bit integer
    assert_eq!(c, a);
    assert_eq!(c.xyz[0], [-3.5, 0.0, -1.5]);
    assert_eq!(c.intensity[39], 38883.0); // 39 · 997
}

#[test]
fn truncated_or_corrupt_compressed_pcd_is_an_error_not_a_panic() {
    let file = "pcd/compressed.pcd";
    let bytes = std::fs::read(fx(file)).unwrap();
    let end = compressed_end(&bytes);
    for cut in 0..end {
        let r = parse_pcd(&bytes[..cut], Path::new(file));
        assert!(r.is_err(), "cut at {cut} of {end} accepted");
    }
    let e = parse_pcd(&bytes[..end - 1], Path::new(file))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("pcd binary_compressed `pcd/compressed.pcd` at byte"),
        "{e}"
    );
    let key = b"DATA binary_compressed\n";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len();
    let mut refused = 0;
    for i in at + 8..end {
        for bit in [0x01u8, 0x20, 0x80] {
            let mut b = bytes.clone();
            b[i] ^= bit;
            refused += usize::from(parse_pcd(&b, Path::new(file)).is_err());
        }
    }
    assert!(refused > 0, "no corrupted copy was refused");
    // sizes that disagree with the header
    let mut b = bytes.clone();
    b[at + 4..at + 8].copy_from_slice(&879u32.to_le_bytes());
    let e = parse_pcd(&b, Path::new(file)).unwrap_err().to_string();
    assert!(e.contains("uncompressed size of 880 bytes"), "{e}");
    let mut b = bytes.clone();
    b[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(parse_pcd(&b, Path::new(file)).is_err());
}

#[test]
fn pcl_tools_binary_compressed_of_a_random_cloud_reads_back_exactly() {
    let tool = "pcl_convert_pcd_ascii_binary";
    let dir = std::env::temp_dir().join(format!("roadctx-pcl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // a cloud of 1000 points with a COUNT 3 field between z and intensity; values k/64
    let n = 1000;
    let mut seed = 0x2545_f491_u64;
    let mut next = |m: u64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed % m
    };
    let mut text = format!(
        "VERSION 0.7\nFIELDS x y z normal intensity\nSIZE 4 4 4 4 1\nTYPE F F F F U\n\
         COUNT 1 1 1 3 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n"
    );
    for _ in 0..n {
        let mut v = |m| (next(m) as f64 - (m / 2) as f64) / 64.0;
        let row = [v(8192), v(8192), v(512), v(128), v(128), v(128)];
        let row: Vec<String> = row.iter().map(|x| format!("{x}")).collect();
        text.push_str(&format!("{} {}\n", row.join(" "), next(256)));
    }
    let (src, out) = (dir.join("in.pcd"), dir.join("out.pcd"));
    std::fs::write(&src, &text).unwrap();
    let status = std::process::Command::new(tool)
        .arg(&src)
        .arg(&out)
        .arg("2")
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run `{tool}` ({e}): install Debian `pcl-tools` (scripts/test.sh does)")
        });
    assert!(status.status.success(), "{tool}: {status:?}");
    let (_, want) = read_pcd(&src).unwrap();
    let (h, got) = read_pcd(&out).unwrap();
    assert_eq!(h.data, "binary_compressed");
    assert_eq!(got.len(), n);
    assert_eq!(got, want);
    std::fs::remove_dir_all(&dir).ok();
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

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-sensors-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn wav_samples_are_scaled_to_unit_range() {
    let p = tmp("a.wav");
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: 8000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&p, spec).unwrap();
    for s in [i16::MAX, i16::MIN, 0, 16384] {
        w.write_sample(s).unwrap();
    }
    w.finalize().unwrap();
    let a = roadctx_fusion::sensors::wav::read_wav(&p).unwrap();
    assert_eq!((a.sample_rate_hz, a.channels), (8000, 2));
    assert_eq!(a.samples, vec![32767.0 / 32768.0, -1.0, 0.0, 0.5]);
    assert!((a.duration_s() - 2.0 / 8000.0).abs() < 1e-15);
    std::fs::write(&p, b"RIFF\x10\x00\x00\x00WAVEjunk").unwrap();
    let e = roadctx_fusion::sensors::wav::read_wav(&p).unwrap_err();
    assert!(e.to_string().starts_with("wav `"), "{e}");
}

#[test]
fn polar_radar_png_reads_and_converts() {
    let p = tmp("radar.png");
    // 8 azimuths × 4 range cells; azimuth 0 (forward) bright
    let img = image::GrayImage::from_fn(4, 8, |_, y| image::Luma([if y == 0 { 255 } else { 0 }]));
    img.save(&p).unwrap();
    let scan = roadctx_fusion::sensors::radar::read_polar(&p, 1.0).unwrap();
    assert_eq!((scan.azimuths, scan.range_cells), (8, 4));
    assert_eq!(scan.power[0], 1.0);
    let bev = roadctx_fusion::geometry::radar_polar_to_bev(&scan, 8, 1.0).unwrap();
    // straight ahead (row 1, just right of centre column 4) is bright, straight behind is dark
    let at = |i: usize, j: usize| bev.power[i * 8 + j];
    assert!(at(1, 4) > 0.5, "{}", at(1, 4));
    assert!(at(6, 4) < 0.01, "{}", at(6, 4));
    assert!(roadctx_fusion::sensors::radar::read_polar(&p, 0.0).is_err());
}

#[test]
fn gps_track_interpolates_between_real_fixes() {
    use roadctx_fusion::align::{interpolate_gps, GpsPoint, Timed};
    let log = roadctx_fusion::sensors::nmea::read_nmea(&fx("gpsd/bu353s4.log")).unwrap();
    let fixes: Vec<Timed<GpsPoint>> = log
        .fixes()
        .into_iter()
        .filter_map(|f| {
            let t = f.datetime?.and_utc();
            Some(Timed {
                t_s: t.timestamp() as f64 + f64::from(t.timestamp_subsec_millis()) / 1e3,
                value: GpsPoint {
                    lat_deg: f.lat_deg?,
                    lon_deg: f.lon_deg?,
                    altitude_m: f.altitude_m.unwrap_or(f64::NAN),
                    speed_mps: f.speed_mps.unwrap_or(f64::NAN),
                },
            })
        })
        .collect();
    assert_eq!(fixes.len(), 25);
    let mid = 0.5 * (fixes[3].t_s + fixes[4].t_s);
    let g = interpolate_gps(&fixes, mid, 1.5).unwrap();
    let want = 0.5 * (fixes[3].value.lat_deg + fixes[4].value.lat_deg);
    assert!((g.lat_deg - want).abs() < 1e-12);
    assert_eq!(interpolate_gps(&fixes, fixes[24].t_s + 0.5, 1.5), None);
}

#[test]
fn hostile_pcd_headers_are_refused() {
    // a huge COUNT or POINTS must be an error, not an allocation failure or overflow
    let huge = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 9223372036854775807\nPOINTS 1\nDATA ascii\n0 0 0\n";
    assert!(parse_pcd(huge.as_bytes(), Path::new("h.pcd")).is_err());
    let many = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 18446744073709551615\nDATA binary\n";
    assert!(parse_pcd(many.as_bytes(), Path::new("h.pcd")).is_err());
}
