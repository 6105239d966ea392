//! `roadctx inspect`: read any supported sensor file and print what it holds.

use std::path::Path;

use roadctx_fusion::sensors::{self, kitti, lidar, nmea, thermal, wav, FileKind};

/// Print what sensor files hold (type detected by extension and content).
///
/// Supported: NMEA logs, thermal CSV (points or frame), PNG/JPEG/TIFF images (16-bit grey
/// shown as a radiometric frame in centikelvin), KITTI velodyne `.bin`, PCD, KITTI
/// calibration and label files, WAV. A file that cannot be read is reported and the others
/// are still inspected; the exit code is 1 if any failed.
#[derive(clap::Args)]
pub struct Args {
    /// Files to inspect.
    #[arg(required = true)]
    files: Vec<String>,
    /// How many skipped NMEA lines to list per file.
    #[arg(long, default_value_t = 5)]
    show_skipped: usize,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let mut failed = 0;
    for f in &a.files {
        let path = Path::new(f);
        match inspect(path, a.show_skipped) {
            Ok(lines) => {
                println!("{f}:");
                for l in lines {
                    println!("  {l}");
                }
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                failed += 1;
            }
        }
    }
    Ok(i32::from(failed > 0))
}

/// The range of the finite values, `None` when there is none.
fn range(it: impl Iterator<Item = f32>) -> Option<(f32, f32)> {
    it.filter(|v| v.is_finite()).fold(None, |r, v| match r {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

fn range_line(name: &str, unit: &str, r: Option<(f32, f32)>) -> String {
    match r {
        Some((lo, hi)) => format!("{name}: {lo:.3} .. {hi:.3}{unit}"),
        None => format!("{name}: no finite value"),
    }
}

fn cloud_lines(c: &lidar::PointCloud, out: &mut Vec<String>) {
    out.push(format!("points: {}", c.len()));
    if c.is_empty() {
        return;
    }
    let bad = c
        .xyz
        .iter()
        .filter(|p| p.iter().any(|v| !v.is_finite()))
        .count();
    if bad > 0 {
        out.push(format!(
            "non-finite points: {bad} (NaN or infinite coordinates, left out of the ranges)"
        ));
    }
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        out.push(range_line(axis, " m", range(c.xyz.iter().map(|p| p[k]))));
    }
    out.push(range_line(
        "intensity",
        "",
        range(c.intensity.iter().copied()),
    ));
}

fn inspect(path: &Path, show_skipped: usize) -> anyhow::Result<Vec<String>> {
    let head = {
        use std::io::Read;
        let mut buf = vec![0u8; 512];
        // only a regular file: a FIFO would wait for ever, a device never end
        let mut file = roadctx_grammar::fsread::open_regular(path)?;
        let n = file
            .read(&mut buf)
            .map_err(|e| sensors::SensorError::io(path, e))?;
        buf.truncate(n);
        buf
    };
    let kind = sensors::detect_kind(path, &head);
    let mut out = vec![format!("kind: {kind:?}")];
    match kind {
        FileKind::Nmea => {
            let log = nmea::read_nmea(path)?;
            let (gga, rmc, vtg) = log.counts();
            if gga + rmc + vtg + log.other == 0 && !log.skipped.is_empty() {
                let first = &log.skipped[0];
                anyhow::bail!(
                    "`{}`: no valid NMEA sentence, {} line(s) skipped (first, line {}: {})",
                    path.display(),
                    log.skipped.len(),
                    first.line,
                    first.reason
                );
            }
            out.push(format!(
                "sentences: GGA {gga}, RMC {rmc}, VTG {vtg}, other {}, skipped {}",
                log.other,
                log.skipped.len()
            ));
            for s in log.skipped.iter().take(show_skipped) {
                out.push(format!("skipped {}:{}: {}", path.display(), s.line, s.reason));
            }
            let fixes = log.fixes();
            out.push(format!("fixes: {}", fixes.len()));
            for (label, fix) in [("first", fixes.first()), ("last", fixes.last())] {
                if let Some(fx) = fix {
                    let when = fx
                        .datetime
                        .map(|d| format!("{}Z", d.format("%Y-%m-%dT%H:%M:%S%.3f")))
                        .or(fx.time.map(|t| format!("{} (no date)", t.format("%H:%M:%S%.3f"))))
                        .unwrap_or_else(|| "no time".into());
                    let pos = match (fx.lat_deg, fx.lon_deg) {
                        (Some(la), Some(lo)) => format!("{la:.6}, {lo:.6}"),
                        _ => "no position".into(),
                    };
                    out.push(format!("{label} fix: {when} at {pos} (line {})", fx.line));
                }
            }
        }
        FileKind::ThermalPoints => {
            let r = thermal::read_points(path)?;
            out.push(format!("readings: {}", r.len()));
            if let (Some(a), Some(b)) = (r.first(), r.last()) {
                let (lo, hi) = r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x.temp_c), h.max(x.temp_c)));
                out.push(format!("time: {} .. {} s", a.t_s, b.t_s));
                out.push(format!("temperature: {lo:.2} .. {hi:.2} °C"));
            }
        }
        FileKind::ThermalFrameCsv => {
            let f = thermal::read_frame_csv(path)?;
            let (lo, mean, hi) = f.stats();
            out.push(format!("frame: {} × {} °C, min {lo:.2}, mean {mean:.2}, max {hi:.2}", f.width, f.height));
        }
        FileKind::Image => {
            let img = sensors::camera::read_image(path)?;
            out.push(format!("image: {} × {}, {:?}", img.width(), img.height(), img.color()));
            if sensors::camera::is_grey16(&img) {
                let f = thermal::read_frame_image(path, thermal::RadiometricScale::default())?;
                let (lo, mean, hi) = f.stats();
                out.push(format!("as radiometric frame (centikelvin): min {lo:.2}, mean {mean:.2}, max {hi:.2} °C"));
            }
        }
        FileKind::KittiBin => cloud_lines(&lidar::read_kitti_bin(path)?, &mut out),
        FileKind::Pcd => {
            let (h, c) = lidar::read_pcd(path)?;
            out.push(format!("fields: {}; data: {}", h.fields.join(" "), h.data));
            cloud_lines(&c, &mut out);
        }
        FileKind::KittiCalib => {
            let c = kitti::read_calib(path)?;
            let present: Vec<String> = (0..4).filter(|i| c.p[*i].is_some()).map(|i| format!("P{i}")).collect();
            out.push(format!("projections: {}", present.join(" ")));
            let p2 = c.p2();
            out.push(format!(
                "P2: fx {:.3}, fy {:.3}, cx {:.3}, cy {:.3}",
                p2[(0, 0)],
                p2[(1, 1)],
                p2[(0, 2)],
                p2[(1, 2)]
            ));
            let t = c.tr_velo_to_cam;
            out.push(format!("Tr_velo_to_cam translation: {:.3}, {:.3}, {:.3} m", t[(0, 3)], t[(1, 3)], t[(2, 3)]));
            out.push(format!("Tr_imu_to_velo: {}", if c.tr_imu_to_velo.is_some() { "present" } else { "absent" }));
        }
        FileKind::KittiLabel => {
            let objs = kitti::read_labels(path)?;
            let mut by: std::collections::BTreeMap<&str, usize> = Default::default();
            for o in &objs {
                *by.entry(o.kind.as_str()).or_default() += 1;
            }
            let list: Vec<String> = by.iter().map(|(k, n)| format!("{k} {n}")).collect();
            out.push(format!("objects: {} ({})", objs.len(), list.join(", ")));
        }
        FileKind::Wav => {
            let a = wav::read_wav(path)?;
            out.push(format!(
                "audio: {} Hz, {} channel(s), {:.3} s, {} samples",
                a.sample_rate_hz,
                a.channels,
                a.duration_s(),
                a.samples.len()
            ));
        }
        _ => anyhow::bail!("`{}`: unrecognised file type (expected NMEA, thermal CSV, image, KITTI .bin/calib/label, PCD or WAV)", path.display()),
    }
    Ok(out)
}
