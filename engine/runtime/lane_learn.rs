//! Lane maps learned from the positions of moving objects (the paper's "boundaries estimated
//! from the actual positions of the moving objects"), local so that they follow curves and
//! serve several roads and both directions of one.
//!
//! The plane is cut into [`TILE_M`] tiles. In each tile the samples are grouped by heading
//! (a group takes the samples within [`HEADING_GROUP_DEG`] of its running circular mean), and
//! each group's positions are projected on the right normal of its mean heading; a histogram
//! of these lateral coordinates (0.25 m bins, smoothed over 1 m) has one peak per lane, refined
//! by a few 1-D k-means steps. Each peak is a *piece*: a lane's centre point in that tile with
//! the group's heading; a peak most of whose samples move across the lanes (objects leaving
//! a lane that ends) is none. Where a lane's traffic thins out below what makes a piece (a
//! lane that ends, its vehicles leaving it well before its end), the lane is continued from
//! its last piece, parallel to the lane beside it, as long as two objects still drive in it
//! (`continue_lanes`). Pieces are chained into lanes: a piece's successor is the piece of a
//! neighbouring tile with a heading within 20° that lies ahead of it (along its heading, less
//! than three tiles) and nearest its line laterally (within a third of a lane width). A chain's
//! centre line runs through its pieces' points, extended a tile at both ends (consecutive
//! chains overlap, so no gap between them hands an object to the next lane), in the direction
//! of travel. Where the traffic tells otherwise it decides: a piece's successor is the piece
//! most of its objects went on to; where a lane's line shifts sideways (a lane drop's through
//! lanes jog a lane across over a few metres), the piece most objects went on to, up to one
//! and a half lanes across, continues it when nothing the traffic followed leads there
//! (`shifts`); a lone piece within three quarters of a lane of another is the smear of the
//! vehicles shifting, not a lane. Chains that meet end to end are joined by `next`. The lane
//! width is the median gap between neighbouring peaks (3.5 m when no tile has two lanes).

use std::collections::HashMap;

use super::site::{Lane, Site};

const M_PER_DEG: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;

/// Local metres (east, north) of a WGS84 position about `origin` (lat, lon), the projection
/// of [`Site`].
pub fn to_local(origin: (f64, f64), lat: f64, lon: f64) -> (f64, f64) {
    (
        (lon - origin.1) * M_PER_DEG * origin.0.to_radians().cos(),
        (lat - origin.0) * M_PER_DEG,
    )
}

/// The learned lanes as a site about `origin` (lat, lon): lanes `est-0`, `est-1`, ….
pub fn to_site(origin: (f64, f64), map: LearnedLanes) -> Site {
    let lanes = map
        .lanes
        .into_iter()
        .enumerate()
        .map(|(k, l)| Lane {
            id: format!("est-{k}"),
            width_m: map.width_m,
            line: l.line,
            next: l.next,
            allows: None,
        })
        .collect();
    Site::from_local(origin.0, origin.1, lanes)
}

/// One position of a moving object: local metres east and north, heading in degrees, and a
/// number naming the object (samples of one object count once towards [`MIN_OBJECTS`]).
pub type Sample = (f64, f64, f64, u32);

/// Learns a site from positions `(lat, lon, speed_mps, heading_deg, object)`: those moving
/// faster than 1 m/s with a heading count. `None` when no lane could be found.
pub fn learn_site(points: impl IntoIterator<Item = (f64, f64, f64, f64, u32)>) -> Option<Site> {
    let mut origin = None;
    let mut samples = Vec::new();
    for (lat, lon, speed, heading, obj) in points {
        if speed > 1.0 && heading.is_finite() && lat.is_finite() && lon.is_finite() {
            let o = *origin.get_or_insert((lat, lon));
            let (x, y) = to_local(o, lat, lon);
            samples.push((x, y, heading, obj));
        }
    }
    Some(to_site(origin?, learn(&samples)?))
}

/// Side of the tiles the samples are grouped in, metres.
pub const TILE_M: f64 = 30.0;

/// Samples of one tile whose headings lie within this of a group's mean join that group.
pub const HEADING_GROUP_DEG: f64 = 35.0;

/// Fewest samples of one heading group in one tile for lanes to be found there.
pub const MIN_GROUP: usize = 20;

/// Samples further than this (metres) from their lane centre do not move it.
pub const TRIM_M: f64 = 1.25;

/// Samples whose heading lies further than this (degrees) from their heading group's mean
/// are objects moving across the lanes (a lane change: SUMO's vehicles turn up to 7° over
/// one) and make no lane centre, as long as at least half of the group is steadier: where a
/// lane is driven mostly by vehicles leaving it (a lane that ends), its centre is then where
/// the vehicles that keep it drive, not pulled towards the next lane.
pub const STEADY_DEG: f64 = 3.0;

/// Fewest samples that make a lane centre in one tile.
pub const MIN_PEAK: usize = 8;

/// Fewest distinct objects of one heading group in one tile, and of one lane centre in it, for
/// a lane to be found there: one odd trajectory (a wrong-way driver, a vehicle reversing)
/// makes no lane.
pub const MIN_OBJECTS: usize = 2;

/// One learned lane: its centre line in local metres, in the direction of travel.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedLane {
    /// Centre line, local metres (east, north).
    pub line: Vec<(f64, f64)>,
    /// Lanes that continue this one.
    pub next: Vec<usize>,
}

/// A learned lane map.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedLanes {
    /// The lanes.
    pub lanes: Vec<LearnedLane>,
    /// Lane width, metres.
    pub width_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Piece {
    /// Centre point of the lane in the tile.
    p: (f64, f64),
    /// Unit direction of travel.
    d: (f64, f64),
    tile: (i64, i64),
}

/// Learns lanes from samples of moving objects.
pub fn learn(samples: &[Sample]) -> Option<LearnedLanes> {
    let mut tiles: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, &(x, y, h, _)) in samples.iter().enumerate() {
        if x.is_finite() && y.is_finite() && h.is_finite() {
            tiles.entry(tile_of((x, y))).or_default().push(i);
        }
    }
    let mut keys: Vec<(i64, i64)> = tiles.keys().copied().collect();
    keys.sort_unstable();
    let mut pieces: Vec<Piece> = Vec::new();
    let mut gaps: Vec<f64> = Vec::new();
    // Per sample: the piece (lane centre of its tile) it lies on, if any.
    let mut piece_of: Vec<usize> = vec![usize::MAX; samples.len()];
    for key in keys {
        for group in heading_groups(samples, &tiles[&key]) {
            if group.len() < MIN_GROUP {
                continue;
            }
            let mut objects: Vec<u32> = group.iter().map(|&i| samples[i].3).collect();
            objects.sort_unstable();
            objects.dedup();
            if objects.len() < MIN_OBJECTS {
                continue;
            }
            let (s, c) = group.iter().fold((0.0, 0.0), |(s, c), &i| {
                let h = samples[i].2.to_radians();
                (s + h.sin(), c + h.cos())
            });
            let h = s.atan2(c);
            let d = (h.sin(), h.cos());
            let n = (h.cos(), -h.sin());
            let m = group.len() as f64;
            let cx = group.iter().map(|&i| samples[i].0).sum::<f64>() / m;
            let cy = group.iter().map(|&i| samples[i].1).sum::<f64>() / m;
            let lat: Vec<f64> = group
                .iter()
                .map(|&i| (samples[i].0 - cx) * n.0 + (samples[i].1 - cy) * n.1)
                .collect();
            let is_steady: Vec<bool> = group
                .iter()
                .map(|&i| {
                    let dh = samples[i].2.to_radians() - h;
                    dh.sin().atan2(dh.cos()).abs().to_degrees() <= STEADY_DEG
                })
                .collect();
            let steady: Vec<f64> = lat
                .iter()
                .zip(&is_steady)
                .filter(|(_, &st)| st)
                .map(|(&l, _)| l)
                .collect();
            let use_steady = 2 * steady.len() >= lat.len();
            let mut centres = lateral_peaks(if use_steady { &steady } else { &lat });
            // A centre held by fewer than MIN_OBJECTS objects is one odd trajectory (a
            // wrong-way driver among the traffic of the other direction), not a lane. Where
            // the headings tell, a centre most of whose samples move across the lanes is
            // where objects leave a lane (or enter one), not where they keep it.
            let mut seen: Vec<Vec<u32>> = vec![Vec::new(); centres.len()];
            let mut near = vec![(0usize, 0usize); centres.len()];
            for (k, (&i, &l)) in group.iter().zip(&lat).enumerate() {
                if !centres.is_empty() {
                    let c = nearest(&centres, l);
                    seen[c].push(samples[i].3);
                    if (l - centres[c]).abs() <= TRIM_M {
                        near[c].0 += 1;
                        near[c].1 += usize::from(is_steady[k]);
                    }
                }
            }
            let mut k = 0;
            centres.retain(|_| {
                let objs = &mut seen[k];
                let (all, still) = near[k];
                k += 1;
                objs.sort_unstable();
                objs.dedup();
                objs.len() >= MIN_OBJECTS && (!use_steady || 2 * still >= all)
            });
            gaps.extend(centres.windows(2).map(|w| w[1] - w[0]));
            if !centres.is_empty() {
                for (&i, &l) in group.iter().zip(&lat) {
                    let k = nearest(&centres, l);
                    if (l - centres[k]).abs() <= TRIM_M {
                        piece_of[i] = pieces.len() + k;
                    }
                }
            }
            for l in centres {
                pieces.push(Piece {
                    p: (cx + n.0 * l, cy + n.1 * l),
                    d,
                    tile: key,
                });
            }
        }
    }
    if pieces.is_empty() {
        return None;
    }
    gaps.sort_by(f64::total_cmp);
    let width_m = if gaps.is_empty() {
        3.5
    } else {
        gaps[gaps.len() / 2].clamp(2.0, 6.0)
    };
    let votes = transitions(samples, &piece_of, &pieces);
    let (_, mut next) = links(&pieces, &votes, &[], width_m);
    let shifts = shifts(&pieces, &votes, &next, width_m);
    for &(a, b) in &shifts {
        // The piece that led to `b` by geometry alone gives it up.
        if let Some(x) = next.iter().position(|&n| n == Some(b)) {
            next[x] = None;
        }
        next[a] = Some(b);
    }
    let mut continued = continue_lanes(samples, &tiles, &mut pieces, &next, width_m);
    continued.extend(shifts);
    Some(chain(&pieces, &votes, &continued, width_m))
}

/// Pieces whose directions are at least this close (cosine: about 20°) may be one lane.
const ALIGNED_COS: f64 = 0.94;

/// Links where a lane's line shifts sideways with all its traffic (a lane drop or gain whose
/// through lanes jog by up to a lane width over a few metres, a lane shifted round a work
/// zone): from a piece to one ahead of it and up to one and a half lanes across, when most
/// objects leaving the first piece went on to the second (at least [`MIN_OBJECTS`]), more
/// than to the piece that follows it by geometry, and the second has no predecessor the
/// traffic went on from (its predecessor by geometry, a piece whose objects mostly went
/// elsewhere, loses it). A lane changer's crossing is never one: the lane it leaves goes on,
/// and the lane it enters went on into that piece before. Each piece takes at most one such
/// link, the one most objects took.
fn shifts(
    pieces: &[Piece],
    votes: &HashMap<(usize, usize), u32>,
    next: &[Option<usize>],
    width_m: f64,
) -> Vec<(usize, usize)> {
    let mut pred = vec![None; pieces.len()];
    for (a, b) in next.iter().enumerate() {
        if let Some(b) = *b {
            pred[b] = Some(a);
        }
    }
    let mut out = vec![0u32; pieces.len()];
    for (&(a, _), &n) in votes {
        out[a] += n;
    }
    let took = |a: usize, b: usize| votes.get(&(a, b)).copied().unwrap_or(0);
    // The traffic went on from `x` into its link (or nothing says where it went).
    let followed = |x: usize, b: usize| out[x] == 0 || 2 * took(x, b) >= out[x];
    let mut cands: Vec<(u32, usize, usize)> = votes
        .iter()
        .filter(|&(&(a, b), &n)| {
            let (pa, pb) = (&pieces[a], &pieces[b]);
            if (n as usize) < MIN_OBJECTS
                || 2 * n < out[a]
                || next[a].is_some_and(|c| took(a, c) >= n)
                || pred[b].is_some_and(|x| x == a || followed(x, b))
            {
                return false;
            }
            let (mx, my) = (pa.d.0 + pb.d.0, pa.d.1 + pb.d.1);
            let norm = mx.hypot(my).max(1e-9);
            let (vx, vy) = (pb.p.0 - pa.p.0, pb.p.1 - pa.p.1);
            let along = (vx * mx + vy * my) / norm;
            let across = (vx * my - vy * mx).abs() / norm;
            pa.d.0 * pb.d.0 + pa.d.1 * pb.d.1 >= ALIGNED_COS
                && along > 0.0
                && along <= 3.0 * TILE_M
                && across <= 1.5 * width_m
        })
        .map(|(&(a, b), &n)| (n, a, b))
        .collect();
    // Most objects first; ties by piece order, so that the same samples give the same map.
    cands.sort_unstable_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let (mut from, mut to) = (vec![false; pieces.len()], vec![false; pieces.len()]);
    let mut links = Vec::new();
    for (_, a, b) in cands {
        if !from[a] && !to[b] {
            from[a] = true;
            to[b] = true;
            links.push((a, b));
        }
    }
    links
}

/// Continues each lane that ends (a piece nothing follows) where too few objects drive it
/// for a lane centre of its own: a lane that ends, whose vehicles leave it well before its
/// end, or one few keep beside busier ones. The lane goes on, a piece at a time, for as long
/// as at least [`MIN_OBJECTS`] objects heading its way drive on past the new piece within half
/// a lane of its line and no piece is known there yet: parallel to its neighbour lane (the next piece of the
/// piece beside it, at the same gap), else a tile along the direction of the traffic around
/// it (the median heading, so that the objects leaving do not tilt it). The new pieces keep
/// the lane's line: where the objects in a lane are leaving it, their positions tell where
/// they go, not where the lane is. Returns the links from each piece to the one that
/// continues it. `next` is each piece's follower in its lane before.
fn continue_lanes(
    samples: &[Sample],
    tiles: &HashMap<(i64, i64), Vec<usize>>,
    pieces: &mut Vec<Piece>,
    next: &[Option<usize>],
    width_m: f64,
) -> Vec<(usize, usize)> {
    let mut links = Vec::new();
    let mut by_tile: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in pieces.iter().enumerate() {
        by_tile.entry(p.tile).or_default().push(i);
    }
    let ends: Vec<usize> = (0..next.len()).filter(|&i| next[i].is_none()).collect();
    // Every step adds a piece where none was within half a lane; this bounds a walk that
    // circles.
    let mut budget = 4 * tiles.len();
    for end in ends {
        let (mut at_i, mut at) = (end, pieces[end]);
        at.d = traffic_heading(samples, tiles, at.p, at.d, width_m).unwrap_or(at.d);
        while budget > 0 {
            budget -= 1;
            let beside = neighbour(pieces, &by_tile, &at, width_m).and_then(|(n, gap)| {
                let m = &pieces[next.get(n).copied().flatten()?];
                let p = (m.p.0 + gap * m.d.1, m.p.1 - gap * m.d.0);
                Some((
                    p,
                    traffic_heading(samples, tiles, p, m.d, width_m).unwrap_or(m.d),
                ))
            });
            let (p, d) = beside.unwrap_or_else(|| {
                let ahead = (at.p.0 + at.d.0 * TILE_M, at.p.1 + at.d.1 * TILE_M);
                let d = traffic_heading(samples, tiles, ahead, at.d, width_m).unwrap_or(at.d);
                // Along the mean of the two directions, as an arc's chord runs.
                let (mx, my) = (at.d.0 + d.0, at.d.1 + d.1);
                let norm = mx.hypot(my).max(1e-9);
                (
                    (at.p.0 + mx / norm * TILE_M, at.p.1 + my / norm * TILE_M),
                    d,
                )
            });
            if piece_near(pieces, &by_tile, p, d, width_m)
                || objects_past(samples, tiles, p, d, width_m / 2.0) < MIN_OBJECTS
            {
                break;
            }
            let piece = Piece {
                p,
                d,
                tile: tile_of(p),
            };
            by_tile.entry(piece.tile).or_default().push(pieces.len());
            links.push((at_i, pieces.len()));
            at_i = pieces.len();
            pieces.push(piece);
            at = piece;
        }
    }
    links
}

/// The piece of the lane beside `a` (about a lane away across, within half a tile along, the
/// same direction), with `a`'s offset from it, metres (+ right).
fn neighbour(
    pieces: &[Piece],
    by_tile: &HashMap<(i64, i64), Vec<usize>>,
    a: &Piece,
    width_m: f64,
) -> Option<(usize, f64)> {
    tiles_around(a.tile)
        .filter_map(|k| by_tile.get(&k))
        .flatten()
        .filter_map(|&j| {
            let b = &pieces[j];
            let (vx, vy) = (a.p.0 - b.p.0, a.p.1 - b.p.1);
            let along = vx * b.d.0 + vy * b.d.1;
            let gap = vx * b.d.1 - vy * b.d.0;
            let ok = a.d.0 * b.d.0 + a.d.1 * b.d.1 >= ALIGNED_COS
                && along.abs() <= TILE_M / 2.0
                && (0.5 * width_m..=1.5 * width_m).contains(&gap.abs());
            ok.then_some((j, gap, along.abs() + (gap.abs() - width_m).abs()))
        })
        .min_by(|x, y| x.2.total_cmp(&y.2))
        .map(|(j, gap, _)| (j, gap))
}

fn tile_of((x, y): (f64, f64)) -> (i64, i64) {
    ((x / TILE_M).floor() as i64, (y / TILE_M).floor() as i64)
}

/// Tile `t` and the eight around it.
fn tiles_around(t: (i64, i64)) -> impl Iterator<Item = (i64, i64)> {
    (-1..=1).flat_map(move |dx| (-1..=1).map(move |dy| (t.0 + dx, t.1 + dy)))
}

/// Whether a piece heading about `d` lies within half a tile along and half a lane across
/// of `c`.
fn piece_near(
    pieces: &[Piece],
    by_tile: &HashMap<(i64, i64), Vec<usize>>,
    c: (f64, f64),
    d: (f64, f64),
    width_m: f64,
) -> bool {
    tiles_around(tile_of(c))
        .filter_map(|k| by_tile.get(&k))
        .flatten()
        .any(|&j| {
            let b = &pieces[j];
            let (vx, vy) = (b.p.0 - c.0, b.p.1 - c.1);
            d.0 * b.d.0 + d.1 * b.d.1 >= ALIGNED_COS
                && (vx * d.0 + vy * d.1).abs() <= TILE_M / 2.0
                && (vx * d.1 - vy * d.0).abs() <= width_m / 2.0
        })
}

/// The samples heading about `d` within half a tile along and `side_m` across of `c`.
fn samples_near<'a>(
    samples: &'a [Sample],
    tiles: &'a HashMap<(i64, i64), Vec<usize>>,
    c: (f64, f64),
    d: (f64, f64),
    side_m: f64,
) -> impl Iterator<Item = &'a Sample> + 'a {
    tiles_around(tile_of(c))
        .filter_map(|k| tiles.get(&k))
        .flatten()
        .map(|&i| &samples[i])
        .filter(move |&&(x, y, h, _)| {
            let h = h.to_radians();
            let (vx, vy) = (x - c.0, y - c.1);
            h.sin() * d.0 + h.cos() * d.1 >= ALIGNED_COS
                && (vx * d.0 + vy * d.1).abs() <= TILE_M / 2.0
                && (vx * d.1 - vy * d.0).abs() <= side_m
        })
}

/// How many distinct objects drive on past `c` (heading about `d`, within half a tile ahead
/// and `side_m` across): a lane's piece goes only where objects still drive it, so that its
/// line reaches no further past them than a learned lane's does.
fn objects_past(
    samples: &[Sample],
    tiles: &HashMap<(i64, i64), Vec<usize>>,
    c: (f64, f64),
    d: (f64, f64),
    side_m: f64,
) -> usize {
    let mut objects: Vec<u32> = samples_near(samples, tiles, c, d, side_m)
        .filter(|&&(x, y, _, _)| (x - c.0) * d.0 + (y - c.1) * d.1 >= 0.0)
        .map(|s| s.3)
        .collect();
    objects.sort_unstable();
    objects.dedup();
    objects.len()
}

/// Direction of the traffic about `c` heading about `d` (the lane and two lanes either side):
/// the median of its headings, `None` with fewer than [`MIN_GROUP`] samples.
fn traffic_heading(
    samples: &[Sample],
    tiles: &HashMap<(i64, i64), Vec<usize>>,
    c: (f64, f64),
    d: (f64, f64),
    width_m: f64,
) -> Option<(f64, f64)> {
    let base = d.0.atan2(d.1);
    let mut dev: Vec<f64> = samples_near(samples, tiles, c, d, 2.5 * width_m)
        .map(|s| {
            let x = s.2.to_radians() - base;
            x.sin().atan2(x.cos())
        })
        .collect();
    if dev.len() < MIN_GROUP {
        return None;
    }
    let mid = dev.len() / 2;
    let (_, m, _) = dev.select_nth_unstable_by(mid, f64::total_cmp);
    let h = base + *m;
    Some((h.sin(), h.cos()))
}

/// How many objects went from one piece straight on to another (of another tile), per pair:
/// the road's own continuity, as the traffic drove it.
fn transitions(
    samples: &[Sample],
    piece_of: &[usize],
    pieces: &[Piece],
) -> HashMap<(usize, usize), u32> {
    let mut last: HashMap<u32, usize> = HashMap::new();
    let mut votes: HashMap<(usize, usize), u32> = HashMap::new();
    for (i, s) in samples.iter().enumerate() {
        let p = piece_of[i];
        if p == usize::MAX {
            continue;
        }
        if let Some(prev) = last.insert(s.3, p) {
            if prev != p && pieces[prev].tile != pieces[p].tile {
                *votes.entry((prev, p)).or_default() += 1;
            }
        }
    }
    votes
}

/// The samples of one tile grouped by heading.
fn heading_groups(samples: &[Sample], idx: &[usize]) -> Vec<Vec<usize>> {
    let mut groups: Vec<((f64, f64), Vec<usize>)> = Vec::new();
    for &i in idx {
        let h = samples[i].2.to_radians();
        let (s, c) = (h.sin(), h.cos());
        let best = groups
            .iter()
            .enumerate()
            .map(|(k, ((gs, gc), _))| {
                let mean = gs.atan2(*gc);
                let diff = (h - mean).sin().atan2((h - mean).cos()).abs().to_degrees();
                (k, diff)
            })
            .filter(|&(_, diff)| diff <= HEADING_GROUP_DEG)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((k, _)) => {
                let g = &mut groups[k];
                g.0 .0 += s;
                g.0 .1 += c;
                g.1.push(i);
            }
            None => groups.push(((s, c), vec![i])),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}

/// Lane centres (ascending) of lateral coordinates: histogram peaks refined by k-means.
pub fn lateral_peaks(lat: &[f64]) -> Vec<f64> {
    if lat.is_empty() {
        return Vec::new();
    }
    let lo = lat.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = lat.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let bin = 0.25;
    let n = (((hi - lo) / bin).ceil() as usize + 1).min(4000);
    let mut hist = vec![0f64; n];
    for &l in lat {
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
    let mut support = vec![0usize; centres.len()];
    for round in 0..10 {
        let mut sum = vec![(0.0f64, 0usize); centres.len()];
        for &l in lat {
            if centres.is_empty() {
                break;
            }
            let k = nearest(&centres, l);
            // Once stray centres are gone, samples far from every centre (between lanes,
            // or an odd trajectory) no longer pull a lane's centre towards them.
            if round > 4 && (l - centres[k]).abs() > TRIM_M {
                continue;
            }
            sum[k].0 += l;
            sum[k].1 += 1;
        }
        for (c, &(s, n)) in centres.iter_mut().zip(&sum) {
            if n > 0 {
                *c = s / n as f64;
            }
        }
        support = sum.iter().map(|&(_, n)| n).collect();
        // A centre few samples hold (a stray trajectory, a tile's corner) is no lane: it goes,
        // and the rest settle without it.
        if round == 4 {
            let most = support.iter().copied().max().unwrap_or(0);
            let keep: Vec<bool> = support
                .iter()
                .map(|&n| n >= MIN_PEAK.max(most / 6))
                .collect();
            let mut k = 0;
            centres.retain(|_| {
                k += 1;
                keep[k - 1]
            });
        }
    }
    let mut out: Vec<f64> = centres
        .iter()
        .zip(&support)
        .filter(|(_, &n)| n >= MIN_PEAK)
        .map(|(&c, _)| c)
        .collect();
    out.sort_by(f64::total_cmp);
    out
}

/// Index of the centre nearest `l` (0 when there is none).
pub fn nearest(centres: &[f64], l: f64) -> usize {
    centres
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 - l).abs().total_cmp(&(b.1 - l).abs()))
        .map(|(i, _)| i)
        .unwrap_or(0)
}

/// Per piece: its best successor with the link's cost, and the piece that follows it in its
/// lane ([`links`]).
type Links = (Vec<Option<(usize, f64)>>, Vec<Option<usize>>);

/// Each piece's best successor, with the link's cost (lower is better): where most of its
/// objects went on in its own lane, the nearest piece of that lane that at least a quarter of
/// them went on to, else the nearest ahead along its direction and near its line; and the
/// piece that follows it in its lane (its successor, where it won the successor's other
/// candidate predecessors). `continued` are the links of [`continue_lanes`], which win.
fn links(
    pieces: &[Piece],
    votes: &HashMap<(usize, usize), u32>,
    continued: &[(usize, usize)],
    width_m: f64,
) -> Links {
    let mut by_tile: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in pieces.iter().enumerate() {
        by_tile.entry(p.tile).or_default().push(i);
    }
    // Best successor of each piece: ahead along its direction, laterally near its line.
    let mut succ: Vec<Option<(usize, f64)>> = vec![None; pieces.len()];
    for (i, a) in pieces.iter().enumerate() {
        for dx in -3..=3 {
            for dy in -3..=3 {
                let Some(cands) = by_tile.get(&(a.tile.0 + dx, a.tile.1 + dy)) else {
                    continue;
                };
                for &j in cands {
                    let b = &pieces[j];
                    if j == i || b.tile == a.tile || a.d.0 * b.d.0 + a.d.1 * b.d.1 < ALIGNED_COS {
                        continue;
                    }
                    let (vx, vy) = (b.p.0 - a.p.0, b.p.1 - a.p.1);
                    let along = vx * a.d.0 + vy * a.d.1;
                    let side = (vx * a.d.1 - vy * a.d.0).abs();
                    if along <= 0.2 * TILE_M || along > 3.0 * TILE_M || side > width_m / 3.0 {
                        continue;
                    }
                    // Prefer the nearest ahead, then the best aligned.
                    let cost = along + 4.0 * side;
                    if succ[i].is_none_or(|(_, c)| cost < c) {
                        succ[i] = Some((j, cost));
                    }
                }
            }
        }
    }
    // Where the traffic tells, it decides: when most objects went on from this piece in its
    // own lane (lane changers that cross a tile's edge mid-change are outvoted), the link's
    // cost is minus that traffic, below any geometric link's, so it also wins the
    // predecessor contest below. Per piece: the pieces of its own lane that objects went on
    // to (votes, distance along).
    let mut ahead_in_lane: Vec<Vec<(usize, u32, f64)>> = vec![Vec::new(); pieces.len()];
    let mut out = vec![0u32; pieces.len()];
    for (&(a, b), &n) in votes {
        out[a] += n;
        let (pa, pb) = (&pieces[a], &pieces[b]);
        let aligned = (pa.d.0 * pb.d.0 + pa.d.1 * pb.d.1) >= ALIGNED_COS;
        // Across the mean direction of both pieces, the step stays within a third of a lane
        // (as a link by geometry): a lane changer's crossing from one lane's piece to the next
        // lane's is never a link, even where the traffic joining a lane tilts both pieces'
        // directions towards each other (an on-ramp's).
        let (mx, my) = (pa.d.0 + pb.d.0, pa.d.1 + pb.d.1);
        let norm = mx.hypot(my).max(1e-9);
        let (vx, vy) = (pb.p.0 - pa.p.0, pb.p.1 - pa.p.1);
        let beside = (vx * my - vy * mx).abs() / norm <= width_m / 3.0;
        // Ahead, and near: a number reused for a new object (ids come and go) joins its
        // last piece to the first of another trip, far behind.
        let along = (vx * mx + vy * my) / norm;
        let ahead = along > 0.0 && along <= 3.0 * TILE_M;
        if aligned && beside && ahead {
            ahead_in_lane[a].push((b, n, along));
        }
    }
    for (a, cands) in ahead_in_lane.iter_mut().enumerate() {
        let kept: u32 = cands.iter().map(|c| c.1).sum();
        if cands.is_empty() || 2 * kept < out[a] {
            continue;
        }
        // The nearest piece ahead that a fair share of the lane's traffic went on to: where
        // records are sparse (a record a second, a tile or two apart) objects skip pieces,
        // and the lane runs through the near one to the far one, not past it.
        cands.sort_unstable_by(|x, y| x.2.total_cmp(&y.2).then(y.1.cmp(&x.1)).then(x.0.cmp(&y.0)));
        let fair = |n: u32| n as usize >= MIN_OBJECTS && 4 * n >= kept;
        let most = cands
            .iter()
            .max_by(|x, y| x.1.cmp(&y.1).then(y.0.cmp(&x.0)))
            .map(|c| c.0);
        if let Some(b) = cands.iter().find(|c| fair(c.1)).map(|c| c.0).or(most) {
            succ[a] = Some((b, -f64::from(kept)));
        }
    }
    for &(a, b) in continued {
        succ[a] = Some((b, f64::NEG_INFINITY));
    }
    // Keep one predecessor per piece: the cheapest link wins.
    let mut pred: Vec<Option<(usize, f64)>> = vec![None; pieces.len()];
    for (i, s) in succ.iter().enumerate() {
        if let Some((j, c)) = *s {
            if pred[j].is_none_or(|(_, pc)| c < pc) {
                pred[j] = Some((i, c));
            }
        }
    }
    let next: Vec<Option<usize>> = (0..pieces.len())
        .map(|i| succ[i].and_then(|(j, _)| (pred[j].map(|p| p.0) == Some(i)).then_some(j)))
        .collect();
    (succ, next)
}

/// Chains pieces into lanes.
fn chain(
    pieces: &[Piece],
    votes: &HashMap<(usize, usize), u32>,
    continued: &[(usize, usize)],
    width_m: f64,
) -> LearnedLanes {
    let (succ, next) = links(pieces, votes, continued, width_m);
    let has_pred: Vec<bool> = (0..pieces.len()).map(|j| next.contains(&Some(j))).collect();
    let mut lane_of = vec![usize::MAX; pieces.len()];
    let mut chains: Vec<Vec<usize>> = Vec::new();
    let starts: Vec<usize> = (0..pieces.len()).filter(|&i| !has_pred[i]).collect();
    // Chains from their first piece, then whatever is left (cycles, broken at any piece).
    for first in starts.into_iter().chain(0..pieces.len()) {
        if lane_of[first] != usize::MAX {
            continue;
        }
        let mut c = Vec::new();
        let mut at = Some(first);
        while let Some(i) = at {
            if lane_of[i] != usize::MAX {
                break;
            }
            lane_of[i] = chains.len();
            c.push(i);
            at = next[i];
        }
        chains.push(c);
    }
    // A lone piece (a chain of one that nothing leads to or follows) within three quarters
    // of a lane across and half a tile along of another piece is no lane of its own: where the
    // lanes shift sideways, the vehicles shifting spread across both lines and make a peak
    // between them, whose line cuts across the lanes.
    let linked: Vec<bool> = (0..pieces.len())
        .map(|i| {
            next[i].is_some()
                || has_pred[i]
                || succ[i].is_some_and(|(j, _)| chains[lane_of[j]].first() == Some(&j))
        })
        .collect();
    let keep: Vec<bool> = chains
        .iter()
        .map(|c| {
            let [i] = c[..] else { return true };
            let a = &pieces[i];
            linked[i]
                || !pieces.iter().enumerate().any(|(j, b)| {
                    let (vx, vy) = (a.p.0 - b.p.0, a.p.1 - b.p.1);
                    j != i
                        && a.d.0 * b.d.0 + a.d.1 * b.d.1 >= ALIGNED_COS
                        && (vx * b.d.0 + vy * b.d.1).abs() <= TILE_M / 2.0
                        && (vx * b.d.1 - vy * b.d.0).abs() < 0.75 * width_m
                })
        })
        .collect();
    let mut new_index = vec![usize::MAX; chains.len()];
    let mut kept = 0;
    for (k, &ok) in keep.iter().enumerate() {
        if ok {
            new_index[k] = kept;
            kept += 1;
        }
    }
    let half = TILE_M;
    let mut lanes: Vec<LearnedLane> = chains
        .iter()
        .zip(&keep)
        .filter(|(_, &ok)| ok)
        .map(|(c, _)| {
            let f = &pieces[c[0]];
            let l = &pieces[c[c.len() - 1]];
            let mut line = vec![(f.p.0 - f.d.0 * half, f.p.1 - f.d.1 * half)];
            line.extend(c.iter().map(|&i| pieces[i].p));
            line.push((l.p.0 + l.d.0 * half, l.p.1 + l.d.1 * half));
            LearnedLane {
                line,
                next: Vec::new(),
            }
        })
        .collect();
    // A chain that ends where another begins (its last piece links to that one's first
    // piece, which kept a better predecessor) continues into it.
    for (k, c) in chains.iter().enumerate() {
        let last = c[c.len() - 1];
        if let Some((j, _)) = succ[last] {
            let to = lane_of[j];
            if to != k && chains[to].first() == Some(&j) && keep[k] && keep[to] {
                lanes[new_index[k]].next.push(new_index[to]);
            }
        }
    }
    LearnedLanes { lanes, width_m }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples of `lanes` lanes 3.5 m apart along an arc of radius `r` (centre at (0, r)),
    /// starting east and turning left over `deg` degrees.
    fn arc(lanes: usize, r: f64, deg: f64) -> Vec<Sample> {
        let mut out = Vec::new();
        for k in 0..lanes {
            let rad = r - 3.5 * k as f64; // lane 0 outermost (right), turning left
            for i in 0..2000 {
                let th = (deg * i as f64 / 2000.0).to_radians();
                let jitter = ((i * 7919 % 13) as f64 / 13.0 - 0.5) * 0.4;
                let rr = rad + jitter;
                let (x, y) = (rr * th.sin(), r - rr * th.cos());
                // Heading: east turning north, degrees clockwise from north.
                out.push((x, y, 90.0 - th.to_degrees(), (k * 10 + i % 10) as u32));
            }
        }
        out
    }

    #[test]
    fn lanes_on_a_curve_are_found_as_curves() {
        let s = arc(3, 400.0, 60.0);
        let l = learn(&s).unwrap();
        assert!((l.width_m - 3.5).abs() < 0.3, "{}", l.width_m);
        // The centre lines follow the arc: every point of the long lanes lies within 0.5 m of
        // a true lane centre; the three long lanes hold most of the map.
        let mut long: Vec<&LearnedLane> = l.lanes.iter().filter(|x| x.line.len() > 8).collect();
        long.sort_by_key(|x| std::cmp::Reverse(x.line.len()));
        assert!(long.len() >= 3, "{:?}", l.lanes.len());
        for lane in &long[..3] {
            for &(x, y) in &lane.line[1..lane.line.len() - 1] {
                let rr = (x * x + (y - 400.0).powi(2)).sqrt();
                let err = (0..3)
                    .map(|k| (rr - (400.0 - 3.5 * k as f64)).abs())
                    .fold(f64::INFINITY, f64::min);
                assert!(err < 0.5, "({x}, {y}) is {err} m off");
            }
        }
    }

    #[test]
    fn two_directions_of_one_road_are_separate_lanes() {
        // Eastbound at y = -1.75, westbound at y = +1.75.
        let mut s = Vec::new();
        for i in 0..3000 {
            let x = i as f64 * 0.1;
            s.push((x, -1.75, 90.0, (i % 7) as u32));
            s.push((x, 1.75, 270.0, 100 + (i % 7) as u32));
        }
        let l = learn(&s).unwrap();
        let east = l.lanes.iter().filter(|x| x.line[1].0 < x.line[2].0).count();
        let west = l.lanes.iter().filter(|x| x.line[1].0 > x.line[2].0).count();
        assert!(east >= 1 && west >= 1, "{l:?}");
        for lane in &l.lanes {
            let y = lane.line[1].1;
            assert!((y.abs() - 1.75).abs() < 0.3, "{lane:?}");
        }
    }

    /// A road of three lanes along a circle of radius `r` about (0, r) (turning left from
    /// east; `r` = infinity is straight east): lanes 0 and 1 (radii r and r - 3.5) driven
    /// through by 30 objects each; lane 2 (r - 7, the left) entered by 12 objects that leave
    /// it for lane 1, object k after 20 + 15 k metres, over 100 m with a cosine profile.
    /// 25 m/s, 10 Hz. Returns the samples and, per object of lane 2, where it starts to
    /// leave.
    fn lane_drop(r: f64) -> (Vec<Sample>, Vec<f64>) {
        let place = |s: f64, off: f64, dh: f64| {
            // Arc length `s`, `off` metres left of lane 0, heading turned `dh` degrees right.
            if r.is_infinite() {
                (s, off, 90.0 + dh)
            } else {
                let th = s / r;
                let rr = r - off;
                (
                    rr * th.sin(),
                    r - rr * th.cos(),
                    90.0 - th.to_degrees() + dh,
                )
            }
        };
        let mut out = Vec::new();
        for o in 0..60u32 {
            let off = if o < 30 { 0.0 } else { 3.5 };
            for i in 0..240 {
                let (x, y, h) = place(i as f64 * 2.5, off, 0.0);
                out.push((x, y, h, o));
            }
        }
        let mut leave = Vec::new();
        for k in 0..12u32 {
            let x0 = 20.0 + 15.0 * f64::from(k);
            leave.push(x0);
            for i in 0..240 {
                let s = i as f64 * 2.5;
                let u = ((s - x0) / 100.0).clamp(0.0, 1.0);
                let off = 7.0 - 3.5 * (1.0 - (std::f64::consts::PI * u).cos()) / 2.0;
                let slope = if u > 0.0 && u < 1.0 {
                    3.5 * std::f64::consts::PI / 200.0 * (std::f64::consts::PI * u).sin()
                } else {
                    0.0
                };
                let (x, y, h) = place(s, off, slope.atan().to_degrees());
                out.push((x, y, h, 100 + k));
            }
        }
        (out, leave)
    }

    #[test]
    fn a_lane_that_ends_reaches_as_far_as_two_vehicles_drive_it() {
        let (s, leave) = lane_drop(f64::INFINITY);
        let l = learn(&s).unwrap();
        let left: Vec<&LearnedLane> = l
            .lanes
            .iter()
            .filter(|x| x.line.iter().any(|p| p.1 > 5.25))
            .collect();
        assert_eq!(left.len(), 1, "{l:?}");
        let line = &left[0].line;
        // The lane keeps its line where everyone in it is leaving (no pull towards lane 1)
        for p in line {
            assert!((p.1 - 7.0).abs() < 0.3, "left lane at {p:?}: {line:?}");
        }
        // and reaches where the last two vehicles in it are still in it (a third of the way
        // across), but not far past the last of them
        let half_in = leave[10] + 100.0 / 3.0;
        let end = line.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        assert!(
            end >= half_in,
            "left lane ends at {end} m, before {half_in} m"
        );
        assert!(
            end <= leave[11] + 100.0 + 2.0 * TILE_M,
            "left lane runs on to {end} m"
        );
    }

    #[test]
    fn a_lane_that_ends_on_a_curve_follows_the_curve() {
        let r = 400.0;
        let (s, leave) = lane_drop(r);
        let l = learn(&s).unwrap();
        let rr = |p: &(f64, f64)| (p.0 * p.0 + (p.1 - r).powi(2)).sqrt();
        let left: Vec<&LearnedLane> = l
            .lanes
            .iter()
            .filter(|x| x.line.iter().any(|p| rr(p) < r - 5.25))
            .collect();
        assert_eq!(left.len(), 1, "{l:?}");
        let line = &left[0].line;
        // every point but the extensions at both ends (straight, a tile long)
        for p in &line[1..line.len() - 1] {
            let err = (rr(p) - (r - 7.0)).abs();
            assert!(err < 0.4, "left lane point {p:?} is {err} m off: {line:?}");
        }
        let last = line[line.len() - 2];
        let reach = r * last.0.atan2(r - last.1);
        assert!(
            reach >= leave[9],
            "left lane's last piece at {reach} m: {line:?}"
        );
    }

    #[test]
    fn a_lane_driven_mostly_by_vehicles_leaving_it_keeps_its_centre() {
        // Eastbound: lane 0 at y = 0 (30 objects), lane 1 at y = 3.5 kept by 8 objects, and
        // 10 objects leaving lane 1 for lane 0 along the stretch (heading 5° right).
        let mut s = Vec::new();
        for o in 0..38u32 {
            let y = if o < 30 { 0.0 } else { 3.5 };
            s.extend((0..600).map(|i| (i as f64 * 0.1, y, 90.0, o)));
        }
        let slope = 5f64.to_radians().tan();
        for o in 0..10u32 {
            let x0 = o as f64 * 2.0;
            s.extend((0..400).map(|i| {
                let x = x0 + i as f64 * 0.1;
                (x, (3.5 - (x - x0) * slope).max(0.0), 95.0, 100 + o)
            }));
        }
        let l = learn(&s).unwrap();
        let left: Vec<f64> = l
            .lanes
            .iter()
            .flat_map(|lane| lane.line[1..lane.line.len() - 1].iter().map(|p| p.1))
            .filter(|&y| y > 1.75)
            .collect();
        assert!(!left.is_empty(), "{l:?}");
        for y in left {
            assert!((y - 3.5).abs() < 0.2, "lane 1 learned at y = {y}: {l:?}");
        }
    }

    /// Pieces heading east along `y`, one a tile from `x0` to `x1` (exclusive), tiles of
    /// their own.
    fn east(pieces: &mut Vec<Piece>, y: f64, x0: i64, x1: i64) -> Vec<usize> {
        (x0..x1)
            .map(|t| {
                let p = ((t as f64 + 0.5) * TILE_M, y);
                pieces.push(Piece {
                    p,
                    d: (1.0, 0.0),
                    tile: tile_of(p),
                });
                pieces.len() - 1
            })
            .collect()
    }

    /// Which learned lane holds the point nearest (x, y), by its vertices.
    fn lane_at(l: &LearnedLanes, x: f64, y: f64) -> usize {
        let d = |k: usize| {
            l.lanes[k]
                .line
                .iter()
                .map(|p| (p.0 - x).hypot(p.1 - y))
                .fold(f64::INFINITY, f64::min)
        };
        (0..l.lanes.len())
            .min_by(|&a, &b| d(a).total_cmp(&d(b)))
            .unwrap()
    }

    #[test]
    fn a_lane_that_shifts_sideways_with_its_traffic_is_one_lane() {
        // Two lanes whose lines jog a lane to the left between tiles 4 and 5 (a lane drop's
        // through lanes): no piece lies in the jog, and every object went on from the last
        // piece before it to the piece a lane across after it.
        let mut pieces = Vec::new();
        let a0 = east(&mut pieces, 0.0, 0, 5);
        let b0 = east(&mut pieces, 3.5, 0, 5);
        let a1 = east(&mut pieces, 3.5, 5, 10);
        let b1 = east(&mut pieces, 7.0, 5, 10);
        let mut votes = HashMap::new();
        for w in [&a0, &b0, &a1, &b1] {
            for p in w.windows(2) {
                votes.insert((p[0], p[1]), 12);
            }
        }
        votes.insert((a0[4], a1[0]), 11);
        votes.insert((b0[4], b1[0]), 9);
        // one lane changer from the first lane to the second, across the jog
        votes.insert((a0[4], b1[0]), 1);
        let (_, next) = links(&pieces, &votes, &[], 3.5);
        let mut found = shifts(&pieces, &votes, &next, 3.5);
        found.sort_unstable();
        assert_eq!(found, vec![(a0[4], a1[0]), (b0[4], b1[0])]);
        let l = chain(&pieces, &votes, &found, 3.5);
        assert_eq!(l.lanes.len(), 2, "{l:?}");
        assert_eq!(lane_at(&l, 15.0, 0.0), lane_at(&l, 285.0, 3.5), "{l:?}");
        assert_eq!(lane_at(&l, 15.0, 3.5), lane_at(&l, 285.0, 7.0), "{l:?}");
    }

    #[test]
    fn a_lane_changers_crossing_is_no_shift() {
        // Lane 0 ends (everyone leaves it for lane 1, which goes on): the crossing into lane 1
        // is a lane change, not lane 0 shifting, since lane 1 began before.
        let mut pieces = Vec::new();
        let a = east(&mut pieces, 0.0, 0, 5);
        let b = east(&mut pieces, 3.5, 0, 10);
        let mut votes = HashMap::new();
        for w in [&a, &b] {
            for p in w.windows(2) {
                votes.insert((p[0], p[1]), 12);
            }
        }
        votes.insert((a[4], b[5]), 12);
        let (_, next) = links(&pieces, &votes, &[], 3.5);
        assert_eq!(shifts(&pieces, &votes, &next, 3.5), vec![]);
        let l = chain(&pieces, &votes, &[], 3.5);
        assert_eq!(l.lanes.len(), 2, "{l:?}");
        assert_ne!(lane_at(&l, 15.0, 0.0), lane_at(&l, 285.0, 3.5), "{l:?}");
    }

    #[test]
    fn a_lone_piece_between_two_lanes_is_no_lane() {
        // The vehicles shifting in a jog's tile make a peak between the lines: one piece,
        // linked to nothing, 1.75 m from the lanes either side.
        let mut pieces = Vec::new();
        east(&mut pieces, 0.0, 0, 10);
        east(&mut pieces, 3.5, 0, 10);
        let lone = Piece {
            p: (5.0 * TILE_M, 1.75),
            d: (0.996, 0.087),
            tile: tile_of((5.0 * TILE_M, 1.75)),
        };
        pieces.push(lone);
        let votes = HashMap::new();
        let l = chain(&pieces, &votes, &[], 3.5);
        assert_eq!(l.lanes.len(), 2, "{l:?}");
        // A lone piece a lane away from the others is a lane (a short one).
        pieces.pop();
        pieces.push(Piece {
            p: (5.0 * TILE_M, 7.0),
            ..lone
        });
        let l = chain(&pieces, &votes, &[], 3.5);
        assert_eq!(l.lanes.len(), 3, "{l:?}");
    }

    #[test]
    fn a_lane_whose_objects_skip_pieces_runs_through_every_piece() {
        // A record a second: each object lands in every other tile or so, so from each piece
        // about as many went on to the next piece as to the one after it.
        let mut pieces = Vec::new();
        let a = east(&mut pieces, 0.0, 0, 10);
        let mut votes = HashMap::new();
        for w in a.windows(2) {
            votes.insert((w[0], w[1]), 9);
        }
        for w in a.windows(3) {
            votes.insert((w[0], w[2]), 10);
        }
        let l = chain(&pieces, &votes, &[], 3.5);
        assert_eq!(l.lanes.len(), 1, "{l:?}");
        assert_eq!(l.lanes[0].line.len(), 12, "{l:?}");
    }

    #[test]
    fn traffic_joining_from_an_acceleration_lane_does_not_join_the_lanes() {
        // A main lane, and an acceleration lane a lane to its right whose first piece's
        // vehicles still head in from the ramp: the tile's direction tilts 2.5 degrees towards
        // the main lane there, 1.3 in the next. A little more of the acceleration lane's
        // vehicles went on into the main lane's next piece (a record a second: the change is
        // one step) than along their own lane, and more than the main lane's own traffic did
        // (some of it made room, changing left).
        let deg = |a: f64| (a.to_radians().cos(), a.to_radians().sin());
        let mut pieces = Vec::new();
        let main = east(&mut pieces, 0.0, 0, 10);
        pieces[main[3]].d = deg(2.5);
        pieces[main[4]].d = deg(1.3);
        let acc: Vec<usize> = [(92.0, -3.1, 2.5), (135.0, -2.8, 1.3), (165.0, -3.5, 0.0)]
            .into_iter()
            .map(|(x, y, a)| {
                pieces.push(Piece {
                    p: (x, y),
                    d: deg(a),
                    tile: tile_of((x, y)),
                });
                pieces.len() - 1
            })
            .collect();
        let mut votes = HashMap::new();
        for w in main.windows(2) {
            votes.insert((w[0], w[1]), 12);
        }
        votes.insert((main[3], main[4]), 7);
        votes.insert((acc[0], main[4]), 9);
        votes.insert((acc[0], acc[1]), 8);
        votes.insert((acc[1], acc[2]), 8);
        let l = chain(&pieces, &votes, &[], 3.5);
        let main_lane = lane_at(&l, 105.0, 0.0);
        assert_eq!(main_lane, lane_at(&l, 195.0, 0.0), "{l:?}");
        assert_ne!(lane_at(&l, 92.0, -3.1), main_lane, "{l:?}");
    }
}
