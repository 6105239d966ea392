//! The `records` table: one row per stored record, the typed record fields as columns and
//! the original JSON line in `record`, so fields outside the schema are not lost.

use std::fs::File;
use std::path::Path;

use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::writer::SerializedRowGroupWriter;

use super::part::{list, opt, req, Columns, Opt, OptList};
use super::ExportError;
use crate::record::Record;

/// The Parquet schema of every part under `records/`.
pub const SCHEMA: &str = "
message context_record {
  REQUIRED INT64 ts (TIMESTAMP(MICROS,true));
  REQUIRED BYTE_ARRAY object (UTF8);
  REQUIRED BYTE_ARRAY class (UTF8);
  REQUIRED DOUBLE lat;
  REQUIRED DOUBLE lon;
  OPTIONAL INT64 frame;
  OPTIONAL DOUBLE score;
  OPTIONAL DOUBLE speed_mps;
  OPTIONAL DOUBLE heading_deg;
  OPTIONAL BYTE_ARRAY lane (UTF8);
  OPTIONAL INT64 lane_index;
  OPTIONAL DOUBLE lateral_offset_m;
  OPTIONAL DOUBLE temp_c;
  OPTIONAL group u (LIST) {
    REPEATED group list {
      REQUIRED DOUBLE element;
    }
  }
  OPTIONAL DOUBLE bbox_u1;
  OPTIONAL DOUBLE bbox_v1;
  OPTIONAL DOUBLE bbox_u2;
  OPTIONAL DOUBLE bbox_v2;
  OPTIONAL BYTE_ARRAY source (UTF8);
  REQUIRED BYTE_ARRAY record (JSON);
}
";

/// Column buffers of the records table.
#[derive(Default)]
pub(crate) struct RecordColumns {
    ts: Vec<i64>,
    object: Vec<ByteArray>,
    class: Vec<ByteArray>,
    lat: Vec<f64>,
    lon: Vec<f64>,
    frame: Opt<i64>,
    score: Opt<f64>,
    speed: Opt<f64>,
    heading: Opt<f64>,
    lane: Opt<ByteArray>,
    lane_index: Opt<i64>,
    lateral: Opt<f64>,
    temp: Opt<f64>,
    u: OptList<f64>,
    bbox: [Opt<f64>; 4],
    source: Opt<ByteArray>,
    record: Vec<ByteArray>,
}

impl RecordColumns {
    /// Adds one record (its time in µs, typed fields and original line).
    pub(crate) fn push(&mut self, ts_us: i64, r: &Record, line: &str) {
        self.ts.push(ts_us);
        self.object.push(ByteArray::from(r.object.as_str()));
        self.class.push(ByteArray::from(r.class.as_str()));
        self.lat.push(r.lat);
        self.lon.push(r.lon);
        self.frame.push(r.frame);
        self.score.push(r.score);
        self.speed.push(r.speed_mps);
        self.heading.push(r.heading_deg);
        self.lane.push(r.lane.as_deref().map(ByteArray::from));
        self.lane_index.push(r.lane_index);
        self.lateral.push(r.lateral_offset_m);
        self.temp.push(r.temp_c);
        self.u.push(r.u.clone());
        for (i, c) in self.bbox.iter_mut().enumerate() {
            c.push(r.bbox.map(|b| b[i]));
        }
        self.source.push(r.source.as_deref().map(ByteArray::from));
        self.record.push(ByteArray::from(line));
    }
}

impl Columns for RecordColumns {
    fn len(&self) -> usize {
        self.ts.len()
    }

    fn write(
        self,
        rg: &mut SerializedRowGroupWriter<'_, File>,
        p: &Path,
    ) -> Result<(), ExportError> {
        req::<Int64Type>(rg, p, &self.ts)?;
        req::<ByteArrayType>(rg, p, &self.object)?;
        req::<ByteArrayType>(rg, p, &self.class)?;
        req::<DoubleType>(rg, p, &self.lat)?;
        req::<DoubleType>(rg, p, &self.lon)?;
        opt::<Int64Type>(rg, p, &self.frame)?;
        opt::<DoubleType>(rg, p, &self.score)?;
        opt::<DoubleType>(rg, p, &self.speed)?;
        opt::<DoubleType>(rg, p, &self.heading)?;
        opt::<ByteArrayType>(rg, p, &self.lane)?;
        opt::<Int64Type>(rg, p, &self.lane_index)?;
        opt::<DoubleType>(rg, p, &self.lateral)?;
        opt::<DoubleType>(rg, p, &self.temp)?;
        list::<DoubleType>(rg, p, &self.u)?;
        for b in &self.bbox {
            opt::<DoubleType>(rg, p, b)?;
        }
        opt::<ByteArrayType>(rg, p, &self.source)?;
        req::<ByteArrayType>(rg, p, &self.record)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::schema::parser::parse_message_type;
    use std::sync::Arc;

    #[test]
    fn schema_parses_with_twenty_leaves() {
        let t = parse_message_type(SCHEMA).unwrap();
        let d = parquet::schema::types::SchemaDescriptor::new(Arc::new(t));
        assert_eq!(d.num_columns(), 20);
        assert_eq!(d.column(13).max_def_level(), 2);
        assert_eq!(d.column(13).max_rep_level(), 1);
        assert_eq!(d.column(19).name(), "record");
    }
}
