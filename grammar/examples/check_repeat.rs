//! `cargo run --release -p roadctx-grammar --example check_repeat -- FILE N`: checks FILE N
//! times (what `roadctx check FILE` does, minus process start and printing) and prints the
//! mean wall time per check. Run it under `/usr/bin/time` to get CPU time on a busy machine.

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), n) = (
        args.get(1),
        args.get(2)
            .and_then(|n| n.parse::<u32>().ok())
            .unwrap_or(10),
    ) else {
        eprintln!("usage: check_repeat FILE [N]");
        return std::process::ExitCode::from(2);
    };
    let t = std::time::Instant::now();
    let mut rules = 0;
    for _ in 0..n {
        match roadctx_grammar::check_file(std::path::Path::new(path)) {
            Ok(c) => rules = c.rules.len(),
            Err(d) => {
                eprint!("{d}");
                return std::process::ExitCode::from(1);
            }
        }
    }
    let per = t.elapsed().as_secs_f64() * 1000.0 / f64::from(n);
    println!("{rules} rules, {n} checks, {per:.1} ms wall per check");
    std::process::ExitCode::SUCCESS
}
