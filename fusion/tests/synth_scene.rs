//! The scene bench: every file it writes is read back by the sensor readers, labels agree
//! with the calibration, the output is deterministic from the seed, and each context degrades
//! the sensors the way the paper's Table 1 says.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns unwrap fixture I/O too

use roadctx_fusion::context::{self, Features};
use roadctx_fusion::sensors::{camera, kitti, lidar, nmea, radar, thermal, wav};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-synth-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn spec(contexts: Vec<Context>, frames: usize, seed: u64) -> SceneSpec {
    SceneSpec {
        contexts,
        frames,
        seed,
        scale: 0.25,
        ..SceneSpec::default()
    }
}

#[test]
fn every_file_reads_back_and_labels_match_calibration() {
    let d = tmp("read");
    let m = write_scene(&spec(vec![Context::Clear, Context::Urban], 4, 7), &d).unwrap();
    assert_eq!(m.frames.len(), 4);
    assert_eq!(m.frames[0].context, Context::Clear);
    assert_eq!(m.frames[3].context, Context::Urban);
    assert_eq!(m.image_size, [311, 94]);
    let log = nmea::read_nmea(&d.join("gps.nmea")).unwrap();
    assert!(log.skipped.is_empty(), "{:?}", log.skipped);
    assert_eq!(log.fixes().len(), 4);
    for i in 0..4 {
        let s = format!("{i:06}");
        let l = camera::read_image(&d.join("image_2").join(format!("{s}.png"))).unwrap();
        assert_eq!((l.width(), l.height()), (311, 94));
        camera::read_image(&d.join("image_3").join(format!("{s}.png"))).unwrap();
        let c = lidar::read_kitti_bin(&d.join("velodyne").join(format!("{s}.bin"))).unwrap();
        assert!(c.len() > 5_000, "{} points", c.len());
        let r =
            radar::read_polar(&d.join("radar").join(format!("{s}.png")), m.radar_res_m).unwrap();
        assert_eq!((r.azimuths, r.range_cells), (400, 576));
        let t = thermal::read_frame_image(
            &d.join("thermal").join(format!("{s}.png")),
            thermal::RadiometricScale::CENTIKELVIN,
        )
        .unwrap();
        assert_eq!((t.width, t.height), (77, 23));
        let a = wav::read_wav(&d.join("audio").join(format!("{s}.wav"))).unwrap();
        assert!((a.duration_s() - 0.1).abs() < 1e-9);
        let cal = kitti::read_calib(&d.join("calib").join(format!("{s}.txt"))).unwrap();
        let labels = kitti::read_labels(&d.join("label_2").join(format!("{s}.txt"))).unwrap();
        assert_eq!(labels.len(), m.frames[i].objects);
        assert!(!labels.is_empty());
        // the label's 3D bottom centre, through P2, lands inside its 2D box horizontally
        let p2 = cal.p2();
        for o in &labels {
            let [x, y, z] = o.location_m;
            let u = (p2[(0, 0)] * x + p2[(0, 2)] * z + p2[(0, 3)]) / z;
            let v = (p2[(1, 1)] * y + p2[(1, 2)] * z + p2[(1, 3)]) / z;
            let b = o.bbox_px;
            if o.truncated < 0.01 {
                assert!(u >= b[0] - 1.0 && u <= b[2] + 1.0, "u {u} outside {b:?}");
                assert!(
                    (v - b[3]).abs() < 0.35 * (b[3] - b[1]) + 2.0,
                    "v {v} far from bottom of {b:?}"
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn same_seed_same_bytes_other_seed_other_scene() {
    let (a, b, c) = (tmp("da"), tmp("db"), tmp("dc"));
    write_scene(&spec(vec![Context::Rain], 2, 3), &a).unwrap();
    write_scene(&spec(vec![Context::Rain], 2, 3), &b).unwrap();
    write_scene(&spec(vec![Context::Rain], 2, 4), &c).unwrap();
    for f in [
        "image_2/000001.png",
        "velodyne/000001.bin",
        "radar/000001.png",
        "label_2/000001.txt",
        "gps.nmea",
    ] {
        let x = std::fs::read(a.join(f)).unwrap();
        assert_eq!(
            x,
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs for the same seed"
        );
        assert_ne!(
            x,
            std::fs::read(c.join(f)).unwrap(),
            "{f} equal for another seed"
        );
    }
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

fn features(ctx: Context) -> Features {
    let d = tmp(ctx.name());
    write_scene(&spec(vec![ctx], 1, 5), &d).unwrap();
    let mut f = Features::default();
    let img = camera::read_image(&d.join("image_2/000000.png"))
        .unwrap()
        .to_rgb8();
    context::camera_features(&img, &mut f);
    let t = thermal::read_frame_image(
        &d.join("thermal/000000.png"),
        thermal::RadiometricScale::CENTIKELVIN,
    )
    .unwrap();
    f.ground_c = context::thermal_ground_c(&t);
    let c = lidar::read_kitti_bin(&d.join("velodyne/000000.bin")).unwrap();
    f.lidar_isolated = context::lidar_isolated(&c, -1.73);
    f.lidar_points = c.len();
    let r = radar::read_polar(&d.join("radar/000000.png"), 0.175).unwrap();
    f.radar_clutter = context::radar_clutter(&r);
    let _ = std::fs::remove_dir_all(&d);
    f
}

#[test]
fn contexts_degrade_sensors_as_table_1() {
    let clear = features(Context::Clear);
    let night = features(Context::Night);
    let fog = features(Context::Fog);
    let snow = features(Context::Snow);
    let rain = features(Context::Rain);
    let urban = features(Context::Urban);
    for (n, f) in [
        ("clear", clear),
        ("night", night),
        ("fog", fog),
        ("snow", snow),
        ("rain", rain),
        ("urban", urban),
    ] {
        eprintln!("{n}: {f:?}");
    }
    assert!(
        night.brightness < 0.3 * clear.brightness,
        "{night:?} {clear:?}"
    );
    assert!(fog.contrast < 0.7 * clear.contrast, "{fog:?} {clear:?}");
    assert!(rain.contrast < 0.8 * clear.contrast, "{rain:?} {clear:?}");
    assert!(rain.ground_c.unwrap() < clear.ground_c.unwrap() - 5.0);
    assert!(snow.lidar_isolated.unwrap() > clear.lidar_isolated.unwrap_or(0.0) + 0.1);
    assert!(snow.lidar_points < clear.lidar_points);
    assert!(snow.ground_c.unwrap() < 2.0 && clear.ground_c.unwrap() > 15.0);
    assert!(urban.radar_clutter.unwrap() > 2.0 * clear.radar_clutter.unwrap());
}

#[test]
fn bad_parameters_and_track_lines_are_errors() {
    let d = tmp("bad");
    let e = write_scene(
        &SceneSpec {
            frames: 0,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap_err();
    assert!(e.to_string().contains("frames"), "{e}");
    let e = write_scene(
        &SceneSpec {
            scale: 9.0,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap_err();
    assert!(e.to_string().contains("scale"), "{e}");
    std::fs::create_dir_all(&d).unwrap();
    let tracks = d.join("t.jsonl");
    std::fs::write(&tracks, "{\"t_s\":0,\"id\":\"a\",\"class\":\"car\",\"x_m\":10,\"y_m\":0}\n{\"t_s\":1,\"id\":\"b\",\"class\":\"tank\",\"x_m\":1,\"y_m\":0}\n").unwrap();
    let e = write_scene(
        &SceneSpec {
            tracks: Some(tracks),
            frames: 1,
            scale: 0.1,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("line 2") && msg.contains("`tank`"), "{msg}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn track_file_drives_the_labels() {
    let d = tmp("tracks");
    std::fs::create_dir_all(&d).unwrap();
    let tracks = d.join("t.jsonl");
    std::fs::write(
        &tracks,
        "{\"t_s\":0,\"id\":\"a\",\"class\":\"truck\",\"x_m\":20,\"y_m\":-1.75}\n{\"t_s\":1,\"id\":\"a\",\"class\":\"truck\",\"x_m\":30,\"y_m\":-1.75}\n",
    )
    .unwrap();
    let m = write_scene(
        &SceneSpec {
            tracks: Some(tracks),
            frames: 3,
            scale: 0.2,
            ..SceneSpec::default()
        },
        &d.join("s"),
    )
    .unwrap();
    assert_eq!(
        m.frames.iter().map(|f| f.objects).collect::<Vec<_>>(),
        vec![1, 1, 1]
    );
    let l = kitti::read_labels(&d.join("s/label_2/000002.txt")).unwrap();
    assert_eq!(l[0].kind, "Truck");
    // 0.2 s in: 22 m ahead (velodyne x) = camera z 21.73
    assert!(
        (l[0].location_m[2] - 21.73).abs() < 1e-2,
        "{:?}",
        l[0].location_m
    );
    let _ = std::fs::remove_dir_all(&d);
}
