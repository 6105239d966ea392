//! `roadctx bench authoring`: how fast an author's tools answer. `check` of a generated file
//! of N rules (against parsing the same file alone, measured in the same run), and the
//! language server's round trip — `didChange` of a rule file of L lines to its
//! `publishDiagnostics` — through a real `roadctx lsp` process over stdio.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::Context as _;

/// Time `check` and the language server on generated rule files.
#[derive(clap::Args)]
pub struct Args {
    /// Rules in the file `check` is timed on.
    #[arg(long, default_value_t = 1000)]
    rules: usize,
    /// Lines of the file the language server is timed on.
    #[arg(long, default_value_t = 1000)]
    lines: usize,
    /// Timed repetitions (the median and the slowest are reported).
    #[arg(long, default_value_t = 21)]
    runs: usize,
}

/// `n` rules (six lines each) over ten parameters.
fn rules_text(n: usize) -> String {
    let mut s = String::new();
    for p in 0..10 {
        s.push_str(&format!(
            "param limit_{p}: speed = {} km/h in [10 km/h, 130 km/h]\n",
            30 + 5 * p
        ));
    }
    for i in 0..n {
        s.push_str(&format!(
            "\nrule r{i} {{\n  match o: object(vehicle)\n  when o.speed_mps > limit_{} and for 2 s {{ o.lane_index >= 0 }}\n  emit e{i} {{ object: o.object, speed: o.speed_mps }}\n}}\n",
            i % 10
        ));
    }
    s
}

fn median_max(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

fn read_message(r: &mut impl BufRead) -> anyhow::Result<serde_json::Value> {
    let mut len = None;
    loop {
        let mut line = String::new();
        if r.read_line(&mut line)? == 0 {
            anyhow::bail!("the language server closed its output");
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some(v) = line.strip_prefix("Content-Length: ") {
            len = v.parse::<usize>().ok();
        }
    }
    let mut buf = vec![0; len.context("a message without Content-Length")?];
    r.read_exact(&mut buf)?;
    Ok(serde_json::from_slice(&buf)?)
}

fn send(w: &mut impl Write, v: &serde_json::Value) -> anyhow::Result<()> {
    let body = v.to_string();
    write!(w, "Content-Length: {}\r\n\r\n{body}", body.len())?;
    w.flush()?;
    Ok(())
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let runs = a.runs.max(1);
    let dir = std::env::temp_dir().join(format!("roadctx-bench-authoring-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    // check against parse, same file, same run
    let text = rules_text(a.rules);
    let name = dir.join("many.rules").display().to_string();
    let (mut parse_ms, mut check_ms) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = Instant::now();
        let _ = roadctx_grammar::parse_str(&name, &text);
        parse_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let c = roadctx_grammar::check_str(&name, &text);
        check_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if let Err(d) = c {
            anyhow::bail!(
                "the generated rules do not check: {}",
                d.render_human(false)
            );
        }
    }
    let (pm, _) = median_max(parse_ms);
    let (cm, cx) = median_max(check_ms);
    println!(
        "check of {} rules ({} lines): median {cm:.1} ms, slowest {cx:.1} ms (target 100 ms); parse alone {pm:.1} ms, check/parse {:.2}x",
        a.rules,
        text.lines().count(),
        cm / pm.max(1e-9)
    );

    // the language server over stdio
    let rules = (a.lines.saturating_sub(10) / 6).max(1);
    let doc = rules_text(rules);
    let path = dir.join("edit.rules");
    std::fs::write(&path, &doc)?;
    let uri = format!("file://{}", path.display());
    let mut child = Command::new(std::env::current_exe()?)
        .arg("lsp")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let mut w = child.stdin.take().context("no stdin")?;
    let mut r = BufReader::new(child.stdout.take().context("no stdout")?);
    send(
        &mut w,
        &serde_json::json!({"jsonrpc":"2.0","id":1,"method":"initialize","params":{"processId":null,"rootUri":null,"capabilities":{}}}),
    )?;
    while read_message(&mut r)?.get("id").is_none() {}
    send(
        &mut w,
        &serde_json::json!({"jsonrpc":"2.0","method":"initialized","params":{}}),
    )?;
    send(
        &mut w,
        &serde_json::json!({"jsonrpc":"2.0","method":"textDocument/didOpen","params":{"textDocument":{"uri":uri,"languageId":"roadctx","version":0,"text":doc}}}),
    )?;
    let wait_diags = |r: &mut BufReader<_>| -> anyhow::Result<usize> {
        loop {
            let m = read_message(r)?;
            if m["method"] == "textDocument/publishDiagnostics" {
                return Ok(m["params"]["diagnostics"].as_array().map_or(0, |d| d.len()));
            }
        }
    };
    wait_diags(&mut r)?;
    let mut rt = Vec::new();
    for k in 0..runs {
        // every other edit breaks a field name (a diagnostic), the next one mends it
        let edited = if k % 2 == 0 {
            doc.replacen("o.speed_mps >", "o.sped_mps >", 1)
        } else {
            doc.clone()
        };
        let t = Instant::now();
        send(
            &mut w,
            &serde_json::json!({"jsonrpc":"2.0","method":"textDocument/didChange","params":{"textDocument":{"uri":uri,"version":k + 1},"contentChanges":[{"text":edited}]}}),
        )?;
        let n = wait_diags(&mut r)?;
        rt.push(t.elapsed().as_secs_f64() * 1e3);
        if (k % 2 == 0) != (n > 0) {
            anyhow::bail!("edit {k}: {n} diagnostics, expected the broken field's");
        }
    }
    send(
        &mut w,
        &serde_json::json!({"jsonrpc":"2.0","id":2,"method":"shutdown","params":null}),
    )?;
    send(
        &mut w,
        &serde_json::json!({"jsonrpc":"2.0","method":"exit","params":null}),
    )?;
    let _ = child.wait();
    let (rm, rx) = median_max(rt);
    println!(
        "lsp didChange -> publishDiagnostics on {} lines: median {rm:.1} ms, slowest {rx:.1} ms (target 20 ms)",
        doc.lines().count()
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(0)
}
