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
        "wrong_way.rules",
        include_str!("../../rules/wrong_way.rules"),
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
        "fixtures/lane_change_lanes.jsonl",
        include_str!("../../rules/fixtures/lane_change_lanes.jsonl"),
    ),
    (
        "fixtures/two_way.jsonl",
        include_str!("../../rules/fixtures/two_way.jsonl"),
    ),
    (
        "fixtures/wrong_way.jsonl",
        include_str!("../../rules/fixtures/wrong_way.jsonl"),
    ),
    (
        "sites/fixture_road.geojson",
        include_str!("../../rules/sites/fixture_road.geojson"),
    ),
    (
        "sites/segmented_road.geojson",
        include_str!("../../rules/sites/segmented_road.geojson"),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Every file of the repository's `rules/` folder (but the fixture scripts) is built in,
    /// and nothing else: a new rule file or fixture cannot be forgotten.
    #[test]
    fn the_built_in_files_are_the_rules_folder() {
        fn walk(dir: &Path, base: &Path, out: &mut Vec<String>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(&p, base, out);
                } else if p.extension().is_none_or(|x| x != "py") {
                    out.push(p.strip_prefix(base).unwrap().to_string_lossy().into_owned());
                }
            }
        }
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");
        let mut on_disk = Vec::new();
        walk(&root, &root, &mut on_disk);
        on_disk.sort();
        let mut built_in: Vec<String> = FILES.iter().map(|(n, _)| n.to_string()).collect();
        built_in.sort();
        assert_eq!(built_in, on_disk);
        for (name, text) in FILES {
            assert_eq!(
                std::fs::read_to_string(root.join(name)).unwrap(),
                *text,
                "{name}"
            );
        }
    }
}
