//! Asking a running daemon (`--url`) instead of a stopped store: a small HTTP/1.1 GET client
//! for the daemon's `/api/v1/` routes, and `/api/v1/records` read page by page, so `roadctx
//! query --url` gives what `roadctx query --db` gives. `https://` (a build with the `tls`
//! feature) verifies the unit's certificate against the CA file given with `--ca`.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use roadctx::history::QueryText;
use roadctx::record::KeyFields;

/// Records the daemon returns per answer at most (`MAX_RECORDS` of its API).
const PAGE: usize = 10_000;

/// An answer: status, headers (names lowercase) and body.
pub struct Answer {
    /// HTTP status.
    pub status: u16,
    headers: Vec<(String, String)>,
    /// The body.
    pub body: String,
}

impl Answer {
    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers
            .iter()
            .find(|(k, _)| *k == name)
            .map(|(_, v)| v.as_str())
    }

    /// The `message` of the daemon's JSON error, or the body.
    fn error(&self) -> String {
        serde_json::from_str::<serde_json::Value>(&self.body)
            .ok()
            .and_then(|v| v["error"]["message"].as_str().map(str::to_string))
            .unwrap_or_else(|| self.body.trim().to_string())
    }
}

/// The `Authorization` line for a unit that wants a bearer token: the first line of the file
/// `ROADCTX_TOKEN_FILE` names (a token is never given on the command line, where `ps` shows
/// it); empty without it.
fn auth_header() -> anyhow::Result<String> {
    let Some(f) = std::env::var_os("ROADCTX_TOKEN_FILE") else {
        return Ok(String::new());
    };
    let text = roadctx_grammar::fsread::read_text(std::path::Path::new(&f), 64 << 10)
        .map_err(|e| anyhow::anyhow!("`ROADCTX_TOKEN_FILE`: {e}"))?;
    let t = text.lines().next().unwrap_or("").trim();
    Ok(format!("Authorization: Bearer {t}\r\n"))
}

/// A running unit: its address (`http://HOST:PORT` or `https://HOST:PORT`) and, for
/// `https`, the CA file its certificate is checked against.
#[derive(Debug, Clone)]
pub struct Unit {
    /// The address as given.
    pub url: String,
    /// `--ca FILE`: PEM certificate(s) of the CA that signed the unit's certificate.
    pub ca: Option<PathBuf>,
}

impl std::fmt::Display for Unit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.url)
    }
}

/// Something a request can be written to and its answer read from.
trait Duplex: Read + Write {}
impl<T: Read + Write> Duplex for T {}

/// `GET path_and_query` of the daemon `unit`.
pub fn get(unit: &Unit, path_and_query: &str) -> anyhow::Result<Answer> {
    let url = unit.url.as_str();
    let (rest, tls) = match (url.strip_prefix("http://"), url.strip_prefix("https://")) {
        (Some(r), _) => (r, false),
        (_, Some(r)) => (r, true),
        _ => bail!(
            "`--url {url}`: expected `http://HOST:PORT` or `https://HOST:PORT` (the daemon's `[http] bind`)"
        ),
    };
    if !tls && unit.ca.is_some() {
        bail!("`--ca` is for `https://`; `--url {url}` is plain HTTP");
    }
    let host = rest.trim_end_matches('/');
    if host.is_empty() || host.contains('/') {
        bail!("`--url {url}`: expected `http://HOST:PORT` without a path");
    }
    let addr = host
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .with_context(|| format!("`--url {url}`: `{host}` is no HOST:PORT that resolves"))?;
    let tcp = TcpStream::connect_timeout(&addr, Duration::from_secs(5))
        .with_context(|| format!("cannot connect to the daemon at `{url}`"))?;
    tcp.set_read_timeout(Some(Duration::from_secs(60)))?;
    let mut s: Box<dyn Duplex> = if tls {
        tls_stream(tcp, host, unit)?
    } else {
        Box::new(tcp)
    };
    write!(
        s,
        "GET {path_and_query} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n{}\r\n",
        auth_header()?
    )?;
    let mut raw = Vec::new();
    match s.read_to_end(&mut raw) {
        Ok(_) => {}
        // a peer that closes without TLS's `close_notify`: the length check below tells
        // whether the answer is whole
        Err(e) if tls && e.kind() == std::io::ErrorKind::UnexpectedEof && !raw.is_empty() => {}
        Err(e) => {
            return Err(e).with_context(|| format!("reading the answer of `{url}`"));
        }
    }
    let text = String::from_utf8(raw).with_context(|| format!("`{url}` answered non-UTF-8"))?;
    let Some((head, body)) = text.split_once("\r\n\r\n") else {
        bail!("`{url}` answered no HTTP response");
    };
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|c| c.parse::<u16>().ok())
        .with_context(|| format!("`{url}` answered no HTTP status line"))?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let answer = Answer {
        status,
        headers,
        body: body.to_string(),
    };
    if let Some(n) = answer.header("content-length") {
        if n.parse::<usize>().ok() != Some(answer.body.len()) {
            bail!("the answer of `{url}` was cut short ({n} bytes announced)");
        }
    }
    Ok(answer)
}

/// A TLS client over `tcp` that trusts the CA of `--ca` only, for the name or address of
/// `host` (`HOST:PORT`).
#[cfg(feature = "tls")]
fn tls_stream(tcp: TcpStream, host: &str, unit: &Unit) -> anyhow::Result<Box<dyn Duplex>> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, ServerName};
    let url = &unit.url;
    let Some(ca) = &unit.ca else {
        bail!("`--url {url}`: `https` needs `--ca FILE`, the PEM certificate of the CA that signed the unit's certificate");
    };
    let pem = roadctx_grammar::fsread::read_limited(ca, 1 << 20)
        .map_err(|e| anyhow::anyhow!("`--ca {}`: {e}", ca.display()))?;
    let mut roots = rustls::RootCertStore::empty();
    for cert in CertificateDer::pem_slice_iter(&pem) {
        let cert = cert
            .map_err(|e| anyhow::anyhow!("`--ca {}`: not a PEM certificate: {e}", ca.display()))?;
        roots
            .add(cert)
            .map_err(|e| anyhow::anyhow!("`--ca {}`: {e}", ca.display()))?;
    }
    if roots.is_empty() {
        bail!(
            "`--ca {}`: no `BEGIN CERTIFICATE` block in it",
            ca.display()
        );
    }
    let config = rustls::ClientConfig::builder_with_provider(roadctx::serve::tls::provider())
        .with_safe_default_protocol_versions()?
        .with_root_certificates(roots)
        .with_no_client_auth();
    let name = host
        .rsplit_once(':')
        .map_or(host, |(h, _)| h)
        .trim_start_matches('[')
        .trim_end_matches(']');
    let name = ServerName::try_from(name.to_string())
        .with_context(|| format!("`--url {url}`: `{name}` is no host name for TLS"))?;
    let conn = rustls::ClientConnection::new(std::sync::Arc::new(config), name)?;
    Ok(Box::new(rustls::StreamOwned::new(conn, tcp)))
}

/// Without the `tls` feature there is no `https`.
#[cfg(not(feature = "tls"))]
fn tls_stream(_tcp: TcpStream, _host: &str, unit: &Unit) -> anyhow::Result<Box<dyn Duplex>> {
    bail!(
        "`--url {}`: this build has no TLS; rebuild with `--features tls`, or use `http://`",
        unit.url
    )
}

/// `s` percent-encoded for a URL parameter.
pub fn encode(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// Damaged blocks the daemon read past, with the records they held.
#[derive(Debug, Default, Clone, Copy)]
pub struct Damaged {
    blocks: u64,
    records: u64,
}

/// Hands every record line of the query to `row`, in the store's order, asking
/// `/api/v1/records` page by page: the next page starts at the last record's time, past the
/// records of that instant already handed.
pub fn records(
    url: &Unit,
    text: &QueryText<'_>,
    limit: Option<usize>,
    row: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<Damaged> {
    let mut from = text.from.map(str::to_string);
    let mut skip = 0usize;
    let mut left = limit;
    let mut damaged = Damaged::default();
    loop {
        let page = left
            .map_or(PAGE, |l| l.min(PAGE))
            .min(PAGE.saturating_sub(skip));
        if left == Some(0) {
            break;
        }
        if page == 0 {
            bail!("more than {PAGE} records share one instant at `{}`; ask with `--object` or `--class`", from.unwrap_or_default());
        }
        let mut q = format!("/api/v1/records?format=json&limit={}", page + skip);
        for (k, v) in [
            ("from", from.as_deref()),
            ("to", text.to),
            ("object", text.object),
            ("class", text.class),
            ("near", text.near),
        ] {
            if let Some(v) = v {
                q.push_str(&format!("&{k}={}", encode(v)));
            }
        }
        let a = get(url, &q)?;
        if a.status != 200 {
            bail!("the daemon at `{url}` answered {}: {}", a.status, a.error());
        }
        let header_n = |name: &str| {
            a.header(name)
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0)
        };
        damaged.blocks += header_n("x-roadctx-damaged-blocks");
        damaged.records += header_n("x-roadctx-damaged-records");
        let mut last: Option<(i64, usize)> = None;
        let mut handed = 0usize;
        for (i, line) in a.body.lines().enumerate() {
            let ts = KeyFields::parse(line)
                .with_context(|| {
                    format!("the daemon at `{url}` answered a record that does not read")
                })?
                .ts_us;
            last = match last {
                Some((t, k)) if t == ts => Some((t, k + 1)),
                _ => Some((ts, 1)),
            };
            if i < skip {
                continue;
            }
            row(line)?;
            handed += 1;
        }
        left = left.map(|l| l.saturating_sub(handed));
        let more = a.header("x-roadctx-more") == Some("true");
        let Some((ts, k)) = last.filter(|_| more) else {
            break;
        };
        let at = chrono::DateTime::from_timestamp_micros(ts)
            .map(|t| t.to_rfc3339_opts(chrono::SecondsFormat::Micros, true))
            .with_context(|| format!("the daemon at `{url}` answered a record out of range"))?;
        // the records of instant `ts` handed so far come first again in the next page
        skip = k;
        from = Some(at);
    }
    Ok(damaged)
}

/// Takes one stored event row: its id, stored time (µs) and message as stored.
#[cfg(feature = "parquet")]
pub type TransitionSink<'a> = dyn FnMut(&str, i64, &[u8]) -> anyhow::Result<()> + 'a;

/// One line of `/api/v1/transitions`.
#[cfg(feature = "parquet")]
#[derive(serde::Deserialize)]
struct Transition<'a> {
    #[serde(borrow)]
    id: std::borrow::Cow<'a, str>,
    ts_us: i64,
    #[serde(borrow)]
    message: Option<&'a serde_json::value::RawValue>,
    message_bytes: Option<Vec<u8>>,
}

/// Hands `(id, stored time µs, message as stored)` of every stored event row with `from <=
/// ts < to` to `row`, in stored-time order, asking `/api/v1/transitions` page by page as
/// [`records`] does.
#[cfg(feature = "parquet")]
pub fn transitions(
    unit: &Unit,
    from: Option<&str>,
    to: Option<&str>,
    row: &mut TransitionSink<'_>,
) -> anyhow::Result<()> {
    let mut from = from.map(str::to_string);
    let mut skip = 0usize;
    loop {
        if skip >= PAGE {
            bail!(
                "more than {PAGE} events share one instant at `{}`",
                from.unwrap_or_default()
            );
        }
        let mut q = format!("/api/v1/transitions?limit={PAGE}");
        for (k, v) in [("from", from.as_deref()), ("to", to)] {
            if let Some(v) = v {
                q.push_str(&format!("&{k}={}", encode(v)));
            }
        }
        let a = get(unit, &q)?;
        if a.status != 200 {
            bail!(
                "the daemon at `{unit}` answered {}: {}",
                a.status,
                a.error()
            );
        }
        let mut last: Option<(i64, usize)> = None;
        for (i, line) in a.body.lines().enumerate() {
            let t: Transition<'_> = serde_json::from_str(line).with_context(|| {
                format!("the daemon at `{unit}` answered an event row that does not read")
            })?;
            last = match last {
                Some((ts, k)) if ts == t.ts_us => Some((ts, k + 1)),
                _ => Some((t.ts_us, 1)),
            };
            if i < skip {
                continue;
            }
            let body = match (&t.message, &t.message_bytes) {
                (Some(m), _) => m.get().as_bytes(),
                (None, Some(b)) => b.as_slice(),
                (None, None) => {
                    bail!("the daemon at `{unit}` answered an event row without its message")
                }
            };
            row(&t.id, t.ts_us, body)?;
        }
        let more = a.header("x-roadctx-more") == Some("true");
        let Some((ts, k)) = last.filter(|_| more) else {
            return Ok(());
        };
        let at = chrono::DateTime::from_timestamp_micros(ts)
            .map(|t| t.to_rfc3339_opts(chrono::SecondsFormat::Micros, true))
            .with_context(|| format!("the daemon at `{unit}` answered a time out of range"))?;
        // the rows of instant `ts` handed so far come first again in the next page
        skip = k;
        from = Some(at);
    }
}

/// Warns of the damaged blocks the daemon read past and returns the exit status, as
/// [`super::query::warn_damaged`] does for a store.
pub fn warn_damaged(verb: &str, url: &Unit, d: Damaged) -> i32 {
    if d.blocks == 0 {
        return 0;
    }
    eprintln!(
        "roadctx {verb}: warning: the daemon at `{url}` skipped {} damaged block(s) ({} records missing from the result); `roadctx store verify --db DIR` on the stopped unit lists the damage",
        d.blocks, d.records
    );
    super::query::EXIT_DAMAGED
}
