//! The `events` table: one row per exported event transition (start, update, end), the
//! message's main fields as columns, `fields` as JSON text and the whole stored message in
//! `message`.

use std::fs::File;
use std::path::Path;

use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int32Type, Int64Type};
use parquet::file::writer::SerializedRowGroupWriter;
use serde_json::Value;

use super::part::{list, opt, req, Columns, Opt, OptList};
use super::ExportError;

/// The Parquet schema of every part under `events/`.
pub const EVENTS_SCHEMA: &str = "
message context_event {
  REQUIRED BYTE_ARRAY id (UTF8);
  REQUIRED BYTE_ARRAY rule (UTF8);
  OPTIONAL BYTE_ARRAY event (UTF8);
  REQUIRED BYTE_ARRAY status (UTF8);
  REQUIRED INT64 ts (TIMESTAMP(MICROS,true));
  OPTIONAL INT64 start (TIMESTAMP(MICROS,true));
  OPTIONAL group objects (LIST) {
    REPEATED group list {
      REQUIRED BYTE_ARRAY element (UTF8);
    }
  }
  OPTIONAL BYTE_ARRAY fields (JSON);
  OPTIONAL DOUBLE lat;
  OPTIONAL DOUBLE lon;
  OPTIONAL BYTE_ARRAY severity (UTF8);
  OPTIONAL BYTE_ARRAY reason (UTF8);
  OPTIONAL INT32 denm_cause;
  OPTIONAL INT32 denm_sub_cause;
  OPTIONAL BYTE_ARRAY source (UTF8);
  REQUIRED BYTE_ARRAY message (JSON);
}
";

/// Column buffers of the events table.
#[derive(Default)]
pub(crate) struct EventColumns {
    id: Vec<ByteArray>,
    rule: Vec<ByteArray>,
    event: Opt<ByteArray>,
    status: Vec<ByteArray>,
    ts: Vec<i64>,
    start: Opt<i64>,
    objects: OptList<ByteArray>,
    fields: Opt<ByteArray>,
    lat: Opt<f64>,
    lon: Opt<f64>,
    severity: Opt<ByteArray>,
    reason: Opt<ByteArray>,
    cause: Opt<i32>,
    sub_cause: Opt<i32>,
    source: Opt<ByteArray>,
    message: Vec<ByteArray>,
}

fn text(v: &Value, k: &str) -> Option<ByteArray> {
    v.get(k).and_then(Value::as_str).map(ByteArray::from)
}

fn code(v: Option<&Value>) -> Option<i32> {
    v.and_then(Value::as_i64)
        .and_then(|c| i32::try_from(c).ok())
}

impl EventColumns {
    /// Adds one stored event: its id and time as the store keys it, its message parsed.
    pub(crate) fn push(&mut self, id: &str, ts_us: i64, msg: &Value, body: &[u8]) {
        self.id.push(ByteArray::from(id));
        self.rule
            .push(text(msg, "rule").unwrap_or_else(|| ByteArray::from("")));
        self.event.push(text(msg, "event"));
        self.status
            .push(text(msg, "status").unwrap_or_else(|| ByteArray::from("")));
        self.ts.push(ts_us);
        self.start.push(msg.get("start_us").and_then(Value::as_i64));
        self.objects
            .push(msg.get("objects").and_then(Value::as_array).map(|a| {
                a.iter()
                    .map(|o| ByteArray::from(o.as_str().unwrap_or_default()))
                    .collect()
            }));
        self.fields.push(
            msg.get("fields")
                .map(|f| ByteArray::from(f.to_string().as_str())),
        );
        self.lat.push(msg.get("lat").and_then(Value::as_f64));
        self.lon.push(msg.get("lon").and_then(Value::as_f64));
        self.severity.push(text(msg, "severity"));
        self.reason.push(text(msg, "reason"));
        let denm = msg.get("denm");
        self.cause.push(code(denm.and_then(|d| d.get("cause"))));
        self.sub_cause
            .push(code(denm.and_then(|d| d.get("sub_cause"))));
        self.source.push(text(msg, "source"));
        self.message.push(ByteArray::from(body.to_vec()));
    }
}

impl Columns for EventColumns {
    fn len(&self) -> usize {
        self.ts.len()
    }

    fn write(
        self,
        rg: &mut SerializedRowGroupWriter<'_, File>,
        p: &Path,
    ) -> Result<(), ExportError> {
        req::<ByteArrayType>(rg, p, &self.id)?;
        req::<ByteArrayType>(rg, p, &self.rule)?;
        opt::<ByteArrayType>(rg, p, &self.event)?;
        req::<ByteArrayType>(rg, p, &self.status)?;
        req::<Int64Type>(rg, p, &self.ts)?;
        opt::<Int64Type>(rg, p, &self.start)?;
        list::<ByteArrayType>(rg, p, &self.objects)?;
        opt::<ByteArrayType>(rg, p, &self.fields)?;
        opt::<DoubleType>(rg, p, &self.lat)?;
        opt::<DoubleType>(rg, p, &self.lon)?;
        opt::<ByteArrayType>(rg, p, &self.severity)?;
        opt::<ByteArrayType>(rg, p, &self.reason)?;
        opt::<Int32Type>(rg, p, &self.cause)?;
        opt::<Int32Type>(rg, p, &self.sub_cause)?;
        opt::<ByteArrayType>(rg, p, &self.source)?;
        req::<ByteArrayType>(rg, p, &self.message)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::schema::parser::parse_message_type;
    use std::sync::Arc;

    #[test]
    fn schema_parses_with_sixteen_leaves() {
        let t = parse_message_type(EVENTS_SCHEMA).unwrap();
        let d = parquet::schema::types::SchemaDescriptor::new(Arc::new(t));
        assert_eq!(d.num_columns(), 16);
        assert_eq!(d.column(6).max_rep_level(), 1);
        assert_eq!(d.column(15).name(), "message");
    }
}
