//! Camera and thermal rendering: a road with lanes, kerbs, buildings (urban), shaded vehicles
//! and pedestrians drawn far to near, then the context's degradation (fog by depth, rain
//! streaks and droplets, snow flakes, night darkness with lamps, sensor noise).

use super::{buildings_boxes, Context, FrameWorld, Kind, ObjectState, Pinhole, Rng, LANE_WIDTH_M};
use image::{ImageBuffer, Luma, Rgb, RgbImage};

/// Which camera of the stereo pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraSide {
    /// Left colour camera (KITTI `image_2`).
    Left,
    /// Right colour camera (KITTI `image_3`).
    Right,
}

const ROAD_HALF_M: f64 = 2.0 * LANE_WIDTH_M;

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<[f32; 3]>,
    depth: Vec<f32>,
}

impl Canvas {
    fn fill_rect(&mut self, b: [f64; 4], depth: f64, mut colour: impl FnMut(f64, f64) -> [f32; 3]) {
        let x0 = b[0].max(0.0).floor() as usize;
        let y0 = b[1].max(0.0).floor() as usize;
        let x1 = (b[2].min(self.w as f64 - 1.0)).ceil().max(0.0) as usize;
        let y1 = (b[3].min(self.h as f64 - 1.0)).ceil().max(0.0) as usize;
        let (bw, bh) = ((b[2] - b[0]).max(1e-6), (b[3] - b[1]).max(1e-6));
        for y in y0..=y1.min(self.h.saturating_sub(1)) {
            for x in x0..=x1.min(self.w.saturating_sub(1)) {
                let fx = (x as f64 - b[0]) / bw;
                let fy = (y as f64 - b[1]) / bh;
                if !(0.0..=1.0).contains(&fx) || !(0.0..=1.0).contains(&fy) {
                    continue;
                }
                let i = y * self.w + x;
                self.rgb[i] = colour(fx, fy);
                self.depth[i] = depth as f32;
            }
        }
    }
}

fn unclipped_box(cam: &Pinhole, corners: &[[f64; 3]]) -> Option<([f64; 4], f64)> {
    let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
    let mut d = f64::MAX;
    for c in corners {
        let (u, v, z) = cam.project(*c)?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
        d = d.min(z);
    }
    Some((b, d))
}

fn c3(c: [u8; 3], k: f64) -> [f32; 3] {
    [
        f32::from(c[0]) * k as f32,
        f32::from(c[1]) * k as f32,
        f32::from(c[2]) * k as f32,
    ]
}

fn draw_object(cv: &mut Canvas, cam: &Pinhole, o: &ObjectState) {
    let Some((b, d)) = unclipped_box(cam, &o.corners()) else {
        return;
    };
    let col = o.colour;
    match o.kind {
        Kind::Pedestrian | Kind::Cyclist => cv.fill_rect(b, d, |fx, fy| {
            if fy < 0.16 {
                if (0.3..0.7).contains(&fx) {
                    [205.0, 160.0, 130.0]
                } else {
                    [f32::NAN; 3]
                }
            } else if fy < 0.55 {
                c3(col, 0.8 + 0.2 * (1.0 - fx))
            } else if o.kind == Kind::Cyclist && fy > 0.7 {
                [25.0, 25.0, 25.0]
            } else {
                [45.0, 45.0, 70.0]
            }
        }),
        _ => cv.fill_rect(b, d, |fx, fy| {
            let cabin = if o.kind == Kind::Truck { 0.0 } else { 0.45 };
            if fy < cabin {
                if (0.15..0.85).contains(&fx) {
                    [70.0, 85.0, 105.0]
                } else {
                    [f32::NAN; 3]
                }
            } else if fy > 0.85 && !(0.22..0.78).contains(&fx) {
                [20.0, 20.0, 20.0]
            } else {
                c3(col, 0.75 + 0.25 * (1.0 - fy))
            }
        }),
    }
}

/// Background row by row: sky, road (lanes, dashes), kerb, verge.
fn background(cv: &mut Canvas, cam: &Pinhole, ctx: Context) {
    let hc = cam.height_m();
    let verge: [f32; 3] = match ctx {
        Context::Urban => [150.0, 150.0, 145.0],
        Context::Snow => [225.0, 228.0, 235.0],
        _ => [70.0, 120.0, 55.0],
    };
    let road: [f32; 3] = if ctx == Context::Snow {
        [175.0, 175.0, 180.0]
    } else {
        [95.0, 95.0, 98.0]
    };
    for y in 0..cv.h {
        let dv = y as f64 + 0.5 - cam.cy;
        for x in 0..cv.w {
            let i = y * cv.w + x;
            if dv <= 0.5 {
                let k = (y as f32 / cam.cy.max(1.0) as f32).min(1.0);
                cv.rgb[i] = [120.0 + 60.0 * k, 160.0 + 40.0 * k, 215.0 + 20.0 * k];
                cv.depth[i] = 1.0e4;
                continue;
            }
            let z = cam.f * hc / dv;
            let xc = (x as f64 + 0.5 - cam.cx) * z / cam.f;
            let yv = -(xc + cam.baseline_m);
            let xv = z + 0.27;
            cv.depth[i] = z as f32;
            let ay = yv.abs();
            cv.rgb[i] = if ay < ROAD_HALF_M {
                let line_w = 0.12;
                let edge = (ay - ROAD_HALF_M + 0.3).abs() < line_w;
                let dash = (-1..=1).any(|k| (yv - f64::from(k) * LANE_WIDTH_M).abs() < line_w)
                    && xv.rem_euclid(9.0) < 3.0;
                if edge || dash {
                    [225.0, 225.0, 220.0]
                } else {
                    road
                }
            } else if ay < ROAD_HALF_M + 2.5 {
                [165.0, 160.0, 150.0]
            } else {
                verge
            };
        }
    }
}

/// Something to draw, with its sort key (distance ahead): an object or a building.
type Item<'a> = (f64, Option<&'a ObjectState>, Option<[f64; 5]>);

/// Renders one camera frame of the world.
pub fn render_camera(world: &FrameWorld, cam: &Pinhole, side: CameraSide) -> RgbImage {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut cv = Canvas {
        w,
        h,
        rgb: vec![[0.0; 3]; w * h],
        depth: vec![0.0; w * h],
    };
    let ctx = world.context;
    background(&mut cv, cam, ctx);
    // buildings and objects, far to near
    let mut items: Vec<Item> = Vec::new();
    for b in &world.buildings {
        items.push((b[0], None, Some(*b)));
    }
    for o in &world.objects {
        items.push((o.x_m, Some(o), None));
    }
    items.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, o, b) in items {
        if let Some(o) = o {
            draw_object(&mut cv, cam, o);
        } else if let Some(bd) = b {
            if let Some((bx, d)) = unclipped_box(cam, &buildings_boxes(&bd)) {
                let tone = 120.0 + (bd[4] as f32 * 7.0) % 60.0;
                cv.fill_rect(bx, d, |fx, fy| {
                    let win = (fx * 12.0).fract() < 0.45 && (fy * 8.0).fract() < 0.4;
                    if win {
                        [60.0, 70.0, 90.0]
                    } else {
                        [tone, tone * 0.9, tone * 0.8]
                    }
                });
            }
        }
    }
    // NaN marks transparent parts of a sprite: restore the background behind them
    let mut bg = Canvas {
        w,
        h,
        rgb: vec![[0.0; 3]; w * h],
        depth: vec![0.0; w * h],
    };
    background(&mut bg, cam, ctx);
    for i in 0..w * h {
        if cv.rgb[i][0].is_nan() {
            cv.rgb[i] = bg.rgb[i];
            cv.depth[i] = bg.depth[i];
        }
    }
    let side_seed = match side {
        CameraSide::Left => 11,
        CameraSide::Right => 23,
    };
    let mut rng = Rng::new(world.seed.wrapping_mul(31).wrapping_add(side_seed));
    let s = cam.f / 721.5377;
    degrade(&mut cv, ctx, s, &mut rng, world, cam);
    let mut img = RgbImage::new(cam.width, cam.height);
    let sigma: f32 = match ctx {
        Context::Clear | Context::Urban => 2.0,
        Context::Rain => 6.0,
        Context::Fog => 3.0,
        Context::Snow => 5.0,
        Context::Night => 7.0,
    };
    for (i, px) in img.pixels_mut().enumerate() {
        let n = (rng.f64() as f32 - 0.5) * 3.46 * sigma;
        let c = cv.rgb[i];
        *px = Rgb([
            (c[0] + n).clamp(0.0, 255.0) as u8,
            (c[1] + n).clamp(0.0, 255.0) as u8,
            (c[2] + n).clamp(0.0, 255.0) as u8,
        ]);
    }
    img
}

fn degrade(
    cv: &mut Canvas,
    ctx: Context,
    s: f64,
    rng: &mut Rng,
    world: &FrameWorld,
    cam: &Pinhole,
) {
    let (w, h) = (cv.w, cv.h);
    match ctx {
        Context::Fog => {
            let vis_m = 22.0f32;
            for i in 0..w * h {
                let t = (-cv.depth[i] / vis_m).exp();
                for k in 0..3 {
                    cv.rgb[i][k] = cv.rgb[i][k] * t + 195.0 * (1.0 - t);
                }
            }
        }
        Context::Rain => {
            for p in &mut cv.rgb {
                for v in p.iter_mut() {
                    *v = *v * 0.6 + 115.0 * 0.4;
                }
            }
            let n = w * h / 300;
            for _ in 0..n {
                let x0 = rng.range(0.0, w as f64);
                let y0 = rng.range(0.0, h as f64);
                let len = rng.range(10.0, 28.0) * s;
                for k in 0..len.ceil() as usize {
                    let x = (x0 + k as f64 * 0.3) as usize;
                    let y = (y0 + k as f64) as usize;
                    if x < w && y < h {
                        for v in cv.rgb[y * w + x].iter_mut() {
                            *v = (*v + 70.0).min(255.0);
                        }
                    }
                }
            }
            // droplets on the lens: discs that smear their surroundings
            for _ in 0..10 {
                let cx = rng.range(0.0, w as f64);
                let cy = rng.range(0.0, h as f64);
                let r = rng.range(12.0, 35.0) * s;
                let ri = r.ceil() as i64;
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        if ((dx * dx + dy * dy) as f64) > r * r {
                            continue;
                        }
                        let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                        let (sx, sy) = (cx as i64 - dx / 2, cy as i64 - dy / 2);
                        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                            continue;
                        }
                        let (sx, sy) = (sx.clamp(0, w as i64 - 1), sy.clamp(0, h as i64 - 1));
                        let src = cv.rgb[sy as usize * w + sx as usize];
                        cv.rgb[y as usize * w + x as usize] = [
                            src[0] * 0.8 + 40.0,
                            src[1] * 0.8 + 40.0,
                            src[2] * 0.8 + 45.0,
                        ];
                    }
                }
            }
        }
        Context::Snow => {
            for p in &mut cv.rgb {
                for v in p.iter_mut() {
                    *v = *v * 0.7 + 200.0 * 0.3;
                }
            }
            let n = w * h / 90;
            for _ in 0..n {
                let x0 = rng.range(0.0, w as f64) as i64;
                let y0 = rng.range(0.0, h as f64) as i64;
                let r = (rng.range(0.5, 2.5) * s.max(0.4)).round() as i64;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (x, y) = (x0 + dx, y0 + dy);
                        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                            cv.rgb[y as usize * w + x as usize] = [245.0, 245.0, 250.0];
                        }
                    }
                }
            }
        }
        Context::Night => {
            for p in &mut cv.rgb {
                for v in p.iter_mut() {
                    *v *= 0.12;
                }
            }
            // head lamps (oncoming, y > 0) and tail lamps (going away)
            for o in &world.objects {
                if !o.kind.is_motor_vehicle() {
                    continue;
                }
                let Some((b, _)) = unclipped_box(cam, &o.corners()) else {
                    continue;
                };
                let oncoming = o.y_m > 0.0;
                let colour = if oncoming {
                    [255.0, 250.0, 220.0]
                } else {
                    [230.0, 30.0, 20.0]
                };
                let r = ((b[2] - b[0]) * 0.07).max(1.0);
                for fx in [0.15, 0.85] {
                    let cx = b[0] + fx * (b[2] - b[0]);
                    let cy = b[1] + 0.7 * (b[3] - b[1]);
                    let ri = r.ceil() as i64;
                    for dy in -ri..=ri {
                        for dx in -ri..=ri {
                            let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                                cv.rgb[y as usize * w + x as usize] = colour;
                            }
                        }
                    }
                }
            }
        }
        Context::Clear | Context::Urban => {}
    }
}

/// Renders the radiometric thermal frame (16-bit, centikelvin) seen from the left camera's
/// position at `tw × th` pixels.
pub fn render_thermal(
    world: &FrameWorld,
    left: &Pinhole,
    tw: u32,
    th: u32,
) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    let k = f64::from(tw) / f64::from(left.width.max(1));
    let cam = Pinhole {
        f: left.f * k,
        cx: left.cx * k,
        cy: left.cy * k,
        width: tw,
        height: th,
        baseline_m: 0.0,
    };
    let ctx = world.context;
    let amb = ctx.ambient_c();
    let (w, h) = (tw as usize, th as usize);
    let night = ctx == Context::Night;
    let sky = if matches!(ctx, Context::Fog | Context::Rain | Context::Snow) {
        amb - 4.0
    } else {
        amb - 18.0
    };
    let mut t = vec![0.0f64; w * h];
    let mut depth = vec![1.0e4f64; w * h];
    for y in 0..h {
        let dv = y as f64 + 0.5 - cam.cy;
        for x in 0..w {
            let i = y * w + x;
            if dv <= 0.5 {
                t[i] = sky;
                continue;
            }
            let z = cam.f * cam.height_m() / dv;
            let yv = -((x as f64 + 0.5 - cam.cx) * z / cam.f);
            depth[i] = z;
            t[i] = if yv.abs() < ROAD_HALF_M {
                amb + if night || ctx == Context::Snow {
                    1.0
                } else {
                    7.0
                }
            } else {
                amb + 2.0
            };
        }
    }
    let mut objs: Vec<&ObjectState> = world.objects.iter().collect();
    objs.sort_by(|a, b| b.x_m.total_cmp(&a.x_m));
    let mut draw = |b: [f64; 4], d: f64, temp: &dyn Fn(f64) -> f64| {
        let x0 = b[0].max(0.0).floor() as usize;
        let y0 = b[1].max(0.0).floor() as usize;
        let x1 = b[2].min(w as f64 - 1.0).max(0.0) as usize;
        let y1 = b[3].min(h as f64 - 1.0).max(0.0) as usize;
        for y in y0..=y1.min(h - 1) {
            for x in x0..=x1.min(w - 1) {
                let fy = (y as f64 - b[1]) / (b[3] - b[1]).max(1e-6);
                t[y * w + x] = temp(fy);
                depth[y * w + x] = d;
            }
        }
    };
    for bd in &world.buildings {
        if let Some((b, d)) = unclipped_box(&cam, &buildings_boxes(bd)) {
            draw(b, d, &|_| amb + 4.0);
        }
    }
    for o in objs {
        if let Some((b, d)) = unclipped_box(&cam, &o.corners()) {
            if o.kind.is_motor_vehicle() {
                draw(b, d, &|fy| if fy > 0.5 { amb + 22.0 } else { amb + 9.0 });
            } else {
                draw(b, d, &|_| 33.0);
            }
        }
    }
    let att_m = match ctx {
        Context::Fog => 150.0,
        Context::Rain | Context::Snow => 300.0,
        _ => 1.0e6,
    };
    let mut rng = Rng::new(world.seed.wrapping_mul(17).wrapping_add(5));
    let mut img = ImageBuffer::new(tw, th);
    for (i, px) in img.pixels_mut().enumerate() {
        let a = (-depth[i] / att_m).exp();
        let v = t[i] * a + amb * (1.0 - a) + 0.25 * rng.normal();
        *px = Luma([((v + 273.15) * 100.0).round().clamp(0.0, 65535.0) as u16]);
    }
    img
}
