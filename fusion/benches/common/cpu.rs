//! Shared by the fusion benches: CPU time per iteration beside criterion's wall time, so a
//! reader can judge absolute targets on a shared machine (`ROADCTX_CPU_TIME=1`).

use std::hint::black_box;

/// CPU time of this thread in nanoseconds (`/proc/thread-self/schedstat`, first field), so a
/// reader can judge absolute targets on a shared machine; `None` off Linux.
pub fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// CPU time of the whole process in nanoseconds (`/proc/self/stat` utime + stime, clock ticks
/// of 10 ms: threads that have ended are counted, which the per-thread figure misses for work
/// split over threads); `None` off Linux.
pub fn process_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks * 10_000_000)
}

/// With `ROADCTX_CPU_TIME=1`: runs `f` `iters` times and prints wall and CPU milliseconds per
/// iteration (this thread's, and the whole process's for work split over threads) with the
/// load average, before criterion starts.
pub fn cpu_report<R>(name: &str, iters: u32, mut f: impl FnMut() -> R) {
    if std::env::var_os("ROADCTX_CPU_TIME").is_none() {
        return;
    }
    black_box(f());
    let (c0, p0, t0) = (thread_cpu_ns(), process_cpu_ns(), std::time::Instant::now());
    for _ in 0..iters {
        black_box(f());
    }
    let wall = t0.elapsed().as_secs_f64() * 1e3 / f64::from(iters);
    let cpu = match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => format!("{:.3}", (b - a) as f64 / 1e6 / f64::from(iters)),
        _ => "?".to_string(),
    };
    let process = match (p0, process_cpu_ns()) {
        (Some(a), Some(b)) => format!("{:.1}", (b - a) as f64 / 1e6 / f64::from(iters)),
        _ => "?".to_string(),
    };
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load: Vec<&str> = load.split_whitespace().take(3).collect();
    println!(
        "cpu-time {name}: {cpu} ms cpu/iter (process {process}), {wall:.3} ms wall/iter over {iters} iters, load {}",
        load.join(" ")
    );
}
