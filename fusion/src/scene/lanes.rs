//! The road's lanes in the sensor frame (x forward, y left, metres): centre lines drawn in the
//! direction of travel, with their widths and ids, from the scene's site (`site.geojson`,
//! parsed by the caller; [`Lanes::from_wgs84`] puts its WGS84 lines into the sensor frame).
//! Which lane a ground-plane position is in and its signed offset from the centre line
//! (+ right of the direction of travel, as the rules' site lanes measure it).

/// One lane.
#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    /// Lane id, as records carry it in `lane`.
    pub id: String,
    /// Width, metres.
    pub width_m: f64,
    /// Centre line (x, y) in the sensor frame, metres, at least two points, in the direction
    /// of travel.
    pub centre_m: Vec<[f64; 2]>,
}

/// The lanes of one site; empty: the scene has no lanes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lanes {
    /// The lanes, in site order.
    pub lanes: Vec<Lane>,
}

impl Lanes {
    /// Lanes from WGS84 centre lines `(id, width_m, [(lat, lon), ..])` for a sensor at
    /// `site` (lat, lon, heading of its +x axis in degrees clockwise from north): the inverse
    /// of [`crate::decision::to_lat_lon`]. Lines with fewer than two points are left out.
    pub fn from_wgs84<I>(site: [f64; 3], lanes: I) -> Lanes
    where
        I: IntoIterator<Item = (String, f64, Vec<[f64; 2]>)>,
    {
        let g = crate::decision::Gps {
            lat: site[0],
            lon: site[1],
            heading_deg: site[2],
        };
        Lanes {
            lanes: lanes
                .into_iter()
                .filter(|l| l.2.len() >= 2)
                .map(|(id, width_m, pts)| Lane {
                    id,
                    width_m,
                    centre_m: pts
                        .iter()
                        .map(|p| crate::decision::to_sensor_frame(&g, p[0], p[1]))
                        .collect(),
                })
                .collect(),
        }
    }

    /// Whether there are no lanes.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// The signed offset (+ right of travel), metres, of `xy` from lane `k`'s centre line;
    /// `None` for no such lane.
    pub fn offset_from(&self, k: usize, xy: [f64; 2]) -> Option<f64> {
        self.lanes.get(k).map(|l| offset(&l.centre_m, xy))
    }

    /// The lane `xy` lies in: the one whose centre line is nearest, when within half its
    /// width, with the offset from it; `None` off every lane.
    pub fn nearest(&self, xy: [f64; 2]) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (k, l) in self.lanes.iter().enumerate() {
            let off = offset(&l.centre_m, xy);
            if off.abs() <= l.width_m / 2.0 && best.is_none_or(|b| off.abs() <= b.1.abs()) {
                best = Some((k, off));
            }
        }
        best
    }
}

/// Signed distance of `p` from the nearest segment of `line` (+ right of the line's
/// direction); past an end, the lateral part only, so a lane reaches along its line.
fn offset(line: &[[f64; 2]], p: [f64; 2]) -> f64 {
    let mut best = (f64::INFINITY, f64::NAN);
    let last = line.len().saturating_sub(2);
    for (k, w) in line.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        if len2 == 0.0 {
            continue;
        }
        let t_raw = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2;
        // the end segments reach on past the line's ends
        let t = match (k == 0, k == last) {
            (true, true) => t_raw,
            (true, false) => t_raw.min(1.0),
            (false, true) => t_raw.max(0.0),
            (false, false) => t_raw.clamp(0.0, 1.0),
        };
        let (cx, cy) = (a[0] + t * dx, a[1] + t * dy);
        let d = (p[0] - cx).hypot(p[1] - cy);
        if d < best.0 {
            let cross = dx * (p[1] - a[1]) - dy * (p[0] - a[0]);
            best = (d, if cross > 0.0 { -d } else { d });
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(ys: &[f64], width_m: f64) -> Lanes {
        Lanes {
            lanes: ys
                .iter()
                .enumerate()
                .map(|(k, &y)| Lane {
                    id: format!("L{}", k + 1),
                    width_m,
                    centre_m: vec![[-50.0, y], [200.0, y]],
                })
                .collect(),
        }
    }

    #[test]
    fn a_position_is_in_the_nearest_lane_within_half_its_width() {
        let l = straight(&[-5.25, -1.75, 1.75, 5.25], 3.5);
        let (k, off) = l.nearest([20.0, -5.0]).unwrap_or((9, 0.0));
        assert_eq!(k, 0);
        assert!((off - -0.25).abs() < 1e-12, "{off}");
        let (k, off) = l.nearest([20.0, 1.0]).unwrap_or((9, 0.0));
        assert_eq!((k, (off * 1e9).round()), (2, 0.75e9));
        // past the outer edge, and beyond the line's far end the lane goes on
        assert_eq!(l.nearest([20.0, 7.1]), None);
        assert_eq!(l.nearest([250.0, -1.75]).map(|n| n.0), Some(1));
        assert!(Lanes::default().nearest([20.0, 0.0]).is_none());
    }

    #[test]
    fn lanes_from_the_site_come_back_to_the_sensor_frame() {
        let site = [48.742, 9.101, 30.0];
        let g = crate::decision::Gps {
            lat: site[0],
            lon: site[1],
            heading_deg: site[2],
        };
        let pts = [[-50.0, -5.25], [200.0, -5.25]]
            .map(|p| crate::decision::to_lat_lon(&g, p[0], p[1]))
            .to_vec();
        let l = Lanes::from_wgs84(site, [("A".to_string(), 3.0, pts)]);
        let c = &l.lanes[0].centre_m;
        assert!(
            (c[0][0] + 50.0).abs() < 1e-6 && (c[1][1] + 5.25).abs() < 1e-6,
            "{c:?}"
        );
        // + right of travel: a lane drawn towards −x has its right at +y
        let back = Lanes {
            lanes: vec![Lane {
                id: "B".into(),
                width_m: 3.5,
                centre_m: vec![[100.0, 0.0], [0.0, 0.0]],
            }],
        };
        assert!(back.offset_from(0, [10.0, 1.0]).unwrap_or(0.0) > 0.0);
    }
}
