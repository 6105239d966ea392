//! `roadctx retain`: apply a retention policy to a store (by age, by size).

use roadctx::store::{Retention, Store, StoreConfig};

/// Remove the oldest history of a store: blocks older than `--max-age` (relative to the
/// newest record, or `--now`), then the oldest blocks until the records fit `--max-bytes`;
/// events whose latest transition is older than `--events-max-age` (events are kept
/// without it).
#[derive(clap::Args)]
pub struct Args {
    /// Store directory.
    #[arg(long, default_value = "roadctx-data")]
    db: String,
    /// Keep this much history, e.g. `90s`, `30min`, `12h`, `7d`.
    #[arg(long)]
    max_age: Option<String>,
    /// Keep at most this many bytes of records, e.g. `500MB`, `20GB`.
    #[arg(long)]
    max_bytes: Option<String>,
    /// Keep the events of this much history, e.g. `30d` (absent: events are kept).
    #[arg(long)]
    events_max_age: Option<String>,
    /// Age is measured back from this time (RFC 3339) instead of the newest record.
    #[arg(long)]
    now: Option<String>,
}

/// Parses `90s`, `30min`, `12h`, `7d` into microseconds.
fn parse_age(flag: &str, s: &str) -> anyhow::Result<i64> {
    let split = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
    let (n, unit) = s.split_at(split);
    let n: i64 = n
        .parse()
        .map_err(|_| anyhow::anyhow!("`{flag} {s}`: expected a number and a unit such as `12h`"))?;
    let us = match unit.trim() {
        "s" => 1_000_000,
        "min" => 60_000_000,
        "h" => 3_600_000_000,
        "d" => 86_400_000_000,
        other => anyhow::bail!("`{flag} {s}`: unknown unit `{other}`; expected s, min, h or d"),
    };
    Ok(n.saturating_mul(us))
}

/// Parses `500MB`, `20GB`, `1024` into bytes.
fn parse_bytes(s: &str) -> anyhow::Result<u64> {
    let split = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
    let (n, unit) = s.split_at(split);
    let n: u64 = n
        .parse()
        .map_err(|_| anyhow::anyhow!("`--max-bytes {s}`: expected a number such as `500MB`"))?;
    let k = match unit.trim() {
        "" | "B" => 1,
        "KB" => 1_000,
        "MB" => 1_000_000,
        "GB" => 1_000_000_000,
        other => {
            anyhow::bail!("`--max-bytes {s}`: unknown unit `{other}`; expected B, KB, MB or GB")
        }
    };
    Ok(n.saturating_mul(k))
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if !std::path::Path::new(&a.db).exists() {
        anyhow::bail!("no store at `{}`", a.db);
    }
    let policy = Retention {
        max_age_us: a
            .max_age
            .as_deref()
            .map(|s| parse_age("--max-age", s))
            .transpose()?,
        max_bytes: a.max_bytes.as_deref().map(parse_bytes).transpose()?,
        events_max_age_us: a
            .events_max_age
            .as_deref()
            .map(|s| parse_age("--events-max-age", s))
            .transpose()?,
    };
    if policy == Retention::default() {
        anyhow::bail!("nothing to do: give `--max-age`, `--max-bytes` and/or `--events-max-age`");
    }
    let store = Store::open(&a.db, &StoreConfig::default())?;
    let now_us = match &a.now {
        Some(t) => roadctx::record::parse_time(t)?.timestamp_micros(),
        None => store.newest_us()?.unwrap_or(0),
    };
    let stats = store.retain(&policy, now_us)?;
    eprintln!(
        "removed {} records in {} blocks and {} events from `{}`",
        stats.records, stats.blocks, stats.events, a.db
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ages_and_sizes_parse_with_units() {
        assert_eq!(parse_age("--max-age", "90s").unwrap(), 90_000_000);
        assert_eq!(parse_age("--max-age", "2d").unwrap(), 172_800_000_000);
        assert!(parse_age("--max-age", "2 weeks").is_err());
        assert_eq!(parse_bytes("500MB").unwrap(), 500_000_000);
        assert!(parse_bytes("lots").is_err());
    }
}
