//! The service manager's notify protocol (sd_notify(3)) without libsystemd: `READY=1` once
//! the daemon listens, `WATCHDOG=1` while its worker makes progress, `STOPPING=1` at
//! shutdown, each one datagram to `$NOTIFY_SOCKET` (a path, or `@name` for an abstract
//! socket). Without the variable nothing is sent.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Where the service manager listens, read from the environment once.
pub struct Notifier {
    socket: Option<(UnixDatagram, Target)>,
    watchdog_usec: Option<u64>,
    failed: AtomicBool,
}

enum Target {
    Path(PathBuf),
    Abstract(Vec<u8>),
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` (a watchdog meant for
    /// another process is not ours).
    pub fn from_env() -> Self {
        let target = std::env::var_os("NOTIFY_SOCKET")
            .filter(|v| !v.is_empty())
            .map(|v| {
                use std::os::unix::ffi::OsStrExt as _;
                match v.as_bytes().strip_prefix(b"@") {
                    Some(name) => Target::Abstract(name.to_vec()),
                    None => Target::Path(PathBuf::from(v)),
                }
            });
        let socket = target.and_then(|t| match UnixDatagram::unbound() {
            Ok(s) => Some((s, t)),
            Err(e) => {
                tracing::warn!("roadctx serve: cannot notify the service manager: {e}");
                None
            }
        });
        let ours = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.trim().parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        let watchdog_usec = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&u| u > 0 && ours && socket.is_some());
        Notifier {
            socket,
            watchdog_usec,
            failed: AtomicBool::new(false),
        }
    }

    /// Sends `state` (`READY=1`, …); a failure is logged once and otherwise ignored.
    pub fn send(&self, state: &str) {
        let Some((socket, target)) = &self.socket else {
            return;
        };
        let sent = match target {
            Target::Path(p) => socket.send_to(state.as_bytes(), p),
            #[cfg(target_os = "linux")]
            Target::Abstract(name) => {
                use std::os::linux::net::SocketAddrExt as _;
                std::os::unix::net::SocketAddr::from_abstract_name(name)
                    .and_then(|a| socket.send_to_addr(state.as_bytes(), &a))
            }
            #[cfg(not(target_os = "linux"))]
            Target::Abstract(_) => Err(std::io::Error::from(std::io::ErrorKind::Unsupported)),
        };
        if let Err(e) = sent {
            if !self.failed.swap(true, Ordering::Relaxed) {
                tracing::warn!("roadctx serve: cannot notify the service manager: {e}");
            }
        }
    }

    /// The watchdog the service manager asked for, if any: pinged every half of its period
    /// while the worker's beat moves within `stall_after` (at least the period).
    pub fn watchdog(&self, stall_after: Duration, now: Instant) -> Option<Watchdog> {
        let period = Duration::from_micros(self.watchdog_usec?);
        Some(Watchdog {
            every: period / 2,
            stall_after: stall_after.max(period),
            pinged_at: now,
            beat: 0,
            beat_at: now,
            stalled: false,
        })
    }
}

/// When to ping: every `every`, as long as the worker's beat counter moved within
/// `stall_after`. A beat of 0 (the worker still replaying the store at start) counts as
/// progress.
pub struct Watchdog {
    every: Duration,
    stall_after: Duration,
    pinged_at: Instant,
    beat: u64,
    beat_at: Instant,
    stalled: bool,
}

/// What the main loop does with the watchdog at one look.
#[derive(Debug, PartialEq, Eq)]
pub enum Tick {
    /// Send `WATCHDOG=1`.
    Ping,
    /// Nothing to send yet.
    Wait,
    /// The worker stopped making progress (told once): no more pings, the service manager
    /// restarts the daemon.
    Stalled(Duration),
}

impl Watchdog {
    /// Looks at the worker's beat counter at `now`.
    pub fn tick(&mut self, beat: u64, now: Instant) -> Tick {
        if beat != self.beat {
            self.beat = beat;
            self.beat_at = now;
            self.stalled = false;
        }
        let still = now.saturating_duration_since(self.beat_at);
        if beat != 0 && still >= self.stall_after {
            if self.stalled {
                return Tick::Wait;
            }
            self.stalled = true;
            return Tick::Stalled(still);
        }
        if now.saturating_duration_since(self.pinged_at) >= self.every {
            self.pinged_at = now;
            return Tick::Ping;
        }
        Tick::Wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dog(t0: Instant) -> Watchdog {
        Watchdog {
            every: Duration::from_millis(100),
            stall_after: Duration::from_secs(1),
            pinged_at: t0,
            beat: 0,
            beat_at: t0,
            stalled: false,
        }
    }

    #[test]
    fn pings_every_half_period_while_the_worker_beats() {
        let t0 = Instant::now();
        let mut w = dog(t0);
        let ms = |n| t0 + Duration::from_millis(n);
        assert_eq!(w.tick(1, ms(50)), Tick::Wait);
        assert_eq!(w.tick(2, ms(100)), Tick::Ping);
        assert_eq!(w.tick(3, ms(150)), Tick::Wait);
        assert_eq!(w.tick(4, ms(200)), Tick::Ping);
    }

    #[test]
    fn a_worker_without_progress_stops_the_pings_once_said() {
        let t0 = Instant::now();
        let mut w = dog(t0);
        let ms = |n| t0 + Duration::from_millis(n);
        assert_eq!(w.tick(7, ms(100)), Tick::Ping);
        assert_eq!(w.tick(7, ms(900)), Tick::Ping);
        assert_eq!(
            w.tick(7, ms(1100)),
            Tick::Stalled(Duration::from_millis(1000))
        );
        assert_eq!(w.tick(7, ms(1300)), Tick::Wait);
        // it moves again: the pings come back
        assert_eq!(w.tick(8, ms(1400)), Tick::Ping);
    }

    #[test]
    fn the_start_up_replay_is_progress() {
        let t0 = Instant::now();
        let mut w = dog(t0);
        assert_eq!(w.tick(0, t0 + Duration::from_secs(60)), Tick::Ping);
    }
}
