//! Runtime benchmark of the two rule-runtime targets, each number beside its parts
//! measured on the same frames in the same run:
//!
//! * frame latency of the standard rules (`rules/{lane_crossing,congestion,hypothesis}.rules`
//!   with the site `rules/sites/fixture_road.geojson`) plus the store writes, at 200 objects
//!   per frame: per frame, the JSON lines are read and validated (`FrameReader` with
//!   `keep_records`, as `roadctx replay` does), evaluated (`Engine::eval_frame`), and the
//!   records and the frame's events written (`Store::put_batch`, `Store::put_events`), or
//!   with `--group-commit` handed to the writer thread as `roadctx run` does
//!   (`roadctx::writer::FrameWriter`: bounded queue, one write and one flush per group of
//!   queued frames; the frame's wait for durability is reported apart);
//!   p50 / p99 / max of the whole and of each part (target: p99 ≤ 2 ms);
//! * monitor state (`Engine::state_bytes()`) over one hour of such traffic (36,000 frames at
//!   10 Hz), sampled every 6 minutes to show whether it stays flat, with the process RSS
//!   (target: state ≤ 50 MB).
//!
//! The traffic is generated here, deterministically: 170 vehicles drive the two left lanes
//! at 8–20 m/s (30 % of trips change lane once, over 4 s), 30 stand in a queue in the right
//! lane for 60–180 s each and are then replaced; every vehicle that leaves is replaced by a
//! new id, so an hour sees thousands of distinct objects. Records carry no `lane` or
//! `lateral_offset_m` (the runtime computes both against the site) but carry `u`.
//!
//! `cargo bench --bench runtime` (add `-- --quick` for 6 simulated minutes, `-- --no-store`
//! to leave the store writes out and see the engine alone, `--group-commit` for the writer
//! thread, `--hz 10` to pace frames as a sensor would, `--frames N`). Prints a
//! markdown table for BENCHMARKS.md. Timing is wall clock on whatever machine runs it; the
//! CPU time and load average are printed with it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::time::Instant;

use roadctx::runtime::{load_rules, EngineOptions, Frame, FrameReader};
use roadctx::store::{Store, StoreConfig};
use roadctx::writer::{FrameWriter, WriterConfig};

const OBJECTS: usize = 200;
const STOPPED: usize = 30;
const HZ: f64 = 10.0;
const M_PER_DEG: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;

/// xorshift64*: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// The site's lanes as (start lon, start lat), unit direction and length in local metres.
struct Road {
    starts: Vec<(f64, f64)>,
    dir: (f64, f64),
    len_m: f64,
    heading_deg: f64,
    m_per_deg_lon: f64,
}

impl Road {
    fn load(path: &Path) -> Road {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let mut starts = Vec::new();
        let mut ends = Vec::new();
        for f in v["features"].as_array().unwrap() {
            if f["geometry"]["type"] == "LineString" {
                let c = f["geometry"]["coordinates"].as_array().unwrap();
                let p = |i: usize| (c[i][0].as_f64().unwrap(), c[i][1].as_f64().unwrap());
                starts.push(p(0));
                ends.push(p(c.len() - 1));
            }
        }
        let m_per_deg_lon = M_PER_DEG * starts[0].1.to_radians().cos();
        let de = (ends[0].0 - starts[0].0) * m_per_deg_lon;
        let dn = (ends[0].1 - starts[0].1) * M_PER_DEG;
        let len_m = (de * de + dn * dn).sqrt();
        Road {
            starts,
            dir: (de / len_m, dn / len_m),
            len_m,
            heading_deg: de.atan2(dn).to_degrees().rem_euclid(360.0),
            m_per_deg_lon,
        }
    }

    /// WGS84 (lat, lon) of a point `s` metres along lane `lane`, `d` metres right of it.
    fn at(&self, lane: usize, s: f64, d: f64) -> (f64, f64) {
        let (lon0, lat0) = self.starts[lane];
        let right = (self.dir.1, -self.dir.0);
        let e = self.dir.0 * s + right.0 * d;
        let n = self.dir.1 * s + right.1 * d;
        (lat0 + n / M_PER_DEG, lon0 + e / self.m_per_deg_lon)
    }
}

#[derive(Clone, Copy)]
enum Motion {
    /// Driving in `lane`; `change` = (start time s, target lane) of this trip's lane change.
    Drive {
        lane: usize,
        v: f64,
        change: Option<(f64, usize)>,
    },
    /// Standing in the queue until `until` seconds.
    Stand { until: f64 },
}

struct Vehicle {
    id: u64,
    s: f64,
    motion: Motion,
    u: [f64; 4],
}

struct Traffic {
    rng: Rng,
    next_id: u64,
    vehicles: Vec<Vehicle>,
    /// The site's lanes: 0 (leftmost) holds the queue, 1 and 2 are driven.
    road: Road,
}

impl Traffic {
    fn new(road: Road) -> Traffic {
        let mut t = Traffic {
            rng: Rng(0x9e37_79b9_7f4a_7c15),
            next_id: 0,
            vehicles: Vec::new(),
            road,
        };
        for k in 0..OBJECTS {
            let v = if k < STOPPED {
                t.stander(k, 0.0)
            } else {
                let s = t.rng.range(0.0, t.road.len_m);
                t.driver(s, 0.0)
            };
            t.vehicles.push(v);
        }
        t
    }

    fn u(&mut self) -> [f64; 4] {
        [0.0; 4].map(|_| self.rng.range(0.3, 1.0))
    }

    fn driver(&mut self, s: f64, now: f64) -> Vehicle {
        self.next_id += 1;
        let lane = 1 + (self.rng.next() * 2.0) as usize % 2;
        let v = self.rng.range(8.0, 20.0);
        let change = (self.rng.next() < 0.3).then(|| {
            let at = self.rng.range(300.0, self.road.len_m - 300.0);
            let start = now + (at - s).max(0.0) / v;
            (start, 3 - lane)
        });
        Vehicle {
            id: self.next_id,
            s,
            motion: Motion::Drive { lane, v, change },
            u: self.u(),
        }
    }

    fn stander(&mut self, slot: usize, now: f64) -> Vehicle {
        self.next_id += 1;
        let until = now + self.rng.range(60.0, 180.0);
        Vehicle {
            id: self.next_id,
            s: 1500.0 - 8.0 * slot as f64,
            motion: Motion::Stand { until },
            u: self.u(),
        }
    }

    /// The frame at time `now` as JSON lines into `buf`; advances the traffic by one step.
    fn frame(&mut self, frame: u64, now: f64, buf: &mut String) {
        use std::fmt::Write;
        buf.clear();
        let ms = (now * 1000.0).round() as u64;
        let ts = format!(
            "2026-01-15T{:02}:{:02}:{:02}.{:03}Z",
            8 + ms / 3_600_000,
            ms / 60_000 % 60,
            ms / 1000 % 60,
            ms % 1000
        );
        let dt = 1.0 / HZ;
        for k in 0..self.vehicles.len() {
            let (s, motion, base_u, id) = {
                let v = &self.vehicles[k];
                (v.s, v.motion, v.u, v.id)
            };
            let (lane, d, speed, heading) = match motion {
                Motion::Stand { .. } => (0, 0.0, self.rng.range(0.0, 0.3), self.road.heading_deg),
                Motion::Drive { lane, v, change } => match change {
                    Some((t0, to)) if now >= t0 => {
                        // 3.5 m sideways over 4 s (lane ids grow to the right of travel).
                        let f = ((now - t0) / 4.0).min(1.0);
                        let side = if to > lane { 3.5 } else { -3.5 };
                        let drift = (side / 4.0_f64).atan2(v).to_degrees();
                        (lane, side * f, v, self.road.heading_deg + drift)
                    }
                    _ => (lane, 0.0, v, self.road.heading_deg),
                },
            };
            let (lat, lon) = self.road.at(lane, s, d);
            let u = base_u.map(|x| (x + self.rng.range(-0.02, 0.02)).clamp(0.0, 1.0));
            writeln!(
                buf,
                "{{\"ts\":\"{ts}\",\"frame\":{frame},\"object\":\"veh-{id}\",\"class\":\"car\",\"lat\":{lat:.8},\"lon\":{lon:.8},\"speed_mps\":{speed:.2},\"heading_deg\":{heading:.2},\"score\":0.9,\"u\":[{:.3},{:.3},{:.3},{:.3}]}}",
                u[0], u[1], u[2], u[3]
            )
            .unwrap();
            // Advance one step; a vehicle that leaves is replaced by a new id.
            match motion {
                Motion::Stand { until } if now >= until => {
                    self.vehicles[k] = self.stander(k, now);
                }
                Motion::Stand { .. } => {}
                Motion::Drive { v, change, .. } => {
                    let veh = &mut self.vehicles[k];
                    veh.s += v * dt;
                    if let Some((t0, to)) = change {
                        if now - t0 >= 4.0 {
                            veh.motion = Motion::Drive {
                                lane: to,
                                v,
                                change: None,
                            };
                        }
                    }
                    if veh.s > self.road.len_m {
                        self.vehicles[k] = self.driver(0.0, now);
                    }
                }
            }
        }
    }
}

/// The latest message of each event of a frame, as `roadctx replay` stores them.
fn latest_messages(events: &[roadctx::runtime::Event]) -> Vec<(String, i64, Vec<u8>)> {
    let mut last: BTreeMap<&str, (i64, String)> = BTreeMap::new();
    for e in events {
        last.insert(&e.id, (e.start_us, e.to_json()));
    }
    last.into_iter()
        .map(|(id, (t, b))| (id.to_string(), t, b.into_bytes()))
        .collect()
}

fn proc_status_mb(key: &str) -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// User + system CPU seconds of this process so far.
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of /proc/PID/stat (utime, stime), counted after the `)`, in 1/100 s.
    (tick(11) + tick(12)) / 100.0
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    // `--no-store`: rules only, to tell the engine's memory and time from the store's.
    let no_store = std::env::args().any(|a| a == "--no-store");
    // `--group-commit`: the product's path (`roadctx run`): each frame's records and events
    // go to the writer thread (`roadctx::writer::FrameWriter`, a bounded queue), which
    // writes the queued frames as one batch and flushes once per group; the frame waits
    // only when the queue is full. Durability is reported apart (submit → flushed).
    let group = std::env::args().any(|a| a == "--group-commit");
    // `--hz H`: frames come at H per second of wall time, as from a sensor (default: as
    // fast as the loop goes, a throughput run); `--frames N` overrides the frame count.
    let arg = |name: &str| {
        let args: Vec<String> = std::env::args().collect();
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse::<f64>().ok())
    };
    let pace_hz = arg("--hz");
    let frames: u64 = arg("--frames")
        .map(|n| n as u64)
        .unwrap_or(if quick { 3_600 } else { 36_000 })
        .max(10);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scratch = std::env::var_os("ROADCTX_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("roadctx-bench-runtime"));
    let _ = std::fs::remove_dir_all(&scratch);
    let rules = scratch.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    for f in ["lane_crossing", "congestion", "hypothesis"] {
        std::fs::copy(
            root.join(format!("rules/{f}.rules")),
            rules.join(format!("{f}.rules")),
        )
        .unwrap();
    }
    std::os::unix::fs::symlink(root.join("rules/fixtures"), rules.join("fixtures")).unwrap();
    let site = root.join("rules/sites/fixture_road.geojson");
    let loaded = load_rules(&rules, Some(&site), &BTreeMap::new()).unwrap();
    let rule_names: Vec<String> = loaded.plan.rules.iter().map(|r| r.name.clone()).collect();
    let mut engine = loaded.engine(EngineOptions::default());
    let store = Store::open(scratch.join("db"), &StoreConfig::default()).unwrap();
    let mut traffic = Traffic::new(Road::load(&site));
    let mut writer = group.then(|| FrameWriter::new(store.clone(), WriterConfig::default()));

    let mut buf = String::new();
    let mut frame = Frame::default();
    let (mut parse, mut eval, mut runtime) = (vec![], vec![], vec![]);
    let (mut put, mut put_ev, mut write, mut total) = (vec![], vec![], vec![], vec![]);
    let mut starts: BTreeMap<String, u64> = BTreeMap::new();
    let mut samples = Vec::new();
    let (mut gen_s, mut records) = (0.0, 0u64);
    let cpu0 = cpu_s();
    let wall0 = Instant::now();
    for f in 0..frames {
        if let Some(hz) = pace_hz {
            let due = wall0 + std::time::Duration::from_secs_f64(f as f64 / hz);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        let g = Instant::now();
        traffic.frame(f, f as f64 / HZ, &mut buf);
        gen_s += g.elapsed().as_secs_f64();

        let t0 = Instant::now();
        let mut rd = FrameReader::new(Cursor::new(buf.as_bytes())).keep_records();
        assert!(rd.next_frame(&mut engine.syms, &mut frame).unwrap());
        assert!(rd.bad.is_empty(), "{:?}", rd.bad);
        let t1 = Instant::now();
        let events = engine.eval_frame(&mut frame);
        let t2 = Instant::now();
        let frame_records = rd.records_of_frame.len() as u64;
        if !no_store && writer.is_none() {
            store.put_batch(&rd.records_of_frame).unwrap();
        }
        let mut t25 = Instant::now();
        if let Some(w) = writer.as_mut() {
            // the frame's records and the latest message of each of its events
            let batch = latest_messages(&events);
            t25 = Instant::now();
            w.submit(std::mem::take(&mut rd.records_of_frame), batch)
                .unwrap();
        } else if !events.is_empty() && !no_store {
            store.put_events(&latest_messages(&events)).unwrap();
        }
        let t3 = Instant::now();
        records += frame_records;
        for e in &events {
            if e.status == roadctx::runtime::Status::Start {
                *starts.entry(e.rule.clone()).or_default() += 1;
            }
        }
        parse.push((t1 - t0).as_secs_f64() * 1e3);
        eval.push((t2 - t1).as_secs_f64() * 1e3);
        runtime.push((t2 - t0).as_secs_f64() * 1e3);
        put.push((t25 - t2).as_secs_f64() * 1e3);
        put_ev.push((t3 - t25).as_secs_f64() * 1e3);
        write.push((t3 - t2).as_secs_f64() * 1e3);
        total.push((t3 - t0).as_secs_f64() * 1e3);
        if (f + 1) % (frames / 10) == 0 {
            samples.push((
                (f + 1) as f64 / HZ / 60.0,
                engine.state_bytes() as f64 / 1e6,
                engine.live_keys(),
                proc_status_mb("VmRSS:"),
            ));
        }
    }
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = cpu_s() - cpu0;
    let written = writer.map(|w| w.finish().unwrap());
    store.flush().unwrap();
    // The disk's floor: `put_batch` ends with a flush (fsync), as "flushed = accepted" needs.
    // The same disk, right after: write 64 KiB (about a frame's block) and fdatasync it.
    let mut fsync = Vec::new();
    {
        use std::io::Write;
        let mut f = std::fs::File::create(scratch.join("fsync.bin")).unwrap();
        let chunk = vec![7u8; 64 * 1024];
        for _ in 0..(frames / 10).max(200) {
            let t = Instant::now();
            f.write_all(&chunk).unwrap();
            f.sync_data().unwrap();
            fsync.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let objects_seen = traffic.next_id;

    // Every rule family must have had work to do, or the latency measures nothing.
    for r in ["lane_crossing", "stationary_blocker", "hypothesis_accept"] {
        assert!(
            starts.get(r).copied().unwrap_or(0) > 0,
            "rule `{r}` never fired: {starts:?}"
        );
    }
    // `queue` (evaluated every frame either way) names the head of a queue: a stopped vehicle
    // with `min_queue` (3) stopped vehicles, itself included, within `queue_gap` (15 m) and
    // none ahead. This traffic's standing vehicles are 8 m apart, so its head has only one
    // other within 15 m and every other one has one ahead: no vehicle is a head by the rule's
    // definition (`roadctx replay` of like traffic at 7 m spacing fires it). Said, not fatal.
    if !starts.contains_key("queue") {
        println!(
            "note: rule `queue` never fired: expected here, the standing vehicles are 8 m apart, so \
             the queue's head has 2 (not min_queue = 3) stopped vehicles within queue_gap = 15 m"
        );
    }

    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (pct(v, 0.5), pct(v, 0.99), v[v.len() - 1])
    };
    let tot = stats(&mut total);
    let par = stats(&mut parse);
    let ev = stats(&mut eval);
    let rt = stats(&mut runtime);
    let pu = stats(&mut put);
    let pe = stats(&mut put_ev);
    let wr = stats(&mut write);
    let fs = stats(&mut fsync);
    println!(
        "{frames} frames × {OBJECTS} objects at 10 Hz ({:.0} simulated minutes, {records} records, {objects_seen} distinct objects{}); rules: {}",
        frames as f64 / HZ / 60.0,
        if pace_hz.is_some() && group {
            ", paced, writer thread (group commit)"
        } else if pace_hz.is_some() && !no_store {
            ", paced, per-frame fsync"
        } else if no_store {
            ", store writes off"
        } else if group {
            ", writer thread (group commit)"
        } else {
            ""
        },
        rule_names.join(", ")
    );
    println!("event starts: {starts:?}");
    println!();
    let (base, base_name) = if no_store {
        (ev, "rules p99")
    } else if group {
        (rt, "read + rules p99")
    } else {
        (wr, "store-write p99")
    };
    println!("| per frame (ms) | p50 | p99 | max | p99 / {base_name} |");
    println!("|---|---:|---:|---:|---:|");
    let rows: Vec<(&str, (f64, f64, f64))> = if group {
        vec![
            ("whole frame: read + rules + hand-off to the writer", tot),
            ("read and validate 200 JSON lines", par),
            ("rules (`eval_frame`, 3 standard files)", ev),
            ("read + rules, no store (baseline)", rt),
            ("the frame's events as JSON messages", pu),
            ("`FrameWriter::submit` of records + events (queue)", pe),
            ("disk floor: write 64 KiB + fdatasync (after the run)", fs),
        ]
    } else {
        vec![
            ("whole frame: read + rules + store", tot),
            ("read and validate 200 JSON lines", par),
            ("rules (`eval_frame`, 3 standard files)", ev),
            ("read + rules, no store", rt),
            ("store writes (`put_batch` + `put_events`), baseline", wr),
            ("`put_batch` of the 200 records (ends with a flush)", pu),
            ("`put_events` of the frame's events", pe),
            ("disk floor: write 64 KiB + fdatasync (after the run)", fs),
        ]
    };
    for (name, s) in rows {
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.2}× |",
            s.0,
            s.1,
            s.2,
            s.1 / base.1
        );
    }
    if let Some(w) = &written {
        println!(
            "| writer: frame wait for durability, submit → flushed ({} groups for {} frames; the queue was full {} times) | {:.1} | {:.1} | {:.1} | |",
            w.groups,
            w.frames,
            w.full_waits,
            w.wait_quantile_ms(0.5),
            w.wait_quantile_ms(0.99),
            w.max_wait_ms
        );
    }
    println!();
    println!("| simulated minutes | state_bytes (MB) | live keys | RSS (MB) |");
    println!("|---:|---:|---:|---:|");
    for (m, mb, keys, rss) in &samples {
        println!("| {m:.0} | {mb:.3} | {keys} | {rss:.0} |");
    }
    println!();
    println!(
        "peak RSS {:.0} MB (whole process: sled's page cache included); wall {wall:.1} s \
         (traffic generation {gen_s:.1} s of it), CPU {cpu:.1} s; load average {}",
        proc_status_mb("VmHWM:"),
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    drop(store);
    let _ = std::fs::remove_dir_all(&scratch);
}
