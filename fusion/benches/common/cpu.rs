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

/// With `ROADCTX_CPU_TIME=1`: runs `f` `iters` (≥ 1) times and prints wall and CPU
/// milliseconds per iteration (this thread's, and the whole process's for work split over
/// threads), the median and fastest wall time of one call (a call the neighbours' load
/// preempted moves the mean, not the median), and the load average, before criterion starts.
pub fn cpu_report<R>(name: &str, iters: u32, mut f: impl FnMut() -> R) {
    if std::env::var_os("ROADCTX_CPU_TIME").is_none() {
        return;
    }
    let iters = iters.max(1);
    black_box(f());
    let mut calls = Vec::with_capacity(iters as usize);
    let (c0, p0, t0) = (thread_cpu_ns(), process_cpu_ns(), std::time::Instant::now());
    for _ in 0..iters {
        let t = std::time::Instant::now();
        black_box(f());
        calls.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let wall = t0.elapsed().as_secs_f64() * 1e3 / f64::from(iters);
    calls.sort_by(f64::total_cmp);
    let (median, fastest) = (calls[calls.len() / 2], calls[0]);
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
        "cpu-time {name}: {cpu} ms cpu/iter (process {process}), {wall:.3} ms wall/iter over {iters} iters (per call: median {median:.3}, fastest {fastest:.3}), load {}",
        load.join(" ")
    );
}
