//! Record fusion (Algorithm 1) on the three cases of the paper's Section 2.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use std::path::Path;

use roadctx_fusion::records::{fuse_records, parse_csv, to_csv, ColumnCase, FuseOptions, Table};

fn t(name: &str, text: &str) -> Table {
    parse_csv(text, Path::new(name)).unwrap()
}

fn col(f: &roadctx_fusion::records::Fused, name: &str) -> usize {
    f.header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {:?}", f.header))
}

#[test]
fn case_a_identical_columns() {
    let a = t("a.csv", "time,lat,lon,speed_mps\n2023-05-01T12:00:00Z,40.7484,-73.9857,1.5\n2023-05-01T12:00:01Z,40.7485,-73.9856,1.6\n2023-05-01T12:00:02Z,40.7486,-73.9855,1.7\n");
    let b = t("b.csv", "time,lat,lon,speed_mps\n2023-05-01T12:00:01Z,40.7485,-73.9856,1.6\n2023-05-01T12:00:02Z,40.7486,-73.9855,1.7\n2023-05-01T12:00:05Z,40.7490,-73.9850,1.9\n");
    let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
    assert_eq!(f.report.case, 'a');
    assert!(f
        .report
        .columns
        .iter()
        .all(|c| c.case == ColumnCase::Identical));
    let pairs: Vec<(usize, usize)> = f
        .report
        .matches
        .iter()
        .map(|m| (m.a_line, m.b_line))
        .collect();
    assert_eq!(pairs, vec![(3, 2), (4, 3)]);
    assert!(f.report.matches.iter().all(|m| m.similarity == 1.0));
    assert_eq!(f.report.unmatched_a, vec![2]);
    assert_eq!(f.report.unmatched_b, vec![4]);
    assert_eq!(f.rows.len(), 4); // 2 fused + 1 + 1 kept
    assert_eq!(f.header, vec!["ts", "lat", "lon", "speed_mps", "source"]);
    assert_eq!(
        f.rows[0],
        vec!["2023-05-01T12:00:01Z", "40.7485", "-73.9856", "1.6", "A+B"]
    );
}

#[test]
fn case_b_different_columns_union() {
    let gps = t("gps.csv", "time,lat,lon\n2023-05-01T12:00:00Z,40.7484,-73.9857\n2023-05-01T12:00:10Z,40.7494,-73.9847\n");
    let thermal = t(
        "thermal.csv",
        "time,temp_c\n2023-05-01T12:00:00.2Z,24.5\n2023-05-01T12:00:07Z,24.9\n",
    );
    let f = fuse_records(&gps, &thermal, FuseOptions::default()).unwrap();
    assert_eq!(f.report.case, 'b');
    let cases: Vec<_> = f
        .report
        .columns
        .iter()
        .map(|c| (c.name.as_str(), c.case))
        .collect();
    assert_eq!(
        cases,
        vec![
            ("ts", ColumnCase::Identical),
            ("lat", ColumnCase::OnlyA),
            ("lon", ColumnCase::OnlyA),
            ("temp_c", ColumnCase::OnlyB)
        ]
    );
    // 0.2 s apart: within the 0.5 s time tolerance; 3 s apart is not
    assert_eq!(f.report.matches.len(), 1);
    assert_eq!(
        (f.report.matches[0].a_line, f.report.matches[0].b_line),
        (2, 2)
    );
    let r = &f.rows[0];
    assert_eq!(
        (
            r[col(&f, "lat")].as_str(),
            r[col(&f, "temp_c")].as_str(),
            r[col(&f, "source")].as_str()
        ),
        ("40.7484", "24.5", "A+B")
    );
    assert_eq!(f.rows.len(), 3);
    assert_eq!(f.rows[1][col(&f, "source")], "A");
    assert_eq!(f.rows[2][col(&f, "source")], "B");
    assert_eq!(f.rows[2][col(&f, "lat")], "");
}

#[test]
fn case_c_same_quantities_other_formats() {
    let a = t(
        "a.csv",
        "timestamp,latitude,longitude,temperature,note\n\
         2023-05-01T14:00:00+02:00,40°44'54.4\"N,73°59'8.5\"W,24 °C,Sensor readings nominal\n\
         2023-05-01T14:00:30+02:00,40°44'55.0\"N,73°59'8.0\"W,24.4 °C,sensor restarted\n",
    );
    let b = t(
        "b.csv",
        "time,lat,lon,temp_k,note\n\
         2023-05-01T07:00:00-05:00,40.74844444,-73.98569444,297.15,the sensor reading nominal.\n\
         2023-05-01T12:00:30Z,40.748611,-73.985556,299.15,sensor restarted\n",
    );
    let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
    assert_eq!(f.report.case, 'c');
    for c in &f.report.columns {
        assert_eq!(
            c.case,
            if c.name == "note" {
                ColumnCase::Identical
            } else {
                ColumnCase::Reformatted
            },
            "{c:?}"
        );
    }
    let fmt = |n: &str| {
        f.report
            .columns
            .iter()
            .find(|c| c.name == n)
            .unwrap()
            .formats
            .clone()
    };
    assert_eq!(fmt("lat"), ("dms".to_string(), "decimal".to_string()));
    assert_eq!(fmt("temp_c"), ("celsius".to_string(), "kelvin".to_string()));
    assert_eq!(
        fmt("ts"),
        (
            "rfc3339+02:00".to_string(),
            "rfc3339+00:00|rfc3339-05:00".to_string()
        )
    );
    // first pair: every column agrees once normalised (stemming makes the notes equal)
    let m0 = &f.report.matches[0];
    assert_eq!((m0.a_line, m0.b_line, m0.similarity), (2, 2, 1.0));
    let r = &f.rows[0];
    assert_eq!(r[col(&f, "ts")], "2023-05-01T12:00:00Z");
    let lat: f64 = r[col(&f, "lat")].parse().unwrap();
    // output numbers are rounded to 9 decimals (0.1 mm in latitude)
    assert!((lat - (40.0 + 44.0 / 60.0 + 54.4 / 3600.0)).abs() < 1e-9);
    assert_eq!(r[col(&f, "temp_c")], "24");
    // second pair: 25 °C vs 24.4 °C disagree; 4 of 5 columns agree → 0.8 ≥ 0.75, with a conflict
    let m1 = &f.report.matches[1];
    assert!((m1.similarity - 0.8).abs() < 1e-12);
    assert_eq!(f.report.conflicts.len(), 1);
    assert_eq!(f.report.conflicts[0].column, "temp_c");
    assert_eq!(
        (
            f.report.conflicts[0].a.as_str(),
            f.report.conflicts[0].b.as_str()
        ),
        ("24.4", "26")
    );
    // a stricter threshold keeps them apart
    let strict = fuse_records(&a, &b, FuseOptions { threshold: 0.9 }).unwrap();
    assert_eq!(strict.report.matches.len(), 1);
    assert_eq!(strict.report.unmatched_a, vec![3]);
    assert_eq!(strict.report.unmatched_b, vec![3]);
}

#[test]
fn matching_is_one_to_one_and_best_first() {
    let a = t("a.csv", "time,v\n0,1\n0.3,1\n");
    let b = t("b.csv", "time,v\n0.25,1\n");
    let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
    assert_eq!(f.report.matches.len(), 1);
    // both A rows are within tolerance; ties in similarity go to file order
    assert_eq!(f.report.matches[0].a_line, 2);
    assert_eq!(f.report.unmatched_a, vec![3]);
}

#[test]
fn bad_cells_name_file_line_and_column() {
    let a = t(
        "gps.csv",
        "time,lat\n2023-05-01T12:00:00Z,40.1\n2023-05-01T12:00:01Z,north\n",
    );
    let b = t("b.csv", "time,lat\n");
    let e = fuse_records(&a, &b, FuseOptions::default()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "csv `gps.csv`:3: expected a latitude (decimal or d°m's\"N) in column `lat`, found `north`"
    );
}

#[test]
fn output_round_trips_through_csv() {
    let a = t("a.csv", "time,note\n1,\"hello, world\"\n");
    let b = t("b.csv", "time,other\n1,\"say \"\"x\"\"\"\n");
    let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
    let text = to_csv(&f.header, &f.rows);
    let back = parse_csv(&text, Path::new("out.csv")).unwrap();
    assert_eq!(back.header, f.header);
    assert_eq!(back.rows, f.rows);
    assert_eq!(back.rows[0][1], "hello, world");
    assert_eq!(back.rows[0][2], "say \"x\"");
}

#[test]
fn extreme_numbers_do_not_overflow_the_index() {
    let a = t("a.csv", "v\n1e308\n-1e308\n");
    let b = t("b.csv", "v\n1e308\n");
    let f = fuse_records(&a, &b, FuseOptions::default()).unwrap();
    assert_eq!(f.report.matches.len(), 1);
}
