//! `roadctx._native`: the compiled half of the `roadctx` Python package. It checks rule files
//! ([`roadctx::flow::check`], as `roadctx check`) and replays loaded rules over JSONL record
//! text ([`roadctx::flow::backtest`], as `roadctx replay --no-store`), taking text or bytes
//! and returning the event lines as strings or as the buffers of an Arrow string array; the
//! pure-Python half (`roadctx/__init__.py`) turns Arrow and pandas rows into record lines,
//! the event lines into a `pyarrow.Table`, and errors into its exceptions.

use std::collections::BTreeMap;
use std::path::PathBuf;

use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyString};

use roadctx::flow::backtest::{backtest_each, BacktestOptions};
use roadctx::runtime::Event;
use roadctx::runtime::{load_rules, EngineOptions, LoadError, Loaded, DEFAULT_BUDGET_STEPS};
use roadctx_grammar::check::Value;
use roadctx_grammar::diag::Format;

pyo3::create_exception!(
    _native,
    NativeError,
    PyException,
    "A failure of the engine: `(kind, message, diagnostics as JSON lines)`; the package raises its own exception for each kind."
);

/// The error of `kind` (`rule`, `param`, `site`, `io`) with the message and the diagnostics.
fn native(kind: &str, message: String, diagnostics: String) -> PyErr {
    NativeError::new_err((kind.to_string(), message, diagnostics))
}

/// Checks the rule files at `path` (a file or a folder); returns the diagnostics as the JSON
/// lines of `roadctx check --error-format json`, with the counts of errors and warnings.
#[pyfunction]
fn check(py: Python<'_>, path: PathBuf) -> PyResult<(String, usize, usize)> {
    let report = py
        .allow_threads(|| roadctx::flow::check::check_paths(std::slice::from_ref(&path)))
        .map_err(|e| {
            native(
                "io",
                format!("cannot read `{}`: {e}", path.display()),
                String::new(),
            )
        })?;
    Ok((report.json_lines(), report.errors, report.warnings))
}

/// A parameter override as `roadctx replay --param NAME=VALUE` reads it: a number or a bool
/// as such, a string that reads as a number or `true`/`false` as that, any other string as
/// written in a rule (`3 s`).
fn param_value(v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(Value::Bool(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() || v.is_instance_of::<PyFloat>() {
        return Ok(Value::Number(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        let s: String = v.extract()?;
        let s = s.trim();
        return Ok(if let Ok(x) = s.parse::<f64>() {
            Value::Number(x)
        } else if s == "true" || s == "false" {
            Value::Bool(s == "true")
        } else {
            Value::String(s.to_string())
        });
    }
    Err(native(
        "param",
        format!(
            "parameter value `{}` is not a number, a bool or a string",
            v.repr()?
        ),
        String::new(),
    ))
}

/// The load error as the package's error kinds.
fn load_error(e: LoadError) -> PyErr {
    match e {
        LoadError::Check {
            diagnostics,
            rendered,
        } => native("rule", rendered, diagnostics.render(Format::Json)),
        LoadError::Param(m) => native("param", m, String::new()),
        LoadError::Site(e) => native("site", e.to_string(), String::new()),
        LoadError::Io(path, why) => {
            native("io", format!("cannot read `{path}`: {why}"), String::new())
        }
        other => native("rule", other.to_string(), String::new()),
    }
}

/// A copy of loaded rules, so that each replay starts from a fresh engine.
fn copy(l: &Loaded) -> Loaded {
    Loaded {
        checked: l.checked.clone(),
        plan: l.plan.clone(),
        syms: l.syms.clone(),
        site: l.site.clone(),
    }
}

/// Rules loaded and compiled (checked first, as `roadctx replay --rules` loads them).
#[pyclass(module = "roadctx._native", name = "Rules", frozen)]
struct Rules {
    loaded: Loaded,
}

#[pymethods]
impl Rules {
    /// Loads the rules at `path` (a `.rules` file or a folder of them) with an optional site
    /// file and parameter overrides `{name: value}`.
    #[new]
    #[pyo3(signature = (path, params = None, site = None))]
    fn new(
        py: Python<'_>,
        path: PathBuf,
        params: Option<&Bound<'_, PyDict>>,
        site: Option<PathBuf>,
    ) -> PyResult<Self> {
        let mut overrides = BTreeMap::new();
        if let Some(params) = params {
            for (k, v) in params.iter() {
                overrides.insert(k.extract::<String>()?.trim().to_string(), param_value(&v)?);
            }
        }
        let loaded = py
            .allow_threads(|| load_rules(&path, site.as_deref(), &overrides))
            .map_err(load_error)?;
        Ok(Rules { loaded })
    }

    /// The names of the rules, in load order.
    fn rule_names(&self) -> Vec<String> {
        self.loaded
            .checked
            .iter()
            .flat_map(|c| c.rules.iter().map(|r| r.rule.name.name.clone()))
            .collect()
    }

    /// Replays the rules over `text` (JSONL records sorted by time, `str` or `bytes`) as
    /// `roadctx replay --no-store` does; returns a dict: `events` (the JSON lines of
    /// `--events`: a list of `str`, or with `arrow` the pair `(data, offsets)` of an Arrow
    /// large-string array, the lines end to end and their `int64` offsets, as `bytes`),
    /// `bad` (`(line, reason)` of each line that is no record), `suspended`, `lanes` (what
    /// was learned about lanes, or None), `records`, `frames`, `open`.
    #[pyo3(signature = (text, eval_budget = DEFAULT_BUDGET_STEPS, online_lanes = false, arrow = false))]
    fn replay<'py>(
        &self,
        py: Python<'py>,
        text: &Bound<'py, PyAny>,
        eval_budget: u64,
        online_lanes: bool,
        arrow: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let opts = BacktestOptions {
            engine: EngineOptions {
                budget_steps: (eval_budget > 0).then_some(eval_budget),
                ..EngineOptions::default()
            },
            online_lanes,
        };
        let loaded = copy(&self.loaded);
        let owned: String;
        let bytes: &[u8] = match text.downcast::<PyBytes>() {
            Ok(b) => b.as_bytes(),
            Err(_) => {
                owned = text.extract()?;
                owned.as_bytes()
            }
        };
        let mut events = Encoded::new(arrow);
        let out = py
            .allow_threads(|| backtest_each(loaded, bytes, opts, |e| events.push(&e)))
            .map_err(|e| native("io", e.to_string(), String::new()))?;
        let d = PyDict::new(py);
        match events {
            Encoded::Lines(lines) => d.set_item("events", lines)?,
            Encoded::Arrow { data, offsets } => {
                let offsets: Vec<u8> = offsets.iter().flat_map(|o| o.to_le_bytes()).collect();
                d.set_item(
                    "events",
                    (PyBytes::new(py, &data), PyBytes::new(py, &offsets)),
                )?
            }
        }
        let bad: Vec<(u64, String)> = out.bad.into_iter().map(|b| (b.line, b.reason)).collect();
        d.set_item("bad", bad)?;
        d.set_item("rejected", out.rejected)?;
        d.set_item("suspended", out.suspended)?;
        d.set_item("lanes", out.lanes)?;
        d.set_item("records", out.records)?;
        d.set_item("frames", out.frames)?;
        d.set_item("open", out.open)?;
        Ok(d)
    }
}

/// Event lines encoded as they are made (one event held at a time): each its own string, or
/// end to end in one buffer with Arrow's offsets.
enum Encoded {
    Lines(Vec<String>),
    Arrow { data: Vec<u8>, offsets: Vec<i64> },
}

impl Encoded {
    fn new(arrow: bool) -> Encoded {
        if arrow {
            Encoded::Arrow {
                data: Vec::new(),
                offsets: vec![0],
            }
        } else {
            Encoded::Lines(Vec::new())
        }
    }

    /// Adds the event's line, the text [`Event::to_json`] gives.
    fn push(&mut self, e: &Event) {
        match self {
            Encoded::Lines(lines) => lines.push(e.to_json()),
            Encoded::Arrow { data, offsets } => {
                let start = data.len();
                if serde_json::to_writer(&mut *data, e).is_err() {
                    data.truncate(start); // as `to_json`: an empty line
                }
                offsets.push(data.len() as i64);
            }
        }
    }
}

/// The module `roadctx._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("NativeError", m.py().get_type::<NativeError>())?;
    m.add("DEFAULT_BUDGET_STEPS", DEFAULT_BUDGET_STEPS)?;
    m.add_function(wrap_pyfunction!(check, m)?)?;
    m.add_class::<Rules>()?;
    Ok(())
}
