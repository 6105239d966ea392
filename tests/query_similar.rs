//! `roadctx query --similar-to`: a context, given as key=value pairs or as a scene frame, against
//! the knowledge base of predefined contexts; the three most similar with their similarity.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

#[test]
fn key_value_context_gives_the_top_three_as_json_and_text() {
    let out = roadctx()
        .args([
            "query",
            "--similar-to",
            "weather=rain,light=night,location=urban",
            "--format",
            "json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["context"]["weather"], "rain");
    assert_eq!(v["context"]["road"], "urban");
    assert!(v["context"]["objects"].is_null());
    let sim = v["similar"].as_array().unwrap();
    assert_eq!(sim.len(), 3);
    let names: Vec<&str> = sim.iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert!(names[0].starts_with("urban-rain-night-"), "{names:?}");
    assert!(names[1].starts_with("urban-rain-night-"), "{names:?}");
    assert_eq!(sim[0]["similarity"].as_f64().unwrap(), 1.0);
    // the third differs in light only: (0.3 road + 0.3 weather) / 0.8
    assert!(
        (sim[2]["similarity"].as_f64().unwrap() - 0.75).abs() < 1e-9,
        "{sim:?}"
    );
    assert!(names[2].starts_with("urban-rain-day-"), "{names:?}");

    // objects make the density part of the match; text output, one line per context
    let out = roadctx()
        .args([
            "query",
            "--similar-to",
            "weather=fog,location=highway,objects=12",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4, "{text}");
    assert!(
        lines[0].contains("weather=fog light=any location=highway objects=12"),
        "{text}"
    );
    assert!(
        lines[1].starts_with("1. highway-fog-") && lines[1].contains("-dense"),
        "{text}"
    );
    assert!(lines[1].trim_end().ends_with("1.000"), "{text}");
}

#[test]
fn a_typo_is_an_error_naming_the_key_and_no_store_is_needed() {
    let out = roadctx()
        .args([
            "query",
            "--db",
            "/nonexistent/roadctx-store",
            "--similar-to",
            "weather=rain,ligth=night",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown key `ligth` at offset 13"), "{err}");
    let out = roadctx()
        .args(["query", "--similar-to", "rainy-night"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected key=value pairs"));
}

#[test]
fn a_scene_frame_is_estimated_by_the_pipeline() {
    let d = std::env::temp_dir().join(format!("roadctx-similar-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let st = roadctx()
        .args([
            "synth",
            "--context",
            "night",
            "--frames",
            "2",
            "--seed",
            "5",
            "--scale",
            "0.25",
            "-o",
        ])
        .arg(&d)
        .status()
        .unwrap();
    assert!(st.success());
    let out = roadctx()
        .args(["query", "--format", "json", "--similar-to"])
        .arg(d.join("image_2").join("000001.png"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // γ sees the night; the best match is a night context on the highway
    assert_eq!(v["context"]["light"], "night", "{v}");
    let first = v["similar"][0]["name"].as_str().unwrap();
    assert!(
        first.starts_with("highway-") && first.contains("-night-"),
        "{v}"
    );
    assert!(v["context"]["objects"].as_u64().is_some());
    let _ = std::fs::remove_dir_all(&d);
}
