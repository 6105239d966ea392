//! fusion::geometry against numpy / scipy on the synthetic KITTI-shaped fixture made by
//! `fixtures/make_geometry.py` (`kitti/calib.txt`, `kitti/cloud.bin`, `kitti/geometry.json`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use std::path::PathBuf;

use roadctx_fusion::geometry::{depth_image, lidar_bev, radar_polar_to_bev, BevSpec, Projector};
use roadctx_fusion::sensors::kitti::read_calib;
use roadctx_fusion::sensors::lidar::read_kitti_bin;
use roadctx_fusion::sensors::radar::PolarScan;
use serde_json::Value;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/kitti")
}

fn fixture() -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir().join("geometry.json")).unwrap()).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

fn usizes(v: &Value) -> Vec<usize> {
    serde_json::from_value(v.clone()).unwrap()
}

fn projector() -> Projector {
    let calib = read_calib(&dir().join("calib.txt")).unwrap();
    Projector::from_kitti(&calib, 1242, 375)
}

#[test]
fn projection_matches_numpy() {
    let f = fixture();
    let p = &f["projection"];
    let cloud = read_kitti_bin(&dir().join("cloud.bin")).unwrap();
    assert_eq!(cloud.len(), 800);
    let px = projector().project(&cloud);
    let idx = usizes(&p["index"]);
    assert_eq!(
        px.iter().map(|q| q.index as usize).collect::<Vec<_>>(),
        idx,
        "kept set differs"
    );
    let (u, v, d) = (f64s(&p["u"]), f64s(&p["v"]), f64s(&p["depth"]));
    for (k, q) in px.iter().enumerate() {
        // pixels are returned as f32: compare at f32 precision of ~1000-px values
        assert!(
            (f64::from(q.u) - u[k]).abs() < 1e-3,
            "u of point {}",
            q.index
        );
        assert!(
            (f64::from(q.v) - v[k]).abs() < 1e-3,
            "v of point {}",
            q.index
        );
        assert!(
            (f64::from(q.depth_m) - d[k]).abs() < 1e-4,
            "depth of point {}",
            q.index
        );
    }
    // the hand-placed points: 0 and 1 duplicate, 3 behind, 4 closer than MIN_DEPTH_M
    assert!(idx.contains(&0) && idx.contains(&1) && idx.contains(&2));
    assert!(!idx.contains(&3) && !idx.contains(&4));
}

#[test]
fn depth_image_matches_numpy() {
    let f = fixture();
    let e = &f["depth_image"];
    let cloud = read_kitti_bin(&dir().join("cloud.bin")).unwrap();
    let img = depth_image(&projector(), &cloud);
    assert_eq!(img.filled(), e["filled"].as_u64().unwrap() as usize);
    let pixels = usizes(&e["pixels"]);
    let depth = f64s(&e["depth"]);
    for (k, d) in pixels.iter().zip(depth) {
        assert!((f64::from(img.depth_m[*k]) - d).abs() < 1e-4, "pixel {k}");
        assert!(img.intensity[*k] > 0.0 || cloud.intensity.contains(&0.0));
    }
    let png = img.to_luma8(80.0);
    assert_eq!(png.dimensions(), (1242, 375));
    assert_eq!(png.pixels().filter(|p| p.0[0] > 0).count(), img.filled());
}

#[test]
fn lidar_bev_matches_numpy() {
    let f = fixture();
    let b = &f["bev"];
    let (x, y, z) = (f64s(&b["x"]), f64s(&b["y"]), f64s(&b["z"]));
    let spec = BevSpec {
        x_m: (x[0], x[1]),
        y_m: (y[0], y[1]),
        z_m: (z[0], z[1]),
        resolution_m: b["res"].as_f64().unwrap(),
    };
    let cloud = read_kitti_bin(&dir().join("cloud.bin")).unwrap();
    let g = lidar_bev(&cloud, &spec).unwrap();
    assert_eq!(
        (g.rows, g.cols),
        (
            b["rows"].as_u64().unwrap() as usize,
            b["cols"].as_u64().unwrap() as usize
        )
    );
    let cells = usizes(&b["cells"]);
    let count = usizes(&b["count"]);
    let height = f64s(&b["height"]);
    let inten = f64s(&b["intensity"]);
    assert_eq!(g.count.iter().filter(|c| **c > 0).count(), cells.len());
    for (k, &c) in cells.iter().enumerate() {
        assert_eq!(g.count[c] as usize, count[k], "count of cell {c}");
        assert!(
            (f64::from(g.height_m[c]) - height[k]).abs() < 1e-6,
            "height of cell {c}"
        );
        assert!(
            (f64::from(g.intensity[c]) - inten[k]).abs() < 1e-7,
            "intensity of cell {c}"
        );
    }
    let bad = BevSpec {
        resolution_m: 0.0,
        ..spec
    };
    assert!(lidar_bev(&cloud, &bad).is_err());
}

#[test]
fn radar_polar_to_bev_matches_scipy_map_coordinates() {
    let f = fixture();
    let r = &f["radar"];
    let scan = PolarScan {
        azimuths: r["azimuths"].as_u64().unwrap() as usize,
        range_cells: r["range_cells"].as_u64().unwrap() as usize,
        power: f64s(&r["polar"]).into_iter().map(|v| v as f32).collect(),
        range_resolution_m: r["range_res"].as_f64().unwrap(),
    };
    let size = r["size"].as_u64().unwrap() as usize;
    let bev = radar_polar_to_bev(&scan, size, r["res"].as_f64().unwrap()).unwrap();
    let want = f64s(&r["bev"]);
    assert_eq!(bev.power.len(), want.len());
    let mut nonzero = 0;
    for (k, (a, b)) in bev.power.iter().zip(&want).enumerate() {
        assert!((f64::from(*a) - b).abs() < 1e-5, "pixel {k}: {a} vs {b}");
        nonzero += usize::from(*b != 0.0);
    }
    assert!(nonzero > size * size / 2);
    assert!(radar_polar_to_bev(&scan, 0, 1.0).is_err());
}
