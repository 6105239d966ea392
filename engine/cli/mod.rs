//! Command-line verbs. Each verb is one file with an `Args` struct and a `run` function
//! returning the process exit code; this module only lists and dispatches them.

use clap::{Parser, Subcommand};

pub mod audio;
pub mod bench;
pub mod bench_authoring;
pub mod bench_configs;
pub mod bench_store;
pub mod check;
pub mod demo;
pub mod detect;
pub mod estimate;
pub mod eval;
pub mod explain;
#[cfg(feature = "parquet")]
pub mod export;
pub mod fmt;
pub mod fuse;
pub mod fuse_audio;
pub mod fuse_boxes;
pub mod fuse_image;
pub mod fuse_records;
pub mod ingest;
pub mod inspect;
pub mod logging;
pub mod lsp;
pub mod metrics;
pub mod query;
pub mod query_similar;
pub mod remote;
pub mod replay;
pub mod retain;
pub mod run;
#[cfg(feature = "serve")]
pub mod serve;
pub mod site;
pub mod std_rules;
pub mod store;
pub mod sumo;
pub mod synth;
pub mod test;

/// roadctx: rule and context knowledge engine for roadside units.
#[derive(Parser)]
#[command(name = "roadctx", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a labelled synthetic multi-sensor scene (the scene bench).
    Synth(synth::Args),
    /// Build and run the bundled demo scene end to end (rain then clear, lane changes, a queue).
    Demo(demo::Args),
    /// Run a scene folder through the whole pipeline: fusion, store, rules, events.
    Run(run::Args),
    /// Benchmarks and studies (`configs`: the configuration study).
    Bench(bench::Args),
    /// Ingest context records (JSONL) into a store.
    Ingest(ingest::Args),
    /// Evaluate rules over records or the store's history; events into the store.
    Replay(replay::Args),
    /// Run the test blocks of rule files.
    Test(test::Args),
    /// Explain an event, or why a rule did not fire.
    Explain(explain::Args),
    /// Query the context history of a store.
    Query(query::Args),
    /// Remove old history from a store (by age and by size).
    Retain(retain::Args),
    /// Detect objects in images (ONNX model or edge detector); JSON and annotated PNGs.
    Detect(detect::Args),
    /// Evaluate detections against ground truth (COCO, VOC, KITTI).
    Eval(eval::Args),
    /// Print what sensor files hold (NMEA, thermal, images, LiDAR, KITTI, WAV).
    Inspect(inspect::Args),
    /// Fuse sensor data from files (records, …).
    Fuse(fuse::Args),
    /// Estimate a state from measurements: WLS / BLUE, covariance intersection, Kalman.
    Estimate(estimate::Args),
    /// Image-fusion quality metrics (SD, AG, SF, PSNR, CC, EN, MI, SSIM); `--compare-all`.
    Metrics(metrics::Args),
    /// Audio features: energy, dominant frequency, MFCC, siren signal, scalogram.
    Audio(audio::Args),
    /// Check rule files: names, types, units, parameter ranges, horizons.
    Check(check::Args),
    /// Format rule files in the canonical layout (`--check` to only report).
    Fmt(fmt::Args),
    /// The language server for rule files (stdio): diagnostics, hover, completion, go to
    /// definition, references, formatting, quick fixes.
    Lsp(lsp::Args),
    /// The roadside-unit daemon: live feeds, rules, events over MQTT, HTTP metrics.
    #[cfg(feature = "serve")]
    Serve(serve::Args),
    /// Site files: `learn` the lane map from stored history or records.
    Site(site::Args),
    /// Traffic from the SUMO simulator: a network's lanes as a site file (`site`), its
    /// floating-car data as records (`fcd`).
    Sumo(sumo::Args),
    /// Check a store on disk (`verify`) or rebuild its index from its segments (`repair`).
    Store(store::Args),
    /// Export records as Parquet partitioned by day and unit (DuckDB, Spark, DataFusion).
    #[cfg(feature = "parquet")]
    Export(export::Args),
}

/// Runs the chosen verb and returns its exit code.
pub fn dispatch(cli: Cli) -> anyhow::Result<i32> {
    match cli.command {
        Command::Synth(a) => synth::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Run(a) => run::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Ingest(a) => ingest::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Test(a) => test::run(a),
        Command::Explain(a) => explain::run(a),
        Command::Query(a) => query::run(a),
        Command::Retain(a) => retain::run(a),
        Command::Detect(a) => detect::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Fuse(a) => fuse::run(a),
        Command::Estimate(a) => estimate::run(a),
        Command::Metrics(a) => metrics::run(a),
        Command::Audio(a) => audio::run(a),
        Command::Check(a) => check::run(a),
        Command::Fmt(a) => fmt::run(a),
        Command::Lsp(a) => lsp::run(a),
        #[cfg(feature = "serve")]
        Command::Serve(a) => serve::run(a),
        Command::Site(a) => site::run(a),
        Command::Sumo(a) => sumo::run(a),
        Command::Store(a) => store::run(a),
        #[cfg(feature = "parquet")]
        Command::Export(a) => export::run(a),
    }
}

/// Rejected input lines printed per run; the rest are counted.
const MAX_SHOWN: u64 = 100;

/// Prints the lines a run's inputs rejected, `FILE:LINE: why`: the first [`MAX_SHOWN`], then
/// how many more (a file of nothing but bad lines does not flood the terminal).
#[derive(Default)]
pub(crate) struct Rejections {
    shown: u64,
    more: u64,
}

impl Rejections {
    /// Prints (or counts) the rejected lines `bad` of `input`.
    pub(crate) fn print(&mut self, input: &str, bad: &[roadctx::runtime::BadLine]) {
        for b in bad {
            self.show(|| eprintln!("{input}:{}: {}", b.line, b.reason));
        }
    }

    /// Prints one rejected line with `print_it`, or counts it once [`MAX_SHOWN`] were shown.
    pub(crate) fn show(&mut self, print_it: impl FnOnce()) {
        if self.shown < MAX_SHOWN {
            print_it();
            self.shown += 1;
        } else {
            self.more += 1;
        }
    }

    /// Counts `n` rejected lines whose reasons were not kept.
    pub(crate) fn count(&mut self, n: u64) {
        self.more += n;
    }

    /// Says how many rejected lines were not shown, if any.
    pub(crate) fn finish(&self) {
        if self.more > 0 {
            eprintln!("{} more rejected line(s) not shown", self.more);
        }
    }
}

/// Where `--events FILE` writes: the file (created, or emptied), or stdout for `-`.
pub(crate) fn event_output(path: &std::path::Path) -> anyhow::Result<Box<dyn std::io::Write>> {
    if path.as_os_str() == "-" {
        return Ok(Box::new(std::io::BufWriter::new(std::io::stdout())));
    }
    let f = std::fs::File::create(path)
        .map_err(|e| anyhow::anyhow!("cannot write `{}`: {e}", path.display()))?;
    Ok(Box::new(std::io::BufWriter::new(f)))
}
