//! The daemon's Parquet export (`[export]`): every `every_s` the records and events stored
//! since the last export are appended to the tree as `roadctx export` appends them (see
//! [`crate::export`]), read from the daemon's own store; at shutdown, once the worker has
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
                eprintln!(
                    "roadctx serve: export: removed `{}`, left by an export cut short",
                    p.display()
                );
            }
        }
        Err(e) => eprintln!(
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
    let events_lag_us = i64::try_from(cfg.events_lag_s.saturating_mul(1_000_000)).unwrap_or(i64::MAX);
    let d = dir.clone();
    let handle = spawn("export", move || {
        while wait_unless_stopped(every, &stop) {
            pass(&store, &d, Cut::Running { events_lag_us });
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
