//! Fusion primitives from the outside, as a user runs them: image metrics of a grey image
//! stored as RGB, WAV files holding NaN, LZF-compressed PCD, box fusion and estimation
//! against their independent references, and record fusion on the paper's own table.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn scratch(name: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("fusion-cli-{name}"));
    d
}

fn run(args: &[&str]) -> Output {
    roadctx().args(args).output().unwrap()
}

fn stdout_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn en_of_a_grey_image_stored_as_rgb_equals_en_of_the_grey_image() {
    let d = scratch("en");
    // every grey level 0..255 once: EN is exactly 8 bits
    let grey = image::GrayImage::from_fn(16, 16, |x, y| image::Luma([(y * 16 + x) as u8]));
    let rgb = image::RgbImage::from_fn(16, 16, |x, y| {
        let v = (y * 16 + x) as u8;
        image::Rgb([v, v, v])
    });
    let (g, c) = (d.join("grey.png"), d.join("rgb.png"));
    grey.save(&g).unwrap();
    rgb.save(&c).unwrap();
    let metrics = |p: &Path| {
        let p = p.to_str().unwrap();
        stdout_json(&run(&[
            "metrics", "image", "--fused", p, "--a", p, "--b", p, "--format", "json",
        ]))
    };
    let (mg, mc) = (metrics(&g), metrics(&c));
    assert!(
        (mg["en_bits"].as_f64().unwrap() - 8.0).abs() < 1e-12,
        "{mg}"
    );
    assert_eq!(mg["en_bits"], mc["en_bits"], "grey {mg}\nrgb {mc}");
    assert_eq!(mg, mc, "every metric of the twins is equal");
}

/// A 32-bit float WAV (format 3) holding `samples`, interleaved over `channels`.
fn float_wav(channels: u16, samples: &[f32]) -> Vec<u8> {
    let rate = 8000u32;
    let data_len = (samples.len() * 4) as u32;
    let mut b = Vec::new();
    b.extend_from_slice(b"RIFF");
    b.extend_from_slice(&(36 + data_len).to_le_bytes());
    b.extend_from_slice(b"WAVEfmt ");
    b.extend_from_slice(&16u32.to_le_bytes());
    b.extend_from_slice(&3u16.to_le_bytes()); // IEEE float
    b.extend_from_slice(&channels.to_le_bytes());
    b.extend_from_slice(&rate.to_le_bytes());
    b.extend_from_slice(&(rate * 4 * u32::from(channels)).to_le_bytes());
    b.extend_from_slice(&(4 * channels).to_le_bytes());
    b.extend_from_slice(&32u16.to_le_bytes());
    b.extend_from_slice(b"data");
    b.extend_from_slice(&data_len.to_le_bytes());
    for s in samples {
        b.extend_from_slice(&s.to_le_bytes());
    }
    b
}

#[test]
fn a_wav_holding_nan_or_infinity_is_an_error_naming_the_file_and_sample() {
    let d = scratch("wav");
    let tone: Vec<f32> = (0..1600).map(|i| (i as f32 * 0.3).sin() * 0.5).collect();
    let ok = d.join("ok.wav");
    std::fs::write(&ok, float_wav(2, &tone)).unwrap();
    let good = stdout_json(&run(&[
        "audio",
        "features",
        "--format",
        "json",
        ok.to_str().unwrap(),
    ]));
    assert!(good.to_string().contains("energy"), "{good}");
    for (name, bad) in [
        ("nan", f32::NAN),
        ("inf", f32::INFINITY),
        ("neginf", f32::NEG_INFINITY),
    ] {
        let mut s = tone.clone();
        s[7] = bad;
        s[900] = f32::NAN;
        let p = d.join(format!("{name}.wav"));
        std::fs::write(&p, float_wav(2, &s)).unwrap();
        let out = run(&["audio", "features", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{name}: exit 0\n{}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert!(err.contains(&format!("{name}.wav")), "{err}");
        assert!(
            err.contains("sample 7 ") && err.contains("frame 3, channel 1"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn inspect_reads_a_binary_compressed_pcd_written_by_pcl() {
    let c = fixture("fusion/tests/fixtures/pcd/compressed.pcd");
    let a = fixture("fusion/tests/fixtures/pcd/compressed_ascii.pcd");
    let out = run(&["inspect", c.to_str().unwrap(), a.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let blocks: Vec<&str> = text.split(".pcd:\n").collect();
    assert_eq!(blocks.len(), 3, "{text}");
    assert!(blocks[1].contains("data: binary_compressed") && blocks[1].contains("points: 40"));
    // the same ranges as the ASCII original
    let ranges = |b: &str| -> Vec<String> {
        b.lines()
            .filter(|l| l.contains(".."))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(ranges(blocks[1]), ranges(blocks[2]), "{text}");
    assert!(ranges(blocks[1]).len() >= 4, "{text}");
    // truncated inside the compressed data: an error with the file and the byte, exit 1
    let d = scratch("pcd");
    let bytes = std::fs::read(&c).unwrap();
    let t = d.join("cut.pcd");
    std::fs::write(&t, &bytes[..600]).unwrap();
    let out = run(&["inspect", t.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("cut.pcd") && err.contains("at byte") && err.contains("compressed"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

/// `|a - b| <= tol · max(1, |a|, |b|)`: relative, with an absolute floor for values near 0.
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}

fn numbers(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(xs) => xs.iter().flat_map(numbers).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        other => panic!("not a number: {other}"),
    }
}

/// Every number of `want` equals the one at the same place in `got` within `tol`; arrays have
/// the same shape; labels (integers) are equal.
fn assert_close_json(what: &str, got: &Value, want: &Value, tol: f64) {
    match (got, want) {
        (Value::Array(g), Value::Array(w)) => {
            assert_eq!(g.len(), w.len(), "{what}: length\ngot  {got}\nwant {want}");
            for (k, (x, y)) in g.iter().zip(w).enumerate() {
                assert_close_json(&format!("{what}[{k}]"), x, y, tol);
            }
        }
        (Value::Number(_), Value::Number(_)) => {
            let (x, y) = (numbers(got)[0], numbers(want)[0]);
            assert!(close(x, y, tol), "{what}: {x} vs {y}");
        }
        _ => assert_eq!(got, want, "{what}"),
    }
}

#[test]
fn fuse_boxes_equals_ensemble_boxes_on_random_cases() {
    let f: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("fusion/tests/fixtures/boxes/boxes_cli.json")).unwrap(),
    )
    .unwrap();
    let d = scratch("boxes");
    let mut runs = 0;
    let mut fused_boxes = 0;
    for (ci, case) in f["cases"].as_array().unwrap().iter().enumerate() {
        let p = d.join(format!("case{ci}.json"));
        std::fs::write(&p, case["input"].to_string()).unwrap();
        for r in case["runs"].as_array().unwrap() {
            let mut args = vec!["fuse", "boxes", p.to_str().unwrap()];
            let extra: Vec<&str> = r["args"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_str().unwrap())
                .collect();
            args.extend(&extra);
            let got = stdout_json(&run(&args));
            let what = format!("case {ci} {}", extra.join(" "));
            let want = &r["output"];
            if let Some(m) = want.get("iou") {
                assert_close_json(&what, &got["iou"], m, 1e-12);
                continue;
            }
            for key in ["boxes", "scores", "labels"] {
                assert_close_json(&format!("{what} {key}"), &got[key], &want[key], 1e-9);
            }
            runs += 1;
            fused_boxes += want["scores"].as_array().unwrap().len();
        }
    }
    assert!(
        runs >= 100 && fused_boxes >= 500,
        "{runs} runs, {fused_boxes} boxes"
    );
}

#[test]
fn fuse_boxes_refuses_malformed_input_with_the_file_and_what_was_expected() {
    let d = scratch("boxes-bad");
    for (name, text, expect) in [
        (
            "counts",
            r#"{"boxes":[[[0.1,0.1,0.2,0.2]]],"scores":[[0.9,0.8]],"labels":[[1]]}"#,
            "model 0 has 1 boxes, 2 scores and 1 labels",
        ),
        (
            "label",
            r#"{"boxes":[[[0.1,0.1,0.2,0.2]]],"scores":[[0.9]],"labels":[[1.5]]}"#,
            "expected an integer",
        ),
        (
            "weights",
            r#"{"boxes":[[[0.1,0.1,0.2,0.2]]],"scores":[[0.9]],"labels":[[1]],"weights":[1,2]}"#,
            "2 weights for 1 models",
        ),
        (
            "shape",
            r#"{"boxes":[[[0.1,0.1,0.2]]],"scores":[[0.9]],"labels":[[1]]}"#,
            "expected {\"boxes\"",
        ),
    ] {
        let p = d.join(format!("{name}.json"));
        std::fs::write(&p, text).unwrap();
        let out = run(&["fuse", "boxes", p.to_str().unwrap(), "--method", "wbf"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name} accepted");
        assert!(
            err.contains(&format!("{name}.json")) && err.contains(expect),
            "{name}: {err}"
        );
    }
}

fn estimate_fixture() -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(fixture("fusion/tests/fixtures/estimate/estimate_cli.json"))
            .unwrap(),
    )
    .unwrap()
}

#[test]
fn estimate_wls_equals_numpy_on_random_json_and_csv_cases() {
    let f = estimate_fixture();
    let d = scratch("wls");
    let cases = f["wls"].as_array().unwrap();
    assert!(cases.len() >= 12);
    for (i, c) in cases.iter().enumerate() {
        let p = if c["format"] == "csv" {
            let p = d.join(format!("wls{i}.csv"));
            std::fs::write(&p, c["input"].as_str().unwrap()).unwrap();
            p
        } else {
            let p = d.join(format!("wls{i}.json"));
            std::fs::write(&p, c["input"].to_string()).unwrap();
            p
        };
        let got = stdout_json(&run(&["estimate", "wls", p.to_str().unwrap()]));
        let want = &c["output"];
        assert_close_json(&format!("wls {i} mean"), &got["mean"], &want["mean"], 1e-9);
        assert_close_json(&format!("wls {i} cov"), &got["cov"], &want["cov"], 1e-9);
        if let Some(s) = want.get("state") {
            assert_eq!(&got["state"], s, "wls {i}");
        }
    }
}

#[test]
fn estimate_ci_equals_scipy_on_random_cases() {
    let f = estimate_fixture();
    let d = scratch("ci");
    let cases = f["ci"].as_array().unwrap();
    let interior = cases
        .iter()
        .filter(|c| c["criterion"] != "fast")
        .filter(|c| {
            let w = c["output"]["omega"].as_f64().unwrap();
            w > 0.0 && w < 1.0
        })
        .count();
    assert!(interior >= 3, "{interior} cases with an interior optimum");
    for (i, c) in cases.iter().enumerate() {
        let p = d.join(format!("ci{i}.json"));
        std::fs::write(&p, c["input"].to_string()).unwrap();
        let crit = c["criterion"].as_str().unwrap();
        let got = stdout_json(&run(&[
            "estimate",
            "ci",
            p.to_str().unwrap(),
            "--criterion",
            crit,
        ]));
        let want = &c["output"];
        let what = format!("ci {i} ({crit})");
        assert_close_json(
            &format!("{what} omega"),
            &got["omega"],
            &want["omega"],
            1e-9,
        );
        assert_close_json(&format!("{what} mean"), &got["mean"], &want["mean"], 1e-9);
        assert_close_json(&format!("{what} cov"), &got["cov"], &want["cov"], 1e-9);
    }
}

#[test]
fn estimate_kalman_equals_filterpy_on_random_models() {
    let f = estimate_fixture();
    let d = scratch("kalman");
    let cases = f["kalman"].as_array().unwrap();
    let mut csv = 0;
    let mut predict_only = 0;
    for (i, c) in cases.iter().enumerate() {
        let p = d.join(format!("kf{i}.json"));
        std::fs::write(&p, c["input"].to_string()).unwrap();
        let mut args = vec!["estimate", "kalman", p.to_str().unwrap()];
        let zp = d.join(format!("kf{i}.csv"));
        if let Some(text) = c.get("measurements_csv") {
            std::fs::write(&zp, text.as_str().unwrap()).unwrap();
            args.extend(["--measurements", zp.to_str().unwrap()]);
            csv += 1;
        }
        let got = stdout_json(&run(&args));
        let (gs, ws) = (
            got["steps"].as_array().unwrap(),
            c["output"]["steps"].as_array().unwrap(),
        );
        assert_eq!(gs.len(), ws.len(), "kalman {i}: steps");
        for (k, (g, w)) in gs.iter().zip(ws).enumerate() {
            let what = format!("kalman {i} step {}", k + 1);
            assert_eq!(g["updated"], w["updated"], "{what}");
            // a step without a measurement: the filter predicts and does not update
            predict_only += usize::from(w["updated"] == false);
            assert_close_json(&format!("{what} mean"), &g["mean"], &w["mean"], 1e-9);
            assert_close_json(&format!("{what} cov"), &g["cov"], &w["cov"], 1e-9);
        }
    }
    assert!(
        csv >= 2 && predict_only >= 4,
        "{csv} CSV cases, {predict_only} steps without a measurement"
    );
}

#[test]
fn estimate_refuses_bad_shapes_and_values_with_the_file_named() {
    let d = scratch("estimate-bad");
    let cases: [(&str, &str, &str, &[&str]); 5] = [
        (
            "ragged.json",
            r#"{"sensors":[{"z":[[1,0],[0]],"r":[[1,0],[0,1]],"x":[1,2]}]}"#,
            "row 1 has 1 numbers",
            &["wls"],
        ),
        (
            "singular.json",
            r#"{"sensors":[{"z":[[1,1],[1,1]],"r":[[1,0],[0,1]],"x":[1,2]}]}"#,
            "singular or ill-conditioned",
            &["wls"],
        ),
        (
            "noise.csv",
            "east,var,x\n1,0,2\n",
            "noise.csv`:2: column `var`: expected a number above 0",
            &["wls"],
        ),
        (
            "shape.json",
            r#"{"f":[[1]],"q":[[1]],"h":[[1,0]],"r":[[1]],"x0":[0],"p0":[[1]],"z":[[1]]}"#,
            "measurement matrix H",
            &["kalman"],
        ),
        (
            "cov.json",
            r#"{"a":{"mean":[1,2],"cov":[[1,0],[0,-1]]},"b":{"mean":[1,2],"cov":[[1,0],[0,1]]}}"#,
            "not symmetric positive definite",
            &["ci"],
        ),
    ];
    for (name, text, expect, verb) in cases {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        let out = run(&["estimate", verb[0], p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name} accepted");
        assert!(err.contains(name) && err.contains(expect), "{name}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// The table of the paper's Figure 16, row for row (its third row prints `Car2` again).
const FIGURE_16: &str = "Temperature,Location,Classified Object\n\
24 °C,\"40.748440, -73.984559\",Car1\n\
24 °C,\"45.748440, -79.984559\",Car2\n\
24 °C,\"46.748440, -81.984559\",Car2\n";

#[test]
fn fuse_records_matches_the_cars_of_the_papers_figure_16_table() {
    let d = scratch("fig16");
    let (a, b) = (d.join("figure16.csv"), d.join("gps.csv"));
    std::fs::write(&a, FIGURE_16).unwrap();
    // the same cars from a GPS export, in another order: only their positions tell them apart
    std::fs::write(
        &b,
        "temp_c,lat,lon,object,speed\n\
         24,46.748440,-81.984559,Car2,0.0\n\
         24,40.748440,-73.984559,Car1,12.5\n\
         24,45.748440,-79.984559,Car2,0.4\n",
    )
    .unwrap();
    let (out, report) = (d.join("fused.csv"), d.join("report.json"));
    let res = run(&[
        "fuse",
        "records",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&res.stdout);
    assert!(
        res.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    // A line → B line: Car1 (A:2) is B:3, Car2 at 45.7 (A:3) is B:4, Car2 at 46.7 (A:4) is B:2
    let pairs: Vec<(u64, u64)> = r["matches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["a_line"].as_u64().unwrap(), m["b_line"].as_u64().unwrap()))
        .collect();
    assert_eq!(pairs, [(2, 3), (3, 4), (4, 2)], "{text}");
    for m in r["matches"].as_array().unwrap() {
        assert_eq!(m["similarity"], 1.0, "{m}");
    }
    assert!(
        r["conflicts"].as_array().unwrap().is_empty(),
        "{}",
        r["conflicts"]
    );
    let fused = std::fs::read_to_string(&out).unwrap();
    assert_eq!(
        fused,
        "temp_c,lat,lon,object,speed_mps,source\n\
         24,40.74844,-73.984559,Car1,12.5,A+B\n\
         24,45.74844,-79.984559,Car2,0.4,A+B\n\
         24,46.74844,-81.984559,Car2,0,A+B\n"
    );
    // how each column was read: the one `Location` cell is two columns
    let cols: Vec<(String, String, String)> = r["columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let s = |v: &Value| v.as_str().unwrap_or("-").to_string();
            (s(&c["name"]), s(&c["a"]), s(&c["b"]))
        })
        .collect();
    let want = [
        ("temp_c", "Temperature", "temp_c"),
        ("lat", "Location", "lat"),
        ("lon", "Location", "lon"),
        ("object", "Classified Object", "object"),
        ("speed_mps", "-", "speed"),
    ];
    let want: Vec<(String, String, String)> = want
        .iter()
        .map(|(a, b, c)| (a.to_string(), b.to_string(), c.to_string()))
        .collect();
    assert_eq!(cols, want);

    // the caption calls the third car Car3: a GPS export saying so still matches it by
    // position, and the disagreement on the object is reported, A's value kept
    std::fs::write(
        &b,
        "temp_c,lat,lon,object,speed\n\
         24,40.748440,-73.984559,Car1,12.5\n\
         24,45.748440,-79.984559,Car2,0.4\n\
         24,46.748440,-81.984559,Car3,0.0\n",
    )
    .unwrap();
    let res = run(&[
        "fuse",
        "records",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{text}");
    assert!(
        text.contains("3 matched, 0 only in A, 0 only in B"),
        "{text}"
    );
    assert!(
        text.contains("column object: kept `Car2`, dropped `Car3`"),
        "{text}"
    );
}
