//! The daemon's Parquet export (`[export]`): every `every_s` the records and events stored
//! since the last export are appended to the tree as `roadctx export` appends them (see
//! [`crate::export`]), read from the daemon's own store (events up to the time its rules
//! have evaluated, the replay watermark); at shutdown, once the worker has
//! stored its last batch, one last pass exports everything, so a stop loses nothing.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use super::config::ExportSection;
use super::{spawn, wait_unless_stopped, ServeError};
use crate::export::{export_tree, Cut, ExportOptions};
use crate::store::Store;

/// The running export thread.
pub struct Exporter {
    handle: JoinHandle<()>,
    dir: PathBuf,
}

fn pass(store: &Store, dir: &std::path::Path, cut: Cut) {
    let opts = ExportOptions {
        cut,
        ..ExportOptions::default()
    };
    match export_tree(store, dir, &opts) {
        Ok(s) => {
            for p in &s.removed {
                tracing::info!(
                    "roadctx serve: export: removed `{}`, left by an export cut short",
                    p.display()
                );
            }
        }
        Err(e) => tracing::error!(
            "roadctx serve: export into `{}` failed (tried again later): {e}",
            dir.display()
        ),
    }
}

/// Starts the export thread of `cfg`, which runs until `stop`.
pub fn start(
    cfg: &ExportSection,
    store: &Store,
    stop: &Arc<AtomicBool>,
) -> Result<Exporter, ServeError> {
    let (store, stop, dir) = (store.clone(), stop.clone(), cfg.dir.clone());
    let every = Duration::from_secs(cfg.every_s);
    // the worker's replay watermark: every record before it has been evaluated, so every
    // event transition before it is stored
    let mark = super::replay::watermark_path(store.path());
    let d = dir.clone();
    let handle = spawn("export", move || {
        while wait_unless_stopped(every, &stop) {
            let events_before_us = super::replay::read_watermark(&mark);
            pass(&store, &d, Cut::Running { events_before_us });
        }
    })?;
    Ok(Exporter { handle, dir })
}

impl Exporter {
    /// Joins the thread and exports what is left; call once nothing writes to `store`.
    pub fn finish(self, store: &Store) {
        let _ = self.handle.join();
        pass(store, &self.dir, Cut::All);
    }
}
