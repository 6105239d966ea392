//! Ranging sensors: a ray-cast LiDAR (64 beams, HDL-64E elevations, over 360°) and a polar
//! scanning radar (RADIATE Navtech geometry) with speckle and, in urban frames, building
//! walls and multipath ghosts. Weather adds LiDAR dropout and spurious near returns.

use super::{buildings_boxes, Context, FrameWorld, Kind, Rng, RADAR_RES_M, SENSOR_HEIGHT_M};
use crate::sensors::lidar::PointCloud;
use image::{GrayImage, Luma};

const MAX_RANGE_M: f64 = 100.0;

/// Ray against an oriented box given by centre, yaw, half extents and z range; returns the
/// entry distance.
fn ray_box(
    o: [f64; 3],
    d: [f64; 3],
    c: [f64; 2],
    yaw: f64,
    half: [f64; 2],
    z: [f64; 2],
) -> Option<f64> {
    let (s, co) = (-yaw).sin_cos();
    let (px, py) = (o[0] - c[0], o[1] - c[1]);
    let po = [co * px - s * py, s * px + co * py, o[2]];
    let dd = [co * d[0] - s * d[1], s * d[0] + co * d[1], d[2]];
    let lo = [-half[0], -half[1], z[0]];
    let hi = [half[0], half[1], z[1]];
    let (mut t0, mut t1) = (0.0f64, MAX_RANGE_M);
    for k in 0..3 {
        if dd[k].abs() < 1e-12 {
            if po[k] < lo[k] || po[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - po[k]) / dd[k], (hi[k] - po[k]) / dd[k]);
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    (t0 > 0.0).then_some(t0)
}

/// A box to ray-cast: centre (x, y), yaw, half extents, z range, reflectance.
type Solid = ([f64; 2], f64, [f64; 2], [f64; 2], f32);

/// Casts `beams × az_steps` rays from the sensor; returns the KITTI-style cloud.
pub fn cast_lidar(world: &FrameWorld, beams: usize, az_steps: usize) -> PointCloud {
    let ctx = world.context;
    let mut rng = Rng::new(world.seed.wrapping_mul(7).wrapping_add(3));
    let (sigma, drop, spurious, spur_max) = match ctx {
        Context::Clear => (0.02, 0.0, 0.0, 1.0),
        Context::Rain => (0.03, 0.08, 0.01, 5.0),
        Context::Fog => (0.03, 0.06, 0.02, 8.0),
        Context::Snow => (0.05, 0.25, 0.07, 12.0),
        Context::Night => (0.02, 0.0, 0.0, 1.0),
        Context::Urban => (0.03, 0.05, 0.03, 40.0),
    };
    // dark bodies return less at night (the paper's Table 1 marks LiDAR weak at night)
    let object_drop = if ctx == Context::Night { 0.35 } else { 0.0 };
    let objs: Vec<Solid> = world
        .objects
        .iter()
        .map(|o| {
            let (l, w, h) = o.kind.size_m();
            let refl = if o.kind.is_motor_vehicle() {
                0.55
            } else {
                0.35
            };
            (
                [o.x_m, o.y_m],
                o.yaw_rad,
                [l / 2.0, w / 2.0],
                [-SENSOR_HEIGHT_M, -SENSOR_HEIGHT_M + h],
                refl,
            )
        })
        .chain(world.buildings.iter().map(|b| {
            let c = buildings_boxes(b);
            (
                [(b[0] + b[1]) / 2.0, (b[2] + b[3]) / 2.0],
                0.0,
                [(b[1] - b[0]) / 2.0, (b[3] - b[2]) / 2.0],
                [c[0][2], c[4][2]],
                0.3,
            )
        }))
        .collect();
    let mut cloud = PointCloud {
        xyz: Vec::with_capacity(beams * az_steps),
        intensity: Vec::with_capacity(beams * az_steps),
    };
    let o = [0.0, 0.0, 0.0];
    for b in 0..beams {
        let el = (2.0 - 26.8 * b as f64 / (beams.max(2) - 1) as f64).to_radians();
        let (se, ce) = el.sin_cos();
        for a in 0..az_steps {
            let az = std::f64::consts::TAU * a as f64 / az_steps as f64;
            let (sa, ca) = az.sin_cos();
            let d = [ce * ca, ce * sa, se];
            let mut best = MAX_RANGE_M;
            let mut refl = 0.0f32;
            let mut is_obj = false;
            if d[2] < -1e-6 {
                let t = -SENSOR_HEIGHT_M / d[2];
                if t < best {
                    best = t;
                    refl = 0.15;
                }
            }
            for (k, (c, yaw, half, z, r)) in objs.iter().enumerate() {
                if let Some(t) = ray_box(o, d, *c, *yaw, *half, *z) {
                    if t < best {
                        best = t;
                        refl = *r;
                        is_obj = k < world.objects.len();
                    }
                }
            }
            if spurious > 0.0 && rng.f64() < spurious {
                let t = rng.range(1.0, spur_max);
                if t < best {
                    best = t;
                    refl = 0.05;
                }
            } else if best >= MAX_RANGE_M
                || rng.f64() < drop * (best / 40.0).clamp(0.3, 1.5)
                || (is_obj && rng.f64() < object_drop)
            {
                continue;
            }
            if best >= MAX_RANGE_M {
                continue;
            }
            let r = best + sigma * rng.normal();
            cloud
                .xyz
                .push([(r * d[0]) as f32, (r * d[1]) as f32, (r * d[2]) as f32]);
            cloud
                .intensity
                .push((refl + 0.03 * rng.normal() as f32).clamp(0.0, 1.0));
        }
    }
    cloud
}

/// Renders the polar radar scan: `azimuths` rows (clockwise from forward) × `cells` range
/// cells of [`RADAR_RES_M`], 8-bit power.
pub fn render_radar(world: &FrameWorld, azimuths: usize, cells: usize) -> GrayImage {
    let ctx = world.context;
    let mut rng = Rng::new(world.seed.wrapping_mul(13).wrapping_add(9));
    let extra = match ctx {
        Context::Rain => 0.02,
        Context::Snow => 0.03,
        Context::Urban => 0.03,
        _ => 0.0,
    };
    let mut p = vec![0.0f64; azimuths * cells];
    for v in &mut p {
        *v = 0.03 + extra + 0.03 * -(rng.f64().max(1e-9)).ln();
    }
    let rows_per_rad = azimuths as f64 / std::f64::consts::TAU;
    let blob = |p: &mut Vec<f64>, range_m: f64, az: f64, amp: f64, half_az: f64| {
        let r0 = range_m / RADAR_RES_M;
        let a0 = az.rem_euclid(std::f64::consts::TAU) * rows_per_rad;
        let ha = (half_az * rows_per_rad).max(1.0);
        for da in -(ha.ceil() as i64)..=(ha.ceil() as i64) {
            let row = (a0.round() as i64 + da).rem_euclid(azimuths as i64) as usize;
            for dr in -3i64..=3 {
                let c = r0.round() as i64 + dr;
                if c < 0 || c >= cells as i64 {
                    continue;
                }
                let g = (-(dr as f64).powi(2) / 3.0 - (da as f64 / ha).powi(2)).exp();
                let i = row * cells + c as usize;
                p[i] = p[i].max(amp * g);
            }
        }
    };
    for o in &world.objects {
        let (l, w, _) = o.kind.size_m();
        let range = o.x_m.hypot(o.y_m) - l.min(w) / 2.0;
        let az = (-o.y_m).atan2(o.x_m);
        let amp = match o.kind {
            Kind::Car | Kind::Van => 0.85,
            Kind::Truck => 0.95,
            Kind::Cyclist => 0.45,
            Kind::Pedestrian => 0.3,
        };
        let half = (w.max(l * 0.5) / 2.0 / range.max(1.0)).atan();
        blob(&mut p, range, az, amp, half);
    }
    if ctx == Context::Urban {
        // building walls: strong returns where each azimuth meets a façade
        for row in 0..azimuths {
            let az = row as f64 / rows_per_rad;
            let (dx, dy) = (az.cos(), -az.sin());
            for b in &world.buildings {
                let wall_y = if b[2] > 0.0 { b[2] } else { b[3] };
                if dy.abs() < 1e-6 || wall_y.signum() != dy.signum() {
                    continue;
                }
                let t = wall_y / dy;
                let x = t * dx;
                if x >= b[0] && x <= b[1] && t < cells as f64 * RADAR_RES_M {
                    let c = (t / RADAR_RES_M) as usize;
                    p[row * cells + c] = p[row * cells + c].max(0.7);
                }
            }
        }
        // multipath ghosts in front of the sensor
        for _ in 0..35 {
            let r = rng.range(6.0, 60.0);
            let az = rng.range(-1.0, 1.0);
            blob(&mut p, r, az, rng.range(0.5, 0.9), 0.01);
        }
    }
    GrayImage::from_fn(cells as u32, azimuths as u32, |x, y| {
        Luma([(p[y as usize * cells + x as usize] * 255.0)
            .round()
            .clamp(0.0, 255.0) as u8])
    })
}
