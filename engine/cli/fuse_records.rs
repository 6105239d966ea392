//! `roadctx fuse records A.csv B.csv -o fused.csv`: record fusion with a report.

use std::path::PathBuf;

use anyhow::Context;
use roadctx_fusion::records::{fuse_records, read_csv, to_csv, FuseOptions, Fused};

/// Fuse two CSV record files (e.g. a GPS export and a thermal export) by Algorithm 1.
///
/// Columns are aligned by meaning (`lat`/`latitude`, `temp_k`/`temperature`,
/// `object`/`Classified Object`, …; a `Location` cell holding `lat, lon` is split in two),
/// values normalised (degrees, °C, UTC), records matched by similarity and fused by union;
/// unmatched records are kept. The output is CSV, or JSONL context records (the
/// `roadctx ingest` schema: `ts`, `object`, `class`, `lat`, `lon`, …) when `-o` ends in
/// `.jsonl`.
#[derive(clap::Args)]
pub struct Args {
    /// First record file (its values win when both have one).
    a: PathBuf,
    /// Second record file.
    b: PathBuf,
    /// Output file (`.csv`, or `.jsonl` for ingestable context records).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Minimum similarity for two records to be fused, in (0, 1].
    #[arg(long, default_value_t = 0.75)]
    threshold: f64,
    /// Also write the full report (alignment, matches with per-column reasons) as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
    /// For `.jsonl` output: class of records that have no `class` column.
    #[arg(long, default_value = "unknown")]
    class: String,
    /// For `.jsonl` output: prefix of the object id of records without an `object` column.
    #[arg(long, default_value = "rec-")]
    object_prefix: String,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if !(a.threshold > 0.0 && a.threshold <= 1.0) {
        anyhow::bail!("`--threshold {}`: expected a number in (0, 1]", a.threshold);
    }
    let ta = read_csv(&a.a)?;
    let tb = read_csv(&a.b)?;
    let fused = fuse_records(
        &ta,
        &tb,
        FuseOptions {
            threshold: a.threshold,
        },
    )?;
    let jsonl = a
        .output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("jsonl"));
    let text = if jsonl {
        to_jsonl(&fused, &a.class, &a.object_prefix)?
    } else {
        to_csv(&fused.header, &fused.rows)
    };
    std::fs::write(&a.output, text)
        .with_context(|| format!("cannot write `{}`", a.output.display()))?;
    let r = &fused.report;
    println!(
        "case ({}): {}",
        r.case,
        match r.case {
            'a' => "identical columns",
            'b' => "different columns",
            _ => "same quantities in different formats",
        }
    );
    for c in &r.columns {
        println!(
            "  column {:<12} A {:<14} B {:<14} {:?} [{} | {}]",
            c.name,
            c.a.as_deref().unwrap_or("-"),
            c.b.as_deref().unwrap_or("-"),
            c.case,
            c.formats.0,
            c.formats.1
        );
    }
    for m in &r.matches {
        let why: Vec<String> = m
            .columns
            .iter()
            .map(|(n, s, x, y)| format!("{n} {s:.2} ({x} ~ {y})"))
            .collect();
        println!(
            "  matched {}:{} with {}:{} similarity {:.2}: {}",
            a.a.display(),
            m.a_line,
            a.b.display(),
            m.b_line,
            m.similarity,
            why.join("; ")
        );
    }
    for c in &r.conflicts {
        println!(
            "  conflict {}:{} / {}:{} column {}: kept `{}`, dropped `{}`",
            a.a.display(),
            c.a_line,
            a.b.display(),
            c.b_line,
            c.column,
            c.a,
            c.b
        );
    }
    println!(
        "{} matched, {} only in A, {} only in B, {} rows written to {}",
        r.matches.len(),
        r.unmatched_a.len(),
        r.unmatched_b.len(),
        fused.rows.len(),
        a.output.display()
    );
    if let Some(p) = &a.report {
        std::fs::write(p, serde_json::to_string_pretty(r)?)
            .with_context(|| format!("cannot write `{}`", p.display()))?;
    }
    Ok(0)
}

/// Context records: typed canonical columns, everything else as strings.
fn to_jsonl(f: &Fused, class: &str, prefix: &str) -> anyhow::Result<String> {
    let mut out = String::new();
    for (n, row) in f.rows.iter().enumerate() {
        let mut obj = serde_json::Map::new();
        for (h, v) in f.header.iter().zip(row) {
            if v.is_empty() {
                continue;
            }
            let val = match h.as_str() {
                "lat" | "lon" | "temp_c" | "speed_mps" | "altitude_m" => v
                    .parse::<f64>()
                    .map(serde_json::Value::from)
                    .unwrap_or_else(|_| v.clone().into()),
                _ => serde_json::Value::from(v.clone()),
            };
            obj.insert(h.clone(), val);
        }
        if !obj.contains_key("ts") {
            anyhow::bail!(
                "fused row {} has no time; context records need a `ts` column in A or B",
                n + 1
            );
        }
        obj.entry("object")
            .or_insert_with(|| format!("{prefix}{}", n + 1).into());
        obj.entry("class").or_insert_with(|| class.into());
        out.push_str(&serde_json::to_string(&obj)?);
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use roadctx_fusion::records::parse_csv;
    use std::path::Path;

    #[test]
    fn jsonl_output_is_valid_context_records() {
        let a = parse_csv(
            "timestamp,latitude,longitude,temperature\n2023-05-01T14:00:00+02:00,40°44'54.4\"N,73°59'8.5\"W,24 °C\n",
            Path::new("a.csv"),
        )
        .unwrap();
        let b = parse_csv(
            "time,lat,lon,temp_k\n2023-05-01T12:00:00Z,40.74844444,-73.98569444,297.15\n2023-05-01T12:05:00Z,40.7,-73.9,290\n",
            Path::new("b.csv"),
        )
        .unwrap();
        let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
        let text = to_jsonl(&f, "pedestrian", "p-").unwrap();
        let recs: Vec<roadctx::record::Record> = text
            .lines()
            .map(|l| roadctx::record::Record::from_line(l).unwrap())
            .collect();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[0].object, "p-1");
        assert_eq!(recs[0].class, "pedestrian");
        assert!((recs[0].lat - 40.748444444).abs() < 1e-9);
        assert_eq!(recs[0].temp_c, Some(24.0));
        assert!((recs[1].temp_c.unwrap() - 16.85).abs() < 1e-9);
        // no time column: refused with a reason instead of records the store would reject
        let c = parse_csv("lat\n1.0\n", Path::new("c.csv")).unwrap();
        let d = parse_csv("lat\n2.0\n", Path::new("d.csv")).unwrap();
        let g = fuse_records(&c, &d, FuseOptions::default()).unwrap();
        assert!(to_jsonl(&g, "x", "y")
            .unwrap_err()
            .to_string()
            .contains("`ts`"));
    }
}
