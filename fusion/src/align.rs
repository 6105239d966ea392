//! Time alignment of sensor streams onto common ticks, in event time.
//!
//! Policy (documented here and applied by every caller):
//! - **Nearest within tolerance** for discrete streams (camera, LiDAR, radar, thermal): at
//!   tick t a stream contributes its sample whose timestamp is nearest to t, provided
//!   |Δt| ≤ tolerance; otherwise the stream is *absent* at that tick (never a stale value).
//!   Ties go to the earlier sample (it was already available at t).
//! - **Linear interpolation for GPS**: position, altitude and speed at t are interpolated
//!   between the two fixes that bracket t, provided they are at most `max_gap_s` apart;
//!   a tick outside the fixes or across a larger gap has no GPS. No extrapolation.
//!   Latitude/longitude are interpolated linearly in degrees (fine over the sub-second to
//!   few-second gaps of a receiver; longitude wrap at ±180° is handled).
//!
//! Streams must be sorted by time; [`is_sorted`] checks it and callers sort or reject.

/// A timestamped sample of any stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed<T> {
    /// Event time in seconds.
    pub t_s: f64,
    /// The sample.
    pub value: T,
}

/// Whether a stream is sorted by non-decreasing time.
pub fn is_sorted<T>(stream: &[Timed<T>]) -> bool {
    stream.windows(2).all(|w| w[0].t_s <= w[1].t_s)
}

/// Index of the sample nearest to `t_s` within `tolerance_s`, or `None` (stream sorted).
pub fn nearest<T>(stream: &[Timed<T>], t_s: f64, tolerance_s: f64) -> Option<usize> {
    if stream.is_empty() || !t_s.is_finite() {
        return None;
    }
    let i = stream.partition_point(|s| s.t_s < t_s);
    let mut best: Option<(usize, f64)> = None;
    for j in [i.checked_sub(1), Some(i)].into_iter().flatten() {
        if let Some(s) = stream.get(j) {
            let d = (s.t_s - t_s).abs();
            if d <= tolerance_s && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((j, d));
            }
        }
    }
    best.map(|(j, _)| j)
}

/// A GPS position sample for interpolation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsPoint {
    /// Latitude in degrees.
    pub lat_deg: f64,
    /// Longitude in degrees.
    pub lon_deg: f64,
    /// Altitude in metres (NaN when unknown).
    pub altitude_m: f64,
    /// Speed in m/s (NaN when unknown).
    pub speed_mps: f64,
}

/// GPS at `t_s` by linear interpolation between bracketing fixes at most `max_gap_s` apart.
pub fn interpolate_gps(fixes: &[Timed<GpsPoint>], t_s: f64, max_gap_s: f64) -> Option<GpsPoint> {
    if !t_s.is_finite() {
        return None;
    }
    let i = fixes.partition_point(|s| s.t_s < t_s);
    if let Some(s) = fixes.get(i) {
        if s.t_s == t_s {
            return Some(s.value);
        }
    }
    let (a, b) = (fixes.get(i.checked_sub(1)?)?, fixes.get(i)?);
    let gap = b.t_s - a.t_s;
    if gap <= 0.0 || gap > max_gap_s {
        return None;
    }
    let w = (t_s - a.t_s) / gap;
    let lerp = |x: f64, y: f64| x + (y - x) * w;
    let mut dlon = b.value.lon_deg - a.value.lon_deg;
    if dlon > 180.0 {
        dlon -= 360.0;
    } else if dlon < -180.0 {
        dlon += 360.0;
    }
    let mut lon = a.value.lon_deg + dlon * w;
    if lon > 180.0 {
        lon -= 360.0;
    } else if lon < -180.0 {
        lon += 360.0;
    }
    Some(GpsPoint {
        lat_deg: lerp(a.value.lat_deg, b.value.lat_deg),
        lon_deg: lon,
        altitude_m: lerp(a.value.altitude_m, b.value.altitude_m),
        speed_mps: lerp(a.value.speed_mps, b.value.speed_mps),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(ts: &[f64]) -> Vec<Timed<()>> {
        ts.iter().map(|&t| Timed { t_s: t, value: () }).collect()
    }

    #[test]
    fn nearest_policy() {
        let st = s(&[0.0, 0.1, 0.2, 0.5]);
        assert_eq!(nearest(&st, 0.14, 0.05), Some(1));
        assert_eq!(nearest(&st, 0.16, 0.05), Some(2));
        assert_eq!(nearest(&st, 0.35, 0.1), None); // absent, not stale
        assert_eq!(nearest(&st, 0.15, 0.1), Some(1)); // tie → earlier
        assert_eq!(nearest(&st, -0.04, 0.05), Some(0));
        assert_eq!(nearest(&st, f64::NAN, 1.0), None);
        assert_eq!(nearest::<()>(&[], 0.0, 1.0), None);
    }

    #[test]
    fn gps_interpolation_policy() {
        let p = |lat, lon| GpsPoint {
            lat_deg: lat,
            lon_deg: lon,
            altitude_m: 10.0,
            speed_mps: 2.0,
        };
        let fx = vec![
            Timed {
                t_s: 0.0,
                value: p(10.0, 179.9),
            },
            Timed {
                t_s: 1.0,
                value: p(11.0, -179.9),
            },
            Timed {
                t_s: 10.0,
                value: p(12.0, 0.0),
            },
        ];
        let g = interpolate_gps(&fx, 0.25, 2.0).unwrap();
        assert!((g.lat_deg - 10.25).abs() < 1e-12);
        assert!((g.lon_deg - 179.95).abs() < 1e-9, "{}", g.lon_deg);
        assert!((interpolate_gps(&fx, 0.75, 2.0).unwrap().lon_deg + 179.95).abs() < 1e-9);
        assert_eq!(interpolate_gps(&fx, 5.0, 2.0), None); // gap too large
        assert_eq!(interpolate_gps(&fx, -1.0, 2.0), None); // no extrapolation
        assert_eq!(
            interpolate_gps(&fx, 10.0, 2.0).map(|g| g.lat_deg),
            Some(12.0)
        );
    }
}
