//! Rule sets in the daemon: the evaluation hook the rule runtime implements, loading a rules
//! folder through the checker, and polling it for changes (hot reload).
//!
//! A new set is checked file by file with `roadctx-grammar`'s checker (the same checks as
//! `roadctx check`); a set with any error is refused and its diagnostics are returned for the
//! log, so the running set keeps going. A set that passes is built into an [`Evaluator`] by
//! the [`EvaluatorFactory`] and handed to the worker, which swaps it between two batches:
//! no batch is ever evaluated by half of one set and half of another.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use roadctx_grammar::check::{check_file_with, collect_rule_files, CheckOptions};
use roadctx_grammar::{CheckedFile, Diagnostics};

use crate::record::Record;
pub use crate::runtime::{Event, Status};

/// Online rule evaluation: what the rule runtime implements for the daemon.
///
/// The daemon calls [`Evaluator::eval`] once per flushed batch with the batch's records in
/// event-time order (records already in the store), and publishes and stores every returned
/// event message (start, update, end) exactly once.
pub trait Evaluator: Send {
    /// Feeds records; returns the event messages they caused, in order.
    fn eval(&mut self, records: &[Record]) -> Vec<Event>;
    /// Feeds stored record lines (each already validated as a record) with their event
    /// times in µs, in event-time order; the default reads each into a [`Record`] and calls
    /// [`Evaluator::eval`].
    fn eval_lines(&mut self, lines: &[(&str, i64)]) -> Vec<Event> {
        let typed: Vec<Record> = lines
            .iter()
            .filter_map(|(l, _)| Record::from_line(l).ok())
            .collect();
        self.eval(&typed)
    }
    /// Rules this evaluator runs (for `/health` and the log).
    fn rule_count(&self) -> usize;
    /// Called once at shutdown, after the last batch: evaluates whatever is held back.
    fn finish(&mut self) -> Vec<Event> {
        Vec::new()
    }
    /// The longest look-back of the rules, µs: how much history rebuilds their state.
    fn horizon_us(&self) -> i64 {
        0
    }
    /// The oldest event time among records fed but not evaluated yet (held back), µs.
    fn held_from_us(&self) -> Option<i64> {
        None
    }
    /// Rules suspended for exceeding the evaluation budget, one line each (rule, place,
    /// unit, frame), until the next reload.
    fn suspended(&self) -> Vec<String> {
        Vec::new()
    }
    /// Approximate bytes of state held for keys and objects, every source (a gauge that
    /// shows the rules' memory bounded while objects come and go).
    fn state_bytes(&self) -> usize {
        0
    }
}

/// A rule set that passed the checker: every root file with its checked form.
#[derive(Debug)]
pub struct CheckedSet {
    /// The rules folder.
    pub dir: PathBuf,
    /// Each `*.rules` file found, checked.
    pub files: Vec<(PathBuf, CheckedFile)>,
    /// Warnings of the check, rendered for the log.
    pub warnings: String,
}

impl CheckedSet {
    /// Rules declared across the set's root files.
    pub fn rule_count(&self) -> usize {
        self.files.iter().map(|(_, c)| c.rules.len()).sum()
    }
}

/// Builds an evaluator from a checked rule set (implemented by the rule runtime).
pub trait EvaluatorFactory: Send + Sync {
    /// Compiles the set; an error is logged and the running set kept.
    fn build(&self, set: &CheckedSet) -> Result<Box<dyn Evaluator>, String>;

    /// The store whose history the evaluators may learn from, given before the first build
    /// (the rule runtime reads the moving positions its learned lane maps come from, once, at
    /// the first build whose rules need them). Ignored by default.
    fn history(&self, _store: &crate::store::Store) {}
}

/// Why a rule set was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    /// The folder could not be listed.
    #[error("cannot read rules folder `{dir}`: {reason}")]
    Io {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        reason: String,
    },
    /// The checker found errors; nothing of this set runs.
    #[error("rule set in `{dir}` refused: {errors} error(s)\n{rendered}")]
    Check {
        /// The folder.
        dir: PathBuf,
        /// Number of errors.
        errors: usize,
        /// The diagnostics as `roadctx check` prints them.
        rendered: String,
    },
    /// The runtime could not compile a checked set.
    #[error("rule set in `{dir}` refused by the runtime: {reason}")]
    Build {
        /// The folder.
        dir: PathBuf,
        /// What the runtime said.
        reason: String,
    },
}

/// Checks every `*.rules` file under `dir`.
pub fn check_dir(dir: &Path) -> Result<CheckedSet, LoadError> {
    let io = |e: std::io::Error| LoadError::Io {
        dir: dir.to_path_buf(),
        reason: e.to_string(),
    };
    if !dir.is_dir() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "not a folder",
        )));
    }
    let found = collect_rule_files(&[dir.to_path_buf()]).map_err(io)?;
    let mut all_errors = Diagnostics::new();
    let mut warnings = Diagnostics::new();
    let mut files = Vec::new();
    for (file, root) in found {
        let opts = CheckOptions {
            rules_root: Some(root),
        };
        match check_file_with(&file, &opts) {
            Ok(c) => {
                warnings.extend(c.warnings.clone());
                files.push((file, c));
            }
            Err(d) => all_errors.extend(d),
        }
    }
    let checked: Vec<_> = files.iter().map(|(_, c)| c.clone()).collect();
    all_errors.extend(roadctx_grammar::check::check_unique(&checked));
    let errors = all_errors.error_count();
    if errors > 0 {
        return Err(LoadError::Check {
            dir: dir.to_path_buf(),
            errors,
            rendered: all_errors.render_human(false),
        });
    }
    Ok(CheckedSet {
        dir: dir.to_path_buf(),
        files,
        warnings: warnings.render_human(false),
    })
}

/// What a rules folder looks like on disk: every `*.rules` file with its size and mtime.
/// Two equal fingerprints mean nothing to reload.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Fingerprint(Vec<(PathBuf, u64, Option<SystemTime>)>);

/// Reads the fingerprint of `dir` (an unreadable folder gives an empty one).
pub fn fingerprint(dir: &Path) -> Fingerprint {
    let mut v = Vec::new();
    if let Ok(found) = collect_rule_files(&[dir.to_path_buf()]) {
        for (f, _) in found {
            if let Ok(m) = std::fs::metadata(&f) {
                v.push((f, m.len(), m.modified().ok()));
            }
        }
    }
    Fingerprint(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("roadctx-rules-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn the_standard_rules_pass_and_a_broken_file_is_refused() {
        let d = tmp("std");
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules/congestion.rules");
        std::fs::copy(&src, d.join("congestion.rules")).unwrap();
        let set = check_dir(&d).unwrap();
        assert!(set.rule_count() >= 1);
        std::fs::write(d.join("bad.rules"), "rule x { when o.sped > 3 }\n").unwrap();
        match check_dir(&d) {
            Err(LoadError::Check {
                errors, rendered, ..
            }) => {
                assert!(errors >= 1);
                assert!(rendered.contains("bad.rules"), "{rendered}");
            }
            other => panic!("expected a refused set, got {other:?}"),
        }
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn fingerprint_changes_with_content() {
        let d = tmp("fp");
        std::fs::write(d.join("a.rules"), "// a\n").unwrap();
        let a = fingerprint(&d);
        assert_eq!(a, fingerprint(&d));
        std::fs::write(d.join("a.rules"), "// a longer\n").unwrap();
        assert_ne!(a, fingerprint(&d));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn missing_folder_is_an_io_error() {
        let e = check_dir(Path::new("/nonexistent/roadctx-rules")).unwrap_err();
        assert!(e.to_string().contains("cannot read rules folder"), "{e}");
    }
}
