//! `roadctx test`: runs the `test` blocks of rule files and prints the results in one of
//! three formats. `human` (the default): one line per case (`ok` / `FAIL`), each failure with
//! the expected and actual events and the condition values compared with their margin;
//! `--coverage` lists rules and conditions no test exercised; the last line is exactly
//! `N passed, N failed`. `junit`: JUnit XML, one `testsuite` per rule file and one `testcase`
//! per test block. `json`: one JSON document (shape in `docs/language.md`). Exit 1 on any
//! failure, whatever the format.

use std::fmt::Write as _;
use std::path::PathBuf;

use roadctx::runtime::testing::{collect, run_file, CaseResult, Coverage, SetupError};
use roadctx_grammar::check::{check_file_with, CheckOptions};
use serde_json::json;

/// Run the rule unit tests.
#[derive(clap::Args)]
pub struct Args {
    /// Rule files or directories (default: `rules`, or the standard rules built into roadctx
    /// when there is no `rules` folder here).
    paths: Vec<PathBuf>,
    /// List rules and conditions that no test exercised (human and JSON output).
    #[arg(long)]
    coverage: bool,
    /// Output format: `human`, `junit` (JUnit XML for CI) or `json`.
    #[arg(long, value_enum, default_value_t = Format::Human)]
    format: Format,
}

/// Output formats of `roadctx test`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// For people: one line per test block, failures in detail, a summary line.
    Human,
    /// JUnit XML: one `testsuite` per rule file, one `testcase` per test block.
    Junit,
    /// One JSON document with every file, test block and failure.
    Json,
}

/// The results of one rule file.
struct Suite {
    file: String,
    /// The rule file's diagnostics when it does not check (no test ran).
    error: Option<String>,
    cases: Vec<Result<CaseResult, SetupError>>,
}

impl Suite {
    fn failures(&self) -> usize {
        self.cases
            .iter()
            .filter(|c| matches!(c, Ok(c) if !c.passed()))
            .count()
    }

    fn errors(&self) -> usize {
        self.cases.iter().filter(|c| c.is_err()).count() + usize::from(self.error.is_some())
    }

    fn tests(&self) -> usize {
        self.cases.len() + usize::from(self.error.is_some())
    }
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    // held until the end: a temporary folder of standard rules is removed when it drops
    let std_dir;
    let paths = if a.paths.is_empty() {
        std_dir = super::std_rules::RulesDir::resolve(None)?;
        vec![std_dir.path.clone()]
    } else {
        a.paths
    };
    let files = collect(&paths)?;
    let mut cov = Coverage::default();
    let mut suites = Vec::new();
    for (file, root) in files {
        let opts = CheckOptions {
            rules_root: Some(root),
        };
        let (error, cases) = match check_file_with(&file, &opts) {
            Ok(checked) => (None, run_file(&checked, a.coverage.then_some(&mut cov))),
            Err(d) => {
                eprint!("{}", d.render_human(false));
                (Some(d.render_human(false)), Vec::new())
            }
        };
        suites.push(Suite {
            file: file.display().to_string(),
            error,
            cases,
        });
    }
    let failed: usize = suites.iter().map(|s| s.failures() + s.errors()).sum();
    let passed: usize = suites.iter().map(|s| s.tests()).sum::<usize>() - failed;
    let text = match a.format {
        Format::Human => human(&suites, a.coverage.then_some(&cov), passed, failed),
        Format::Junit => junit(&suites),
        Format::Json => {
            let mut s = serde_json::to_string_pretty(&to_json(
                &suites,
                a.coverage.then_some(&cov),
                passed,
                failed,
            ))?;
            s.push('\n');
            s
        }
    };
    print!("{text}");
    Ok(if failed > 0 { 1 } else { 0 })
}

fn human(suites: &[Suite], cov: Option<&Coverage>, passed: usize, failed: usize) -> String {
    let mut out = String::new();
    for s in suites {
        if s.error.is_some() {
            let _ = writeln!(out, "FAIL {}: the rule file has errors", s.file);
        }
        for c in &s.cases {
            match c {
                Ok(c) if c.passed() => {
                    let _ = writeln!(
                        out,
                        "ok   {} :: {} ({} expectation{})",
                        c.file,
                        c.name,
                        c.expects,
                        if c.expects == 1 { "" } else { "s" }
                    );
                }
                Ok(c) => {
                    let _ = writeln!(out, "FAIL {} :: {}", c.file, c.name);
                    for f in &c.failures {
                        let _ = writeln!(out, "    {f}");
                    }
                }
                Err(e) => {
                    let _ = writeln!(out, "FAIL {e}");
                }
            }
        }
    }
    if let Some(cov) = cov {
        let gaps = cov.gaps();
        let _ = writeln!(
            out,
            "coverage: {} rules, {} conditions; {} gaps",
            cov.rules.len(),
            cov.conditions(),
            gaps.len()
        );
        for g in gaps {
            let _ = writeln!(out, "  not exercised: {g}");
        }
    }
    let _ = writeln!(out, "{passed} passed, {failed} failed");
    out
}

fn to_json(
    suites: &[Suite],
    cov: Option<&Coverage>,
    passed: usize,
    failed: usize,
) -> serde_json::Value {
    let files: Vec<_> = suites
        .iter()
        .map(|s| {
            let tests: Vec<_> = s
                .cases
                .iter()
                .map(|c| match c {
                    Ok(c) => json!({
                        "name": c.name,
                        "file": c.file,
                        "passed": c.passed(),
                        "expectations": c.expects,
                        "failures": c.failures,
                        "error": null,
                    }),
                    Err(e) => json!({
                        "name": e.test,
                        "file": e.file,
                        "passed": false,
                        "expectations": 0,
                        "failures": [],
                        "error": e.message,
                    }),
                })
                .collect();
            json!({ "file": s.file, "error": s.error, "tests": tests })
        })
        .collect();
    let mut doc = json!({ "passed": passed, "failed": failed, "files": files });
    if let Some(cov) = cov {
        let gaps: Vec<_> = cov
            .gaps()
            .iter()
            .map(|g| {
                json!({
                    "file": g.file,
                    "rule": g.rule,
                    "line": g.cond.as_ref().map(|c| c.line),
                    "column": g.cond.as_ref().map(|c| c.column),
                    "condition": g.cond.as_ref().map(|c| c.text.as_str()),
                    "gap": g.kind.name(),
                })
            })
            .collect();
        doc["coverage"] = json!({
            "rules": cov.rules.len(),
            "conditions": cov.conditions(),
            "gaps": gaps,
        });
    }
    doc
}

fn junit(suites: &[Suite]) -> String {
    let total: usize = suites.iter().map(Suite::tests).sum();
    let failures: usize = suites.iter().map(Suite::failures).sum();
    let errors: usize = suites.iter().map(Suite::errors).sum();
    let mut out = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(
        out,
        "<testsuites name=\"roadctx test\" tests=\"{total}\" failures=\"{failures}\" errors=\"{errors}\">"
    );
    for s in suites {
        let file = xml(&s.file);
        let _ = writeln!(
            out,
            "  <testsuite name=\"{file}\" tests=\"{}\" failures=\"{}\" errors=\"{}\">",
            s.tests(),
            s.failures(),
            s.errors()
        );
        if let Some(e) = &s.error {
            let _ = writeln!(
                out,
                "    <testcase name=\"check\" classname=\"{file}\">\n      \
                 <error message=\"the rule file has errors\">{}</error>\n    </testcase>",
                xml_text(e)
            );
        }
        for c in &s.cases {
            match c {
                Ok(c) if c.passed() => {
                    let _ = writeln!(
                        out,
                        "    <testcase name=\"{}\" classname=\"{}\"/>",
                        xml(&c.name),
                        xml(&c.file)
                    );
                }
                Ok(c) => {
                    let _ = writeln!(
                        out,
                        "    <testcase name=\"{}\" classname=\"{}\">",
                        xml(&c.name),
                        xml(&c.file)
                    );
                    for f in &c.failures {
                        let first = f.lines().next().unwrap_or_default();
                        let _ = writeln!(
                            out,
                            "      <failure message=\"{}\">{}</failure>",
                            xml(first),
                            xml_text(f)
                        );
                    }
                    let _ = writeln!(out, "    </testcase>");
                }
                Err(e) => {
                    let _ = writeln!(
                        out,
                        "    <testcase name=\"{}\" classname=\"{}\">\n      \
                         <error message=\"{}\">{}</error>\n    </testcase>",
                        xml(&e.test),
                        xml(&e.file),
                        xml(&e.message),
                        xml_text(&e.to_string())
                    );
                }
            }
        }
        let _ = writeln!(out, "  </testsuite>");
    }
    out.push_str("</testsuites>\n");
    out
}

/// `s` as an XML attribute value (line ends kept as character references).
fn xml(s: &str) -> String {
    escape(s, true)
}

/// `s` as XML element text.
fn xml_text(s: &str) -> String {
    escape(s, false)
}

/// Markup characters escaped, characters XML 1.0 does not allow (control characters other
/// than tab and line ends) replaced by U+FFFD.
fn escape(s: &str, attr: bool) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\n' if attr => out.push_str("&#10;"),
            '\r' if attr => out.push_str("&#13;"),
            '\t' if attr => out.push_str("&#9;"),
            '\t' | '\n' | '\r' => out.push(ch),
            c if (c as u32) < 0x20 || c == '\u{fffe}' || c == '\u{ffff}' => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
    out
}
