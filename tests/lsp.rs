//! `roadctx lsp` driven as an editor drives it: JSON-RPC messages with `Content-Length`
//! framing over the server's stdin/stdout.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::{json, Value};

struct Client {
    child: Child,
    stdin: ChildStdin,
    rx: mpsc::Receiver<Value>,
    next_id: i64,
    /// Notifications seen while waiting for responses.
    notes: Vec<Value>,
}

fn read_message(r: &mut BufReader<ChildStdout>) -> Option<Value> {
    let mut len = None;
    loop {
        let mut line = String::new();
        if r.read_line(&mut line).ok()? == 0 {
            return None;
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some(v) = line.strip_prefix("Content-Length: ") {
            len = v.parse::<usize>().ok();
        }
    }
    let mut buf = vec![0; len?];
    r.read_exact(&mut buf).ok()?;
    serde_json::from_slice(&buf).ok()
}

impl Client {
    fn start() -> Client {
        let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .arg("lsp")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            while let Some(v) = read_message(&mut out) {
                if tx.send(v).is_err() {
                    return;
                }
            }
        });
        Client {
            child,
            stdin,
            rx,
            next_id: 1,
            notes: Vec::new(),
        }
    }

    fn send(&mut self, v: Value) {
        let body = v.to_string();
        write!(self.stdin, "Content-Length: {}\r\n\r\n{body}", body.len()).unwrap();
        self.stdin.flush().unwrap();
    }

    fn notify(&mut self, method: &str, params: Value) {
        self.send(json!({"jsonrpc": "2.0", "method": method, "params": params}));
    }

    fn request(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        self.send(json!({"jsonrpc": "2.0", "id": id, "method": method, "params": params}));
        loop {
            let v = self
                .rx
                .recv_timeout(Duration::from_secs(20))
                .unwrap_or_else(|_| panic!("no answer to `{method}`"));
            if v["id"] == id {
                assert!(v.get("error").is_none(), "`{method}` failed: {v}");
                return v["result"].clone();
            }
            self.notes.push(v);
        }
    }

    /// The next `publishDiagnostics` for `uri`.
    fn diagnostics(&mut self, uri: &str) -> Vec<Value> {
        if let Some(i) = self.notes.iter().position(|n| {
            n["method"] == "textDocument/publishDiagnostics" && n["params"]["uri"] == uri
        }) {
            let n = self.notes.remove(i);
            return n["params"]["diagnostics"].as_array().unwrap().clone();
        }
        loop {
            let v = self
                .rx
                .recv_timeout(Duration::from_secs(20))
                .expect("no diagnostics published");
            if v["method"] == "textDocument/publishDiagnostics" && v["params"]["uri"] == uri {
                return v["params"]["diagnostics"].as_array().unwrap().clone();
            }
            self.notes.push(v);
        }
    }
}

fn pos(text: &str, needle: &str, nth: usize) -> Value {
    let off = text.match_indices(needle).nth(nth).unwrap().0;
    let line = text[..off].matches('\n').count();
    let col = off - text[..off].rfind('\n').map_or(0, |i| i + 1);
    json!({"line": line, "character": col})
}

#[test]
fn an_editor_gets_diagnostics_hover_completion_definitions_formatting_and_fixes() {
    let dir = std::env::temp_dir().join(format!("roadctx-lsp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("speeding.rules");
    let uri = format!("file://{}", path.display());
    let good = "param limit: speed = 50 km/h in [10 km/h, 130 km/h]\n\nrule speeding {\n  severity warning\n  match o: object(vehicle)\n  when o.speed_mps > limit\n  emit speeding { object: o.object, speed: o.speed_mps }\n}\n";
    std::fs::write(&path, good).unwrap();

    let mut c = Client::start();
    let init = c.request(
        "initialize",
        json!({"processId": null, "rootUri": null, "capabilities": {}}),
    );
    let caps = &init["capabilities"];
    assert_eq!(caps["hoverProvider"], true, "{init}");
    assert_eq!(caps["definitionProvider"], true, "{init}");
    c.notify("initialized", json!({}));

    // a misspelt field: an error with the checker's code, at the word, with its fix
    let bad = good.replace("o.speed_mps > limit", "o.sped_mps > limit");
    c.notify(
        "textDocument/didOpen",
        json!({"textDocument": {"uri": uri, "languageId": "roadctx", "version": 1, "text": bad}}),
    );
    let diags = c.diagnostics(&uri);
    assert_eq!(diags.len(), 1, "{diags:?}");
    let d = &diags[0];
    assert_eq!(d["severity"], 1, "{d}");
    assert!(d["code"].as_str().unwrap().starts_with('E'), "{d}");
    assert_eq!(d["source"], "roadctx");
    assert!(d["message"].as_str().unwrap().contains("speed_mps"), "{d}");
    assert_eq!(d["range"]["start"]["line"], 5, "{d}");
    let actions = c.request(
        "textDocument/codeAction",
        json!({"textDocument": {"uri": uri}, "range": d["range"], "context": {"diagnostics": [d]}}),
    );
    let edit = &actions[0]["edit"]["changes"][&uri][0];
    assert_eq!(edit["newText"], "speed_mps", "{actions}");
    // applying the fix gives the good text: no diagnostics
    let start = &edit["range"]["start"];
    let line: usize = start["line"].as_u64().unwrap() as usize;
    let (a, b) = (
        start["character"].as_u64().unwrap() as usize,
        edit["range"]["end"]["character"].as_u64().unwrap() as usize,
    );
    let mut lines: Vec<String> = bad.lines().map(str::to_string).collect();
    lines[line].replace_range(a..b, "speed_mps");
    let fixed = lines.join("\n") + "\n";
    assert_eq!(fixed, good);
    c.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 2}, "contentChanges": [{"text": fixed}]}),
    );
    assert_eq!(c.diagnostics(&uri), Vec::<Value>::new());

    // hover: the parameter as declared and the rule that reads it; a field's type; a function
    let h = c.request(
        "textDocument/hover",
        json!({"textDocument": {"uri": uri}, "position": pos(good, "limit", 1)}),
    );
    let text = h["contents"]["value"].as_str().unwrap();
    assert!(
        text.contains("param limit: speed = 50 km/h in [10 km/h, 130 km/h]"),
        "{text}"
    );
    assert!(text.contains("`speeding`"), "{text}");
    let h = c.request(
        "textDocument/hover",
        json!({"textDocument": {"uri": uri}, "position": pos(good, "speed_mps", 0)}),
    );
    assert!(
        h["contents"]["value"].as_str().unwrap().contains("Speed"),
        "{h}"
    );

    // completion after `o.`: the record fields
    let partial = good.replace("o.speed_mps > limit", "o.");
    c.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 3}, "contentChanges": [{"text": partial}]}),
    );
    let _ = c.diagnostics(&uri);
    let at = pos(&partial, "o.\n", 0);
    let at = json!({"line": at["line"], "character": at["character"].as_u64().unwrap() + 2});
    let items = c.request(
        "textDocument/completion",
        json!({"textDocument": {"uri": uri}, "position": at}),
    );
    let labels: Vec<&str> = items
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["label"].as_str().unwrap())
        .collect();
    for f in ["speed_mps", "lane", "heading_deg"] {
        assert!(labels.contains(&f), "{labels:?}");
    }
    assert!(!labels.contains(&"limit"), "{labels:?}");

    // definition and references of the parameter (back on the good text)
    c.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 4}, "contentChanges": [{"text": good}]}),
    );
    let _ = c.diagnostics(&uri);
    let def = c.request(
        "textDocument/definition",
        json!({"textDocument": {"uri": uri}, "position": pos(good, "limit", 1)}),
    );
    assert_eq!(def["range"]["start"], pos(good, "limit", 0), "{def}");
    let refs = c.request(
        "textDocument/references",
        json!({"textDocument": {"uri": uri}, "position": pos(good, "limit", 0), "context": {"includeDeclaration": true}}),
    );
    assert_eq!(refs.as_array().unwrap().len(), 2, "{refs}");

    // formatting: `roadctx fmt`'s layout
    let messy = good.replace("  severity warning\n", "      severity   warning\n");
    c.notify(
        "textDocument/didChange",
        json!({"textDocument": {"uri": uri, "version": 5}, "contentChanges": [{"text": messy}]}),
    );
    let _ = c.diagnostics(&uri);
    let edits = c.request(
        "textDocument/formatting",
        json!({"textDocument": {"uri": uri}, "options": {"tabSize": 2, "insertSpaces": true}}),
    );
    let formatted = edits[0]["newText"].as_str().unwrap();
    assert!(formatted.contains("\n  severity warning\n"), "{formatted}");

    let _ = c.request("shutdown", Value::Null);
    c.notify("exit", Value::Null);
    let status = c.child.wait().unwrap();
    assert!(status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The editor files parse, and the TextMate grammar highlights every built-in function the
/// checker knows.
#[test]
fn the_editor_files_are_valid_and_know_every_builtin() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("editors/vscode");
    let read = |p: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(root.join(p)).unwrap())
            .unwrap_or_else(|e| panic!("`{p}`: {e}"))
    };
    let pkg = read("package.json");
    assert_eq!(
        pkg["contributes"]["languages"][0]["extensions"][0],
        ".rules"
    );
    let _ = read("language-configuration.json");
    let g = read("syntaxes/roadctx.tmLanguage.json");
    assert_eq!(
        g["scopeName"],
        pkg["contributes"]["grammars"][0]["scopeName"]
    );
    let builtins = g["repository"]["builtin"]["match"].as_str().unwrap();
    for b in roadctx_grammar::schema::BUILTINS {
        assert!(
            builtins.contains(&format!("|{}|", b.name))
                || builtins.contains(&format!("({}|", b.name)),
            "the grammar does not highlight `{}`",
            b.name
        );
    }
    assert!(std::fs::read_to_string(root.join("extension.js"))
        .unwrap()
        .contains("args: [\"lsp\"]"));
}
