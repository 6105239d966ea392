//! The `roadctx` command: thin glue over the libraries, one file per verb under `cli/`.

mod cli;

use clap::Parser;

/// True when an error (or a panic message) comes from writing into a closed pipe, as in
/// `roadctx query ... | head`: the reader has what it wanted, so the command ends quietly.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn main() {
    // `println!` panics when stdout is a closed pipe; end quietly instead, as Unix tools do.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.contains("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    let args = cli::Cli::parse();
    cli::logging::init();
    let code = match cli::dispatch(args) {
        Ok(code) => code,
        Err(err) if is_broken_pipe(&err) => 141,
        Err(err) => {
            eprintln!("error: {err:#}");
            1
        }
    };
    std::process::exit(code);
}
