//! KITTI object-benchmark text files: calibration (`calib/*.txt`) and labels (`label_2/*.txt`).
//!
//! Calibration lines are `KEY: v1 v2 …`; P0–P3 and Tr_velo_to_cam / Tr_imu_to_velo are 3×4,
//! R0_rect is 3×3. P2, R0_rect and Tr_velo_to_cam are required (they are what projecting
//! LiDAR into the left colour camera needs); the rest are optional. Label lines have 15
//! fields (16 with a detection score), as in the KITTI object devkit's `readme.txt`.

use std::path::Path;

use nalgebra::{Matrix3, Matrix3x4};

use super::{read_text, Place, SensorError};

/// Object classes of KITTI `label_2`.
pub const OBJECT_TYPES: [&str; 9] = [
    "Car",
    "Van",
    "Truck",
    "Pedestrian",
    "Person_sitting",
    "Cyclist",
    "Tram",
    "Misc",
    "DontCare",
];

/// A KITTI object calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiCalib {
    /// Projection matrices of cameras 0–3 (rectified), where given.
    pub p: [Option<Matrix3x4<f64>>; 4],
    /// Rectifying rotation of camera 0.
    pub r0_rect: Matrix3<f64>,
    /// Velodyne → camera 0 rigid transform.
    pub tr_velo_to_cam: Matrix3x4<f64>,
    /// IMU → velodyne rigid transform, where given.
    pub tr_imu_to_velo: Option<Matrix3x4<f64>>,
}

impl KittiCalib {
    /// P2, the left colour camera's projection (always present after parsing).
    pub fn p2(&self) -> Matrix3x4<f64> {
        self.p[2].unwrap_or_else(Matrix3x4::zeros)
    }
}

/// Reads a KITTI calibration file.
pub fn read_calib(path: &Path) -> Result<KittiCalib, SensorError> {
    parse_calib(&read_text(path, "kitti calibration")?, path)
}

/// Parses KITTI calibration text; `path` is used in errors only.
pub fn parse_calib(text: &str, path: &Path) -> Result<KittiCalib, SensorError> {
    const F: &str = "kitti calibration";
    let mut p: [Option<Matrix3x4<f64>>; 4] = [None; 4];
    let mut r0 = None;
    let mut tr = None;
    let mut imu = None;
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((key, rest)) = line.split_once(':') else {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(ln),
                "`KEY: numbers`",
                line,
            ));
        };
        let mut vals = Vec::with_capacity(12);
        for tok in rest.split_whitespace() {
            match tok.parse::<f64>() {
                Ok(v) if v.is_finite() => vals.push(v),
                _ => {
                    return Err(SensorError::malformed(
                        F,
                        path,
                        Place::Line(ln),
                        format!("a number in `{key}`"),
                        tok,
                    ))
                }
            }
        }
        let want = |n: usize| -> Result<(), SensorError> {
            if vals.len() == n {
                Ok(())
            } else {
                Err(SensorError::malformed(
                    F,
                    path,
                    Place::Line(ln),
                    format!("{n} numbers after `{key}:`"),
                    format!("{} numbers", vals.len()),
                ))
            }
        };
        match key.trim() {
            k @ ("P0" | "P1" | "P2" | "P3") => {
                want(12)?;
                let idx = usize::from(k.as_bytes()[1] - b'0');
                p[idx] = Some(Matrix3x4::from_row_slice(&vals));
            }
            "R0_rect" | "R_rect" => {
                want(9)?;
                r0 = Some(Matrix3::from_row_slice(&vals));
            }
            "Tr_velo_to_cam" | "Tr_velo_cam" => {
                want(12)?;
                tr = Some(Matrix3x4::from_row_slice(&vals));
            }
            "Tr_imu_to_velo" | "Tr_imu_velo" => {
                want(12)?;
                imu = Some(Matrix3x4::from_row_slice(&vals));
            }
            _ => {} // other keys (e.g. Tr_cam_to_road) are allowed and ignored
        }
    }
    let missing = |what: &str| {
        SensorError::malformed(F, path, Place::File, format!("a `{what}:` line"), "none")
    };
    if p[2].is_none() {
        return Err(missing("P2"));
    }
    Ok(KittiCalib {
        p,
        r0_rect: r0.ok_or_else(|| missing("R0_rect"))?,
        tr_velo_to_cam: tr.ok_or_else(|| missing("Tr_velo_to_cam"))?,
        tr_imu_to_velo: imu,
    })
}

/// One KITTI `label_2` object.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiObject {
    /// Class name (`Car`, `Pedestrian`, … or `DontCare`).
    pub kind: String,
    /// Truncation in [0, 1] (−1 for DontCare).
    pub truncated: f64,
    /// Occlusion state 0–3 (−1 for DontCare).
    pub occluded: i32,
    /// Observation angle α in radians, [−π, π].
    pub alpha_rad: f64,
    /// 2D box in the left colour image, pixels: left, top, right, bottom.
    pub bbox_px: [f64; 4],
    /// 3D size in metres: height, width, length.
    pub dimensions_m: [f64; 3],
    /// 3D location (bottom centre) in camera coordinates, metres.
    pub location_m: [f64; 3],
    /// Rotation around the camera Y axis, radians.
    pub rotation_y_rad: f64,
    /// Detection score (results files only).
    pub score: Option<f64>,
}

/// Reads a KITTI label file.
pub fn read_labels(path: &Path) -> Result<Vec<KittiObject>, SensorError> {
    parse_labels(&read_text(path, "kitti label")?, path)
}

/// Parses KITTI label text; `path` is used in errors only.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<KittiObject>, SensorError> {
    const F: &str = "kitti label";
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.is_empty() {
            continue;
        }
        if toks.len() != 15 && toks.len() != 16 {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(ln),
                "15 fields (16 with a score)",
                format!("{} fields", toks.len()),
            ));
        }
        if !OBJECT_TYPES.contains(&toks[0]) {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(ln),
                format!("a class among {}", OBJECT_TYPES.join(", ")),
                toks[0],
            ));
        }
        let mut v = [0.0f64; 15];
        for (k, tok) in toks.iter().enumerate().skip(1) {
            v[k - 1] = match tok.parse::<f64>() {
                Ok(x) if x.is_finite() => x,
                _ => {
                    return Err(SensorError::malformed(
                        F,
                        path,
                        Place::Line(ln),
                        format!("a number in field {}", k + 1),
                        tok,
                    ))
                }
            };
        }
        let occ = v[1];
        if occ.fract() != 0.0 || !(-1.0..=3.0).contains(&occ) {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(ln),
                "occlusion -1, 0, 1, 2 or 3 in field 3",
                toks[2],
            ));
        }
        out.push(KittiObject {
            kind: toks[0].to_string(),
            truncated: v[0],
            occluded: occ as i32,
            alpha_rad: v[2],
            bbox_px: [v[3], v[4], v[5], v[6]],
            dimensions_m: [v[7], v[8], v[9]],
            location_m: [v[10], v[11], v[12]],
            rotation_y_rad: v[13],
            score: (toks.len() == 16).then_some(v[14]),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CALIB: &str = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\n\
R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n";

    #[test]
    fn calib_parses_and_requires_keys() {
        let c = parse_calib(CALIB, Path::new("c.txt")).unwrap();
        assert_eq!(c.p2()[(0, 3)], 45.0);
        assert_eq!(c.tr_velo_to_cam[(2, 3)], -0.27);
        assert!(c.p[1].is_none());
        let e = parse_calib("P2: 1 2 3\n", Path::new("c.txt")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "kitti calibration `c.txt`:1: expected 12 numbers after `P2:`, found `3 numbers`"
        );
        let e = parse_calib("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n", Path::new("c.txt")).unwrap_err();
        assert!(e.to_string().contains("`R0_rect:`"), "{e}");
        assert!(parse_calib("P2: 1 0 0 0 0 1 0 nan 0 0 1 0\n", Path::new("c")).is_err());
    }

    #[test]
    fn labels_parse_and_reject() {
        let t =
            "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n\
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10 0.5\n";
        let l = parse_labels(t, Path::new("l.txt")).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(l[0].location_m, [-0.65, 1.71, 46.70]);
        assert_eq!(l[1].score, Some(0.5));
        let e = parse_labels("Bus 0 0 0 0 0 0 0 0 0 0 0 0 0 0\n", Path::new("l.txt")).unwrap_err();
        assert!(e.to_string().contains("found `Bus`"), "{e}");
        let e = parse_labels("Car 0 0 0\n", Path::new("l.txt")).unwrap_err();
        assert!(e.to_string().contains(":1: expected 15 fields"), "{e}");
        assert!(parse_labels("Car 0 7 0 0 0 0 0 0 0 0 0 0 0 0\n", Path::new("l")).is_err());
    }
}
