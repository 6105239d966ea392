//! The daemon's JSON API (`/api/v1/…`) and its dashboard (`/`), read from the live store
//! (the daemon's own handle: sled is safe to read from several threads while the worker
//! writes), the rule set running now and the newest frame of every source ([`super::live`]).
//!
//! Routes are matched here on the path; [`super::http`] stays the transport. Every route is
//! in [`ROUTES`] and in the OpenAPI document served at `/api/v1/openapi.json` (a test keeps
//! the two equal and asks each route). Errors are JSON, `{"error":{"code","message"}}`,
//! naming the parameter at fault: 400 for a parameter that does not read (or is unknown),
//! 404 for an unknown path or id, 500 when the store fails a read.

use std::sync::Mutex;

use super::http::Response;
use super::live::Live;
use crate::flow::rules::CheckedSet;
use crate::history::{self, QueryText, Rows};
use crate::store::Store;

/// Records one `/api/v1/records` answer holds at most, whatever `limit` asks for (also the
/// default): a client asks again from the last record's time for more (the answer says so
/// with `X-Roadctx-More: true`).
pub const MAX_RECORDS: usize = 10_000;

/// Events one `/api/v1/events` answer holds at most (also the default).
pub const MAX_EVENTS: usize = 1_000;

/// Header set when more records (or events) match than the answer holds.
pub const MORE_HEADER: &str = "X-Roadctx-More";

/// Header giving the damaged blocks a records answer read past (their records missing).
pub const DAMAGED_HEADER: &str = "X-Roadctx-Damaged-Blocks";

/// Every route of the API, as the OpenAPI document writes its paths.
pub const ROUTES: &[&str] = &[
    "/api/v1/records",
    "/api/v1/events",
    "/api/v1/events/{id}",
    "/api/v1/events/{id}/explain",
    "/api/v1/transitions",
    "/api/v1/series",
    "/api/v1/site",
    "/api/v1/rules",
    "/api/v1/objects",
    "/api/v1/frame",
    "/api/v1/frame.png",
    "/api/v1/stream",
    "/api/v1/openapi.json",
];

const OPENAPI: &str = include_str!("openapi.json");

/// The running rule set as the API shows it: rules, parameters, site, load time.
#[derive(Debug, Default, Clone)]
struct RuleSet {
    /// `/api/v1/rules`.
    rules: serde_json::Value,
    /// The site's GeoJSON: the one a rule file names, else `[rules] site`.
    site: Option<serde_json::Value>,
}

/// What the API reads.
#[derive(Debug)]
pub struct Api {
    store: Store,
    /// The newest frame of each source; the worker notes every stored batch.
    pub live: Live,
    /// `/api/v1/stream`'s subscribers.
    pub streams: super::stream::Streams,
    rules: Mutex<RuleSet>,
    /// The site the daemon gives the rules (`[rules] site`), shown when no rule file names
    /// its own.
    default_site: Option<std::path::PathBuf>,
    /// The last perceived sensor frame (`[sensors]`): its left image and its boxes.
    last_frame: (std::path::PathBuf, std::path::PathBuf),
    /// The dashboard's series steps that are final, summed once.
    series: super::series::SeriesCache,
}

impl Api {
    /// The API over the daemon's store, showing the newest frames of at most `max_sources`
    /// sources.
    pub fn new(
        store: Store,
        max_sources: usize,
        default_site: Option<std::path::PathBuf>,
        store_path: &std::path::Path,
    ) -> Api {
        Api {
            store,
            default_site,
            last_frame: super::sensors::last_frame_paths(store_path),
            live: Live::new(max_sources),
            streams: super::stream::Streams::default(),
            series: super::series::SeriesCache::default(),
            rules: Mutex::new(RuleSet {
                rules: serde_json::json!({ "loaded_at": null, "files": [], "rules": [], "params": {}, "site": null }),
                site: None,
            }),
        }
    }

    /// Notes the rule set that runs from now on: its rules, their parameters and the site
    /// its files name (read again here; a site that does not read is left out and logged).
    pub fn rules_loaded(&self, set: &CheckedSet) {
        let mut rules = Vec::new();
        let mut params = serde_json::Map::new();
        let mut site_path = None;
        for (_, c) in &set.files {
            for r in &c.rules {
                let m = &r.rule.meta;
                rules.push(serde_json::json!({
                    "name": r.rule.name.name,
                    "file": r.file,
                    "title": m.title.as_ref().map(|t| t.value.clone()),
                    "severity": m.severity.as_ref().map(|s| s.value.keyword()),
                    "horizon_s": r.horizon.seconds,
                    "params_used": r.params_used,
                }));
            }
            for (name, p) in &c.params {
                let default = match &p.default {
                    roadctx_grammar::check::Value::Number(v) => serde_json::json!(v),
                    roadctx_grammar::check::Value::Bool(b) => serde_json::json!(b),
                    roadctx_grammar::check::Value::String(s) => serde_json::json!(s),
                };
                params.insert(
                    name.clone(),
                    serde_json::json!({
                        "type": serde_json::to_value(&p.ty).unwrap_or_default(),
                        "default": default,
                        "range": p.range.map(|(lo, hi)| [lo, hi]),
                        "file": p.file,
                    }),
                );
            }
            if site_path.is_none() {
                site_path = c.sites.first().map(|s| s.resolved.clone());
            }
        }
        let site_path = site_path.or_else(|| self.default_site.clone());
        let site = site_path
            .as_deref()
            .and_then(|p| match crate::runtime::Site::load(p) {
                Ok(s) => Some(s.to_geojson()),
                Err(e) => {
                    tracing::warn!("roadctx serve: api: the site is not shown: {e}");
                    None
                }
            });
        let now = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        let body = serde_json::json!({
            "dir": set.dir.display().to_string(),
            "loaded_at": now,
            "files": set.files.iter().map(|(f, _)| f.display().to_string()).collect::<Vec<_>>(),
            "rules": rules,
            "params": params,
            "site": site_path.map(|p| p.display().to_string()),
        });
        if let Ok(mut g) = self.rules.lock() {
            *g = RuleSet { rules: body, site };
        }
    }

    /// The answer to `target` when the path is the API's or the dashboard's; `None` for the
    /// other pages of the daemon.
    pub fn get(&self, target: &str) -> Option<Response> {
        let path = target.split_once('?').map_or(target, |(p, _)| p);
        if path != "/" && path != "/api" && !path.starts_with("/api/") {
            return None;
        }
        let Some((path, params)) = super::http::params(target) else {
            return Some(error(
                400,
                "bad_parameter",
                "a parameter holds a bad `%` escape or is not UTF-8".into(),
            ));
        };
        let resp = match self.route(path, &params) {
            Ok(r) => r,
            Err(r) => r,
        };
        // live answers: a cache in between would show an old unit
        Some(resp.with_header("Cache-Control", "no-store".into()))
    }

    fn route(&self, path: &str, params: &[(String, String)]) -> Result<Response, Response> {
        match path {
            // the page takes no parameter and minds none (a bookmark may carry some)
            "/" => Ok(Response::new(
                200,
                "text/html; charset=utf-8",
                super::dashboard::PAGE.to_string(),
            )),
            "/api/v1/records" => self.records(params),
            "/api/v1/events" => self.events(params),
            "/api/v1/transitions" => self.transitions(params),
            "/api/v1/series" => {
                known(params, &["to", "window_s", "step_s"])?;
                super::series::series(
                    &self.store,
                    &self.series,
                    param(params, "to"),
                    param(params, "window_s"),
                    param(params, "step_s"),
                )
                .map(|v| json(&v))
                .map_err(|e| match e {
                    super::series::SeriesError::Param(p, m) => bad(p, m),
                    super::series::SeriesError::Store(m) => error(500, "store", m),
                })
            }
            "/api/v1/site" => {
                known(params, &[])?;
                let site = self.rules.lock().ok().and_then(|g| g.site.clone());
                match site {
                    Some(s) => Ok(json(&s)),
                    None => Err(error(
                        404,
                        "no_site",
                        "the rules running now name no site file".into(),
                    )),
                }
            }
            // a GET is a stream the HTTP loop keeps open (`Handler::subscribe`); this answers
            // HEAD
            "/api/v1/stream" => Ok(Response::new(200, "text/event-stream", String::new())),
            "/api/v1/frame" | "/api/v1/frame.png" => {
                // `t`: what a page adds to the image's address to load each new frame
                known(params, if path.ends_with(".png") { &["t"] } else { &[] })?;
                let no_frame = || {
                    error(
                        404,
                        "no_frame",
                        "no sensor frame perceived yet (`[sensors]` off, or no frame complete)"
                            .into(),
                    )
                };
                let (png, meta) = &self.last_frame;
                if path.ends_with(".png") {
                    let b = roadctx_grammar::fsread::read_limited(png, 64 << 20)
                        .map_err(|_| no_frame())?;
                    return Ok(Response::binary(200, "image/png", b));
                }
                let text =
                    roadctx_grammar::fsread::read_text(meta, 16 << 20).map_err(|_| no_frame())?;
                Ok(Response::new(200, "application/json", text))
            }
            "/api/v1/rules" => {
                known(params, &[])?;
                let body = self
                    .rules
                    .lock()
                    .map(|g| g.rules.clone())
                    .unwrap_or_default();
                Ok(json(&body))
            }
            "/api/v1/objects" => {
                known(params, &[])?;
                Ok(json(&self.live.to_json()))
            }
            "/api/v1/openapi.json" => {
                known(params, &[])?;
                Ok(Response::new(200, "application/json", OPENAPI.to_string()))
            }
            p => match p.strip_prefix("/api/v1/events/") {
                Some(id)
                    if id
                        .strip_suffix("/explain")
                        .is_some_and(|i| !i.is_empty() && !i.contains('/')) =>
                {
                    known(params, &[])?;
                    let id = id.strip_suffix("/explain").unwrap_or_default();
                    let id = super::http::percent_decode(id).unwrap_or_default();
                    self.explain(&id)
                }
                Some(id) if !id.is_empty() && !id.contains('/') => {
                    known(params, &[])?;
                    let id = super::http::percent_decode(id).unwrap_or_default();
                    match self.store.event(&id) {
                        Ok(Some(body)) => Ok(Response::new(
                            200,
                            "application/json",
                            format!("{}\n", String::from_utf8_lossy(&body)),
                        )),
                        Ok(None) => Err(error(404, "not_found", format!("no event `{id}`"))),
                        Err(e) => Err(error(500, "store", e.to_string())),
                    }
                }
                _ => Err(error(
                    404,
                    "not_found",
                    format!("no route `{p}`; the routes are listed at /api/v1/openapi.json"),
                )),
            },
        }
    }

    /// `/api/v1/records`: the records `roadctx query` gives for the same parameters.
    fn records(&self, params: &[(String, String)]) -> Result<Response, Response> {
        known(
            params,
            &["from", "to", "object", "class", "near", "limit", "format"],
        )?;
        let text = QueryText {
            from: param(params, "from"),
            to: param(params, "to"),
            object: param(params, "object"),
            class: param(params, "class"),
            near: param(params, "near"),
        };
        let rows = match param(params, "format") {
            None | Some("json") => Rows::Json,
            Some("csv") => Rows::Csv,
            Some(f) => {
                return Err(bad(
                    "format",
                    format!("`{f}` is not a format; expected `json` or `csv`"),
                ))
            }
        };
        let limit = limit(params, MAX_RECORDS)?;
        let mut query = text.parse().map_err(|e| bad(e.param, e.message))?;
        // one more than asked for tells whether there are more
        query.limit = Some(limit + 1);
        let mut results = self
            .store
            .query(&query)
            .map_err(|e| error(500, "store", e.to_string()))?;
        let mut body = Vec::new();
        if let Some(h) = history::header(rows) {
            body.extend_from_slice(h.as_bytes());
        }
        let mut more = false;
        for (n, r) in results.by_ref().enumerate() {
            let r = r.map_err(|e| error(500, "store", e.to_string()))?;
            if n == limit {
                more = true;
                break;
            }
            history::write_row(&mut body, rows, r.line())
                .map_err(|e| error(500, "store", e.to_string()))?;
        }
        let ct = match rows {
            Rows::Csv => "text/csv; charset=utf-8",
            _ => "application/x-ndjson",
        };
        // stored lines are UTF-8 (checked at ingest): no copy, no scan for bad bytes
        let body = String::from_utf8(body)
            .unwrap_or_else(|e| String::from_utf8_lossy(e.as_bytes()).into_owned());
        let mut resp = Response::new(200, ct, body);
        if more {
            resp = resp.with_header(MORE_HEADER, "true".into());
        }
        let damaged = results.damaged();
        if !damaged.is_empty() {
            let records: u64 = damaged.iter().map(|d| u64::from(d.records)).sum();
            resp = resp
                .with_header(DAMAGED_HEADER, damaged.len().to_string())
                .with_header("X-Roadctx-Damaged-Records", records.to_string());
        }
        Ok(resp)
    }

    /// `/api/v1/events`: the stored events (each as its latest transition), filtered.
    fn events(&self, params: &[(String, String)]) -> Result<Response, Response> {
        known(
            params,
            &["from", "to", "rule", "object", "status", "limit", "order"],
        )?;
        let range = QueryText {
            from: param(params, "from"),
            to: param(params, "to"),
            ..QueryText::default()
        }
        .parse()
        .map_err(|e| bad(e.param, e.message))?;
        let status = param(params, "status");
        if let Some(s) = status.filter(|s| !matches!(*s, "start" | "update" | "end")) {
            return Err(bad(
                "status",
                format!("`{s}` is not a status; expected `start`, `update` or `end`"),
            ));
        }
        let newest_first = match param(params, "order") {
            None | Some("asc") => false,
            Some("desc") => true,
            Some(o) => {
                return Err(bad(
                    "order",
                    format!("`{o}` is not an order; expected `asc` or `desc`"),
                ))
            }
        };
        let limit = limit(params, MAX_EVENTS)?;
        let (rule, object) = (param(params, "rule"), param(params, "object"));
        let rows = self.store.events_range(
            range.from_us.unwrap_or(i64::MIN),
            range.to_us.unwrap_or(i64::MAX),
        );
        let keep = |v: &serde_json::Value| {
            rule.is_none_or(|r| v["rule"] == r)
                && status.is_none_or(|s| v["status"] == s)
                && object.is_none_or(|o| {
                    v["object"] == o
                        || v["objects"]
                            .as_array()
                            .is_some_and(|a| a.iter().any(|x| x == o))
                })
        };
        type Row = Result<(String, i64, Vec<u8>), crate::store::QueryError>;
        let rows: Box<dyn Iterator<Item = Row>> = if newest_first {
            Box::new(rows.rev())
        } else {
            Box::new(rows)
        };
        let mut list = Vec::new();
        for row in rows {
            let (_, _, body) = row.map_err(|e| error(500, "store", e.to_string()))?;
            let Ok(v) = serde_json::from_slice::<serde_json::Value>(&body) else {
                continue;
            };
            if keep(&v) {
                list.push(v);
                if list.len() > limit {
                    break;
                }
            }
        }
        let more = list.len() > limit;
        list.truncate(limit);
        let mut resp = json(&serde_json::json!({ "events": list }));
        if more {
            resp = resp.with_header(MORE_HEADER, "true".into());
        }
        Ok(resp)
    }
}

impl Api {
    /// `/api/v1/events/{id}/explain`: what `roadctx explain --event ID --format json` says
    /// of a stored event, its rules read again from the file the event names.
    fn explain(&self, id: &str) -> Result<Response, Response> {
        let body = match self.store.event(id) {
            Ok(Some(b)) => b,
            Ok(None) => return Err(error(404, "not_found", format!("no event `{id}`"))),
            Err(e) => return Err(error(500, "store", e.to_string())),
        };
        let ev: serde_json::Value = serde_json::from_slice(&body)
            .map_err(|e| error(500, "store", format!("event `{id}` does not read: {e}")))?;
        let Some(file) = ev["rules_file"].as_str() else {
            return Err(error(
                404,
                "no_rules",
                format!("event `{id}` names no rule file"),
            ));
        };
        let cannot = |m: String| error(500, "explain", m);
        let loaded = crate::runtime::load_rules(
            std::path::Path::new(file),
            self.default_site.as_deref(),
            &std::collections::BTreeMap::new(),
        )
        .and_then(|l| l.with_probes())
        .map_err(|e| cannot(format!("the rules of `{file}` do not load: {e}")))?;
        let (rule, at_us, objects) = crate::runtime::trace::event_key(&ev);
        let Some((from, to)) = crate::runtime::trace::window(&loaded, &rule, at_us) else {
            return Err(cannot(format!("no rule `{rule}` in `{file}` now")));
        };
        let q = crate::store::Query {
            from_us: Some(from),
            to_us: Some(to),
            ..crate::store::Query::default()
        };
        let mut window = Vec::new();
        for r in self
            .store
            .query(&q)
            .map_err(|e| error(500, "store", e.to_string()))?
        {
            let r = r.map_err(|e| error(500, "store", e.to_string()))?;
            window.push((r.object().to_string(), r.line().to_string()));
        }
        let t = crate::runtime::trace::trace(loaded, &rule, at_us, &objects, window)
            .map_err(|e| cannot(e.to_string()))?;
        Ok(json(&t.event_json(&ev)))
    }

    /// `/api/v1/transitions`: the stored event rows as `roadctx export` reads them, one
    /// NDJSON line each, `{"id","ts_us","message"}` with the message as stored, in stored
    /// time order; at most [`MAX_RECORDS`] an answer (`X-Roadctx-More` when more match).
    fn transitions(&self, params: &[(String, String)]) -> Result<Response, Response> {
        known(params, &["from", "to", "limit"])?;
        let range = QueryText {
            from: param(params, "from"),
            to: param(params, "to"),
            ..QueryText::default()
        }
        .parse()
        .map_err(|e| bad(e.param, e.message))?;
        let limit = limit(params, MAX_RECORDS)?;
        let rows = self.store.events_range(
            range.from_us.unwrap_or(i64::MIN),
            range.to_us.unwrap_or(i64::MAX),
        );
        let mut body = String::new();
        let mut more = false;
        for (n, row) in rows.enumerate() {
            let (id, ts_us, message) = row.map_err(|e| error(500, "store", e.to_string()))?;
            if n == limit {
                more = true;
                break;
            }
            let id = serde_json::Value::String(id);
            match std::str::from_utf8(&message).ok().filter(|m| {
                m.trim() == *m && serde_json::from_str::<serde::de::IgnoredAny>(m).is_ok()
            }) {
                Some(m) => body.push_str(&format!(
                    "{{\"id\":{id},\"ts_us\":{ts_us},\"message\":{m}}}\n"
                )),
                // never in a store the daemon wrote; kept whole all the same
                None => body.push_str(&format!(
                    "{}\n",
                    serde_json::json!({
                        "id": id,
                        "ts_us": ts_us,
                        "message_bytes": message,
                    })
                )),
            }
        }
        let mut resp = Response::new(200, "application/x-ndjson", body);
        if more {
            resp = resp.with_header(MORE_HEADER, "true".into());
        }
        Ok(resp)
    }
}

/// Whether answering `target` reads the store at length (answered off the HTTP loop).
pub fn is_slow(target: &str) -> bool {
    let path = target.split_once('?').map_or(target, |(p, _)| p);
    matches!(
        path,
        "/api/v1/records" | "/api/v1/transitions" | "/api/v1/series"
    ) || path.starts_with("/api/v1/events")
}

fn param<'a>(params: &'a [(String, String)], key: &str) -> Option<&'a str> {
    params
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
}

/// 400 for the first parameter not in `allowed`, or given twice.
fn known(params: &[(String, String)], allowed: &[&str]) -> Result<(), Response> {
    for (i, (k, _)) in params.iter().enumerate() {
        if !allowed.contains(&k.as_str()) {
            let hint = match allowed {
                [] => "this route takes no parameter".to_string(),
                a => format!("expected one of {}", a.join(", ")),
            };
            return Err(bad_named(k, format!("unknown parameter `{k}`; {hint}")));
        }
        if params.iter().skip(i + 1).any(|(k2, _)| k2 == k) {
            return Err(bad_named(k, format!("parameter `{k}` is given twice")));
        }
    }
    Ok(())
}

/// `limit`, at most `cap` (and `cap` when absent).
fn limit(params: &[(String, String)], cap: usize) -> Result<usize, Response> {
    match param(params, "limit") {
        None => Ok(cap),
        // a count too large for this machine is as capped as any other
        Some(l) if !l.is_empty() && l.bytes().all(|b| b.is_ascii_digit()) => {
            Ok(l.parse::<usize>().unwrap_or(usize::MAX).min(cap))
        }
        Some(l) => match l.parse::<usize>() {
            Ok(n) => Ok(n.min(cap)),
            Err(_) => Err(bad(
                "limit",
                format!("`{l}` is not a count; expected a whole number ≥ 0"),
            )),
        },
    }
}

fn json(v: &serde_json::Value) -> Response {
    Response::new(200, "application/json", format!("{v}\n"))
}

fn bad(param: &str, message: String) -> Response {
    bad_named(param, format!("`{param}`: {message}"))
}

fn bad_named(param: &str, message: String) -> Response {
    let body = serde_json::json!({
        "error": { "code": "bad_parameter", "parameter": param, "message": message }
    });
    Response::new(400, "application/json", format!("{body}\n"))
}

/// An error answer: `{"error":{"code":…,"message":…}}`.
fn error(status: u16, code: &str, message: String) -> Response {
    let body = serde_json::json!({ "error": { "code": code, "message": message } });
    Response::new(status, "application/json", format!("{body}\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_openapi_document_lists_every_route() {
        let doc: serde_json::Value = serde_json::from_str(OPENAPI).unwrap();
        let mut paths: Vec<&str> = doc["paths"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        paths.sort_unstable();
        let mut routes = ROUTES.to_vec();
        routes.sort_unstable();
        assert_eq!(paths, routes);
    }

    #[test]
    fn parameters_are_checked() {
        let p = |s: &[(&str, &str)]| -> Vec<(String, String)> {
            s.iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        assert!(known(&p(&[("from", "x")]), &["from"]).is_ok());
        let e = known(&p(&[("form", "x")]), &["from"]).unwrap_err();
        assert_eq!(e.status, 400);
        assert!(e.body.contains("unknown parameter `form`"), "{}", e.body);
        assert_eq!(
            known(&p(&[("from", "a"), ("from", "b")]), &["from"])
                .unwrap_err()
                .status,
            400
        );
        assert_eq!(limit(&p(&[("limit", "99999999")]), 10).unwrap(), 10);
        let huge = "9".repeat(40);
        assert_eq!(limit(&p(&[("limit", huge.as_str())]), 10).unwrap(), 10);
        assert_eq!(limit(&p(&[]), 10).unwrap(), 10);
        assert_eq!(limit(&p(&[("limit", "3")]), 10).unwrap(), 3);
        let e = limit(&p(&[("limit", "-1")]), 10).unwrap_err();
        assert!(e.body.contains("\"parameter\":\"limit\""), "{}", e.body);
    }
}
