//! GPS (NMEA GGA + RMC with position noise) and audio (one WAV per frame: road noise from the
//! vehicles near the sensor, rain hiss, an optional wailing siren).

use super::{io_err, Context, FrameWorld, Rng, SynthError, AUDIO_RATE_HZ, FRAME_DT_S, SCENE_START};
use std::path::Path;

fn checksum(body: &str) -> u8 {
    body.bytes().fold(0u8, |a, b| a ^ b)
}

fn sentence(body: &str) -> String {
    format!("${body}*{:02X}\r\n", checksum(body))
}

fn dm(deg: f64, lat: bool) -> (String, char) {
    let hemi = match (lat, deg >= 0.0) {
        (true, true) => 'N',
        (true, false) => 'S',
        (false, true) => 'E',
        (false, false) => 'W',
    };
    let a = deg.abs();
    let d = a.floor();
    let m = (a - d) * 60.0;
    let s = if lat {
        format!("{:02}{:07.4}", d as u32, m)
    } else {
        format!("{:03}{:07.4}", d as u32, m)
    };
    (s, hemi)
}

/// GGA and RMC sentences for a frame: the site's position with 1.5 m (1σ) noise, speed ≈ 0
/// (the roadside unit is fixed), at the frame's event time.
pub fn nmea_for_frame(world: &FrameWorld, site: [f64; 3], rng: &mut Rng) -> String {
    let start = chrono::DateTime::parse_from_rfc3339(SCENE_START)
        .map(|d| d.naive_utc())
        .unwrap_or_default();
    let t = start + chrono::Duration::milliseconds((world.t_s * 1000.0).round() as i64);
    let m_per_deg = 111_320.0;
    let lat = site[0] + 1.5 * rng.normal() / m_per_deg;
    let lon = site[1] + 1.5 * rng.normal() / (m_per_deg * site[0].to_radians().cos());
    let (la, ns) = dm(lat, true);
    let (lo, ew) = dm(lon, false);
    let hms = t.format("%H%M%S%.3f").to_string();
    let hms = &hms[..hms.len() - 1];
    let date = t.format("%d%m%y");
    let speed_kn = (0.05 * rng.normal()).abs();
    let gga = format!("GPGGA,{hms},{la},{ns},{lo},{ew},1,09,0.9,245.0,M,47.0,M,,");
    let rmc = format!(
        "GPRMC,{hms},A,{la},{ns},{lo},{ew},{speed_kn:.2},{:.1},{date},,,A",
        site[2]
    );
    format!("{}{}", sentence(&gga), sentence(&rmc))
}

/// Writes one frame period of 16-bit mono audio to `path`.
pub fn render_audio(world: &FrameWorld, siren: bool, path: &Path) -> Result<(), SynthError> {
    let n = (f64::from(AUDIO_RATE_HZ) * FRAME_DT_S).round() as usize;
    let mut rng = Rng::new(world.seed.wrapping_mul(19).wrapping_add(1));
    let mut road = 0.01;
    for o in &world.objects {
        if o.kind.is_motor_vehicle() {
            road += 0.6 / o.x_m.hypot(o.y_m).max(5.0);
        }
    }
    let (hiss, hum) = match world.context {
        Context::Rain => (0.08, 0.0),
        Context::Snow => (0.01, 0.0),
        Context::Urban => (0.01, 0.04),
        _ => (0.005, 0.0),
    };
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: AUDIO_RATE_HZ,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(|e| io_err(path, e))?;
    let mut lp = 0.0f64;
    let rate = f64::from(AUDIO_RATE_HZ);
    for k in 0..n {
        let t = world.t_s + k as f64 / rate;
        lp = 0.95 * lp + 0.05 * rng.normal();
        let mut s =
            road * lp * 4.0 + hiss * rng.normal() + hum * (std::f64::consts::TAU * 120.0 * t).sin();
        if siren {
            // wail: 700–1500 Hz swept at 0.3 Hz; phase is the integral of the frequency
            let phase = std::f64::consts::TAU
                * (1100.0 * t
                    - 400.0 / (std::f64::consts::TAU * 0.3)
                        * (std::f64::consts::TAU * 0.3 * t).cos());
            s += 0.25 * phase.sin();
        }
        let v = (s.clamp(-1.0, 1.0) * 32767.0).round() as i16;
        w.write_sample(v).map_err(|e| io_err(path, e))?;
    }
    w.finalize().map_err(|e| io_err(path, e))
}
