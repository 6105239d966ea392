//! The daemon's `/metrics` as Prometheus reads it, and the monitoring files shipped with it:
//! `promtool` (Debian's `prometheus` package; scripts/test.sh installs it, the test fails
//! without it) checks the live exposition and `deploy/alerts.yml`, and every `roadctx_` or
//! `process_` metric that the alerts and `deploy/grafana-dashboard.json` query is one the
//! running daemon exposes.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeSet;
use std::io::Write;
use std::process::{Command, Stdio};

use serve_support::{api_daemon, get, rec, send_with_acks, tempdir, wait_until};

const PROMTOOL: &str = "/usr/bin/promtool";
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// `promtool ARGS` with `stdin`; (success, output).
fn promtool(args: &[&str], stdin: &str) -> (bool, String) {
    assert!(
        std::path::Path::new(PROMTOOL).exists(),
        "promtool is not installed (apt-get install prometheus; scripts/test.sh installs it)"
    );
    let mut child = Command::new(PROMTOOL)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

/// The `roadctx_…` and `process_…` metric names a PromQL text refers to (histogram series
/// by their family name).
fn metric_names(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        let rest = &text[i..];
        if (rest.starts_with("roadctx_") || rest.starts_with("process_"))
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
        {
            let end = rest
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            let name = &rest[..end];
            let name = name.strip_suffix("_bucket").unwrap_or(name).to_string();
            out.insert(name);
            i += end;
        } else {
            i += 1;
        }
    }
    out
}

#[test]
fn the_exposition_and_the_shipped_alerts_and_dashboard_check() {
    let (ok, out) = promtool(
        &["check", "rules", &format!("{ROOT}/deploy/alerts.yml")],
        "",
    );
    assert!(ok, "{out}");

    let dir = tempdir("metrics-deploy");
    let (_d, tcp, http) = api_daemon(
        &dir,
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    );
    let body: String = (0..4)
        .flat_map(|s| {
            [
                rec(s, "a", if s < 2 { 0.5 } else { 9.0 }, "rsu-1"),
                rec(s, "b", 0.5, "rsu-2"),
            ]
        })
        .map(|l| l + "\n")
        .collect();
    send_with_acks(tcp, &body);
    assert!(wait_until(20, || get(http, "/metrics").is_some_and(
        |(_, m)| m.contains("roadctx_rule_events_total{rule=\"slow\",status=\"end\"} 1")
    )));
    let (_, metrics) = get(http, "/metrics").unwrap();
    let (ok, out) = promtool(&["check", "metrics"], &metrics);
    assert!(ok, "promtool: {out}\n{metrics}");
    for want in [
        "roadctx_source_records_total{source=\"rsu-1\"} 4",
        "roadctx_source_records_total{source=\"rsu-2\"} 4",
        "roadctx_rule_events_total{rule=\"slow\",status=\"start\"} 2",
        "roadctx_build_info{version=",
        "process_resident_memory_bytes ",
        "process_open_fds ",
    ] {
        assert!(metrics.contains(want), "no `{want}` in\n{metrics}");
    }
    // two scrapes in a row say the same of every counter (nothing resets on a scrape)
    let (_, again) = get(http, "/metrics").unwrap();
    let counters = |m: &str| -> Vec<String> {
        m.lines()
            .filter(|l| {
                l.starts_with("roadctx_") && l.split(' ').next().unwrap().contains("_total")
            })
            .map(str::to_string)
            .collect()
    };
    assert_eq!(counters(&metrics), counters(&again));

    let exposed: BTreeSet<String> = metrics
        .lines()
        .filter(|l| l.starts_with("# TYPE "))
        .map(|l| l.split(' ').nth(2).unwrap().to_string())
        .collect();
    let alerts = std::fs::read_to_string(format!("{ROOT}/deploy/alerts.yml")).unwrap();
    let dash: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{ROOT}/deploy/grafana-dashboard.json")).unwrap(),
    )
    .unwrap();
    let mut queries = alerts.clone();
    for p in dash["panels"].as_array().unwrap() {
        for t in p["targets"].as_array().unwrap() {
            queries.push_str(t["expr"].as_str().unwrap());
            queries.push('\n');
        }
    }
    let used = metric_names(&queries);
    assert!(used.len() >= 15, "{used:?}");
    let unknown: Vec<_> = used.difference(&exposed).collect();
    assert!(
        unknown.is_empty(),
        "the alerts or the dashboard query metrics the daemon does not expose: {unknown:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
