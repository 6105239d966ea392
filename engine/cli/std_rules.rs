//! The standard rules built into the binary: `rules/` of the repository (the rule files, the
//! fixtures their tests read, the fixture site), so that an installed `roadctx` checks, tests
//! and runs them anywhere. `run`, `check`, `test` and `demo` use them when they are given no
//! rules and the current directory has no `rules` folder.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

/// The rules folder the verbs read by default, relative to the current directory.
pub const DEFAULT_DIR: &str = "rules";

/// Every file of the standard rules folder, by its path inside it.
const FILES: &[(&str, &str)] = &[
    (
        "congestion.rules",
        include_str!("../../rules/congestion.rules"),
    ),
    (
        "hypothesis.rules",
        include_str!("../../rules/hypothesis.rules"),
    ),
    (
        "lane_crossing.rules",
        include_str!("../../rules/lane_crossing.rules"),
    ),
    (
        "bench/contract.rules",
        include_str!("../../rules/bench/contract.rules"),
    ),
    (
        "fixtures/free_flow.jsonl",
        include_str!("../../rules/fixtures/free_flow.jsonl"),
    ),
    (
        "fixtures/lane_change.jsonl",
        include_str!("../../rules/fixtures/lane_change.jsonl"),
    ),
    (
        "sites/fixture_road.geojson",
        include_str!("../../rules/sites/fixture_road.geojson"),
    ),
];

/// Writes the standard rules into `dir` (created; files of the same name are replaced).
pub fn write_to(dir: &Path) -> anyhow::Result<()> {
    for (name, text) in FILES {
        let p = dir.join(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create `{}`", parent.display()))?;
        }
        std::fs::write(&p, text).with_context(|| format!("cannot write `{}`", p.display()))?;
    }
    Ok(())
}

/// A rules folder to read: the one given, `rules` of the current directory, or the standard
/// rules written into a temporary folder that is removed when this is dropped.
pub struct RulesDir {
    /// The folder.
    pub path: PathBuf,
    temporary: bool,
}

impl RulesDir {
    /// `given`, else `rules` when the current directory has one, else the standard rules
    /// (saying so in one line on stderr).
    pub fn resolve(given: Option<PathBuf>) -> anyhow::Result<RulesDir> {
        if let Some(path) = given {
            return Ok(RulesDir {
                path,
                temporary: false,
            });
        }
        if Path::new(DEFAULT_DIR).is_dir() {
            return Ok(RulesDir {
                path: PathBuf::from(DEFAULT_DIR),
                temporary: false,
            });
        }
        let path = std::env::temp_dir().join(format!("roadctx-rules-{}", std::process::id()));
        let dir = RulesDir {
            path,
            temporary: true,
        };
        write_to(&dir.path)?;
        eprintln!("no `{DEFAULT_DIR}` folder here: using the standard rules built into roadctx");
        Ok(dir)
    }
}

impl Drop for RulesDir {
    fn drop(&mut self) {
        if self.temporary {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
