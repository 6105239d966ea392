//! The checker: loads a rule file with its includes, then resolves names, checks types and
//! units, parameter defaults, ranges and overrides, computes each rule's look-back horizon
//! (an unbounded one is an error) and reports unused parameters. Its output, [`CheckedFile`],
//! is what the runtime compiles; it never sees an unchecked tree.

use crate::ast::*;
use crate::diag::{did_you_mean, Code, Diagnostic, Diagnostics};
use crate::fsread;
use crate::parse::parse_str;
use crate::schema::{self, ArgKind};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Component, Path, PathBuf};

/// A constant value, quantities in their canonical unit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Value {
    /// A number or quantity in SI (metres, m/s, seconds, °C, degrees, fraction).
    Number(f64),
    /// A bool.
    Bool(bool),
    /// A string.
    String(String),
}

impl Value {
    /// The number, if this is one.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Number(v) => Some(*v),
            _ => None,
        }
    }
}

/// A checked parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamInfo {
    /// Name.
    pub name: String,
    /// Declared type.
    pub ty: Type,
    /// Default value (SI).
    pub default: Value,
    /// Inclusive range (SI), when declared.
    pub range: Option<(f64, f64)>,
    /// The range in the units its declaration wrote (`[10 km/h, 130 km/h]`), for messages.
    #[serde(skip)]
    pub range_shown: Option<String>,
    /// Declaring file.
    pub file: String,
    /// The declaration.
    #[serde(skip)]
    pub span: Span,
    /// Whether a rule uses it in a window (`for hold { .. }`): it must stay above 0 s.
    #[serde(skip)]
    pub window: bool,
}

/// How far back a rule looks.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Horizon {
    /// Longest look-back in seconds with parameter defaults.
    pub seconds: f64,
    /// Longest look-back in seconds with each parameter at the top of its range (the default
    /// when it has no range): the state a runtime must be ready to keep.
    pub max_seconds: f64,
    /// Whether the rule needs the previous frame of a key (`rising`, `falling`, hysteresis).
    pub previous_frame: bool,
}

/// A checked rule.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckedRule {
    /// File that declares it.
    pub file: String,
    /// The rule.
    pub rule: Rule,
    /// Its look-back horizon.
    pub horizon: Horizon,
    /// Parameters it reads, sorted.
    pub params_used: Vec<String>,
}

/// A test block with the file it is in (paths in it are relative to that file).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckedTest {
    /// File that declares it.
    pub file: String,
    /// The test.
    pub test: Test,
}

/// A site reference: the GeoJSON path (as written and resolved) and the overrides.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SiteRef {
    /// File that names the site.
    pub file: String,
    /// Path as written.
    pub path: String,
    /// Path resolved against the naming file's directory.
    pub resolved: PathBuf,
    /// Parameter overrides for this site (SI).
    pub overrides: BTreeMap<String, Value>,
}

/// A rule file and its includes, checked.
#[derive(Debug, Clone, Serialize)]
pub struct CheckedFile {
    /// The parsed files: the root first, then includes in load order.
    pub files: Vec<File>,
    /// Parameters by name.
    pub params: BTreeMap<String, ParamInfo>,
    /// Rules in file and source order.
    pub rules: Vec<CheckedRule>,
    /// Test blocks.
    pub tests: Vec<CheckedTest>,
    /// Site references.
    pub sites: Vec<SiteRef>,
    /// Warnings (no errors: with errors, checking returns `Err`).
    #[serde(skip)]
    pub warnings: Diagnostics,
}

/// Options of a check.
#[derive(Debug, Clone, Default)]
pub struct CheckOptions {
    /// The rules directory includes may not leave; default: the root file's directory.
    pub rules_root: Option<PathBuf>,
}

/// The `*.rules` files named by `paths`: files as given, directories searched recursively
/// (sorted, so output order is stable). Each comes with the rules directory its includes may
/// not leave: the directory given, or a file's own directory.
pub fn collect_rule_files(paths: &[PathBuf]) -> std::io::Result<Vec<(PathBuf, PathBuf)>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found = Vec::new();
            walk(p, &mut found)?;
            found.sort();
            out.extend(found.into_iter().map(|f| (f, p.clone())));
        } else {
            let root = p.parent().map(Path::to_path_buf).unwrap_or_default();
            out.push((p.clone(), root));
        }
    }
    Ok(out)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let path = entry.path();
        // a linked folder is not followed (it may lead outside, or back up into a loop)
        if entry.file_type()?.is_dir() {
            walk(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "rules") {
            out.push(path);
        }
    }
    Ok(())
}

/// Checks the rule file at `path` and everything it includes.
pub fn check_file(path: &Path) -> Result<CheckedFile, Diagnostics> {
    check_file_with(path, &CheckOptions::default())
}

/// Checks parameter overrides from outside the rule files (the command line's `--param
/// NAME=VALUE`) against the declared `params`, as a test block's `params { NAME = VALUE }`
/// is checked: the name is declared (else did-you-mean), the value has the declared type and
/// lies in the declared range, and a parameter used as a window stays above 0 s. A
/// [`Value::String`] is the value as written, read in the rule language (`3 s`, `50 km/h`,
/// `500 ms`, `true`; a `string` parameter takes the text itself); a bare [`Value::Number`]
/// is in the parameter's canonical unit (SI). Returns the values in SI, or one message per
/// bad override.
pub fn check_overrides(
    params: &BTreeMap<String, ParamInfo>,
    overrides: &BTreeMap<String, Value>,
) -> Result<BTreeMap<String, Value>, Vec<String>> {
    let mut out = BTreeMap::new();
    let mut errors = Vec::new();
    for (name, v) in overrides {
        let shown = match v {
            Value::String(t) => t.clone(),
            Value::Number(x) => x.to_string(),
            Value::Bool(b) => b.to_string(),
        };
        let Some(p) = params.get(name) else {
            let help = match did_you_mean(name, params.keys().map(String::as_str)) {
                Some(x) => format!("did you mean `{x}`?"),
                None if params.is_empty() => "the rules declare no parameter".to_string(),
                None => format!(
                    "declared parameters: {}",
                    params
                        .keys()
                        .map(|k| format!("`{k}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            };
            errors.push(format!("`{name}` is not a declared parameter; {help}"));
            continue;
        };
        // The value as rule text, so it is read (and its units checked) as in a test block.
        let text = match (v, &p.ty) {
            (Value::String(t), Type::String) if !t.starts_with('"') => {
                out.insert(name.clone(), Value::String(t.clone()));
                continue;
            }
            (Value::Number(x), Type::String) => {
                out.insert(name.clone(), Value::String(x.to_string()));
                continue;
            }
            (Value::Number(x), ty) => match canonical_unit(ty) {
                Some(u) => format!("{x} {u}"),
                None => x.to_string(),
            },
            _ => shown.clone(),
        };
        let src = format!("test \"\" {{ params {{ {name} = {text} }} }}");
        let sets = match parse_str("--param", &src) {
            Ok(f) => match f.items.as_slice() {
                [Item::Test(t)] => match t.body.as_slice() {
                    [TestStmt::Params(sets, _)] if sets.len() == 1 => Some(sets.clone()),
                    _ => None,
                },
                _ => None,
            },
            Err(_) => None,
        };
        let Some(sets) = sets else {
            errors.push(format!(
                "`{name}={shown}` is not a value of {}; write it like `{}`",
                a_type(&p.ty),
                example_value(&p.ty)
            ));
            continue;
        };
        let mut diags = Diagnostics::new();
        let mut cx = Checker {
            diags: &mut diags,
            root_real: None,
            params: params.clone(),
            rule_names: BTreeMap::new(),
            used: BTreeSet::new(),
            file: "--param".to_string(),
        };
        let got = cx.overrides(&sets);
        for d in &diags.items {
            errors.push(match &d.help {
                Some(h) => format!("`{name}={shown}`: {}; {h}", d.message),
                None => format!("`{name}={shown}`: {}", d.message),
            });
        }
        if let Some(val) = got.get(name).filter(|_| diags.items.is_empty()) {
            out.insert(name.clone(), val.clone());
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(errors)
    }
}

/// The parameter names in a constant expression.
fn param_names(e: &Expr, out: &mut Vec<String>) {
    match &e.kind {
        ExprKind::Name(id) => out.push(id.name.clone()),
        ExprKind::Unary { operand, .. } => param_names(operand, out),
        ExprKind::Binary { lhs, rhs, .. } => {
            param_names(lhs, out);
            param_names(rhs, out);
        }
        _ => {}
    }
}

/// The unit a bare number of type `t` is read in, as written in rules.
/// A constant bound as its declaration wrote it: a literal with its unit (`10 km/h`), else
/// its value `si` in the canonical unit of `ty`.
fn as_written(e: &Expr, si: f64, ty: &Type) -> String {
    match &e.kind {
        ExprKind::Literal(Literal::Quantity(q)) => format!("{} {}", q.value, q.unit.symbol()),
        ExprKind::Literal(Literal::Number(v)) => v.to_string(),
        _ => match canonical_unit(ty) {
            Some(u) => format!("{si} {u}"),
            None if *ty == Type::Percent => format!("{} %", si * 100.0),
            None => si.to_string(),
        },
    }
}

fn canonical_unit(t: &Type) -> Option<&'static str> {
    match t {
        Type::Length => Some("m"),
        Type::Speed => Some("m/s"),
        Type::Duration => Some("s"),
        Type::Temperature => Some("°C"),
        Type::Angle => Some("deg"),
        _ => None,
    }
}

fn example_value(t: &Type) -> &'static str {
    match t {
        Type::Length => "15 m",
        Type::Speed => "50 km/h",
        Type::Duration => "3 s",
        Type::Temperature => "20 °C",
        Type::Angle => "30 deg",
        Type::Percent => "60 %",
        Type::Bool => "true",
        Type::String => "text",
        _ => "0.5",
    }
}

/// Names that must be unique across the rule files one path loads (a folder of files, each
/// checked on its own): two rules with one name, or two declarations of one (global)
/// parameter, in different places. A rule or parameter that two files reach through one
/// included file is one definition, not two. Each duplicate is an error at the second place,
/// naming the first.
pub fn check_unique(checked: &[CheckedFile]) -> Diagnostics {
    let mut out = Diagnostics::new();
    let mut rules: BTreeMap<&str, (&str, Span)> = BTreeMap::new();
    let mut params: BTreeMap<&str, (&str, Span)> = BTreeMap::new();
    let place = |file: &str, span: Span| -> String {
        let src = std::fs::read_to_string(file).unwrap_or_default();
        let (l, c) = crate::diag::line_col(&src, span.start.min(src.len()));
        format!("{file}:{l}:{c}")
    };
    for c in checked {
        for r in &c.rules {
            let (name, span) = (r.rule.name.name.as_str(), r.rule.name.span);
            match rules.get(name) {
                Some(&(f, sp)) if (f, sp) != (r.file.as_str(), span) => {
                    out.push(
                        Diagnostic::new(
                            Code::DuplicateRule,
                            &r.file,
                            span,
                            format!("rule `{name}` is defined in two files"),
                        )
                        .label("second definition")
                        .help(format!(
                            "first defined at {}; rule names are ids and must be unique across the files one `--rules` path loads",
                            place(f, sp)
                        )),
                    );
                }
                Some(_) => {}
                None => {
                    rules.insert(name, (r.file.as_str(), span));
                }
            }
        }
        for p in c.params.values() {
            match params.get(p.name.as_str()) {
                Some(&(f, sp)) if (f, sp) != (p.file.as_str(), p.span) => {
                    out.push(
                        Diagnostic::new(
                            Code::DuplicateParam,
                            &p.file,
                            p.span,
                            format!("parameter `{}` is declared in two files", p.name),
                        )
                        .label("second declaration")
                        .help(format!(
                            "first declared at {}; parameters are global to the files one `--rules` path loads: rename one, or declare it once in a file both include",
                            place(f, sp)
                        )),
                    );
                }
                Some(_) => {}
                None => {
                    params.insert(p.name.as_str(), (p.file.as_str(), p.span));
                }
            }
        }
    }
    out
}

/// Checks the rule file at `path` with `opts`.
pub fn check_file_with(path: &Path, opts: &CheckOptions) -> Result<CheckedFile, Diagnostics> {
    let name = path.display().to_string();
    let root = opts
        .rules_root
        .clone()
        .unwrap_or_else(|| path.parent().map(Path::to_path_buf).unwrap_or_default());
    let fail = |code: Code, msg: String, help: &str| {
        let mut d = Diagnostics::new();
        d.add_source(&name, "");
        d.push(Diagnostic::new(code, &name, Span::new(0, 0), msg).help(help.to_string()));
        d
    };
    // Nothing is read from a file the rules directory only links to, nor from a link named
    // like a rule file that leads to another kind of file: its text would show in diagnostics.
    let real = real_path(path);
    if !real.starts_with(real_path(&root)) {
        return Err(fail(
            Code::IncludeOutside,
            format!(
                "`{name}` leads outside the rules directory `{}`",
                root.display()
            ),
            "keep rule files inside the rules directory; copy the file in instead of linking to it",
        ));
    }
    if is_rules(path) && !is_rules(&real) {
        return Err(fail(
            Code::IncludeNotFound,
            format!("`{name}` links to a file that is not a `.rules` file"),
            "link rule files only to rule files",
        ));
    }
    let src = read_rule_text(path)?;
    check_source(&name, &src, Some((path, &root)))
}

/// The text of the rule file at `path` (at most the parser's size limit), or a diagnostic:
/// a file that is not UTF-8 is shown at its first bad byte.
pub fn read_rule_text(path: &Path) -> Result<String, Diagnostics> {
    let name = path.display().to_string();
    let fail = |code: Code, msg: String, help: &str| {
        let mut d = Diagnostics::new();
        d.add_source(&name, "");
        d.push(Diagnostic::new(code, &name, Span::new(0, 0), msg).help(help.to_string()));
        d
    };
    match fsread::read_text(path, MAX_RULE_FILE_BYTES) {
        Ok(s) => Ok(s),
        Err(e @ fsread::ReadError::TooLarge { .. }) => Err(fail(
            Code::TooLarge,
            format!("cannot read `{name}`: {}", e.reason()),
            "split the rules into several files",
        )),
        Err(fsread::ReadError::NotUtf8 {
            offset,
            line,
            column,
            lossy,
            ..
        }) => {
            // the text shown with U+FFFD for the bad bytes; the offset is the same in it
            let end = lossy[offset..]
                .chars()
                .next()
                .map_or(offset, |c| offset + c.len_utf8());
            let mut d = Diagnostics::new();
            d.add_source(&name, &lossy);
            d.push(
                Diagnostic::new(
                    Code::IncludeNotFound,
                    &name,
                    Span::new(offset, end),
                    format!(
                        "`{name}` is not UTF-8 text: byte {offset} (line {line}, column {column}) is not part of a UTF-8 character"
                    ),
                )
                .label("not UTF-8")
                .help("save the file as UTF-8 text"),
            );
            Err(d)
        }
        Err(e) => Err(fail(
            Code::IncludeNotFound,
            format!("cannot read `{name}`: {}", e.reason()),
            "check the path",
        )),
    }
}

/// The largest rule file read (the parser's limit).
const MAX_RULE_FILE_BYTES: u64 = crate::parse::MAX_INPUT_BYTES as u64;

/// `p` with every symbolic link resolved when it exists; else its folder's real path joined
/// with its name, else `p` made absolute lexically.
fn real_path(p: &Path) -> PathBuf {
    let p = if p.as_os_str().is_empty() {
        Path::new(".")
    } else {
        p
    };
    if let Ok(real) = std::fs::canonicalize(p) {
        return real;
    }
    let abs = absolute(p);
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => std::fs::canonicalize(dir)
            .map(|d| d.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    }
}

fn is_rules(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "rules")
}

/// Checks rule text `src` called `name`. Includes are resolved relative to `name`'s directory
/// and may not leave it.
pub fn check_str(name: &str, src: &str) -> Result<CheckedFile, Diagnostics> {
    let p = Path::new(name);
    let root = p.parent().map(Path::to_path_buf).unwrap_or_default();
    check_source(name, src, Some((p, &root)))
}

fn check_source(
    name: &str,
    src: &str,
    loc: Option<(&Path, &PathBuf)>,
) -> Result<CheckedFile, Diagnostics> {
    let mut diags = Diagnostics::new();
    diags.add_source(name, src);
    let root_file = parse_str(name, src)?;
    let mut files = vec![root_file];
    if let Some((path, root)) = loc {
        let mut loader = Loader {
            root: absolute(root),
            root_real: real_path(root),
            root_display: root.display().to_string(),
            loaded: BTreeSet::new(),
            diags: &mut diags,
        };
        loader.loaded.insert(absolute(path));
        let mut stack = vec![absolute(path)];
        let includes: Vec<Include> = files[0]
            .items
            .iter()
            .filter_map(|i| match i {
                Item::Include(inc) => Some(inc.clone()),
                _ => None,
            })
            .collect();
        let root_name = files[0].name.clone();
        loader.includes(&root_name, &includes, path, &mut stack, &mut files);
    }
    if diags.has_errors() {
        return Err(diags);
    }
    let mut cx = Checker {
        diags: &mut diags,
        root_real: loc.map(|(_, root)| real_path(root)),
        params: BTreeMap::new(),
        rule_names: BTreeMap::new(),
        used: BTreeSet::new(),
        file: String::new(),
    };
    let out = cx.run(&files, loc.map(|(p, _)| p));
    diags.sort();
    if diags.has_errors() {
        return Err(diags);
    }
    let mut out = out;
    out.files = files;
    out.warnings = diags;
    Ok(out)
}

fn absolute(p: &Path) -> PathBuf {
    let p = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    normalize(&p)
}

/// Removes `.` and folds `..` lexically.
fn normalize(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

struct Loader<'a> {
    root: PathBuf,
    /// `root` with its symbolic links resolved.
    root_real: PathBuf,
    root_display: String,
    loaded: BTreeSet<PathBuf>,
    diags: &'a mut Diagnostics,
}

impl Loader<'_> {
    fn includes(
        &mut self,
        file_name: &str,
        incs: &[Include],
        path: &Path,
        stack: &mut Vec<PathBuf>,
        out: &mut Vec<File>,
    ) {
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        for inc in incs {
            let rel = &inc.path.value;
            let display = normalize(&dir.join(rel));
            let abs = absolute(&display);
            if !abs.starts_with(&self.root) {
                self.diags.push(
                    Diagnostic::new(
                        Code::IncludeOutside,
                        file_name,
                        inc.path.span,
                        format!("include `{rel}` leaves the rules directory `{}`", self.root_display),
                    )
                    .label("outside the rules directory")
                    .help("move the shared file into the rules directory, or check from a directory above both"),
                );
                continue;
            }
            if stack.contains(&abs) {
                self.diags.push(
                    Diagnostic::new(
                        Code::IncludeCycle,
                        file_name,
                        inc.path.span,
                        format!("include `{rel}` forms a cycle"),
                    )
                    .label("this file is already being included")
                    .help("remove one of the includes; common items belong in a third file both include"),
                );
                continue;
            }
            if self.loaded.contains(&abs) {
                continue;
            }
            let name = display.display().to_string();
            let real = real_path(&abs);
            if !real.starts_with(&self.root_real) {
                self.diags.push(
                    Diagnostic::new(
                        Code::IncludeOutside,
                        file_name,
                        inc.path.span,
                        format!(
                            "include `{rel}` leads outside the rules directory `{}` through a symbolic link",
                            self.root_display
                        ),
                    )
                    .label("outside the rules directory")
                    .help("copy the shared file into the rules directory instead of linking to it"),
                );
                continue;
            }
            let read = if is_rules(&real) {
                fsread::read_text(&abs, MAX_RULE_FILE_BYTES).map_err(|e| e.reason())
            } else {
                Err("it is not a `.rules` file".to_string())
            };
            let src = match read {
                Ok(s) => s,
                Err(reason) => {
                    self.diags.push(
                        Diagnostic::new(
                            Code::IncludeNotFound,
                            file_name,
                            inc.path.span,
                            format!("cannot read included file `{rel}`: {reason}"),
                        )
                        .label("included here")
                        .help("include paths are relative to the including file"),
                    );
                    continue;
                }
            };
            self.loaded.insert(abs.clone());
            self.diags.add_source(&name, &src);
            match parse_str(&name, &src) {
                Ok(f) => {
                    stack.push(abs);
                    let sub: Vec<Include> = f
                        .items
                        .iter()
                        .filter_map(|i| match i {
                            Item::Include(x) => Some(x.clone()),
                            _ => None,
                        })
                        .collect();
                    let fname = f.name.clone();
                    out.push(f);
                    self.includes(&fname, &sub, &display, stack, out);
                    stack.pop();
                }
                Err(d) => self.diags.extend(d),
            }
        }
    }
}

/// Internal type of an expression during checking.
#[derive(Debug, Clone, PartialEq)]
enum T {
    Ty(Type),
    Context,
    /// An error was already reported.
    Err,
}

fn type_name(t: &Type) -> String {
    match t {
        Type::Number => "number".into(),
        Type::Length => "length".into(),
        Type::Speed => "speed".into(),
        Type::Duration => "duration".into(),
        Type::Temperature => "temperature".into(),
        Type::Angle => "angle".into(),
        Type::Percent => "percent".into(),
        Type::Bool => "bool".into(),
        Type::String => "string".into(),
        Type::Object => "object".into(),
        Type::Time => "time".into(),
        Type::List(e) => format!("list of {}", type_name(e)),
    }
}

fn a_type(t: &Type) -> String {
    let n = type_name(t);
    if n.starts_with(['a', 'e', 'i', 'o', 'u']) {
        format!("an {n}")
    } else {
        format!("a {n}")
    }
}

fn unit_hint(t: &Type) -> &'static str {
    match t {
        Type::Length => "`m` or `km`",
        Type::Speed => "`m/s` or `km/h`",
        Type::Duration => "`s`, `ms` or `min`",
        Type::Temperature => "`°C`",
        Type::Angle => "`deg`",
        Type::Percent => "`%`",
        _ => "no unit",
    }
}

fn is_numeric(t: &Type) -> bool {
    matches!(
        t,
        Type::Number
            | Type::Length
            | Type::Speed
            | Type::Duration
            | Type::Temperature
            | Type::Angle
            | Type::Percent
    )
}

fn dimensionless(t: &Type) -> bool {
    matches!(t, Type::Number | Type::Percent)
}

/// Whether values of `a` and `b` can be compared / added.
fn compatible(a: &Type, b: &Type) -> bool {
    a == b || (dimensionless(a) && dimensionless(b))
}

struct Scope {
    bindings: Vec<String>,
}

struct Checker<'a> {
    diags: &'a mut Diagnostics,
    /// The rules directory with its symbolic links resolved, when the files are on disk.
    root_real: Option<PathBuf>,
    params: BTreeMap<String, ParamInfo>,
    rule_names: BTreeMap<String, Span>,
    used: BTreeSet<String>,
    file: String,
}

/// Per-rule accumulated facts.
#[derive(Default)]
struct RuleFacts {
    params: BTreeSet<String>,
    previous_frame: bool,
}

impl Checker<'_> {
    fn emit(&mut self, d: Diagnostic) {
        self.diags.push(d);
    }

    fn diag(&self, code: Code, span: Span, msg: impl Into<String>) -> Diagnostic {
        Diagnostic::new(code, &self.file, span, msg)
    }

    /// Why the site file `resolved` (written `written`) may not be read: it lies outside the
    /// rules directory, symbolic links resolved, or is not a regular file.
    fn site_refused(&self, resolved: &Path, written: &str) -> Option<String> {
        let root = self.root_real.as_ref()?;
        if !real_path(resolved).starts_with(root) {
            return Some(format!(
                "site file `{written}` is outside the rules directory"
            ));
        }
        fsread::not_regular_kind(resolved)
            .map(|kind| format!("site file `{written}` is {kind}, not a regular file"))
    }

    fn run(&mut self, files: &[File], root_path: Option<&Path>) -> CheckedFile {
        // 1. parameters, across all files
        for f in files {
            self.file = f.name.clone();
            for item in &f.items {
                if let Item::Param(p) = item {
                    self.param(p);
                }
            }
        }
        // 2. rules, sites, tests
        let mut rules = Vec::new();
        let mut tests = Vec::new();
        let mut sites = Vec::new();
        for f in files {
            self.file = f.name.clone();
            for item in &f.items {
                if let Item::Rule(r) = item {
                    if let Some(prev) = self.rule_names.get(&r.name.name) {
                        let _ = prev;
                        let d = self
                            .diag(
                                Code::DuplicateRule,
                                r.name.span,
                                format!("rule `{}` is defined twice", r.name.name),
                            )
                            .label("second definition")
                            .help("rule names are ids and must be unique across included files");
                        self.emit(d);
                        continue;
                    }
                    self.rule_names.insert(r.name.name.clone(), r.name.span);
                    if let Some(cr) = self.rule(r) {
                        rules.push(cr);
                    }
                }
            }
        }
        let rule_fields: BTreeMap<String, Vec<String>> = rules
            .iter()
            .map(|r: &CheckedRule| {
                (
                    r.rule.name.name.clone(),
                    r.rule
                        .emit
                        .as_ref()
                        .map(|e| e.fields.iter().map(|f| f.name.name.clone()).collect())
                        .unwrap_or_default(),
                )
            })
            .collect();
        for f in files {
            self.file = f.name.clone();
            let dir = if Some(Path::new(&f.name)) == root_path {
                root_path.and_then(Path::parent).map(Path::to_path_buf)
            } else {
                Path::new(&f.name).parent().map(Path::to_path_buf)
            }
            .unwrap_or_default();
            for item in &f.items {
                match item {
                    Item::Site(s) => {
                        let resolved = dir.join(&s.path.value);
                        let refused = self.site_refused(&resolved, &s.path.value);
                        if let Some(msg) = refused {
                            let d = self
                                .diag(Code::SiteOutside, s.path.span, msg)
                                .help("site files live in the rules directory as regular files; copy the file in instead of linking to it");
                            self.emit(d);
                        } else if !resolved.exists() {
                            let d = self
                                .diag(
                                    Code::SiteNotFound,
                                    s.path.span,
                                    format!("site file `{}` does not exist", s.path.value),
                                )
                                .help("site paths are relative to the rule file; lanes and zones will be missing until it exists");
                            self.emit(d);
                        }
                        let overrides = self.overrides(&s.overrides);
                        sites.push(SiteRef {
                            file: f.name.clone(),
                            path: s.path.value.clone(),
                            resolved,
                            overrides,
                        });
                    }
                    Item::Test(t) => {
                        self.test(t, &rule_fields);
                        self.fixtures(t, Path::new(&f.name));
                        tests.push(CheckedTest {
                            file: f.name.clone(),
                            test: t.clone(),
                        });
                    }
                    _ => {}
                }
            }
        }
        // 3. unused parameters
        let unused: Vec<ParamInfo> = self
            .params
            .values()
            .filter(|p| !self.used.contains(&p.name))
            .cloned()
            .collect();
        for p in unused {
            self.file = p.file.clone();
            let d = self
                .diag(
                    Code::UnusedParam,
                    p.span,
                    format!("parameter `{}` is not used by any rule", p.name),
                )
                .help("remove it, or use it in a rule's condition");
            self.emit(d);
        }
        CheckedFile {
            files: Vec::new(),
            params: self.params.clone(),
            rules,
            tests,
            sites,
            warnings: Diagnostics::new(),
        }
    }

    // ---- parameters ----

    fn param(&mut self, p: &Param) {
        if let Some(prev) = self.params.get(&p.name.name) {
            let where_ = prev.file.clone();
            let d = self
                .diag(
                    Code::DuplicateParam,
                    p.name.span,
                    format!("parameter `{}` is declared twice", p.name.name),
                )
                .label("second declaration")
                .help(format!("the first declaration is in `{where_}`; keep one"));
            self.emit(d);
            return;
        }
        let ty = p.ty.value.clone();
        let Some(default) =
            self.const_value(&p.default, &ty, &format!("parameter `{}`", p.name.name))
        else {
            return;
        };
        let mut range = None;
        if let Some(r) = &p.range {
            let what = format!("range of `{}`", p.name.name);
            let lo = self.const_value(&r.lo, &ty, &what);
            let hi = self.const_value(&r.hi, &ty, &what);
            match (
                lo.as_ref().and_then(Value::as_f64),
                hi.as_ref().and_then(Value::as_f64),
            ) {
                (Some(lo), Some(hi)) => {
                    if lo > hi {
                        let d = self
                            .diag(
                                Code::BadRange,
                                r.span,
                                "range is empty: its lower bound is above its upper bound",
                            )
                            .help("write the range as `[lo, hi]` with lo <= hi");
                        self.emit(d);
                    } else {
                        range = Some((lo, hi));
                    }
                }
                (None, None) | (Some(_), None) | (None, Some(_)) => {
                    if lo.is_some() && hi.is_some() {
                        let d = self
                            .diag(
                                Code::BadRange,
                                r.span,
                                format!("{} values have no range", a_type(&ty)),
                            )
                            .help("only numeric parameters can have a range");
                        self.emit(d);
                    }
                }
            }
        }
        let range_shown = match (range, &p.range) {
            (Some((lo, hi)), Some(r)) => Some(format!(
                "[{}, {}]",
                as_written(&r.lo, lo, &ty),
                as_written(&r.hi, hi, &ty)
            )),
            _ => None,
        };
        if let (Some((lo, hi)), Some(v)) = (range, default.as_f64()) {
            if v < lo || v > hi {
                let d = self
                    .diag(
                        Code::ParamOutOfRange,
                        p.default.span,
                        format!("default of `{}` is outside its range", p.name.name),
                    )
                    .label("outside the range")
                    .help(format!(
                        "the declared range is {}; change the default or widen the range",
                        range_shown.as_deref().unwrap_or("")
                    ));
                self.emit(d);
            }
        }
        self.params.insert(
            p.name.name.clone(),
            ParamInfo {
                name: p.name.name.clone(),
                ty,
                default,
                range_shown,
                range,
                file: self.file.clone(),
                span: p.name.span,
                window: false,
            },
        );
    }

    /// Evaluates a constant of type `ty` (literals, parameters, arithmetic).
    fn const_value(&mut self, e: &Expr, ty: &Type, what: &str) -> Option<Value> {
        let got = self.const_type(e)?;
        if !compatible(&got, ty) {
            let mut d = self
                .diag(
                    Code::ParamType,
                    e.span,
                    format!("{what} is {}, but {} is expected", a_type(&got), a_type(ty)),
                )
                .label(a_type(&got));
            if is_numeric(ty) && *ty != Type::Number {
                d = d.help(format!("write it with a unit: {}", unit_hint(ty)));
            }
            self.emit(d);
            return None;
        }
        self.eval(e)
    }

    /// The type of a constant expression, or an error (not constant).
    fn const_type(&mut self, e: &Expr) -> Option<Type> {
        match &e.kind {
            ExprKind::Literal(Literal::Number(_)) => Some(Type::Number),
            ExprKind::Literal(Literal::Quantity(q)) => Some(q.unit.ty()),
            ExprKind::Literal(Literal::Bool(_)) => Some(Type::Bool),
            ExprKind::Literal(Literal::String(_)) => Some(Type::String),
            ExprKind::Name(id) => match self.params.get(&id.name) {
                Some(p) => {
                    self.used.insert(id.name.clone());
                    Some(p.ty.clone())
                }
                None => {
                    let sugg = did_you_mean(&id.name, self.params.keys().map(String::as_str))
                        .map(str::to_string);
                    let d = self
                        .diag(
                            Code::UnknownName,
                            id.span,
                            format!("unknown parameter `{}`", id.name),
                        )
                        .help(match sugg {
                            Some(s) => format!("did you mean `{s}`?"),
                            None => {
                                "constants may use literals and parameters declared before".into()
                            }
                        });
                    self.emit(d);
                    None
                }
            },
            ExprKind::Unary {
                op: UnaryOp::Neg,
                operand,
            } => self.const_type(operand),
            ExprKind::Binary { op, lhs, rhs }
                if matches!(
                    op,
                    BinaryOp::Add | BinaryOp::Sub | BinaryOp::Mul | BinaryOp::Div
                ) =>
            {
                let a = self.const_type(lhs)?;
                let b = self.const_type(rhs)?;
                match arith(*op, &a, &b) {
                    Some(t) => Some(t),
                    None => {
                        self.arith_error(*op, &a, &b, e.span);
                        None
                    }
                }
            }
            _ => {
                let d = self
                    .diag(Code::NotConstant, e.span, "this value must be a constant")
                    .label("not a constant")
                    .help("use a literal such as `3 s`, a parameter, or arithmetic on them");
                self.emit(d);
                None
            }
        }
    }

    /// Evaluates a constant expression (types already checked) with parameter defaults.
    fn eval(&self, e: &Expr) -> Option<Value> {
        self.eval_with(e, false)
    }

    /// With `upper`, parameters take the top of their range (for the maximum horizon).
    fn eval_with(&self, e: &Expr, upper: bool) -> Option<Value> {
        Some(match &e.kind {
            ExprKind::Literal(Literal::Number(v)) => Value::Number(*v),
            ExprKind::Literal(Literal::Quantity(q)) => Value::Number(q.si),
            ExprKind::Literal(Literal::Bool(b)) => Value::Bool(*b),
            ExprKind::Literal(Literal::String(s)) => Value::String(s.clone()),
            ExprKind::Name(id) => {
                let p = self.params.get(&id.name)?;
                match (upper, p.range) {
                    (true, Some((_, hi))) => Value::Number(hi),
                    _ => p.default.clone(),
                }
            }
            ExprKind::Unary {
                op: UnaryOp::Neg,
                operand,
            } => Value::Number(-self.eval_with(operand, upper)?.as_f64()?),
            ExprKind::Binary { op, lhs, rhs } => {
                let a = self.eval_with(lhs, upper)?.as_f64()?;
                let b = self.eval_with(rhs, upper)?.as_f64()?;
                Value::Number(match op {
                    BinaryOp::Add => a + b,
                    BinaryOp::Sub => a - b,
                    BinaryOp::Mul => a * b,
                    BinaryOp::Div => a / b,
                    _ => return None,
                })
            }
            _ => return None,
        })
    }

    /// Whether `e` is made only of literals, parameters and arithmetic.
    fn is_const(&self, e: &Expr) -> bool {
        match &e.kind {
            ExprKind::Literal(_) => true,
            ExprKind::Name(id) => self.params.contains_key(&id.name),
            ExprKind::Unary {
                op: UnaryOp::Neg,
                operand,
            } => self.is_const(operand),
            ExprKind::Binary { op, lhs, rhs } => {
                matches!(
                    op,
                    BinaryOp::Add | BinaryOp::Sub | BinaryOp::Mul | BinaryOp::Div
                ) && self.is_const(lhs)
                    && self.is_const(rhs)
            }
            _ => false,
        }
    }

    fn overrides(&mut self, sets: &[ParamSet]) -> BTreeMap<String, Value> {
        let mut out = BTreeMap::new();
        for s in sets {
            let Some(p) = self.params.get(&s.name.name).cloned() else {
                let sugg = did_you_mean(&s.name.name, self.params.keys().map(String::as_str))
                    .map(str::to_string);
                let d = self
                    .diag(
                        Code::UnknownParam,
                        s.name.span,
                        format!("`{}` is not a declared parameter", s.name.name),
                    )
                    .help(match sugg {
                        Some(x) => format!("did you mean `{x}`?"),
                        None => "declare it with `param NAME: TYPE = DEFAULT`".into(),
                    });
                self.emit(d);
                continue;
            };
            if out.contains_key(&s.name.name) {
                let d = self
                    .diag(
                        Code::DuplicateField,
                        s.name.span,
                        format!("`{}` is set twice", s.name.name),
                    )
                    .help("keep one assignment");
                self.emit(d);
                continue;
            }
            let Some(v) = self.const_value(&s.value, &p.ty, &format!("override of `{}`", p.name))
            else {
                continue;
            };
            if let (Some((lo, hi)), Some(x)) = (p.range, v.as_f64()) {
                if x < lo || x > hi {
                    let d = self
                        .diag(
                            Code::ParamOutOfRange,
                            s.value.span,
                            format!("override of `{}` is outside its range", p.name),
                        )
                        .label("outside the range")
                        .help(format!(
                            "the declared range is {}",
                            p.range_shown
                                .clone()
                                .unwrap_or_else(|| format!("[{lo}, {hi}]"))
                        ));
                    self.emit(d);
                    continue;
                }
            }
            if p.window && v.as_f64().is_some_and(|x| x <= 0.0) {
                let d = self
                    .diag(
                        Code::WindowNotDuration,
                        s.value.span,
                        format!("`{}` is a window and must be longer than 0 s", p.name),
                    )
                    .help("use a positive duration");
                self.emit(d);
                continue;
            }
            out.insert(s.name.name.clone(), v);
        }
        out
    }

    // ---- rules ----

    fn rule(&mut self, r: &Rule) -> Option<CheckedRule> {
        let before = self.diags.error_count();
        let mut scope = Scope {
            bindings: Vec::new(),
        };
        if let Some(m) = &r.matches {
            for p in &m.patterns {
                self.classes(&p.classes);
                if self.params.contains_key(&p.binding.name) {
                    self.shadow(&p.binding, "a parameter");
                }
                scope.bindings.push(p.binding.name.clone());
            }
        }
        let mut facts = RuleFacts::default();
        let mut horizon = (0.0f64, 0.0f64);
        let t = self.expr(&r.when, &mut scope, &mut facts, &mut horizon, false);
        self.want_bool(&t, &r.when, "the `when` condition");
        if let Some(u) = &r.until {
            let mut h2 = (0.0, 0.0);
            let t = self.expr(u, &mut scope, &mut facts, &mut h2, false);
            self.want_bool(&t, u, "the `until` condition");
            horizon = (horizon.0.max(h2.0), horizon.1.max(h2.1));
        }
        if let Some(s) = &r.meta.suppress {
            self.window(s, "`suppress for`", &mut facts);
        }
        let emitted: Vec<&str> = r
            .emit
            .iter()
            .flat_map(|em| em.fields.iter().map(|f| f.name.name.as_str()))
            .collect();
        let mut named = BTreeSet::new();
        for f in &r.meta.update_on {
            if !named.insert(f.name.as_str()) {
                let d = self
                    .diag(
                        Code::DuplicateField,
                        f.span,
                        format!("field `{}` is named twice", f.name),
                    )
                    .help("keep one");
                self.emit(d);
            } else if !emitted.contains(&f.name.as_str()) {
                let help = match did_you_mean(&f.name, emitted.iter().copied()) {
                    Some(s) => format!("did you mean `{s}`?"),
                    None if emitted.is_empty() => "the rule has no `emit` fields".to_string(),
                    None => format!(
                        "the rule emits {}",
                        emitted
                            .iter()
                            .map(|n| format!("`{n}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                };
                let d = self
                    .diag(
                        Code::UnknownUpdateField,
                        f.span,
                        format!(
                            "`update on change of` names `{}`, which the rule does not emit",
                            f.name
                        ),
                    )
                    .label("not an emitted field")
                    .help(help);
                self.emit(d);
            }
        }
        if let Some(em) = &r.emit {
            let mut seen = BTreeSet::new();
            for f in &em.fields {
                if !seen.insert(f.name.name.clone()) {
                    let d = self
                        .diag(
                            Code::DuplicateField,
                            f.name.span,
                            format!("event field `{}` is written twice", f.name.name),
                        )
                        .help("keep one");
                    self.emit(d);
                }
                let mut h2 = (0.0, 0.0);
                match &f.value.kind {
                    // A list of ids is a value of an event field, and only of one.
                    ExprKind::Quantifier {
                        kind: QuantifierKind::Objects,
                        set,
                    } => self.object_set(set, &mut scope, &mut facts, &mut h2, false),
                    _ => {
                        self.expr(&f.value, &mut scope, &mut facts, &mut h2, false);
                    }
                }
                horizon = (horizon.0.max(h2.0), horizon.1.max(h2.1));
            }
        }
        if horizon.1 > 3600.0 {
            let d = self
                .diag(
                    Code::LongHorizon,
                    r.name.span,
                    format!(
                        "rule `{}` looks back {} s, more than one hour",
                        r.name.name, horizon.1
                    ),
                )
                .help("state is kept per object for the whole horizon; shorten the windows if you can");
            self.emit(d);
        }
        if self.diags.error_count() > before {
            return None;
        }
        if let Some(g) = crate::cost::growth(r) {
            self.growth(r, &g);
        }
        Some(CheckedRule {
            file: self.file.clone(),
            rule: r.clone(),
            horizon: Horizon {
                seconds: horizon.0,
                max_seconds: horizon.1,
                previous_frame: facts.previous_frame,
            },
            params_used: facts.params.into_iter().collect(),
        })
    }

    /// `W0004` for a rule whose time grows with the square of the frame's objects or faster,
    /// underlining the pair match (or else the set) to bound.
    fn growth(&mut self, r: &Rule, g: &crate::cost::Growth) {
        let how = match g.power {
            2 => "the square".to_string(),
            3 => "the cube".to_string(),
            p => format!("the power {p}"),
        };
        let mut fix = Vec::new();
        if g.pair.is_some() {
            fix.push("bound the pair in the `when` (a top-level `and`) with `distance(a, b) < R` or `a.lane == b.lane`");
        }
        if g.set.is_some() {
            fix.push("give the set a neighbourhood, `within R of o` or `in lane o.lane`");
        }
        let (span, label) = match (g.pair, g.set) {
            (Some(p), _) => (p, "every pair of objects is tried"),
            (None, Some(s)) => (s, "each evaluation looks at every object of the frame"),
            (None, None) => (r.name.span, ""),
        };
        let d = self
            .diag(
                Code::QuadraticCost,
                span,
                format!(
                    "rule `{}` takes time that grows with {how} of the number of objects in a frame",
                    r.name.name
                ),
            )
            .label(label)
            .help(format!(
                "{}; the runtime suspends a rule that takes more than its evaluation budget in one frame",
                fix.join(", and ")
            ));
        self.emit(d);
    }

    fn shadow(&mut self, id: &Ident, what: &str) {
        let d = self
            .diag(
                Code::Shadowing,
                id.span,
                format!("binding `{}` hides {what} of the same name", id.name),
            )
            .help("rename the binding");
        self.emit(d);
    }

    fn classes(&mut self, classes: &[Ident]) {
        for c in classes {
            if schema::expand_class(&c.name).is_none() {
                let all = schema::CLASSES
                    .iter()
                    .copied()
                    .chain(schema::CLASS_GROUPS.iter().map(|(g, _)| *g));
                let sugg = did_you_mean(&c.name, all).map(str::to_string);
                let d = self
                    .diag(
                        Code::UnknownClass,
                        c.span,
                        format!("unknown class `{}`", c.name),
                    )
                    .help(match sugg {
                        Some(s) => format!("did you mean `{s}`?"),
                        None => format!(
                            "classes are {}; groups are `vehicle` and `vru`",
                            schema::CLASSES.join(", ")
                        ),
                    });
                self.emit(d);
            }
        }
    }

    fn want_bool(&mut self, t: &T, e: &Expr, what: &str) {
        if let T::Ty(ty) = t {
            if *ty != Type::Bool {
                let d = self
                    .diag(
                        Code::NotBool,
                        e.span,
                        format!("{what} must be a bool, but this is {}", a_type(ty)),
                    )
                    .label(a_type(ty))
                    .help("compare it with something, e.g. `x > 3 m`");
                self.emit(d);
            }
        } else if *t == T::Context {
            let d = self
                .diag(
                    Code::NotBool,
                    e.span,
                    format!("{what} must be a bool, but this is `context`"),
                )
                .help("read a field of it, e.g. `context.weather == \"rain\"`");
            self.emit(d);
        }
    }

    /// Checks a window (constant positive duration); returns (default, max) seconds.
    fn window(&mut self, e: &Expr, what: &str, facts: &mut RuleFacts) -> Option<(f64, f64)> {
        if !self.is_const(e) {
            let d = self
                .diag(
                    Code::NotConstant,
                    e.span,
                    format!("the window of {what} must be a constant duration"),
                )
                .label("depends on the frame")
                .help("use a literal such as `10 s` or a `duration` parameter; a window that changes per frame has no bounded look-back");
            self.emit(d);
            return None;
        }
        let ty = self.const_type(e)?;
        self.note_params(e, facts);
        if ty != Type::Duration {
            let d = self
                .diag(
                    Code::WindowNotDuration,
                    e.span,
                    format!(
                        "the window of {what} must be a duration, but this is {}",
                        a_type(&ty)
                    ),
                )
                .label(a_type(&ty))
                .help("write it in `s`, `ms` or `min`, e.g. `3 s`");
            self.emit(d);
            return None;
        }
        let v = self.eval_with(e, false).and_then(|v| v.as_f64())?;
        let vmax = self.eval_with(e, true).and_then(|v| v.as_f64())?.max(v);
        if v.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            let d = self
                .diag(
                    Code::WindowNotDuration,
                    e.span,
                    format!("the window of {what} must be longer than 0 s"),
                )
                .help("use a positive duration");
            self.emit(d);
            return None;
        }
        let mut names = Vec::new();
        param_names(e, &mut names);
        for n in names {
            let Some(p) = self.params.get_mut(&n) else {
                continue;
            };
            p.window = true;
            if let Some((lo, hi)) = p.range.filter(|(lo, _)| *lo <= 0.0) {
                if matches!(&e.kind, ExprKind::Name(_)) {
                    let d = self
                        .diag(
                            Code::WindowNotDuration,
                            e.span,
                            format!(
                                "the window of {what} is `{n}`, whose range [{lo} s, {hi} s] includes 0 s"
                            ),
                        )
                        .label("may be 0 s")
                        .help(format!(
                            "a window must be longer than 0 s: start the range of `{n}` above 0 s"
                        ));
                    self.emit(d);
                    return None;
                }
            }
        }
        Some((v, vmax))
    }

    fn note_params(&mut self, e: &Expr, facts: &mut RuleFacts) {
        match &e.kind {
            ExprKind::Name(id) if self.params.contains_key(&id.name) => {
                self.used.insert(id.name.clone());
                facts.params.insert(id.name.clone());
            }
            ExprKind::Unary { operand, .. } => self.note_params(operand, facts),
            ExprKind::Binary { lhs, rhs, .. } => {
                self.note_params(lhs, facts);
                self.note_params(rhs, facts);
            }
            _ => {}
        }
    }

    fn arith_error(&mut self, op: BinaryOp, a: &Type, b: &Type, span: Span) {
        let verb = match op {
            BinaryOp::Add => "add",
            BinaryOp::Sub => "subtract",
            BinaryOp::Mul => "multiply",
            _ => "divide",
        };
        let msg = match op {
            BinaryOp::Add => format!("cannot add {} to {}", a_type(b), a_type(a)),
            BinaryOp::Sub => format!("cannot subtract {} from {}", a_type(b), a_type(a)),
            BinaryOp::Mul => format!("cannot multiply {} by {}", a_type(a), a_type(b)),
            _ => format!("cannot divide {} by {}", a_type(a), a_type(b)),
        };
        let help = if matches!(op, BinaryOp::Add | BinaryOp::Sub) && is_numeric(a) && is_numeric(b)
        {
            format!(
                "both sides of `{}` need the same kind of unit; the left side is in {}",
                op.symbol(),
                unit_hint(a)
            )
        } else {
            format!("units {verb} as physics does: length / duration is a speed, speed * duration a length")
        };
        let d = self.diag(Code::TypeMismatch, span, msg).help(help);
        self.emit(d);
    }

    /// Type-checks `e`; `horizon` accumulates (default, max) look-back; `in_set` forbids
    /// temporal operators.
    fn expr(
        &mut self,
        e: &Expr,
        scope: &mut Scope,
        facts: &mut RuleFacts,
        horizon: &mut (f64, f64),
        in_set: bool,
    ) -> T {
        match &e.kind {
            ExprKind::Literal(l) => T::Ty(match l {
                Literal::Number(_) => Type::Number,
                Literal::Quantity(q) => q.unit.ty(),
                Literal::Bool(_) => Type::Bool,
                Literal::String(_) => Type::String,
            }),
            ExprKind::Name(id) => {
                if scope.bindings.contains(&id.name) {
                    return T::Ty(Type::Object);
                }
                if let Some(p) = self.params.get(&id.name) {
                    let ty = p.ty.clone();
                    self.used.insert(id.name.clone());
                    facts.params.insert(id.name.clone());
                    return T::Ty(ty);
                }
                if id.name == "context" {
                    return T::Context;
                }
                let mut cands: Vec<String> = scope.bindings.clone();
                cands.extend(self.params.keys().cloned());
                cands.push("context".into());
                let sugg =
                    did_you_mean(&id.name, cands.iter().map(String::as_str)).map(str::to_string);
                let help = match sugg {
                    Some(s) => format!("did you mean `{s}`?"),
                    None if schema::object_field(&id.name).is_some()
                        && !scope.bindings.is_empty() =>
                    {
                        format!(
                            "`{}` is a record field; write `{}.{}`",
                            id.name, scope.bindings[0], id.name
                        )
                    }
                    None => "names are `match` bindings, parameters, or `context`".into(),
                };
                let d = self
                    .diag(
                        Code::UnknownName,
                        id.span,
                        format!("unknown name `{}`", id.name),
                    )
                    .label("not found")
                    .help(help);
                self.emit(d);
                T::Err
            }
            ExprKind::Field { base, field } => {
                let bt = self.expr(base, scope, facts, horizon, in_set);
                match bt {
                    T::Err => T::Err,
                    T::Context => match schema::context_field(&field.name) {
                        Some(t) => T::Ty(t),
                        None => {
                            let sugg = did_you_mean(
                                &field.name,
                                schema::CONTEXT_FIELDS.iter().map(|(n, _)| *n),
                            );
                            let d = self
                                .diag(
                                    Code::UnknownContextField,
                                    field.span,
                                    format!("unknown field `{}` on `context`", field.name),
                                )
                                .help(match sugg {
                                    Some(s) => format!("did you mean `{s}`?"),
                                    None => format!(
                                        "context fields are {}",
                                        schema::CONTEXT_FIELDS
                                            .iter()
                                            .map(|(n, _)| format!("`{n}`"))
                                            .collect::<Vec<_>>()
                                            .join(", ")
                                    ),
                                });
                            self.emit(d);
                            T::Err
                        }
                    },
                    T::Ty(Type::Object) => match schema::object_field(&field.name) {
                        Some(t) => T::Ty(t),
                        None => {
                            let names = schema::OBJECT_FIELDS
                                .iter()
                                .chain(schema::OBJECT_LIST_FIELDS.iter())
                                .map(|(n, _)| *n);
                            let sugg = did_you_mean(&field.name, names);
                            let d = self
                                .diag(
                                    Code::UnknownField,
                                    field.span,
                                    format!("unknown field `{}` on `object`", field.name),
                                )
                                .label("no such field")
                                .help(match sugg {
                                    Some(s) => format!("did you mean `{s}`?"),
                                    None => "see the record fields in docs/language.md".into(),
                                });
                            self.emit(d);
                            T::Err
                        }
                    },
                    T::Ty(t) => {
                        let d = self
                            .diag(
                                Code::NotAnObject,
                                base.span,
                                format!("`.{}` needs an object or `context`, but this is {}", field.name, a_type(&t)),
                            )
                            .help("fields are read from `match` bindings (`o.speed_mps`) or `context`");
                        self.emit(d);
                        T::Err
                    }
                }
            }
            ExprKind::Index { base, index } => {
                let bt = self.expr(base, scope, facts, horizon, in_set);
                let it = self.expr(index, scope, facts, horizon, in_set);
                let elem = match bt {
                    T::Ty(Type::List(el)) => Some(*el),
                    T::Err => None,
                    T::Ty(t) => {
                        let d = self
                            .diag(
                                Code::BadIndex,
                                base.span,
                                format!("cannot index {}", a_type(&t)),
                            )
                            .help("only lists such as `o.u` and `o.bbox` can be indexed");
                        self.emit(d);
                        None
                    }
                    T::Context => {
                        let d = self
                            .diag(Code::BadIndex, base.span, "cannot index `context`")
                            .help("read a field instead: `context.weather`");
                        self.emit(d);
                        None
                    }
                };
                match it {
                    T::Ty(Type::Number) => {
                        if let Some(Value::Number(v)) =
                            self.is_const(index).then(|| self.eval(index)).flatten()
                        {
                            if v < 0.0 || v.fract() != 0.0 {
                                let d = self
                                    .diag(
                                        Code::BadIndex,
                                        index.span,
                                        format!("index `{v}` is not a whole number ≥ 0"),
                                    )
                                    .help(
                                        "lists are indexed from 0: `o.u[0]` is the first element",
                                    );
                                self.emit(d);
                                return T::Err;
                            }
                        }
                    }
                    T::Ty(t) => {
                        let d = self
                            .diag(
                                Code::BadIndex,
                                index.span,
                                format!("an index must be a number, but this is {}", a_type(&t)),
                            )
                            .help("lists are indexed from 0: `o.u[0]`");
                        self.emit(d);
                        return T::Err;
                    }
                    _ => return T::Err,
                }
                elem.map(T::Ty).unwrap_or(T::Err)
            }
            ExprKind::List(items) => {
                let mut el: Option<Type> = None;
                for i in items {
                    if let T::Ty(t) = self.expr(i, scope, facts, horizon, in_set) {
                        match &el {
                            None => el = Some(t),
                            Some(prev) if compatible(prev, &t) => {}
                            Some(prev) => {
                                let d = self
                                    .diag(
                                        Code::TypeMismatch,
                                        i.span,
                                        format!("list elements must have one type: this is {}, the first is {}", a_type(&t), a_type(prev)),
                                    )
                                    .help("write every element in the same kind of unit");
                                self.emit(d);
                                return T::Err;
                            }
                        }
                    }
                }
                T::Ty(Type::List(Box::new(el.unwrap_or(Type::Number))))
            }
            ExprKind::Unary { op, operand } => {
                let t = self.expr(operand, scope, facts, horizon, in_set);
                match (op, t) {
                    (_, T::Err) => T::Err,
                    (UnaryOp::Not, t) => {
                        self.want_bool(&t, operand, "the operand of `not`");
                        T::Ty(Type::Bool)
                    }
                    (UnaryOp::Neg, T::Ty(t)) if is_numeric(&t) => T::Ty(t),
                    (UnaryOp::Neg, t) => {
                        let n = match &t {
                            T::Ty(t) => a_type(t),
                            _ => "`context`".into(),
                        };
                        let d = self
                            .diag(Code::TypeMismatch, e.span, format!("cannot negate {n}"))
                            .help("`-` applies to numbers and quantities");
                        self.emit(d);
                        T::Err
                    }
                }
            }
            ExprKind::Binary { op, lhs, rhs } => {
                let a = self.expr(lhs, scope, facts, horizon, in_set);
                let b = self.expr(rhs, scope, facts, horizon, in_set);
                let t = self.binary(*op, a, b, lhs, rhs, e.span);
                if t != T::Err && matches!(op, BinaryOp::Eq | BinaryOp::Ne | BinaryOp::In) {
                    self.context_constants(lhs, rhs, scope);
                    if *op != BinaryOp::In {
                        self.context_constants(rhs, lhs, scope);
                    }
                }
                t
            }
            ExprKind::Call { func, args } => {
                self.call(func, args, scope, facts, horizon, in_set, e.span)
            }
            ExprKind::Temporal { op, window, body } => {
                let name = match op {
                    TemporalOp::For => "`for`",
                    TemporalOp::Within => "`within`",
                    _ => "`for ... at least`",
                };
                if in_set {
                    self.temporal_in_set(e.span, name);
                    return T::Err;
                }
                let w = match window {
                    None => {
                        self.unbounded(e.span, name);
                        None
                    }
                    Some(w) => self.window(w, name, facts),
                };
                if let TemporalOp::ForAtLeast { min } = op {
                    self.fraction(min, facts);
                }
                let mut inner_h = (0.0, 0.0);
                let t = self.expr(body, scope, facts, &mut inner_h, in_set);
                self.want_bool(&t, body, &format!("the body of {name}"));
                if let Some((w, wmax)) = w {
                    horizon.0 = horizon.0.max(w + inner_h.0);
                    horizon.1 = horizon.1.max(wmax + inner_h.1);
                } else {
                    return T::Err;
                }
                T::Ty(Type::Bool)
            }
            ExprKind::Edge { kind, body } => {
                let name = match kind {
                    EdgeKind::Rising => "`rising`",
                    _ => "`falling`",
                };
                if in_set {
                    self.temporal_in_set(e.span, name);
                    return T::Err;
                }
                facts.previous_frame = true;
                let t = self.expr(body, scope, facts, horizon, in_set);
                self.want_bool(&t, body, &format!("the argument of {name}"));
                T::Ty(Type::Bool)
            }
            ExprKind::Quantifier { kind, set } => {
                self.object_set(set, scope, facts, horizon, in_set);
                match kind {
                    QuantifierKind::Count => T::Ty(Type::Number),
                    QuantifierKind::Objects => {
                        let d = self
                            .diag(
                                Code::BadSetUse,
                                e.span,
                                "`objects(...)` is a list of object ids for an event field",
                            )
                            .label("not an event field")
                            .help("in a condition, count the set with `count(...)` or test it with `exists(...)`");
                        self.emit(d);
                        T::Err
                    }
                    _ => T::Ty(Type::Bool),
                }
            }
            ExprKind::SetAggregate { func, value, set } => {
                self.object_set(set, scope, facts, horizon, in_set);
                scope.bindings.push(set.binding.name.clone());
                let t = self.expr(value, scope, facts, horizon, true);
                scope.bindings.pop();
                self.numeric_agg(*func, t, value)
            }
            ExprKind::WindowAggregate {
                func,
                value,
                window,
            } => {
                let name = format!("`{}(... over ...)`", func.name());
                if in_set {
                    self.temporal_in_set(e.span, &name);
                    return T::Err;
                }
                let w = match window {
                    None => {
                        self.unbounded(e.span, &name);
                        None
                    }
                    Some(w) => self.window(w, &name, facts),
                };
                let mut inner_h = (0.0, 0.0);
                let t = self.expr(value, scope, facts, &mut inner_h, in_set);
                if let Some((w, wmax)) = w {
                    horizon.0 = horizon.0.max(w + inner_h.0);
                    horizon.1 = horizon.1.max(wmax + inner_h.1);
                }
                if *func == AggFunc::Count {
                    self.want_bool(&t, value, "the value counted by `count(... over ...)`");
                    return T::Ty(Type::Number);
                }
                self.numeric_agg(*func, t, value)
            }
            ExprKind::Combinator { kind, items } => {
                let name = match kind {
                    CombinatorKind::AllOf => "all_of",
                    CombinatorKind::AnyOf => "any_of",
                    _ => "k_of",
                };
                for i in items {
                    let t = self.expr(i, scope, facts, horizon, in_set);
                    self.want_bool(&t, i, &format!("each item of `{name}`"));
                }
                if let CombinatorKind::KOf(k) = kind {
                    let ok = if self.is_const(k) {
                        let ty = self.const_type(k);
                        self.note_params(k, facts);
                        match (ty, self.eval(k)) {
                            (Some(Type::Number), Some(Value::Number(v))) => {
                                v.fract() == 0.0 && v >= 1.0 && v <= items.len() as f64
                            }
                            _ => false,
                        }
                    } else {
                        false
                    };
                    if !ok {
                        let d = self
                            .diag(
                                Code::BadK,
                                k.span,
                                format!(
                                    "`k_of(k)` needs a constant whole number k from 1 to {}",
                                    items.len()
                                ),
                            )
                            .label("bad k")
                            .help(format!("this `k_of` has {} items", items.len()));
                        self.emit(d);
                    }
                }
                T::Ty(Type::Bool)
            }
            ExprKind::Hysteresis {
                value,
                direction,
                threshold,
                release,
            } => {
                facts.previous_frame = true;
                let v = self.expr(value, scope, facts, horizon, in_set);
                let th = self.expr(threshold, scope, facts, horizon, in_set);
                let rl = self.expr(release, scope, facts, horizon, in_set);
                let (T::Ty(v), T::Ty(th), T::Ty(rl)) = (v, th, rl) else {
                    return T::Err;
                };
                if !is_numeric(&v) {
                    let d = self
                        .diag(
                            Code::TypeMismatch,
                            value.span,
                            format!(
                                "hysteresis needs a number or quantity, but this is {}",
                                a_type(&v)
                            ),
                        )
                        .help("write `VALUE above T release R` with a numeric VALUE");
                    self.emit(d);
                    return T::Err;
                }
                for (x, ex) in [(&th, threshold), (&rl, release)] {
                    if !compatible(&v, x) {
                        let d = self
                            .diag(
                                Code::TypeMismatch,
                                ex.span,
                                format!("cannot compare {} with {}", a_type(&v), a_type(x)),
                            )
                            .help(format!("write the threshold in {}", unit_hint(&v)));
                        self.emit(d);
                        return T::Err;
                    }
                }
                if self.is_const(threshold) && self.is_const(release) {
                    if let (Some(Value::Number(t)), Some(Value::Number(r))) =
                        (self.eval(threshold), self.eval(release))
                    {
                        let bad = match direction {
                            HysteresisDir::Above => r > t,
                            _ => r < t,
                        };
                        if bad {
                            let (side, rel) = match direction {
                                HysteresisDir::Above => ("above", "at or below"),
                                _ => ("below", "at or above"),
                            };
                            let d = self
                                .diag(
                                    Code::BadHysteresis,
                                    release.span,
                                    format!(
                                        "with `{side}`, the release must be {rel} the threshold"
                                    ),
                                )
                                .label("wrong side")
                                .help("swap the two values");
                            self.emit(d);
                        }
                    }
                }
                T::Ty(Type::Bool)
            }
        }
    }

    fn temporal_in_set(&mut self, span: Span, name: &str) {
        let d = self
            .diag(
                Code::TemporalInSet,
                span,
                format!("{name} is not allowed inside an object set"),
            )
            .help("history is kept per rule binding; move the temporal condition out of the set, onto a `match` binding");
        self.emit(d);
    }

    fn unbounded(&mut self, span: Span, name: &str) {
        let d = self
            .diag(
                Code::UnboundedLookback,
                span,
                format!("{name} has no window: an unbounded look-back"),
            )
            .label("needs a window")
            .help("give the window length, e.g. `for 3 s { ... }` or `avg(x over 10 s)`");
        self.emit(d);
    }

    fn fraction(&mut self, min: &Expr, facts: &mut RuleFacts) {
        if !self.is_const(min) {
            let d = self
                .diag(
                    Code::NotConstant,
                    min.span,
                    "the `at least` fraction must be a constant",
                )
                .help("write a percentage such as `90 %`");
            self.emit(d);
            return;
        }
        self.note_params(min, facts);
        let ty = self.const_type(min);
        let v = self.eval(min).and_then(|v| v.as_f64());
        let ok = matches!(ty, Some(Type::Number | Type::Percent))
            && v.is_some_and(|v| (0.0..=1.0).contains(&v));
        if !ok {
            let d = self
                .diag(
                    Code::BadFraction,
                    min.span,
                    "the `at least` fraction must be between 0 % and 100 %",
                )
                .label("outside 0..=100 %")
                .help("write a percentage such as `90 %` (or a number from 0 to 1)");
            self.emit(d);
        }
    }

    fn numeric_agg(&mut self, func: AggFunc, t: T, value: &Expr) -> T {
        match t {
            T::Ty(t) if is_numeric(&t) => T::Ty(t),
            T::Err => T::Err,
            other => {
                let n = match &other {
                    T::Ty(t) => a_type(t),
                    _ => "`context`".into(),
                };
                let d = self
                    .diag(
                        Code::NotNumeric,
                        value.span,
                        format!(
                            "`{}` needs numbers or quantities, but this is {n}",
                            func.name()
                        ),
                    )
                    .help("aggregate a numeric field such as `x.speed_mps`");
                self.emit(d);
                T::Err
            }
        }
    }

    fn object_set(
        &mut self,
        set: &ObjectSet,
        scope: &mut Scope,
        facts: &mut RuleFacts,
        horizon: &mut (f64, f64),
        _in_set: bool,
    ) {
        self.classes(&set.classes);
        if scope.bindings.contains(&set.binding.name) {
            self.shadow(&set.binding, "a `match` binding");
        } else if self.params.contains_key(&set.binding.name) {
            self.shadow(&set.binding, "a parameter");
        }
        match &set.scope {
            Scope_::All => {}
            Scope_::Zone(z) | Scope_::Lane(z) => {
                let t = self.expr(z, scope, facts, horizon, true);
                if let T::Ty(t) = t {
                    if t != Type::String {
                        let what = if matches!(set.scope, Scope_::Zone(_)) {
                            "zone"
                        } else {
                            "lane"
                        };
                        let d = self
                            .diag(
                                Code::TypeMismatch,
                                z.span,
                                format!(
                                    "a {what} is named by a string, but this is {}",
                                    a_type(&t)
                                ),
                            )
                            .help(format!(
                                "write `in {what} \"NAME\"` or a string field such as `o.lane`"
                            ));
                        self.emit(d);
                    }
                }
            }
            Scope_::Radius { radius, center } => {
                let rt = self.expr(radius, scope, facts, horizon, true);
                if let T::Ty(t) = rt {
                    if t != Type::Length {
                        let d = self
                            .diag(
                                Code::TypeMismatch,
                                radius.span,
                                format!("the radius must be a length, but this is {}", a_type(&t)),
                            )
                            .help("write it in `m` or `km`, e.g. `within 20 m of o`");
                        self.emit(d);
                    }
                }
                let ct = self.expr(center, scope, facts, horizon, true);
                if let T::Ty(t) = ct {
                    if t != Type::Object {
                        let d = self
                            .diag(
                                Code::ArgType,
                                center.span,
                                format!("the centre must be an object, but this is {}", a_type(&t)),
                            )
                            .help("name a `match` binding, e.g. `within 20 m of o`");
                        self.emit(d);
                    }
                }
            }
        }
        if let Some(c) = &set.condition {
            scope.bindings.push(set.binding.name.clone());
            let mut h = (0.0, 0.0);
            let t = self.expr(c, scope, facts, &mut h, true);
            scope.bindings.pop();
            self.want_bool(&t, c, "the `where` condition");
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn call(
        &mut self,
        func: &Ident,
        args: &[Expr],
        scope: &mut Scope,
        facts: &mut RuleFacts,
        horizon: &mut (f64, f64),
        in_set: bool,
        span: Span,
    ) -> T {
        let types: Vec<T> = args
            .iter()
            .map(|a| self.expr(a, scope, facts, horizon, in_set))
            .collect();
        if matches!(func.name.as_str(), "avg" | "sum") {
            // an aggregate written without its window or set
            let f = &func.name;
            let value = "VALUE";
            let d = self
                .diag(
                    Code::UnboundedLookback,
                    span,
                    format!("`{f}` needs a window `over DURATION` or an object set"),
                )
                .label("no window")
                .help(format!(
                    "`{f}({value} over 5 s)` aggregates the key's frames over a window; \
                     `{f}(VALUE for x: object(...))` the objects of the frame"
                ));
            self.emit(d);
            return T::Err;
        }
        let Some(b) = schema::builtin(&func.name) else {
            let mut names: Vec<&str> = schema::BUILTINS.iter().map(|b| b.name).collect();
            names.extend([
                "count", "exists", "forall", "objects", "avg", "sum", "rising", "falling",
            ]);
            let sugg = did_you_mean(&func.name, names.iter().copied()).filter(|s| *s != func.name);
            let d = self
                .diag(
                    Code::UnknownFunction,
                    func.span,
                    format!("unknown function `{}`", func.name),
                )
                .label("not a built-in")
                .help(match sugg {
                    Some(s) => format!("did you mean `{s}`?"),
                    None => "see the built-in functions in docs/language.md".into(),
                });
            self.emit(d);
            return T::Err;
        };
        let n = args.len();
        let fixed = b.args.len();
        let count_ok = if b.variadic { n >= fixed } else { n == fixed };
        if !count_ok {
            let want = if b.variadic {
                format!("at least {fixed}")
            } else {
                format!("{fixed}")
            };
            let d = self
                .diag(
                    Code::ArgCount,
                    span,
                    format!(
                        "`{}` takes {want} argument{}, got {n}",
                        b.name,
                        if fixed == 1 { "" } else { "s" }
                    ),
                )
                .help(if b.variadic && n == 1 && matches!(b.name, "min" | "max") {
                    // one value: the aggregate over time or over a set was meant
                    format!(
                        "`{0}` of one value over time is `{0}(VALUE over 5 s)`, over the objects \
                         of the frame `{0}(VALUE for x: object(...))`",
                        b.name
                    )
                } else {
                    format!("`{}`: {}", b.name, b.doc)
                });
            self.emit(d);
            return T::Err;
        }
        if types.contains(&T::Err) {
            return T::Err;
        }
        let mut same: Option<Type> = None;
        for (i, (t, a)) in types.iter().zip(args).enumerate() {
            let kind = b
                .args
                .get(i)
                .copied()
                .or(b.args.last().copied())
                .unwrap_or(ArgKind::Same);
            let t = match t {
                T::Ty(t) => t.clone(),
                _ => {
                    let d = self
                        .diag(
                            Code::ArgType,
                            a.span,
                            format!("`context` cannot be passed to `{}`", b.name),
                        )
                        .help("pass one of its fields");
                    self.emit(d);
                    return T::Err;
                }
            };
            let ok = match kind {
                ArgKind::Object => t == Type::Object,
                ArgKind::Is(want) => compatible(want, &t),
                ArgKind::NumberList => matches!(&t, Type::List(e) if dimensionless(e)),
                ArgKind::Same => {
                    if !is_numeric(&t) {
                        let d = self
                            .diag(
                                Code::NotNumeric,
                                a.span,
                                format!(
                                    "`{}` needs numbers or quantities, but this is {}",
                                    b.name,
                                    a_type(&t)
                                ),
                            )
                            .help(format!("`{}`: {}", b.name, b.doc));
                        self.emit(d);
                        return T::Err;
                    }
                    match &same {
                        None => {
                            same = Some(t.clone());
                            true
                        }
                        Some(s) => compatible(s, &t),
                    }
                }
            };
            if !ok {
                let want = match kind {
                    ArgKind::Object => "an object".to_string(),
                    ArgKind::Is(w) => a_type(w),
                    ArgKind::NumberList => "a list of numbers".into(),
                    ArgKind::Same => same.as_ref().map(a_type).unwrap_or_default(),
                };
                let d = self
                    .diag(
                        Code::ArgType,
                        a.span,
                        format!(
                            "argument {} of `{}` must be {want}, but this is {}",
                            i + 1,
                            b.name,
                            a_type(&t)
                        ),
                    )
                    .label(a_type(&t))
                    .help(format!("`{}`: {}", b.name, b.doc));
                self.emit(d);
                return T::Err;
            }
        }
        T::Ty(match b.result {
            ArgKind::Same => same.unwrap_or(Type::Number),
            ArgKind::Is(t) => t.clone(),
            ArgKind::Object => Type::Object,
            ArgKind::NumberList => Type::List(Box::new(Type::Number)),
        })
    }

    fn binary(&mut self, op: BinaryOp, a: T, b: T, lhs: &Expr, rhs: &Expr, span: Span) -> T {
        if a == T::Err || b == T::Err {
            return T::Err;
        }
        if a == T::Context || b == T::Context {
            let which = if a == T::Context { lhs } else { rhs };
            let d = self
                .diag(
                    Code::TypeMismatch,
                    which.span,
                    "`context` cannot be used as a value",
                )
                .help("read one of its fields, e.g. `context.weather`");
            self.emit(d);
            return T::Err;
        }
        let (T::Ty(a), T::Ty(b)) = (a, b) else {
            return T::Err;
        };
        match op {
            BinaryOp::And | BinaryOp::Or => {
                let w = format!("an operand of `{}`", op.symbol());
                self.want_bool(&T::Ty(a), lhs, &w);
                self.want_bool(&T::Ty(b), rhs, &w);
                T::Ty(Type::Bool)
            }
            BinaryOp::Eq | BinaryOp::Ne => {
                if compatible(&a, &b) {
                    T::Ty(Type::Bool)
                } else {
                    self.compare_error(&a, &b, rhs, span);
                    T::Err
                }
            }
            BinaryOp::Lt | BinaryOp::Le | BinaryOp::Gt | BinaryOp::Ge => {
                if !is_numeric(&a) || !is_numeric(&b) {
                    let bad = if is_numeric(&a) { &b } else { &a };
                    let d = self
                        .diag(
                            Code::TypeMismatch,
                            span,
                            format!(
                                "`{}` orders numbers and quantities, not {}",
                                op.symbol(),
                                a_type(bad)
                            ),
                        )
                        .help("use `==` or `!=` for strings, bools and objects");
                    self.emit(d);
                    return T::Err;
                }
                if compatible(&a, &b) {
                    T::Ty(Type::Bool)
                } else {
                    self.compare_error(&a, &b, rhs, span);
                    T::Err
                }
            }
            BinaryOp::In => match &b {
                Type::List(el) if compatible(el, &a) => T::Ty(Type::Bool),
                _ => {
                    let d = self
                        .diag(
                            Code::BadIn,
                            rhs.span,
                            format!("`in` needs a list of {}s on the right, but this is {}", type_name(&a), a_type(&b)),
                        )
                        .help("write the values to test in brackets, e.g. `o.lane in [\"L1\", \"L2\"]`");
                    self.emit(d);
                    T::Err
                }
            },
            _ => match arith(op, &a, &b) {
                Some(t) => T::Ty(t),
                None => {
                    self.arith_error(op, &a, &b, span);
                    T::Err
                }
            },
        }
    }

    fn compare_error(&mut self, a: &Type, b: &Type, rhs: &Expr, span: Span) {
        let help = if is_numeric(a) && is_numeric(b) {
            format!("write the right side in {}", unit_hint(a))
        } else {
            "both sides of a comparison must have the same type".into()
        };
        let d = self
            .diag(
                Code::TypeMismatch,
                span,
                format!("cannot compare {} with {}", a_type(a), a_type(b)),
            )
            .label(format!("{} vs {}", type_name(a), type_name(b)))
            .help(help);
        let _ = rhs;
        self.emit(d);
    }

    // ---- tests ----

    fn test(&mut self, t: &Test, rule_fields: &BTreeMap<String, Vec<String>>) {
        for s in &t.body {
            match s {
                TestStmt::Params(sets, _) => {
                    self.overrides(sets);
                }
                TestStmt::Clock { period, .. } => {
                    if let Some(p) = period {
                        self.test_time(p, "the clock period");
                    }
                }
                TestStmt::Fixture(_) => {}
                TestStmt::Frame(f) => {
                    self.test_time(&f.at, "a frame time");
                    self.frame(f);
                }
                TestStmt::Repeat {
                    every,
                    from,
                    to,
                    frame,
                    ..
                } => {
                    self.test_time(every, "the repeat period");
                    self.test_time(from, "a frame time");
                    self.test_time(to, "a frame time");
                    self.frame(frame);
                }
                TestStmt::Expect(x) => {
                    let Some(fields) = rule_fields.get(&x.rule.name) else {
                        let sugg =
                            did_you_mean(&x.rule.name, rule_fields.keys().map(String::as_str))
                                .map(str::to_string);
                        let d = self
                            .diag(
                                Code::UnknownRule,
                                x.rule.span,
                                format!("no rule named `{}`", x.rule.name),
                            )
                            .help(match sugg {
                                Some(s) => format!("did you mean `{s}`?"),
                                None => {
                                    "expectations name a rule of this file or its includes".into()
                                }
                            });
                        self.emit(d);
                        continue;
                    };
                    match &x.timing {
                        Timing::Any => {}
                        Timing::At { at, tolerance } => {
                            self.test_time(at, "the expected time");
                            if let Some(t) = tolerance {
                                self.test_time(t, "the tolerance");
                            }
                        }
                        Timing::Before(t) | Timing::After(t) => {
                            self.test_time(t, "the expected time")
                        }
                        Timing::Between(a, b) => {
                            self.test_time(a, "the expected time");
                            self.test_time(b, "the expected time");
                        }
                    }
                    if let Some(n) = &x.times {
                        let ok = self.const_type(n) == Some(Type::Number)
                            && self
                                .eval(n)
                                .and_then(|v| v.as_f64())
                                .is_some_and(|v| v >= 0.0 && v.fract() == 0.0);
                        if !ok {
                            let d = self
                                .diag(
                                    Code::BadNumber,
                                    n.span,
                                    "the number of times must be a whole number ≥ 0",
                                )
                                .help("write e.g. `2 times`");
                            self.emit(d);
                        }
                    }
                    let mut seen = BTreeSet::new();
                    for f in &x.with {
                        if !seen.insert(f.name.name.clone()) {
                            let d = self
                                .diag(
                                    Code::DuplicateField,
                                    f.name.span,
                                    format!("field `{}` is written twice", f.name.name),
                                )
                                .help("keep one");
                            self.emit(d);
                        } else if !fields.contains(&f.name.name) {
                            let sugg =
                                did_you_mean(&f.name.name, fields.iter().map(String::as_str))
                                    .map(str::to_string);
                            let d = self
                                .diag(
                                    Code::UnknownRecordField,
                                    f.name.span,
                                    format!(
                                        "rule `{}` emits no field `{}`",
                                        x.rule.name, f.name.name
                                    ),
                                )
                                .help(match sugg {
                                    Some(s) => format!("did you mean `{s}`?"),
                                    None => format!("its event fields are: {}", fields.join(", ")),
                                });
                            self.emit(d);
                        }
                        match &f.value.kind {
                            // the ids of an `objects(...)` field, in order
                            ExprKind::List(items) => {
                                for i in items {
                                    self.const_type(i);
                                }
                            }
                            _ => {
                                self.const_type(&f.value);
                            }
                        }
                    }
                }
            }
        }
    }

    fn test_time(&mut self, e: &Expr, what: &str) {
        let Some(t) = self.const_type(e) else { return };
        if t != Type::Duration {
            let d = self
                .diag(
                    Code::TestTime,
                    e.span,
                    format!("{what} must be a duration, but this is {}", a_type(&t)),
                )
                .help("times in tests are durations from the clock start, e.g. `2 s` or `300 ms`");
            self.emit(d);
        }
    }

    fn frame(&mut self, f: &Frame) {
        for r in &f.objects {
            let mut seen = BTreeSet::new();
            for fi in &r.fields {
                let name = &fi.name.name;
                if !seen.insert(name.clone()) {
                    let d = self
                        .diag(
                            Code::DuplicateField,
                            fi.name.span,
                            format!("field `{name}` is written twice"),
                        )
                        .help("keep one");
                    self.emit(d);
                    continue;
                }
                let want = if name == "ts" || name == "object" {
                    None
                } else {
                    schema::object_field(name)
                };
                let Some(want) = want else {
                    let names = schema::OBJECT_FIELDS
                        .iter()
                        .chain(schema::OBJECT_LIST_FIELDS.iter())
                        .map(|(n, _)| *n)
                        .filter(|n| *n != "ts" && *n != "object");
                    let sugg = did_you_mean(name, names);
                    let help = match (name.as_str(), sugg) {
                        ("ts", _) => "the frame time comes from `at`".to_string(),
                        ("object", _) => "the object id is the string after `object`".to_string(),
                        (_, Some(s)) => format!("did you mean `{s}`?"),
                        _ => "see the record fields in docs/language.md".into(),
                    };
                    let d = self
                        .diag(
                            Code::UnknownRecordField,
                            fi.name.span,
                            format!("`{name}` is not a record field here"),
                        )
                        .help(help);
                    self.emit(d);
                    continue;
                };
                self.record_value(&fi.value, &want, name);
            }
        }
        let mut seen = BTreeSet::new();
        for fi in &f.context {
            let name = &fi.name.name;
            if !seen.insert(name.clone()) {
                let d = self
                    .diag(
                        Code::DuplicateField,
                        fi.name.span,
                        format!("field `{name}` is written twice"),
                    )
                    .help("keep one");
                self.emit(d);
                continue;
            }
            match schema::context_field(name) {
                Some(want) => {
                    self.record_value(&fi.value, &want, name);
                    self.context_value(name, &fi.value);
                }
                None => {
                    let sugg = did_you_mean(name, schema::CONTEXT_FIELDS.iter().map(|(n, _)| *n));
                    let d = self
                        .diag(
                            Code::UnknownRecordField,
                            fi.name.span,
                            format!("`{name}` is not a context field"),
                        )
                        .help(match sugg {
                            Some(s) => format!("did you mean `{s}`?"),
                            None => "see the context fields in docs/language.md".into(),
                        });
                    self.emit(d);
                }
            }
        }
    }

    /// A test's `frames "PATH"` fixtures, relative to the test's file (as `roadctx test` reads
    /// them), must be readable files.
    fn fixtures(&mut self, t: &Test, file: &Path) {
        let dir = file.parent().unwrap_or(Path::new(""));
        for s in &t.body {
            let TestStmt::Fixture(path) = s else {
                continue;
            };
            let resolved = dir.join(&path.value);
            let (why, label) = match std::fs::metadata(&resolved) {
                Ok(m) if m.is_file() => continue,
                Ok(_) => (
                    match crate::fsread::not_regular_kind(&resolved) {
                        Some(kind) => format!("is {kind}, not a regular file"),
                        None => "is not a regular file".to_string(),
                    },
                    "not a regular file",
                ),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    ("does not exist".to_string(), "not found")
                }
                Err(e) => (format!("cannot be read: {e}"), "cannot be read"),
            };
            let d = self
                .diag(
                    Code::FixtureNotFound,
                    path.span,
                    format!("fixture `{}` of test `{}` {why}", path.value, t.name.value),
                )
                .label(label)
                .help(format!(
                    "fixture paths are relative to the rule file; this one resolves to `{}`",
                    resolved.display()
                ));
            self.emit(d);
        }
    }

    /// `context.light == "nigth"`: `field` reads a context field with a closed set of values
    /// (`schema::CONTEXT_VALUES`) and `value` is a string literal (or a list of them) outside it.
    fn context_constants(&mut self, field: &Expr, value: &Expr, scope: &Scope) {
        let ExprKind::Field { base, field: f } = &field.kind else {
            return;
        };
        let ExprKind::Name(b) = &base.kind else {
            return;
        };
        if b.name != "context"
            || scope.bindings.contains(&b.name)
            || self.params.contains_key(&b.name)
        {
            return;
        }
        let items = match &value.kind {
            ExprKind::List(items) => items.iter().collect(),
            _ => vec![value],
        };
        for it in items {
            self.context_value(&f.name, it);
        }
    }

    /// Reports a string literal `e` that `context.FIELD` never takes.
    fn context_value(&mut self, field: &str, e: &Expr) {
        let (Some(allowed), ExprKind::Literal(Literal::String(v))) =
            (schema::context_values(field), &e.kind)
        else {
            return;
        };
        if allowed.contains(&v.as_str()) {
            return;
        }
        let list = allowed
            .iter()
            .map(|a| format!("`{a}`"))
            .collect::<Vec<_>>()
            .join(", ");
        let help = match did_you_mean(v, allowed.iter().copied()) {
            Some(s) => format!("did you mean `{s}`? `{field}` is one of {list}"),
            None => format!("`{field}` is one of {list}"),
        };
        let d = self
            .diag(
                Code::UnknownContextValue,
                e.span,
                format!("`context.{field}` is never `{v}`"),
            )
            .label("not a value of this field")
            .help(help);
        self.emit(d);
    }

    fn record_value(&mut self, e: &Expr, want: &Type, name: &str) {
        if let Type::List(el) = want {
            let ExprKind::List(items) = &e.kind else {
                let d = self
                    .diag(Code::ParamType, e.span, format!("field `{name}` is a list"))
                    .help("write it in brackets, e.g. `[0.9, 0.8, 0.7, 0.6]`");
                self.emit(d);
                return;
            };
            for i in items {
                self.const_value(i, el, &format!("an element of `{name}`"));
            }
            return;
        }
        // a bare number is read in the field's own unit (`speed_mps: 3` is 3 m/s)
        if is_numeric(want) && self.is_const(e) && self.const_type(e) == Some(Type::Number) {
            return;
        }
        self.const_value(e, want, &format!("field `{name}`"));
    }
}

type Scope_ = crate::ast::Scope;

/// The type of `a op b` for arithmetic operators, if defined.
fn arith(op: BinaryOp, a: &Type, b: &Type) -> Option<Type> {
    if !is_numeric(a) || !is_numeric(b) {
        return None;
    }
    match op {
        BinaryOp::Add | BinaryOp::Sub => {
            if a == b {
                Some(a.clone())
            } else if dimensionless(a) && dimensionless(b) {
                Some(Type::Number)
            } else {
                None
            }
        }
        BinaryOp::Mul => match (a, b) {
            (x, y) if dimensionless(x) && dimensionless(y) => {
                Some(if x == y { x.clone() } else { Type::Number })
            }
            (x, y) if dimensionless(x) => Some(y.clone()),
            (x, y) if dimensionless(y) => Some(x.clone()),
            (Type::Speed, Type::Duration) | (Type::Duration, Type::Speed) => Some(Type::Length),
            _ => None,
        },
        BinaryOp::Div => match (a, b) {
            (x, y) if dimensionless(y) => Some(if dimensionless(x) {
                Type::Number
            } else {
                x.clone()
            }),
            (x, y) if x == y => Some(Type::Number),
            (Type::Length, Type::Duration) => Some(Type::Speed),
            (Type::Length, Type::Speed) => Some(Type::Duration),
            _ => None,
        },
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(src: &str) -> CheckedFile {
        match check_str("mem.rules", src) {
            Ok(c) => c,
            Err(d) => panic!("{}", d.render_human(false)),
        }
    }

    fn codes(src: &str) -> Vec<Code> {
        match check_str("mem.rules", src) {
            Ok(c) => c.warnings.items.iter().map(|d| d.code).collect(),
            Err(d) => d.items.iter().map(|d| d.code).collect(),
        }
    }

    #[test]
    fn horizon_adds_nested_windows_and_uses_range_top() {
        let c = ok("param d: duration = 3 s in [1 s, 10 s]\n\
                    rule r { match o: object when for d { within 2 s { o.speed_mps < 1 m/s } } }");
        let h = c.rules[0].horizon;
        assert_eq!(h.seconds, 5.0);
        assert_eq!(h.max_seconds, 12.0);
        assert_eq!(c.rules[0].params_used, vec!["d".to_string()]);
    }

    #[test]
    fn units_compose() {
        ok("rule r { match o: object when o.lateral_offset_m / 2 s > 0.1 m/s and 3 s * o.speed_mps < 10 m }");
        assert_eq!(
            codes("rule r { match o: object when o.speed_mps > 3 m }"),
            vec![Code::TypeMismatch]
        );
        assert_eq!(
            codes("rule r { match o: object when o.speed_mps * o.speed_mps > 3 m }"),
            vec![Code::TypeMismatch]
        );
    }

    #[test]
    fn unused_param_is_a_warning() {
        let c = ok("param x: length = 3 m\nrule r { when true }");
        assert_eq!(c.warnings.items[0].code, Code::UnusedParam);
    }

    #[test]
    fn percent_mixes_with_numbers() {
        ok("rule r { match o: object when o.score >= 60 % and o.u[0] > 0.5 }");
    }
}
