//! The naive layout the store was measured against (kept for `benches/store.rs`): one sled
//! key per record (time · object · seq → the JSON line) plus one key per record in each of
//! three index trees (object, class, spatial cell). Not used by roadctx itself.

use super::block::{cell_of, enc_i64};
use super::{w, NewRecord, WriteError};

/// A store with one key per record.
pub struct NaiveStore {
    db: sled::Db,
    records: sled::Tree,
    by_object: sled::Tree,
    by_class: sled::Tree,
    by_cell: sled::Tree,
}

impl NaiveStore {
    /// Opens (or creates) a naive store.
    pub fn open(path: &std::path::Path) -> Result<NaiveStore, WriteError> {
        let db = sled::Config::new()
            .path(path)
            .cache_capacity(32 << 20)
            .mode(sled::Mode::HighThroughput)
            .open()
            .map_err(w)?;
        Ok(NaiveStore {
            records: db.open_tree("records").map_err(w)?,
            by_object: db.open_tree("by_object").map_err(w)?,
            by_class: db.open_tree("by_class").map_err(w)?,
            by_cell: db.open_tree("by_cell").map_err(w)?,
            db,
        })
    }

    /// Writes one batch (a key per record and per index entry), then flushes.
    pub fn put_batch(&self, records: &[NewRecord]) -> Result<(), WriteError> {
        let (mut r, mut o, mut c, mut g) = Default::default();
        let (r, o, c, g): (
            &mut sled::Batch,
            &mut sled::Batch,
            &mut sled::Batch,
            &mut sled::Batch,
        ) = (&mut r, &mut o, &mut c, &mut g);
        for rec in records {
            let seq = self.db.generate_id().map_err(w)?;
            let mut key = enc_i64(rec.key.ts_us).to_vec();
            key.extend_from_slice(rec.key.object.as_bytes());
            key.push(0);
            key.extend_from_slice(&seq.to_be_bytes());
            r.insert(key.clone(), rec.line.as_bytes());
            let mut ok = rec.key.object.as_bytes().to_vec();
            ok.push(0);
            ok.extend_from_slice(&key);
            o.insert(ok, &[] as &[u8]);
            let mut ck = rec.key.class.as_bytes().to_vec();
            ck.push(0);
            ck.extend_from_slice(&key);
            c.insert(ck, &[] as &[u8]);
            let cell = cell_of(rec.key.lat, rec.key.lon);
            let mut gk = cell.0.to_be_bytes().to_vec();
            gk.extend_from_slice(&cell.1.to_be_bytes());
            gk.extend_from_slice(&key);
            g.insert(gk, &[] as &[u8]);
        }
        self.records.apply_batch(std::mem::take(r)).map_err(w)?;
        self.by_object.apply_batch(std::mem::take(o)).map_err(w)?;
        self.by_class.apply_batch(std::mem::take(c)).map_err(w)?;
        self.by_cell.apply_batch(std::mem::take(g)).map_err(w)?;
        self.db.flush().map_err(w)?;
        Ok(())
    }

    /// Size of the store's files.
    pub fn disk_bytes(&self) -> u64 {
        self.db.size_on_disk().unwrap_or(0)
    }
}
