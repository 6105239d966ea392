//! The process's logger: `tracing` events (ours, ort's) and `log` records (sled's,
//! rumqttc's) go to stderr as one line each, `LEVEL message`, filtered by `RUST_LOG`
//! (default `info`, with ort's chatter from `warn` on). Under systemd, whose journal reads
//! stderr (`JOURNAL_STREAM` set), every line starts with its syslog priority (`<3>` error …
//! `<7>` debug, sd-daemon(3)) so `journalctl -p err` finds the errors.
//! Verbs' own output (summaries, diagnostics, the error `main` prints) is no log: it stays
//! `println!`/`eprintln!`.

use std::fmt::Write as _;

use tracing::{Event, Level, Subscriber};
use tracing_log::NormalizeEvent as _;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::EnvFilter;

/// What `RUST_LOG` unset means: our messages from `info` on, ONNX Runtime's (which reports
/// every session it builds at `info`) from `warn`.
const DEFAULT_FILTER: &str = "info,ort=warn";

/// Installs the logger for the whole process; a second call does nothing.
pub fn init() {
    let filter = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => EnvFilter::builder().parse(&v).unwrap_or_else(|e| {
            eprintln!("warning: `RUST_LOG` value `{v}` ignored: {e}");
            EnvFilter::new(DEFAULT_FILTER)
        }),
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let journal = std::env::var_os("JOURNAL_STREAM").is_some_and(|v| !v.is_empty());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .event_format(Line { journal })
        .try_init();
}

/// One event, one line (a message of several lines keeps them, each prefixed under journald).
struct Line {
    journal: bool,
}

impl<S, N> FormatEvent<S, N> for Line
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        // a `log` record arrives as an event of target `log`: take its own target and level
        let normalized = event.normalized_metadata();
        let meta = normalized.as_ref().unwrap_or_else(|| event.metadata());
        let mut body = String::new();
        ctx.format_fields(Writer::new(&mut body), event)?;
        writer.write_str(&render(*meta.level(), meta.target(), &body, self.journal))
    }
}

/// The text of one event: `LEVEL [target: ]message`, the target named only for other crates'
/// messages (ours carry their `roadctx …:` prefix); under journald each line starts `<P>`.
fn render(level: Level, target: &str, body: &str, journal: bool) -> String {
    let ours = target == "roadctx" || target.starts_with("roadctx::");
    let mut out = String::with_capacity(body.len() + 16);
    for (i, line) in body.trim_end_matches('\n').split('\n').enumerate() {
        if journal {
            let _ = write!(out, "<{}>", priority(level));
        }
        if i == 0 {
            let _ = write!(out, "{level} ");
            if !ours {
                let _ = write!(out, "{target}: ");
            }
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// The syslog priority of a level, as sd-daemon(3) `SD_ERR` … `SD_DEBUG` spell it.
fn priority(level: Level) -> u8 {
    match level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_level_then_message_and_names_other_crates() {
        assert_eq!(
            render(
                Level::WARN,
                "roadctx::serve::mqtt",
                "roadctx serve: x",
                false
            ),
            "WARN roadctx serve: x\n"
        );
        assert_eq!(
            render(Level::INFO, "rumqttc::state", "connected", false),
            "INFO rumqttc::state: connected\n"
        );
    }

    #[test]
    fn under_journald_every_line_carries_its_priority() {
        assert_eq!(
            render(Level::ERROR, "roadctx", "refused:\n  a\n  b\n", true),
            "<3>ERROR refused:\n<3>  a\n<3>  b\n"
        );
        assert_eq!(render(Level::DEBUG, "roadctx", "d", true), "<7>DEBUG d\n");
        assert_eq!(render(Level::INFO, "roadctx", "i", true), "<6>INFO i\n");
    }
}
