//! Lanes for rules: fills in an observation's `lane` and `lateral_offset_m` when the record
//! lacks them and gives each object its lane's half width, from the site file when there is
//! one, else from lane boundaries estimated from the trajectories of moving objects (the
//! paper's method: "the actual boundaries of the lane are estimated from the actual positions
//! of the moving objects").
//!
//! The estimate: the road axis is the circular mean heading of moving objects (speed above
//! 1 m/s); each position is projected on the axis' right normal; a histogram of these lateral
//! coordinates (0.25 m bins, smoothed over 1 m) has one peak per lane; the lane width is the
//! median gap between neighbouring peaks (3.5 m with a single peak) and the boundaries lie
//! half a width either side of each centre. It is computed once [`WARMUP`] moving
//! observations have been seen and refreshed every [`WARMUP`] more. An object keeps its lane
//! until [`SWITCH_DWELL_US`] after it came within a quarter width of another lane's centre,
//! provided that lane stayed the nearest, so a lane change shows as an offset that grows past
//! the boundary and stays there while the object settles in the new lane (position noise
//! cannot cut it short).

use super::obj::{Interner, Obj, Sym};
use super::site::Site;

/// Moving observations collected before lanes are estimated.
pub const WARMUP: usize = 600;

/// How long after an object came within a quarter width of another lane's centre that lane
/// becomes its own, if it stayed the nearest lane meanwhile. Switching at the first such observation made a lane change's offset
/// beyond the boundary last only while the object moved across 0.7 m (under a second), which
/// position noise of 0.3 m cut below the rules' debounce in a third of SUMO's lane changes.
pub const SWITCH_DWELL_US: i64 = 1_000_000;

/// An object's lane so far, and the lane it may be moving to.
#[derive(Debug, Clone, Copy)]
struct Home {
    lane: u32,
    seen_us: i64,
    cand: u32,
    cand_since_us: i64,
}

const NO_LANE: u32 = u32::MAX;

/// How long an object's lane is remembered after its last observation; after that it starts
/// in the nearest lane, as a new object does.
pub const HOME_MEMORY_US: i64 = 5_000_000;

impl Default for Home {
    fn default() -> Self {
        Home {
            lane: NO_LANE,
            seen_us: i64::MIN,
            cand: NO_LANE,
            cand_since_us: i64::MIN,
        }
    }
}

impl Home {
    /// The lane at `ts`: `near` is the nearest lane; `inside` says whether the position is
    /// within a quarter width of its centre; `n` is the number of lanes.
    fn update(&mut self, ts: i64, near: usize, inside: bool, n: usize) -> usize {
        let fresh = self.lane != NO_LANE
            && ts.saturating_sub(self.seen_us) < HOME_MEMORY_US
            && (self.lane as usize) < n;
        self.seen_us = ts;
        if !fresh {
            self.lane = near as u32;
            self.cand = NO_LANE;
            return near;
        }
        if near == self.lane as usize {
            self.cand = NO_LANE;
        } else if self.cand == near as u32 {
            // Still nearest the candidate: the dwell goes on (noise may scatter a position out
            // of the quarter width without the object leaving the lane).
        } else if inside {
            self.cand = near as u32;
            self.cand_since_us = ts;
        } else {
            self.cand = NO_LANE;
        }
        if self.cand != NO_LANE && ts - self.cand_since_us >= SWITCH_DWELL_US {
            self.lane = self.cand;
            self.cand = NO_LANE;
        }
        self.lane as usize
    }
}

/// Lane state: the site's lanes, or the estimate.
#[derive(Debug, Clone, Default)]
pub struct LaneModel {
    site: bool,
    origin: Option<(f64, f64)>,
    samples: Vec<(f64, f64, f64)>,
    heading_sum: (f64, f64),
    /// Estimated road axis heading (degrees) and lane centres (m, lateral coordinate).
    estimate: Option<Estimate>,
    home: Vec<Home>,
    lane_syms: Vec<Sym>,
    seen_moving: usize,
}

/// Lanes estimated from trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Road axis, degrees clockwise from north.
    pub heading_deg: f64,
    /// Lane centres on the right normal of the axis, metres, ascending.
    pub centres: Vec<f64>,
    /// Lane width, metres.
    pub width_m: f64,
}

const M_PER_DEG: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;

impl LaneModel {
    /// A model; `site` says whether a site file gives the lanes.
    pub fn new(site: bool) -> LaneModel {
        LaneModel {
            site,
            ..LaneModel::default()
        }
    }

    /// Whether half widths are available (a site, or an estimate so far).
    pub fn active(&self) -> bool {
        self.site || self.estimate.is_some() || self.seen_moving > 0
    }

    /// The current estimate, if any.
    pub fn estimate(&self) -> Option<&Estimate> {
        self.estimate.as_ref()
    }

    fn local(&mut self, lat: f64, lon: f64) -> (f64, f64) {
        let o = *self.origin.get_or_insert((lat, lon));
        (
            (lon - o.1) * M_PER_DEG * o.0.to_radians().cos(),
            (lat - o.0) * M_PER_DEG,
        )
    }

    fn lateral(&self, est: &Estimate, x: f64, y: f64) -> f64 {
        let h = est.heading_deg.to_radians();
        // Right normal of the direction (sin h, cos h) in (east, north).
        x * h.cos() - y * h.sin()
    }

    /// Fills missing `lane` / `lateral_offset_m` of this frame's observations.
    pub fn enrich(&mut self, objs: &mut [Obj], site: Option<&Site>, syms: &mut Interner) {
        if let Some(site) = site {
            for o in objs.iter_mut() {
                if !o.lateral_offset_m.is_nan() && !o.lane.is_none() {
                    continue;
                }
                let lane = if o.lane.is_none() {
                    let Some((i, _)) = self.sticky_site(o, site) else {
                        continue;
                    };
                    o.lane = syms.intern(&site.lanes[i].id);
                    Some(i)
                } else {
                    site.lane_index(syms.name(o.lane))
                };
                if o.lateral_offset_m.is_nan() {
                    if let Some(i) = lane {
                        o.lateral_offset_m = site.offset_from(i, o.lat, o.lon).unwrap_or(f64::NAN);
                    }
                }
            }
            return;
        }
        for o in objs.iter() {
            if o.speed_mps > 1.0 && o.heading_deg.is_finite() {
                let (x, y) = self.local(o.lat, o.lon);
                let h = o.heading_deg.to_radians();
                self.heading_sum.0 += h.sin();
                self.heading_sum.1 += h.cos();
                self.samples.push((x, y, o.heading_deg));
                self.seen_moving += 1;
            }
        }
        if self.samples.len() >= WARMUP {
            self.estimate = estimate(&self.samples, self.heading_sum).or(self.estimate.take());
            self.samples.clear();
            self.heading_sum = (0.0, 0.0);
        }
        let Some(est) = self.estimate.clone() else {
            return;
        };
        if self.lane_syms.len() != est.centres.len() {
            self.lane_syms = (0..est.centres.len())
                .map(|k| syms.intern(&format!("est-{k}")))
                .collect();
        }
        for o in objs.iter_mut() {
            if !o.lateral_offset_m.is_nan() && !o.lane.is_none() {
                continue;
            }
            let (x, y) = self.local(o.lat, o.lon);
            let l = self.lateral(&est, x, y);
            let k = self.sticky(o.object, o.ts_us, l, &est.centres, est.width_m);
            if o.lateral_offset_m.is_nan() {
                o.lateral_offset_m = l - est.centres[k];
            }
            if o.lane.is_none() {
                o.lane = self.lane_syms[k];
            }
        }
    }

    fn sticky_site(&mut self, o: &Obj, site: &Site) -> Option<(usize, f64)> {
        let (near, off) = site.nearest_lane(o.lat, o.lon)?;
        let idx = o.object.0 as usize;
        if self.home.len() <= idx {
            self.home.resize(idx + 1, Home::default());
        }
        let inside = off.abs() <= 0.25 * site.lanes[near].width_m;
        let lane = self.home[idx].update(o.ts_us, near, inside, site.lanes.len());
        Some((lane, off))
    }

    fn sticky(&mut self, obj: Sym, ts: i64, l: f64, centres: &[f64], width: f64) -> usize {
        let near = nearest(centres, l);
        let idx = obj.0 as usize;
        if self.home.len() <= idx {
            self.home.resize(idx + 1, Home::default());
        }
        let inside = (centres[near] - l).abs() <= 0.25 * width;
        self.home[idx].update(ts, near, inside, centres.len())
    }

    /// Forgets the lane memory of an object whose id was released.
    pub fn forget(&mut self, obj: Sym) {
        if let Some(h) = self.home.get_mut(obj.0 as usize) {
            *h = Home::default();
        }
    }

    /// Approximate heap bytes of the per-object lane memory and the pending samples.
    pub fn heap_bytes(&self) -> usize {
        self.home.capacity() * std::mem::size_of::<Home>()
            + self.samples.capacity() * std::mem::size_of::<(f64, f64, f64)>()
    }

    /// Half the width of the object's lane: the site's, else the estimate's, else `NaN`.
    pub fn half_width(&self, o: &Obj, site: Option<&Site>, syms: &Interner) -> f64 {
        if let Some(site) = site {
            return site
                .lane_index(syms.name(o.lane))
                .map(|i| site.lanes[i].width_m / 2.0)
                .unwrap_or(f64::NAN);
        }
        self.estimate.as_ref().map_or(f64::NAN, |e| e.width_m / 2.0)
    }
}

/// Estimates lanes from positions `(x, y, heading)` of moving objects.
pub fn estimate(samples: &[(f64, f64, f64)], heading_sum: (f64, f64)) -> Option<Estimate> {
    if samples.len() < 20 {
        return None;
    }
    let heading = heading_sum.0.atan2(heading_sum.1);
    let (c, s) = (heading.cos(), heading.sin());
    let lat: Vec<f64> = samples.iter().map(|&(x, y, _)| x * c - y * s).collect();
    let lo = lat.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = lat.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let bin = 0.25;
    let n = (((hi - lo) / bin).ceil() as usize + 1).min(4000);
    let mut hist = vec![0f64; n];
    for &l in &lat {
        let i = (((l - lo) / bin) as usize).min(n - 1);
        hist[i] += 1.0;
    }
    // Smooth over +-2 bins (1 m in all).
    let sm: Vec<f64> = (0..n)
        .map(|i| {
            let a = i.saturating_sub(2);
            let b = (i + 2).min(n - 1);
            hist[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        })
        .collect();
    let max = sm.iter().copied().fold(0.0, f64::max);
    let mut peaks: Vec<(f64, f64)> = Vec::new();
    for i in 0..n {
        let left = if i == 0 { -1.0 } else { sm[i - 1] };
        let right = if i + 1 == n { -1.0 } else { sm[i + 1] };
        if sm[i] >= 0.1 * max && sm[i] > left && sm[i] >= right {
            let pos = lo + (i as f64 + 0.5) * bin;
            match peaks.last_mut() {
                Some(p) if pos - p.0 < 2.0 => {
                    if sm[i] > p.1 {
                        *p = (pos, sm[i]);
                    }
                }
                _ => peaks.push((pos, sm[i])),
            }
        }
    }
    let mut centres: Vec<f64> = peaks.iter().map(|p| p.0).collect();
    if centres.is_empty() {
        return None;
    }
    // Refine the histogram peaks with a few 1-D k-means steps over the samples.
    for _ in 0..8 {
        let mut sum = vec![(0.0f64, 0usize); centres.len()];
        for &l in &lat {
            let k = nearest(&centres, l);
            sum[k].0 += l;
            sum[k].1 += 1;
        }
        for (c, (s, n)) in centres.iter_mut().zip(sum) {
            if n > 0 {
                *c = s / n as f64;
            }
        }
    }
    let mut gaps: Vec<f64> = centres.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let width_m = if gaps.is_empty() {
        3.5
    } else {
        gaps[gaps.len() / 2]
    };
    Some(Estimate {
        heading_deg: heading.to_degrees().rem_euclid(360.0),
        centres,
        width_m,
    })
}

fn nearest(centres: &[f64], l: f64) -> usize {
    centres
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 - l).abs().total_cmp(&(b.1 - l).abs()))
        .map(|(i, _)| i)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lane_switches_after_the_object_has_settled_in_the_new_one() {
        let mut h = Home::default();
        // Lane 0 from the start; at 1 s the object comes within a quarter width of lane 1.
        assert_eq!(h.update(0, 0, true, 3), 0);
        assert_eq!(
            h.update(500_000, 1, false, 3),
            0,
            "nearer lane 1, not inside it"
        );
        assert_eq!(
            h.update(1_000_000, 1, true, 3),
            0,
            "inside lane 1: the dwell starts"
        );
        assert_eq!(h.update(1_900_000, 1, true, 3), 0);
        // Nearer lane 0 again: the dwell restarts (at the next position inside lane 1).
        assert_eq!(h.update(1_950_000, 0, false, 3), 0);
        assert_eq!(h.update(2_000_000, 1, false, 3), 0, "outside: no dwell yet");
        assert_eq!(h.update(2_100_000, 1, true, 3), 0, "the dwell starts again");
        // Scattered out of the quarter width but still nearest lane 1: the dwell goes on.
        assert_eq!(h.update(2_600_000, 1, false, 3), 0);
        assert_eq!(h.update(3_000_000, 1, true, 3), 0);
        assert_eq!(
            h.update(3_100_000, 1, false, 3),
            1,
            "1 s after entering lane 1"
        );
        assert_eq!(h.update(3_200_000, 1, true, 3), 1);
        // Unseen for 5 s: the nearest lane at once.
        assert_eq!(h.update(8_200_000, 2, false, 3), 2);
    }

    #[test]
    fn three_lanes_are_found_from_positions() {
        // A road heading 29 deg; three lanes 3.5 m apart; objects spread along the road.
        let h = 29f64.to_radians();
        let (dx, dy) = (h.sin(), h.cos());
        let (nx, ny) = (h.cos(), -h.sin());
        let mut samples = Vec::new();
        let mut hs = (0.0, 0.0);
        for k in 0..3 {
            for i in 0..300 {
                let along = i as f64 * 1.3;
                let jitter = ((i * 7919 % 13) as f64 / 13.0 - 0.5) * 0.6;
                let lat = k as f64 * 3.5 + jitter;
                samples.push((dx * along + nx * lat, dy * along + ny * lat, 29.0));
                hs.0 += h.sin();
                hs.1 += h.cos();
            }
        }
        let e = estimate(&samples, hs).unwrap();
        assert_eq!(e.centres.len(), 3, "{e:?}");
        assert!((e.width_m - 3.5).abs() < 0.3, "{e:?}");
        assert!((e.heading_deg - 29.0).abs() < 1e-6);
    }
}
