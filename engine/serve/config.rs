//! The daemon's configuration file (`roadctx.toml`): where the store lives, which feeds to
//! listen on, the MQTT broker and its credentials, the HTTP endpoint and the limits.
//!
//! Every section and field has a default, so an empty file is a valid configuration that
//! listens on loopback only. Addresses that are not loopback are refused unless the file
//! says `allow_remote = true` in that section. [`Config::parse`] checks the text (limits,
//! credentials, a clear-text remote broker); [`Config::check_files`] checks what it names on
//! disk (the password file's mode and owner, the store path, the rules folder).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use super::tls::Acceptor;

/// Why a configuration file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config `{path}`: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        reason: String,
    },
    /// The file is not valid TOML or a field has the wrong type.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the TOML parser said (with line and column).
        reason: String,
    },
    /// A field holds a value the daemon cannot use.
    #[error("{path}: `{field}` is `{value}`, expected {expected}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted field name.
        field: &'static str,
        /// The offending value.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// The HTTPS certificate or key of `[http]` is not usable.
    #[error("{path}: `{field}` is `{value}`, expected {expected}")]
    Tls {
        /// The file.
        path: PathBuf,
        /// The dotted field name.
        field: &'static str,
        /// The file named.
        value: String,
        /// What was expected (with what reading it said).
        expected: String,
    },
}

/// The whole configuration.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The embedded store.
    pub store: StoreSection,
    /// Record feeds and their limits.
    pub ingest: IngestSection,
    /// The MQTT broker (absent: no MQTT).
    pub mqtt: Option<MqttSection>,
    /// The HTTP endpoint.
    pub http: HttpSection,
    /// Rule files (absent: records are stored, no rules run).
    pub rules: Option<RulesSection>,
    /// Live perception: a sensor folder the unit's drivers write frames to (absent: the
    /// daemon takes fused JSON records only).
    pub sensors: Option<SensorsSection>,
    /// Parquet export while the daemon runs (absent: none).
    pub export: Option<ExportSection>,
    /// The file this configuration was read from (for messages).
    #[serde(skip)]
    pub source: PathBuf,
}

/// `[store]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreSection {
    /// Store folder (created when missing).
    pub path: PathBuf,
    /// Page cache in MiB.
    pub cache_mib: u64,
    /// Records per flushed batch at most.
    pub batch_max: usize,
    /// Longest a record waits before its batch is flushed, in milliseconds.
    pub batch_wait_ms: u64,
    /// Keep this many seconds of record history, counted back from the newest stored record
    /// (absent: no age limit). Applied as `roadctx retain --max-age` is, while the daemon runs.
    pub retain_max_age_s: Option<u64>,
    /// Keep at most this many MiB of records (absent: no size limit), the oldest going first.
    pub retain_max_mib: Option<u64>,
    /// Keep the events whose latest transition is at most this many seconds older than the
    /// newest stored record (absent: events are kept); an event not yet confirmed published
    /// keeps its outbox entry.
    pub retain_events_max_age_s: Option<u64>,
    /// Seconds between retention passes.
    pub retain_every_s: u64,
}

impl StoreSection {
    /// The retention policy of this section, if it sets one.
    pub fn retention(&self) -> Option<crate::store::Retention> {
        if self.retain_max_age_s.is_none()
            && self.retain_max_mib.is_none()
            && self.retain_events_max_age_s.is_none()
        {
            return None;
        }
        Some(crate::store::Retention {
            max_age_us: self
                .retain_max_age_s
                .map(|s| i64::try_from(s.saturating_mul(1_000_000)).unwrap_or(i64::MAX)),
            max_bytes: self.retain_max_mib.map(|m| m.saturating_mul(1024 * 1024)),
            events_max_age_us: self
                .retain_events_max_age_s
                .map(|s| i64::try_from(s.saturating_mul(1_000_000)).unwrap_or(i64::MAX)),
        })
    }
}

impl Default for StoreSection {
    fn default() -> Self {
        StoreSection {
            path: PathBuf::from("roadctx-store"),
            cache_mib: 64,
            batch_max: 1000,
            batch_wait_ms: 50,
            retain_max_age_s: None,
            retain_max_mib: None,
            retain_events_max_age_s: None,
            retain_every_s: 60,
        }
    }
}

/// `[export]`: the daemon appends its records and events to a Parquet tree, as
/// `roadctx export --out DIR` would.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportSection {
    /// The export tree (created when missing).
    pub dir: PathBuf,
    /// Seconds between exports.
    #[serde(default = "default_export_every_s")]
    pub every_s: u64,
}

fn default_export_every_s() -> u64 {
    300
}

/// `[ingest]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestSection {
    /// Address of the JSONL-over-TCP listener (absent: no TCP feed).
    pub tcp_bind: Option<String>,
    /// Allow a listener address that is not loopback.
    pub allow_remote: bool,
    /// Longest accepted record in bytes (at most 65536).
    pub max_record_bytes: usize,
    /// Most records in one frame: one MQTT message, and the records of one `source` with
    /// one `ts`, counted across every connection and message; the rest is rejected.
    pub max_objects_per_frame: usize,
    /// Most distinct `source` values (units) records are taken from; a record of one more
    /// is rejected (a source silent for 10 minutes no longer counts).
    pub max_sources: usize,
    /// Most simultaneous TCP connections.
    pub max_connections: usize,
    /// A TCP connection that completes no line for this many seconds is closed, so silent
    /// connections cannot hold every slot.
    pub idle_timeout_s: u64,
}

impl Default for IngestSection {
    fn default() -> Self {
        IngestSection {
            tcp_bind: Some("127.0.0.1:7800".to_string()),
            allow_remote: false,
            max_record_bytes: crate::record::MAX_RECORD_BYTES,
            max_objects_per_frame: 1000,
            max_sources: 1024,
            max_connections: 64,
            idle_timeout_s: 30,
        }
    }
}

/// `[mqtt]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MqttSection {
    /// Broker host name or address.
    pub host: String,
    /// Broker port.
    pub port: u16,
    /// Client id (unique per unit).
    pub client_id: String,
    /// User name (MQTT 3.1.1 credentials).
    pub username: Option<String>,
    /// Password, inline (refused unless `allow_inline_password = true`).
    pub password: Option<String>,
    /// Password read from this file (first line): mode 0600 or 0400, owned by the daemon's
    /// user.
    pub password_file: Option<PathBuf>,
    /// Allow an inline `password` (the configuration file is usually world-readable).
    pub allow_inline_password: bool,
    /// Topic filter to subscribe to for records (absent: no MQTT feed).
    pub records_topic: Option<String>,
    /// Events are published under `<events_topic>/<rule>` with QoS 1.
    pub events_topic: String,
    /// Retained status topic: `online` while running, `offline` (also the last will).
    pub status_topic: String,
    /// Keep-alive in seconds.
    pub keep_alive_s: u64,
    /// Allow a broker that is not on loopback.
    pub allow_remote: bool,
    /// Allow a broker that is not on loopback without `[mqtt.tls]` (credentials and
    /// records in clear text on the network).
    pub allow_insecure: bool,
    /// TLS to the broker (needs a build with the `tls` feature).
    pub tls: Option<TlsSection>,
}

impl Default for MqttSection {
    fn default() -> Self {
        MqttSection {
            host: "127.0.0.1".to_string(),
            port: 1883,
            client_id: "roadctx".to_string(),
            username: None,
            password: None,
            password_file: None,
            allow_inline_password: false,
            records_topic: None,
            events_topic: "roadctx/events".to_string(),
            status_topic: "roadctx/status".to_string(),
            keep_alive_s: 30,
            allow_remote: false,
            allow_insecure: false,
            tls: None,
        }
    }
}

/// `[mqtt.tls]`: PEM files.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSection {
    /// CA certificate(s) that sign the broker's certificate.
    pub ca_file: PathBuf,
    /// Client certificate for mutual TLS.
    pub client_cert_file: Option<PathBuf>,
    /// Client private key for mutual TLS.
    pub client_key_file: Option<PathBuf>,
}

/// `[http]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpSection {
    /// Address of `/health`, `/metrics`, `/events` (absent: no HTTP).
    pub bind: Option<String>,
    /// Allow an address that is not loopback (then `token_file` is required).
    pub allow_remote: bool,
    /// How many recent events `/events` keeps.
    pub recent_events: usize,
    /// A bearer token (the file's first line; mode 0600 or 0400, owned by the daemon's
    /// user) every request but `/health` and the dashboard's page must carry as
    /// `Authorization: Bearer TOKEN`.
    pub token_file: Option<PathBuf>,
    /// The server's PEM certificate chain: with `tls_key`, the port speaks HTTPS only
    /// (needs a build with the `tls` feature).
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of `tls_cert` (mode 0600 or 0400, owned by the daemon's user).
    pub tls_key: Option<PathBuf>,
}

impl Default for HttpSection {
    fn default() -> Self {
        HttpSection {
            bind: Some("127.0.0.1:9108".to_string()),
            allow_remote: false,
            recent_events: 100,
            token_file: None,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// `[rules]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RulesSection {
    /// Folder searched for `*.rules`.
    pub dir: PathBuf,
    /// How often file modification times are polled, in milliseconds.
    pub reload_poll_ms: u64,
    /// Start (and take a reloaded set) without any rule; otherwise a folder without rules,
    /// or whose set the checker refuses, stops the daemon at start.
    pub allow_no_rules: bool,
    /// Evaluation steps a rule may take per frame before it is suspended until the next
    /// reload (0: no limit; see docs/language.md, "Evaluation budget").
    pub eval_budget_steps: u64,
    /// Site file (GeoJSON lanes and zones) the rules use, unless a rule file names its own.
    pub site: Option<PathBuf>,
}

/// `[sensors]`: the folder a unit's sensor drivers write frames to, in the scene layout
/// (`docs/scene-layout.md`); the daemon runs each frame through the fusion pipeline as soon
/// as its files are there.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsSection {
    /// The sensor folder (`scene.json`, `calib/000000.txt`, `gps.nmea`, and per frame
    /// `image_2/NNNNNN.png`, `velodyne/NNNNNN.bin`, `radar/NNNNNN.png`, `thermal/NNNNNN.png`,
    /// optionally `image_3/`, `audio/`).
    pub dir: PathBuf,
    /// Unit id the records carry as `source`.
    pub unit: String,
    /// How long a frame whose first file is there may wait for the rest before it is
    /// skipped (counted by missing modality), in milliseconds.
    pub wait_ms: u64,
    /// How often the folder is looked at, in milliseconds.
    pub poll_ms: u64,
    /// Keep the sensor files of processed frames (default: deleted once perceived).
    pub keep_frames: bool,
    /// The camera branches' detector: `background` (default), `edge` or `onnx`.
    pub camera_detector: roadctx_fusion::pipeline::CameraDetector,
    /// The ONNX detector's model config (`models/*.json`), for `camera_detector = "onnx"`.
    pub onnx_model: Option<PathBuf>,
}

impl Default for SensorsSection {
    fn default() -> Self {
        SensorsSection {
            dir: PathBuf::from("sensors"),
            unit: "rsu".into(),
            wait_ms: 1000,
            poll_ms: 10,
            keep_frames: false,
            camera_detector: roadctx_fusion::pipeline::CameraDetector::default(),
            onnx_model: None,
        }
    }
}

impl Default for RulesSection {
    fn default() -> Self {
        RulesSection {
            dir: PathBuf::from("rules"),
            reload_poll_ms: 2000,
            allow_no_rules: false,
            eval_budget_steps: crate::runtime::DEFAULT_BUDGET_STEPS,
            site: None,
        }
    }
}

impl Config {
    /// Reads and validates a configuration file. Relative paths in it are taken relative
    /// to the file's folder.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text =
            roadctx_grammar::fsread::read_text(path, 1 << 20).map_err(|e| ConfigError::Read {
                path: path.to_path_buf(),
                reason: e.reason(),
            })?;
        let mut cfg = Config::parse(&text, path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        cfg.store.path = rebase(base, &cfg.store.path);
        for p in [
            &mut cfg.http.token_file,
            &mut cfg.http.tls_cert,
            &mut cfg.http.tls_key,
        ]
        .into_iter()
        .flatten()
        {
            *p = rebase(base, p);
        }
        if let Some(r) = cfg.rules.as_mut() {
            r.dir = rebase(base, &r.dir);
            if let Some(s) = r.site.as_mut() {
                *s = rebase(base, s);
            }
        }
        if let Some(e) = cfg.export.as_mut() {
            e.dir = rebase(base, &e.dir);
        }
        if let Some(s) = cfg.sensors.as_mut() {
            s.dir = rebase(base, &s.dir);
            if let Some(m) = s.onnx_model.as_mut() {
                *m = rebase(base, m);
            }
        }
        if let Some(m) = cfg.mqtt.as_mut() {
            if let Some(p) = m.password_file.as_mut() {
                *p = rebase(base, p);
            }
            if let Some(t) = m.tls.as_mut() {
                t.ca_file = rebase(base, &t.ca_file);
                for p in [&mut t.client_cert_file, &mut t.client_key_file]
                    .into_iter()
                    .flatten()
                {
                    *p = rebase(base, p);
                }
            }
        }
        Ok(cfg)
    }

    /// Parses and validates configuration text; `path` is only used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let mut cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            reason: toml_reason(text, &e),
        })?;
        cfg.validate(path)?;
        cfg.source = path.to_path_buf();
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid = |field, value: String, expected| ConfigError::Invalid {
            path: path.to_path_buf(),
            field,
            value,
            expected,
        };
        if let Some(b) = &self.ingest.tcp_bind {
            check_bind(b, self.ingest.allow_remote)
                .map_err(|exp| invalid("ingest.tcp_bind", b.clone(), exp))?;
        }
        if let Some(b) = &self.http.bind {
            check_bind(b, self.http.allow_remote)
                .map_err(|exp| invalid("http.bind", b.clone(), exp))?;
            let remote = b
                .parse::<SocketAddr>()
                .is_ok_and(|sa| !sa.ip().is_loopback());
            if remote && self.http.token_file.is_none() {
                return Err(invalid(
                    "http.bind",
                    b.clone(),
                    "a loopback address, or `token_file` in `[http]`: off loopback every request but `/health` needs a bearer token",
                ));
            }
        }
        match (&self.http.tls_cert, &self.http.tls_key) {
            (Some(_), None) | (None, Some(_)) => {
                return Err(invalid(
                    "http.tls_key",
                    format!("{:?}", self.http.tls_key),
                    "both `tls_cert` and `tls_key` in `[http]`, or neither",
                ))
            }
            (Some(c), Some(_)) if cfg!(not(feature = "tls")) => {
                return Err(invalid(
                    "http.tls_cert",
                    c.display().to_string(),
                    "no `tls_cert` (this build has no TLS; rebuild with `--features tls`)",
                ))
            }
            _ => {}
        }
        if let (Some(t), Some(h)) = (&self.ingest.tcp_bind, &self.http.bind) {
            if same_listener(t, h) {
                return Err(invalid(
                    "http.bind",
                    h.clone(),
                    "a port other than the one of `ingest.tcp_bind`",
                ));
            }
        }
        if let Some(e) = &self.export {
            if cfg!(not(feature = "parquet")) {
                return Err(invalid(
                    "export.dir",
                    e.dir.display().to_string(),
                    "no `[export]` (this build has no Parquet support)",
                ));
            }
            if e.every_s == 0 {
                return Err(invalid("export.every_s", "0".into(), "at least 1"));
            }
        }
        if self.ingest.max_connections == 0 {
            return Err(invalid("ingest.max_connections", "0".into(), "at least 1"));
        }
        if self.store.batch_wait_ms > MAX_BATCH_WAIT_MS {
            return Err(invalid(
                "store.batch_wait_ms",
                self.store.batch_wait_ms.to_string(),
                "at most 3600000 (one hour)",
            ));
        }
        let max = self.ingest.max_record_bytes;
        if max == 0 || max > crate::record::MAX_RECORD_BYTES {
            return Err(invalid(
                "ingest.max_record_bytes",
                max.to_string(),
                "a size from 1 to 65536 bytes",
            ));
        }
        if self.ingest.max_objects_per_frame == 0 {
            return Err(invalid(
                "ingest.max_objects_per_frame",
                "0".into(),
                "at least 1",
            ));
        }
        if self.ingest.max_sources == 0 || self.ingest.max_sources > 1_000_000 {
            return Err(invalid(
                "ingest.max_sources",
                self.ingest.max_sources.to_string(),
                "from 1 to 1000000 sources",
            ));
        }
        if self.ingest.idle_timeout_s == 0 || self.ingest.idle_timeout_s > 86_400 {
            return Err(invalid(
                "ingest.idle_timeout_s",
                self.ingest.idle_timeout_s.to_string(),
                "a time from 1 to 86400 seconds",
            ));
        }
        if self.store.batch_max == 0 {
            return Err(invalid("store.batch_max", "0".into(), "at least 1"));
        }
        if let Some(s) = &self.sensors {
            if s.unit.trim().is_empty() {
                return Err(invalid("sensors.unit", s.unit.clone(), "a unit id"));
            }
            if s.poll_ms == 0 || s.poll_ms > 10_000 {
                return Err(invalid(
                    "sensors.poll_ms",
                    s.poll_ms.to_string(),
                    "from 1 to 10000 milliseconds",
                ));
            }
            if s.wait_ms > 600_000 {
                return Err(invalid(
                    "sensors.wait_ms",
                    s.wait_ms.to_string(),
                    "at most 600000 milliseconds",
                ));
            }
        }
        if self.store.retain_every_s == 0 {
            return Err(invalid(
                "store.retain_every_s",
                "0".into(),
                "at least 1 second",
            ));
        }
        if self.store.retain_max_age_s == Some(0) {
            return Err(invalid(
                "store.retain_max_age_s",
                "0".into(),
                "at least 1 second (leave it out for no age limit)",
            ));
        }
        if self.store.retain_events_max_age_s == Some(0) {
            return Err(invalid(
                "store.retain_events_max_age_s",
                "0".into(),
                "at least 1 second (leave it out to keep events)",
            ));
        }
        if let Some(m) = &self.mqtt {
            if !m.allow_remote && !is_loopback_host(&m.host) {
                return Err(invalid(
                    "mqtt.host",
                    m.host.clone(),
                    "a loopback broker (`127.0.0.1`, `localhost`, `::1`), or `allow_remote = true` in `[mqtt]`",
                ));
            }
            if m.client_id.is_empty() || m.client_id.len() > 23 {
                return Err(invalid(
                    "mqtt.client_id",
                    m.client_id.clone(),
                    "1 to 23 characters (MQTT 3.1.1)",
                ));
            }
            for (field, t) in [
                ("mqtt.events_topic", &m.events_topic),
                ("mqtt.status_topic", &m.status_topic),
            ] {
                if t.is_empty() || t.contains(['+', '#']) {
                    return Err(invalid(field, t.clone(), "a topic name without wildcards"));
                }
            }
            if let Some(t) = &m.tls {
                if t.client_cert_file.is_some() != t.client_key_file.is_some() {
                    return Err(invalid(
                        "mqtt.tls.client_key_file",
                        format!("{:?}", t.client_key_file),
                        "both `client_cert_file` and `client_key_file`, or neither",
                    ));
                }
            }
            if m.password.is_some() && m.password_file.is_some() {
                return Err(invalid(
                    "mqtt.password",
                    "(hidden)".into(),
                    "either `password` or `password_file`, not both",
                ));
            }
            if m.password.is_some() && !m.allow_inline_password {
                return Err(invalid(
                    "mqtt.password",
                    "(hidden)".into(),
                    "`password_file` (mode 0600) instead, or `allow_inline_password = true` in `[mqtt]`",
                ));
            }
            let has_password = m.password.is_some() || m.password_file.is_some();
            match (&m.username, has_password) {
                (Some(u), false) => {
                    return Err(invalid(
                        "mqtt.username",
                        u.clone(),
                        "a `password_file` (or `password`) with it",
                    ))
                }
                (None, true) => {
                    return Err(invalid(
                        "mqtt.username",
                        "(none)".into(),
                        "a user name for the password",
                    ))
                }
                _ => {}
            }
            if m.tls.is_none() && !m.allow_insecure && !is_loopback_host(&m.host) {
                return Err(invalid(
                    "mqtt.host",
                    m.host.clone(),
                    "TLS (`[mqtt.tls]`) for a broker that is not on loopback, or `allow_insecure = true` in `[mqtt]`",
                ));
            }
        }
        Ok(())
    }

    /// Checks what the configuration names on disk: the password file (there, a file, mode
    /// 0600 or 0400, owned by this process's user), the TLS files, the store path (a folder
    /// or nothing yet) and the rules folder. Run at start and by `--check-config`.
    pub fn check_files(&self) -> Result<(), ConfigError> {
        let invalid = |field, path: &Path, expected| ConfigError::Invalid {
            path: self.source.clone(),
            field,
            value: path.display().to_string(),
            expected,
        };
        if self.store.path.exists() && !self.store.path.is_dir() {
            return Err(invalid(
                "store.path",
                &self.store.path,
                "a folder, or a path where one can be created (it is a file)",
            ));
        }
        if let Some(r) = &self.rules {
            if !r.dir.is_dir() {
                return Err(invalid(
                    "rules.dir",
                    &r.dir,
                    "an existing folder of rule files",
                ));
            }
            if let Some(s) = r.site.as_ref().filter(|s| !s.is_file()) {
                return Err(invalid("rules.site", s, "an existing GeoJSON site file"));
            }
        }
        if let Some(s) = &self.sensors {
            if s.dir.exists() && !s.dir.is_dir() {
                return Err(invalid(
                    "sensors.dir",
                    &s.dir,
                    "a folder (the unit's drivers write frames into it)",
                ));
            }
        }
        if let Some(f) = &self.http.token_file {
            check_secret(f).map_err(|exp| invalid("http.token_file", f, exp))?;
        }
        self.http_tls()?;
        let Some(m) = &self.mqtt else { return Ok(()) };
        if let Some(f) = &m.password_file {
            check_secret(f).map_err(|exp| invalid("mqtt.password_file", f, exp))?;
        }
        if let Some(t) = &m.tls {
            for (field, f) in [
                ("mqtt.tls.ca_file", Some(&t.ca_file)),
                ("mqtt.tls.client_cert_file", t.client_cert_file.as_ref()),
                ("mqtt.tls.client_key_file", t.client_key_file.as_ref()),
            ] {
                if let Some(f) = f.filter(|f| !f.is_file()) {
                    return Err(invalid(field, f, "an existing PEM file"));
                }
            }
        }
        Ok(())
    }

    /// The HTTPS certificate and key of `[http]`, read and matched (`None` without them):
    /// the certificate an existing file, the key a secret file as the password file is.
    pub fn http_tls(&self) -> Result<Option<Acceptor>, ConfigError> {
        let (Some(cert), Some(key)) = (&self.http.tls_cert, &self.http.tls_key) else {
            return Ok(None);
        };
        let invalid = |field, path: &Path, expected: String| ConfigError::Tls {
            path: self.source.clone(),
            field,
            value: path.display().to_string(),
            expected,
        };
        if !cert.is_file() {
            return Err(invalid(
                "http.tls_cert",
                cert,
                "an existing PEM file".into(),
            ));
        }
        check_secret(key).map_err(|exp| invalid("http.tls_key", key, exp.into()))?;
        Acceptor::load(cert, key).map(Some).map_err(|e| {
            invalid(
                "http.tls_cert",
                cert,
                format!("a certificate and key that load ({e})"),
            )
        })
    }

    /// Wall-clock wait for a batch.
    pub fn batch_wait(&self) -> Duration {
        Duration::from_millis(self.store.batch_wait_ms)
    }
}

/// The longest `store.batch_wait_ms` taken: one hour.
const MAX_BATCH_WAIT_MS: u64 = 3_600_000;

/// Whether two listener addresses would take the same port.
fn same_listener(a: &str, b: &str) -> bool {
    match (a.parse::<SocketAddr>(), b.parse::<SocketAddr>()) {
        (Ok(a), Ok(b)) => {
            a.port() != 0
                && a.port() == b.port()
                && (a.ip() == b.ip() || a.ip().is_unspecified() || b.ip().is_unspecified())
        }
        _ => false,
    }
}

/// A secret file must exist, be a file, be readable by its owner only and be owned by the
/// user this process runs as.
fn check_secret(f: &Path) -> Result<(), &'static str> {
    let meta = std::fs::metadata(f).map_err(|_| "an existing file (it cannot be read)")?;
    if !meta.is_file() {
        return Err("a file (it is not one)");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let mode = meta.mode() & 0o777;
        if mode != 0o600 && mode != 0o400 {
            return Err("a file of mode 0600 or 0400 (others can read it)");
        }
        if effective_uid().is_some_and(|uid| uid != meta.uid()) {
            return Err("a file owned by the user the daemon runs as");
        }
    }
    Ok(())
}

/// The effective user id of this process (Linux: from `/proc/self/status`).
#[cfg(unix)]
fn effective_uid() -> Option<u32> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("Uid:"))?;
    line.split_whitespace().nth(2)?.parse().ok()
}

fn rebase(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn toml_reason(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().to_string();
    match e.span() {
        Some(span) => {
            let line = text
                .get(..span.start)
                .map(|s| s.matches('\n').count() + 1)
                .unwrap_or(1);
            format!("line {line}: {msg}")
        }
        None => msg,
    }
}

fn check_bind(addr: &str, allow_remote: bool) -> Result<(), &'static str> {
    let sa: SocketAddr = addr
        .parse()
        .map_err(|_| "an address and port such as `127.0.0.1:7800`")?;
    if !allow_remote && !sa.ip().is_loopback() {
        return Err("a loopback address, or `allow_remote = true` in its section");
    }
    Ok(())
}

fn is_loopback_host(host: &str) -> bool {
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .map(|ip| ip.is_loopback())
            .unwrap_or(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_loopback_only() {
        let c = Config::parse("", Path::new("x.toml")).unwrap();
        assert_eq!(c.ingest.tcp_bind.as_deref(), Some("127.0.0.1:7800"));
        assert_eq!(c.http.bind.as_deref(), Some("127.0.0.1:9108"));
        assert!(c.mqtt.is_none());
    }

    #[test]
    fn remote_bind_needs_allow_remote() {
        let e = Config::parse("[http]\nbind = \"0.0.0.0:9108\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`http.bind` is `0.0.0.0:9108`"), "{e}");
        // off loopback the HTTP side also needs its bearer token
        let e = Config::parse(
            "[http]\nbind = \"0.0.0.0:9108\"\nallow_remote = true\n",
            Path::new("x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("token_file"), "{e}");
        let ok = Config::parse(
            "[http]\nbind = \"0.0.0.0:9108\"\nallow_remote = true\ntoken_file = \"t\"\n",
            Path::new("x.toml"),
        );
        assert!(ok.is_ok());
        let e = Config::parse("[mqtt]\nhost = \"broker.city\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`mqtt.host`"), "{e}");
    }

    #[test]
    fn unknown_field_names_the_line() {
        let e = Config::parse("[store]\npath = \"a\"\nbatch = 3\n", Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml: line 3:"), "{e}");
        assert!(e.contains("batch"), "{e}");
    }

    #[test]
    fn the_shipped_unit_config_parses_with_its_retention() {
        let c = Config::parse(
            include_str!("../../deploy/roadctx.toml"),
            Path::new("deploy/roadctx.toml"),
        )
        .unwrap();
        let r = c.store.retention().unwrap();
        assert_eq!(r.max_age_us, Some(7 * 86_400_000_000));
        assert_eq!(r.events_max_age_us, Some(7 * 86_400_000_000));
    }

    #[test]
    fn export_needs_a_folder_and_a_positive_period() {
        let c = Config::parse("[export]\ndir = \"tree\"\n", Path::new("c.toml")).unwrap();
        let e = c.export.unwrap();
        assert_eq!((e.dir, e.every_s), (PathBuf::from("tree"), 300));
        assert!(Config::parse("", Path::new("c.toml"))
            .unwrap()
            .export
            .is_none());
        for (text, want) in [
            ("[export]\ndir = \"t\"\nevery_s = 0\n", "export.every_s"),
            ("[export]\nevery_s = 5\n", "dir"),
        ] {
            let e = Config::parse(text, Path::new("c.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{e}");
        }
    }

    #[test]
    fn retention_needs_a_positive_period_and_age() {
        let c = Config::parse(
            "[store]\nretain_max_age_s = 3600\nretain_max_mib = 2048\n",
            Path::new("c.toml"),
        )
        .unwrap();
        let r = c.store.retention().unwrap();
        assert_eq!(r.max_age_us, Some(3_600_000_000));
        assert_eq!(r.max_bytes, Some(2048 * 1024 * 1024));
        assert_eq!(r.events_max_age_us, None, "events are kept unless told");
        assert_eq!(c.store.retain_every_s, 60);
        let e = Config::parse(
            "[store]\nretain_events_max_age_s = 86400\n",
            Path::new("c.toml"),
        )
        .unwrap();
        let r = e.store.retention().unwrap();
        assert_eq!(r.events_max_age_us, Some(86_400_000_000));
        assert_eq!((r.max_age_us, r.max_bytes), (None, None));
        assert!(Config::parse("", Path::new("c.toml"))
            .unwrap()
            .store
            .retention()
            .is_none());
        for (text, field) in [
            ("[store]\nretain_every_s = 0\n", "store.retain_every_s"),
            ("[store]\nretain_max_age_s = 0\n", "store.retain_max_age_s"),
            (
                "[store]\nretain_events_max_age_s = 0\n",
                "store.retain_events_max_age_s",
            ),
        ] {
            let e = Config::parse(text, Path::new("c.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn https_needs_its_certificate_and_key_together_and_a_tls_build() {
        for (text, field) in [
            ("[http]\ntls_cert = \"c.pem\"\n", "http.tls_key"),
            ("[http]\ntls_key = \"k.pem\"\n", "http.tls_key"),
        ] {
            let e = Config::parse(text, Path::new("c.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{e}");
        }
        let both = Config::parse(
            "[http]\ntls_cert = \"c.pem\"\ntls_key = \"k.pem\"\n",
            Path::new("c.toml"),
        );
        assert_eq!(both.is_ok(), cfg!(feature = "tls"));
        if let Err(e) = both {
            assert!(e.to_string().contains("--features tls"), "{e}");
        }
    }

    #[test]
    fn credentials_and_insecure_brokers_are_refused_unless_allowed() {
        let refused = |text: &str, field: &str| {
            let e = Config::parse(text, Path::new("c.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{field}`")), "{text}: {e}");
            assert!(!e.contains("s3cret"), "the password is shown: {e}");
        };
        refused(
            "[mqtt]\nusername = \"u\"\npassword = \"s3cret\"\n",
            "mqtt.password",
        );
        refused("[mqtt]\nusername = \"u\"\n", "mqtt.username");
        refused("[mqtt]\npassword_file = \"p\"\n", "mqtt.username");
        refused(
            "[mqtt]\nhost = \"broker.city\"\nallow_remote = true\n",
            "mqtt.host",
        );
        for ok in [
            "[mqtt]\nusername = \"u\"\npassword = \"s3cret\"\nallow_inline_password = true\n",
            "[mqtt]\nusername = \"u\"\npassword_file = \"p\"\n",
            "[mqtt]\nhost = \"broker.city\"\nallow_remote = true\nallow_insecure = true\n",
            "[mqtt]\nhost = \"broker.city\"\nallow_remote = true\n[mqtt.tls]\nca_file = \"ca.pem\"\n",
        ] {
            assert!(Config::parse(ok, Path::new("c.toml")).is_ok(), "{ok}");
        }
    }

    #[test]
    fn absurd_limits_and_a_shared_port_are_refused() {
        for (text, field) in [
            ("[ingest]\nmax_connections = 0\n", "ingest.max_connections"),
            ("[ingest]\nidle_timeout_s = 0\n", "ingest.idle_timeout_s"),
            ("[ingest]\nmax_sources = 0\n", "ingest.max_sources"),
            (
                "[store]\nbatch_wait_ms = 18446744073709551615\n",
                "store.batch_wait_ms",
            ),
            (
                "[ingest]\ntcp_bind = \"127.0.0.1:7800\"\n[http]\nbind = \"127.0.0.1:7800\"\n",
                "http.bind",
            ),
        ] {
            let e = Config::parse(text, Path::new("c.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{text}: {e}");
        }
        let ok = "[ingest]\ntcp_bind = \"127.0.0.1:0\"\n[http]\nbind = \"127.0.0.1:0\"\n";
        assert!(Config::parse(ok, Path::new("c.toml")).is_ok());
    }

    #[test]
    fn record_limit_is_bounded() {
        let e = Config::parse("[ingest]\nmax_record_bytes = 100000\n", Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_record_bytes"), "{e}");
    }

    #[test]
    fn relative_paths_follow_the_file() {
        let dir = std::env::temp_dir().join(format!("roadctx-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("roadctx.toml");
        std::fs::write(&f, "[store]\npath = \"db\"\n[rules]\ndir = \"r\"\n").unwrap();
        let c = Config::load(&f).unwrap();
        assert_eq!(c.store.path, dir.join("db"));
        assert_eq!(c.rules.unwrap().dir, dir.join("r"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
