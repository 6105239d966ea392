//! γ's sensor statistics against numpy on fixed inputs
//! (`fusion/tests/fixtures/context/make_context.py`).

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns unwrap fixture I/O too

use roadctx_fusion::context::{self, Features};
use roadctx_fusion::sensors::{camera, lidar::PointCloud, radar::PolarScan};
use serde_json::Value;

fn fixture() -> Value {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/context/context.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn camera_statistics_match_numpy() {
    let v = fixture();
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/context/image.png"
    );
    let img = camera::read_image(std::path::Path::new(p))
        .unwrap()
        .to_rgb8();
    let mut f = Features::default();
    context::camera_features(&img, &mut f);
    for (name, got) in [
        ("brightness", f.brightness),
        ("contrast", f.contrast),
        ("saturation", f.saturation),
        ("speck_h", f.speck_h),
        ("speck_v", f.speck_v),
    ] {
        let want = v[name].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "{name}: {got} vs numpy {want}");
    }
    assert!(
        f.speck_h > 0.0 && f.speck_v > 0.0,
        "fixture must exercise the speck counts"
    );
}

#[test]
fn lidar_and_radar_statistics_match_numpy() {
    let v = fixture();
    let xyz: Vec<[f32; 3]> = v["cloud"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let a = p.as_array().unwrap();
            [
                a[0].as_f64().unwrap() as f32,
                a[1].as_f64().unwrap() as f32,
                a[2].as_f64().unwrap() as f32,
            ]
        })
        .collect();
    let cloud = PointCloud {
        intensity: vec![0.0; xyz.len()],
        xyz,
    };
    let got = context::lidar_isolated(&cloud, -1.73).unwrap();
    let want = v["lidar_isolated"].as_f64().unwrap();
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    assert!(want > 0.0 && want < 1.0);
    let r = &v["radar"];
    let scan = PolarScan {
        azimuths: r["azimuths"].as_u64().unwrap() as usize,
        range_cells: r["range_cells"].as_u64().unwrap() as usize,
        power: r["power"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect(),
        range_resolution_m: r["res_m"].as_f64().unwrap(),
    };
    let got = context::radar_clutter(&scan).unwrap();
    let want = v["radar_clutter"].as_f64().unwrap();
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
}
