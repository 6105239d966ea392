//! `roadctx lsp`: a Language Server for rule files (JSON-RPC over stdio, `lsp-server` and
//! `lsp-types`), so an editor shows what `roadctx check` says while the author types.
//!
//! - Diagnostics: every open document is checked as `roadctx check` checks it (includes
//!   resolved against its path), on open and on every change; the checker's codes, spans,
//!   labels and help.
//! - Hover: a parameter's declaration as written (type, default, range) and the rules that
//!   read it; a rule's title, severity and horizon; a built-in function's signature and
//!   doc; a record or context field's type; a context field's values.
//! - Completion: record fields after `o.`, context fields after `context.`, context values
//!   inside the string compared with one, else parameters, built-ins, classes and keywords.
//! - Go to definition and find references for parameters and rules (whole words outside
//!   comments and strings, in the document and the files it includes).
//! - Formatting through `roadctx fmt`'s printer; code actions for the checker's
//!   "did you mean" fixes.
//!
//! Positions are UTF-16 code units, as the protocol's default says.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use lsp_server::{Connection, Message, Notification, Request, RequestId, Response};
use lsp_types as lt;
use roadctx_grammar::ast::{Item, Span};
use roadctx_grammar::{schema, CheckedFile, Diagnostics, Level};

/// One open document.
struct Doc {
    text: String,
    /// The path it is checked under (includes resolve against it).
    path: PathBuf,
    /// The last text that passed the checker, checked (hover, definitions).
    checked: Option<CheckedFile>,
}

/// The server's state: the open documents.
#[derive(Default)]
pub struct Server {
    docs: HashMap<String, Doc>,
}

/// Runs the server on stdin/stdout until the client says `exit`.
pub fn run_stdio() -> anyhow::Result<()> {
    let (conn, io) = Connection::stdio();
    let caps = serde_json::to_value(capabilities())?;
    conn.initialize(caps)?;
    let mut server = Server::default();
    server.serve(&conn)?;
    drop(conn);
    io.join()?;
    Ok(())
}

/// What the server can do.
pub fn capabilities() -> lt::ServerCapabilities {
    lt::ServerCapabilities {
        text_document_sync: Some(lt::TextDocumentSyncCapability::Kind(
            lt::TextDocumentSyncKind::FULL,
        )),
        hover_provider: Some(lt::HoverProviderCapability::Simple(true)),
        completion_provider: Some(lt::CompletionOptions {
            trigger_characters: Some(vec![".".into(), "\"".into()]),
            ..Default::default()
        }),
        definition_provider: Some(lt::OneOf::Left(true)),
        references_provider: Some(lt::OneOf::Left(true)),
        document_formatting_provider: Some(lt::OneOf::Left(true)),
        code_action_provider: Some(lt::CodeActionProviderCapability::Simple(true)),
        ..Default::default()
    }
}

impl Server {
    /// Handles messages until `shutdown` (then `exit`).
    pub fn serve(&mut self, conn: &Connection) -> anyhow::Result<()> {
        for msg in &conn.receiver {
            match msg {
                Message::Request(req) => {
                    if conn.handle_shutdown(&req)? {
                        return Ok(());
                    }
                    let resp = self.request(req);
                    conn.sender.send(Message::Response(resp))?;
                }
                Message::Notification(n) => {
                    for out in self.notification(n) {
                        conn.sender.send(Message::Notification(out))?;
                    }
                }
                Message::Response(_) => {}
            }
        }
        Ok(())
    }

    fn request(&mut self, req: Request) -> Response {
        let id = req.id.clone();
        let result = match req.method.as_str() {
            "textDocument/hover" => {
                self.with_pos(&req, |s, d, off| serde_json::to_value(s.hover(d, off)).ok())
            }
            "textDocument/completion" => self.with_pos(&req, |s, d, off| {
                serde_json::to_value(s.completion(d, off)).ok()
            }),
            "textDocument/definition" => self.with_pos(&req, |s, d, off| {
                serde_json::to_value(s.definition(d, off)).ok()
            }),
            "textDocument/references" => self.with_pos(&req, |s, d, off| {
                serde_json::to_value(s.references(d, off)).ok()
            }),
            "textDocument/formatting" => {
                match serde_json::from_value::<lt::DocumentFormattingParams>(req.params) {
                    Ok(p) => Ok(self
                        .docs
                        .get(p.text_document.uri.as_str())
                        .and_then(|d| serde_json::to_value(format(d)).ok())),
                    Err(e) => Err(e.to_string()),
                }
            }
            "textDocument/codeAction" => {
                match serde_json::from_value::<lt::CodeActionParams>(req.params) {
                    Ok(p) => Ok(self
                        .docs
                        .get(p.text_document.uri.as_str())
                        .and_then(|d| serde_json::to_value(code_actions(d, &p)).ok())),
                    Err(e) => Err(e.to_string()),
                }
            }
            m => {
                return Response::new_err(
                    id,
                    lsp_server::ErrorCode::MethodNotFound as i32,
                    format!("`{m}` is not supported"),
                )
            }
        };
        match result {
            Ok(v) => Response::new_ok(id, v.unwrap_or(serde_json::Value::Null)),
            Err(e) => bad_params(id, e),
        }
    }

    /// Runs `f` on the document and byte offset a position request names.
    fn with_pos(
        &self,
        req: &Request,
        f: impl Fn(&Self, &Doc, usize) -> Option<serde_json::Value>,
    ) -> Result<Option<serde_json::Value>, String> {
        let p: lt::TextDocumentPositionParams = serde_json::from_value(req.params.clone())
            .map_err(|e| format!("not a text document position: {e}"))?;
        let Some(doc) = self.docs.get(p.text_document.uri.as_str()) else {
            return Ok(None);
        };
        let off = offset_of(&doc.text, p.position);
        Ok(f(self, doc, off))
    }

    fn notification(&mut self, n: Notification) -> Vec<Notification> {
        let uri_text = match n.method.as_str() {
            "textDocument/didOpen" => {
                let Ok(p) = serde_json::from_value::<lt::DidOpenTextDocumentParams>(n.params)
                else {
                    return Vec::new();
                };
                let uri = p.text_document.uri;
                self.docs.insert(
                    uri.as_str().to_string(),
                    Doc {
                        text: p.text_document.text,
                        path: uri_path(&uri),
                        checked: None,
                    },
                );
                uri
            }
            "textDocument/didChange" => {
                let Ok(p) = serde_json::from_value::<lt::DidChangeTextDocumentParams>(n.params)
                else {
                    return Vec::new();
                };
                let uri = p.text_document.uri;
                let Some(doc) = self.docs.get_mut(uri.as_str()) else {
                    return Vec::new();
                };
                // full sync: the last change is the whole text
                if let Some(c) = p.content_changes.into_iter().last() {
                    doc.text = c.text;
                }
                uri
            }
            "textDocument/didClose" => {
                if let Ok(p) = serde_json::from_value::<lt::DidCloseTextDocumentParams>(n.params) {
                    self.docs.remove(p.text_document.uri.as_str());
                    return vec![publish(p.text_document.uri, Vec::new())];
                }
                return Vec::new();
            }
            _ => return Vec::new(),
        };
        let Some(doc) = self.docs.get_mut(uri_text.as_str()) else {
            return Vec::new();
        };
        let diags = check(doc);
        vec![publish(uri_text, diags)]
    }

    fn hover(&self, doc: &Doc, off: usize) -> Option<lt::Hover> {
        let (word, span) = word_at(&doc.text, off)?;
        let before = doc.text[..span.start].trim_end();
        let md = if let Some(var) = before.strip_suffix('.').map(str::trim_end) {
            let var = trailing_word(var);
            if var == "context" {
                let ty = schema::context_field(word)?;
                let values = schema::context_values(word)
                    .map(|v| format!("\n\nvalues: {}", quoted(v)))
                    .unwrap_or_default();
                format!("`context.{word}`: {ty:?}{values}")
            } else if let Some(ty) = schema::object_field(word) {
                format!("`{var}.{word}`: {ty:?} (record field)")
            } else {
                let ty = schema::OBJECT_LIST_FIELDS
                    .iter()
                    .find(|(n, _)| *n == word)
                    .map(|(_, t)| t)?;
                format!("`{var}.{word}[i]`: list of {ty:?} (record field)")
            }
        } else if let Some(md) = self.describe_name(doc, word) {
            md
        } else if let Some(b) = schema::builtin(word) {
            format!("`{}`\n\n{}", signature(b), b.doc)
        } else if schema::CLASSES.contains(&word) || schema::expand_class(word).is_some() {
            match schema::expand_class(word) {
                Some(v) if v.len() > 1 => format!("class group `{word}`: {}", quoted(&v)),
                _ => format!("object class `{word}`"),
            }
        } else {
            keyword_doc(word)?.to_string()
        };
        Some(lt::Hover {
            contents: lt::HoverContents::Markup(lt::MarkupContent {
                kind: lt::MarkupKind::Markdown,
                value: md,
            }),
            range: Some(range_of(&doc.text, span)),
        })
    }

    /// A parameter or rule of the document (or its includes) named `word`, described.
    fn describe_name(&self, doc: &Doc, word: &str) -> Option<String> {
        let c = doc.checked.as_ref()?;
        if c.params.contains_key(word) {
            let decl = param_decl(doc, c, word).unwrap_or_default();
            let users: Vec<&str> = c
                .rules
                .iter()
                .filter(|r| r.params_used.iter().any(|u| u == word))
                .map(|r| r.rule.name.name.as_str())
                .collect();
            let used = if users.is_empty() {
                "no rule reads it".to_string()
            } else {
                format!("read by {}", quoted(&users))
            };
            return Some(format!("```\n{}\n```\nparameter; {used}", decl.trim()));
        }
        let r = c.rules.iter().find(|r| r.rule.name.name == word)?;
        let mut md = format!("rule `{word}`");
        if let Some(t) = &r.rule.meta.title {
            md.push_str(&format!(": {}", t.value));
        }
        if let Some(s) = &r.rule.meta.severity {
            md.push_str(&format!("\n\nseverity {:?}", s.value).to_lowercase());
        }
        md.push_str(&format!(
            "\n\nlooks back {} s (at most {} s with its parameters' ranges)",
            trim_num(r.horizon.seconds),
            trim_num(r.horizon.max_seconds)
        ));
        Some(md)
    }

    fn completion(&self, doc: &Doc, off: usize) -> lt::CompletionResponse {
        let text = &doc.text[..off.min(doc.text.len())];
        let item = |label: &str, kind, detail: String| lt::CompletionItem {
            label: label.to_string(),
            kind: Some(kind),
            detail: Some(detail),
            ..Default::default()
        };
        // inside the string of `context.FIELD == "`
        if let Some(field) = context_string_field(text) {
            let values = schema::context_values(&field).unwrap_or(&[]);
            return lt::CompletionResponse::Array(
                values
                    .iter()
                    .map(|v| item(v, lt::CompletionItemKind::VALUE, format!("context.{field}")))
                    .collect(),
            );
        }
        let head = text.trim_end_matches(is_ident_char);
        if let Some(var) = head.strip_suffix('.') {
            let var = trailing_word(var);
            let out = if var == "context" {
                schema::CONTEXT_FIELDS
                    .iter()
                    .map(|(n, t)| item(n, lt::CompletionItemKind::FIELD, format!("{t:?}")))
                    .collect()
            } else {
                schema::OBJECT_FIELDS
                    .iter()
                    .chain(schema::OBJECT_LIST_FIELDS.iter())
                    .map(|(n, t)| item(n, lt::CompletionItemKind::FIELD, format!("{t:?}")))
                    .collect()
            };
            return lt::CompletionResponse::Array(out);
        }
        let mut out = Vec::new();
        if let Some(c) = &doc.checked {
            for n in c.params.keys() {
                let decl = param_decl(doc, c, n).unwrap_or_default();
                out.push(item(
                    n,
                    lt::CompletionItemKind::CONSTANT,
                    decl.trim().to_string(),
                ));
            }
        }
        for b in schema::BUILTINS {
            out.push(item(b.name, lt::CompletionItemKind::FUNCTION, signature(b)));
        }
        for c in schema::CLASSES {
            out.push(item(c, lt::CompletionItemKind::ENUM_MEMBER, "class".into()));
        }
        for (g, _) in schema::CLASS_GROUPS {
            out.push(item(
                g,
                lt::CompletionItemKind::ENUM_MEMBER,
                "class group".into(),
            ));
        }
        for k in KEYWORDS {
            out.push(item(k.0, lt::CompletionItemKind::KEYWORD, k.1.into()));
        }
        lt::CompletionResponse::Array(out)
    }

    /// Where the parameter or rule under the cursor is declared.
    fn definition(&self, doc: &Doc, off: usize) -> Option<lt::GotoDefinitionResponse> {
        let (word, _) = word_at(&doc.text, off)?;
        let c = doc.checked.as_ref()?;
        let (file, span) = declaration(c, word)?;
        let loc = location(doc, c, &file, span)?;
        Some(lt::GotoDefinitionResponse::Scalar(loc))
    }

    /// Every use of the parameter or rule under the cursor, its declaration included.
    fn references(&self, doc: &Doc, off: usize) -> Option<Vec<lt::Location>> {
        let (word, _) = word_at(&doc.text, off)?;
        let c = doc.checked.as_ref()?;
        declaration(c, word)?;
        let mut out = Vec::new();
        for f in &c.files {
            let Some(src) = file_source(doc, c, &f.name) else {
                continue;
            };
            for span in word_uses(&src, word) {
                if let Some(loc) = location(doc, c, &f.name, span) {
                    out.push(loc);
                }
            }
        }
        Some(out)
    }
}

/// Checks the document (as `roadctx check` does), keeps a passing result for hover and
/// definitions, and returns its diagnostics in the document.
fn check(doc: &mut Doc) -> Vec<lt::Diagnostic> {
    let name = doc.path.display().to_string();
    let diags = match roadctx_grammar::check_str(&name, &doc.text) {
        Ok(c) => {
            let w = c.warnings.clone();
            doc.checked = Some(c);
            w
        }
        Err(d) => d,
    };
    to_lsp(&doc.text, &name, &diags)
}

fn to_lsp(text: &str, name: &str, diags: &Diagnostics) -> Vec<lt::Diagnostic> {
    diags
        .items
        .iter()
        .filter(|d| d.file == name)
        .map(|d| {
            let mut message = d.message.clone();
            if let Some(l) = &d.label {
                message.push_str(&format!(" ({l})"));
            }
            if let Some(h) = &d.help {
                message.push_str(&format!("\nhelp: {h}"));
            }
            lt::Diagnostic {
                range: range_of(text, d.span),
                severity: Some(match d.level {
                    Level::Error => lt::DiagnosticSeverity::ERROR,
                    Level::Warning => lt::DiagnosticSeverity::WARNING,
                }),
                code: Some(lt::NumberOrString::String(d.code.as_str().to_string())),
                source: Some("roadctx".into()),
                message,
                ..Default::default()
            }
        })
        .collect()
}

fn publish(uri: lt::Uri, diagnostics: Vec<lt::Diagnostic>) -> Notification {
    Notification::new(
        "textDocument/publishDiagnostics".into(),
        lt::PublishDiagnosticsParams {
            uri,
            diagnostics,
            version: None,
        },
    )
}

fn bad_params(id: RequestId, e: String) -> Response {
    Response::new_err(id, lsp_server::ErrorCode::InvalidParams as i32, e)
}

/// The whole document formatted as `roadctx fmt` formats it (nothing when it does not parse).
fn format(doc: &Doc) -> Option<Vec<lt::TextEdit>> {
    let name = doc.path.display().to_string();
    let out = roadctx_grammar::format_str(&name, &doc.text).ok()?;
    if out == doc.text {
        return Some(Vec::new());
    }
    Some(vec![lt::TextEdit {
        range: range_of(
            &doc.text,
            Span {
                start: 0,
                end: doc.text.len(),
            },
        ),
        new_text: out,
    }])
}

/// Quick fixes: a diagnostic saying "did you mean `X`?" replaces its range with `X`.
// `WorkspaceEdit::changes` is keyed by `Uri`, whose parsed form caches in a `Cell`; the key
// is never changed while in the map.
#[allow(clippy::mutable_key_type)]
fn code_actions(doc: &Doc, p: &lt::CodeActionParams) -> Vec<lt::CodeActionOrCommand> {
    let mut out = Vec::new();
    for d in &p.context.diagnostics {
        let Some(fix) = suggestion(&d.message) else {
            continue;
        };
        let start = offset_of(&doc.text, d.range.start);
        let end = offset_of(&doc.text, d.range.end);
        let Some(old) = doc.text.get(start..end) else {
            continue;
        };
        // replace the misspelt word of the range (its last word: `o.sped` → `sped`)
        let (range, new_text) = match old.rfind(|c: char| !is_ident_char(c)) {
            Some(i) if !fix.contains('.') => (
                range_of(
                    &doc.text,
                    Span {
                        start: start + i + 1,
                        end,
                    },
                ),
                fix.clone(),
            ),
            _ => (d.range, fix.clone()),
        };
        let mut changes = HashMap::new();
        changes.insert(
            p.text_document.uri.clone(),
            vec![lt::TextEdit { range, new_text }],
        );
        out.push(lt::CodeActionOrCommand::CodeAction(lt::CodeAction {
            title: format!("replace with `{fix}`"),
            kind: Some(lt::CodeActionKind::QUICKFIX),
            diagnostics: Some(vec![d.clone()]),
            edit: Some(lt::WorkspaceEdit {
                changes: Some(changes),
                ..Default::default()
            }),
            is_preferred: Some(true),
            ..Default::default()
        }));
    }
    out
}

/// `X` of a message's "did you mean `X`?".
fn suggestion(message: &str) -> Option<String> {
    let rest = &message[message.find("did you mean `")? + "did you mean `".len()..];
    let end = rest.find('`')?;
    Some(rest[..end].to_string()).filter(|s| !s.is_empty())
}

/// The declaration of a parameter or rule: its file and span.
fn declaration(c: &CheckedFile, word: &str) -> Option<(String, Span)> {
    if let Some(p) = c.params.get(word) {
        let span = c
            .files
            .iter()
            .find(|f| f.name == p.file)
            .and_then(|f| {
                f.items.iter().find_map(|i| match i {
                    Item::Param(q) if q.name.name == word => Some(q.name.span),
                    _ => None,
                })
            })
            .unwrap_or(p.span);
        return Some((p.file.clone(), span));
    }
    let r = c.rules.iter().find(|r| r.rule.name.name == word)?;
    Some((r.file.clone(), r.rule.name.span))
}

/// The text of file `name` of a checked set: the open document itself, or an include read
/// from disk.
fn file_source(doc: &Doc, _c: &CheckedFile, name: &str) -> Option<String> {
    if Path::new(name) == doc.path {
        return Some(doc.text.clone());
    }
    roadctx_grammar::fsread::read_text(Path::new(name), 8 << 20).ok()
}

/// The declaration of parameter `name` as written (`param limit: speed = 50 km/h in …`).
fn param_decl(doc: &Doc, c: &CheckedFile, name: &str) -> Option<String> {
    let p = c.params.get(name)?;
    let f = c.files.iter().find(|f| f.name == p.file)?;
    let span = f.items.iter().find_map(|i| match i {
        Item::Param(q) if q.name.name == name => Some(q.span),
        _ => None,
    })?;
    let src = file_source(doc, c, &p.file)?;
    src.get(span.start..span.end).map(str::to_string)
}

fn location(doc: &Doc, c: &CheckedFile, file: &str, span: Span) -> Option<lt::Location> {
    let src = file_source(doc, c, file)?;
    let uri: lt::Uri = format!("file://{}", encode_path(Path::new(file)))
        .parse()
        .ok()?;
    Some(lt::Location {
        uri,
        range: range_of(&src, span),
    })
}

/// Every whole-word use of `word` outside comments and strings.
fn word_uses(src: &str, word: &str) -> Vec<Span> {
    let b = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' && b[i] != b'\n' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let s = i;
                while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                    i += 1;
                }
                // a field after `.` is a record field, not the parameter
                let field = s > 0 && b[s - 1] == b'.';
                if &src[s..i] == word && !field {
                    out.push(Span { start: s, end: i });
                }
            }
            _ => i += 1,
        }
    }
    out
}

fn is_ident_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The identifier around byte `off`, with its span.
fn word_at(text: &str, off: usize) -> Option<(&str, Span)> {
    let off = off.min(text.len());
    let start = text[..off]
        .rfind(|c: char| !is_ident_char(c))
        .map_or(0, |i| i + 1);
    let end = text[off..]
        .find(|c: char| !is_ident_char(c))
        .map_or(text.len(), |i| off + i);
    let w = &text[start..end];
    (!w.is_empty() && !w.starts_with(|c: char| c.is_ascii_digit()))
        .then_some((w, Span { start, end }))
}

/// The identifier `text` ends with.
fn trailing_word(text: &str) -> &str {
    let start = text.rfind(|c: char| !is_ident_char(c)).map_or(0, |i| i + 1);
    &text[start..]
}

/// `FIELD` when `text` ends inside the string of `context.FIELD == "…` (or `!=`).
fn context_string_field(text: &str) -> Option<String> {
    let line = text.rsplit('\n').next()?;
    let q = line.rfind('"')?;
    // an odd number of quotes on the line: inside a string
    if line.matches('"').count() % 2 == 0 {
        return None;
    }
    let before = line[..q].trim_end();
    let before = before
        .strip_suffix("==")
        .or_else(|| before.strip_suffix("!="))?
        .trim_end();
    let field = trailing_word(before);
    let rest = before[..before.len() - field.len()].trim_end();
    rest.strip_suffix('.')
        .filter(|r| trailing_word(r) == "context")
        .map(|_| field.to_string())
}

fn quoted<S: AsRef<str>>(v: &[S]) -> String {
    v.iter()
        .map(|s| format!("`{}`", s.as_ref()))
        .collect::<Vec<_>>()
        .join(", ")
}

fn trim_num(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn signature(b: &schema::Builtin) -> String {
    let kind = |k: &schema::ArgKind| match k {
        schema::ArgKind::Object => "object".to_string(),
        schema::ArgKind::Same => "T".to_string(),
        schema::ArgKind::Is(t) => format!("{t:?}").to_lowercase(),
        schema::ArgKind::NumberList => "[number]".to_string(),
    };
    let mut args: Vec<String> = b.args.iter().map(kind).collect();
    if b.variadic {
        args.push("…".into());
    }
    format!("{}({}) -> {}", b.name, args.join(", "), kind(&b.result))
}

/// The language's keywords with one line each.
const KEYWORDS: &[(&str, &str)] = &[
    ("rule", "rule NAME { match …; when …; emit … }"),
    ("param", "param NAME: TYPE = DEFAULT in [LO, HI]"),
    (
        "include",
        "include \"other.rules\": the items of another rule file",
    ),
    (
        "site",
        "site \"lanes.geojson\" { param = value }: lanes and zones",
    ),
    (
        "test",
        "test \"name\" { frames …; expect … }: a unit test of the rules",
    ),
    (
        "match",
        "match o: object(CLASS) — the objects a rule is evaluated for",
    ),
    ("when", "when CONDITION — the event holds while it is true"),
    (
        "emit",
        "emit NAME { field: expr } — the event and its fields",
    ),
    ("until", "until CONDITION — the event ends when it holds"),
    ("for", "for D { c } — c has held for the last D"),
    (
        "within",
        "within D { c } — c held at some time in the last D",
    ),
    ("over", "AGG(x over D) — a window aggregate over the last D"),
    ("and", "both conditions"),
    ("or", "either condition"),
    ("not", "the condition is false"),
    ("in", "x in [a, b, …] or in zone(\"name\")"),
    (
        "all_of",
        "all_of(o: object where …) { c } — c holds for every such object",
    ),
    (
        "any_of",
        "any_of(o: object where …) { c } — c holds for one such object",
    ),
    (
        "k_of",
        "k_of(K, o: object where …) { c } — c holds for at least K",
    ),
    ("severity", "severity info|warning|major|critical"),
    ("title", "title \"text\""),
    (
        "denm",
        "denm cause NAME|CODE sub_cause N — the ETSI DENM cause",
    ),
    (
        "suppress",
        "suppress for D — no new event of the key for D after an end",
    ),
    (
        "update",
        "update on change of FIELD, … — which field changes send an update",
    ),
    ("priority", "priority N — higher first"),
    (
        "context",
        "context.FIELD — the frame's weather, light, road",
    ),
];

fn keyword_doc(word: &str) -> Option<&'static str> {
    KEYWORDS.iter().find(|k| k.0 == word).map(|k| k.1)
}

/// The byte offset of an LSP position (UTF-16 columns), clamped to the text.
pub fn offset_of(text: &str, pos: lt::Position) -> usize {
    let mut line_start = 0;
    for _ in 0..pos.line {
        match text[line_start..].find('\n') {
            Some(i) => line_start += i + 1,
            None => return text.len(),
        }
    }
    let line_end = text[line_start..]
        .find('\n')
        .map_or(text.len(), |i| line_start + i);
    let mut units = 0u32;
    for (i, c) in text[line_start..line_end].char_indices() {
        if units >= pos.character {
            return line_start + i;
        }
        units += c.len_utf16() as u32;
    }
    line_end
}

/// The LSP position (UTF-16 columns) of a byte offset.
pub fn position_of(text: &str, off: usize) -> lt::Position {
    let off = off.min(text.len());
    let mut off = off;
    while !text.is_char_boundary(off) {
        off -= 1;
    }
    let before = &text[..off];
    let line = before.matches('\n').count() as u32;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let character = before[line_start..]
        .chars()
        .map(|c| c.len_utf16() as u32)
        .sum();
    lt::Position { line, character }
}

fn range_of(text: &str, span: Span) -> lt::Range {
    lt::Range {
        start: position_of(text, span.start),
        end: position_of(text, span.end.max(span.start)),
    }
}

/// The path of a `file://` URI (percent-decoded); other schemes are taken as a name.
fn uri_path(uri: &lt::Uri) -> PathBuf {
    let s = uri.as_str();
    let Some(rest) = s.strip_prefix("file://") else {
        return PathBuf::from(s);
    };
    let b = rest.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            let hex = |c: u8| (c as char).to_digit(16);
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    PathBuf::from(String::from_utf8_lossy(&out).into_owned())
}

fn encode_path(p: &Path) -> String {
    let mut out = String::new();
    for b in p.display().to_string().bytes() {
        if b.is_ascii_alphanumeric() || b"/-_.~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_uris_decode_their_escapes() {
        let u: lt::Uri = "file:///tmp/a%20b/%C3%A9.rules".parse().unwrap();
        assert_eq!(uri_path(&u), PathBuf::from("/tmp/a b/é.rules"));
        // a URI that is not a file's is taken as a name
        let u: lt::Uri = "untitled:Untitled-1".parse().unwrap();
        assert_eq!(uri_path(&u), PathBuf::from("untitled:Untitled-1"));
    }

    #[test]
    fn positions_count_utf16_units() {
        let t = "ab\nµ😀x\n";
        // `x` is after µ (1 unit) and 😀 (2 units)
        let off = t.find('x').unwrap();
        let p = position_of(t, off);
        assert_eq!((p.line, p.character), (1, 3));
        assert_eq!(offset_of(t, p), off);
        assert_eq!(offset_of(t, lt::Position::new(9, 0)), t.len());
    }

    #[test]
    fn uses_skip_comments_strings_and_fields() {
        let src =
            "param hold: duration = 2 s // hold\nrule r { when o.hold > hold and \"hold\" == x }";
        let uses = word_uses(src, "hold");
        let texts: Vec<usize> = uses.iter().map(|s| s.start).collect();
        assert_eq!(texts.len(), 2, "{texts:?}");
        assert_eq!(&src[uses[1].start..uses[1].end], "hold");
        assert!(src[..uses[1].start].ends_with("> "));
    }

    #[test]
    fn the_string_of_a_context_comparison_is_found() {
        assert_eq!(
            context_string_field("  when context.light == \"ni").as_deref(),
            Some("light")
        );
        assert_eq!(context_string_field("when o.class == \"ca"), None);
        assert_eq!(
            context_string_field("when context.light == \"night\" "),
            None
        );
    }
}
