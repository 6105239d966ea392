//! KITTI 2D evaluation on small label folders whose R11/R40 values are worked out by hand
//! below (41-point sampling, running max from the right, R11 = points 0,4,…,40 / 11,
//! R40 = points 1..40 / 40, both ×100), plus the ignore rules: neighbouring classes, the
//! difficulty limits, detection height and `DontCare` regions.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::eval::kitti::{evaluate_class, load_folder, parse_label, KittiFrame};
use std::path::Path;

fn frame(name: &str, text: &str) -> KittiFrame {
    KittiFrame {
        name: name.into(),
        objects: parse_label(text, Path::new(name)).unwrap(),
    }
}

fn line(kind: &str, trunc: f64, occ: i64, b: [f64; 4], score: Option<f64>) -> String {
    let s = score.map_or(String::new(), |s| format!(" {s}"));
    format!(
        "{kind} {trunc} {occ} 0 {} {} {} {} 1.5 1.6 3.9 1 1.7 20 0{s}\n",
        b[0], b[1], b[2], b[3]
    )
}

#[test]
fn two_cars_one_false_positive_gives_the_hand_computed_r11_r40() {
    let gt = line("Car", 0.0, 0, [100.0, 100.0, 200.0, 150.0], None)
        + &line("Car", 0.0, 0, [300.0, 100.0, 400.0, 160.0], None);
    let dt = line("Car", 0.0, 0, [102.0, 101.0, 200.0, 150.0], Some(0.9))
        + &line("Car", 0.0, 0, [600.0, 100.0, 700.0, 160.0], Some(0.8))
        + &line("Car", 0.0, 0, [301.0, 100.0, 400.0, 160.0], Some(0.7));
    let g = vec![frame("000000", &gt)];
    let d = vec![frame("000000", &dt)];
    let r = evaluate_class(&g, &d, "Car", 1, 0.7);
    // thresholds [0.9, 0.7]: precision [1, 2/3], recall [1/2, 1]
    assert_eq!(r.num_valid_gt, 2);
    assert!((r.precision[0] - 1.0).abs() < 1e-12 && (r.precision[1] - 2.0 / 3.0).abs() < 1e-12);
    assert!(
        (r.recall[0] - 1.0).abs() < 1e-12,
        "running max of recall: {:?}",
        &r.recall[..3]
    );
    assert!(
        (r.ap_r11.unwrap() - 100.0 / 11.0).abs() < 1e-9,
        "{:?}",
        r.ap_r11
    );
    assert!(
        (r.ap_r40.unwrap() - (2.0 / 3.0) / 40.0 * 100.0).abs() < 1e-9,
        "{:?}",
        r.ap_r40
    );
}

#[test]
fn many_true_positives_fill_the_41_points() {
    // 41 cars, all found with falling scores: 41 thresholds, every sample has precision 1;
    // with 40 cars only 40 thresholds exist and sample 40 stays 0 (R11 10/11, R40 39/40)
    for (n, r11, r40) in [(41, 100.0, 100.0), (40, 1000.0 / 11.0, 97.5)] {
        let mut gt = String::new();
        let mut dt = String::new();
        for i in 0..n {
            let x = f64::from(i) * 30.0;
            gt += &line("Car", 0.0, 0, [x, 100.0, x + 25.0, 150.0], None);
            dt += &line(
                "Car",
                0.0,
                0,
                [x, 100.0, x + 25.0, 150.0],
                Some(1.0 - f64::from(i) * 0.01),
            );
        }
        let r = evaluate_class(&[frame("a", &gt)], &[frame("a", &dt)], "Car", 0, 0.7);
        assert!(
            (r.ap_r11.unwrap() - r11).abs() < 1e-9,
            "{n}: {:?}",
            r.ap_r11
        );
        assert!(
            (r.ap_r40.unwrap() - r40).abs() < 1e-9,
            "{n}: {:?}",
            r.ap_r40
        );
    }
}

#[test]
fn van_dontcare_and_difficulty_rules_ignore_without_penalty() {
    let gt = line("Car", 0.0, 0, [100.0, 100.0, 200.0, 150.0], None)
        + &line("Van", 0.0, 0, [300.0, 100.0, 400.0, 160.0], None)
        + &line("DontCare", -1.0, -1, [500.0, 100.0, 700.0, 200.0], None)
        + &line("Car", 0.0, 2, [800.0, 100.0, 900.0, 130.0], None); // occluded 2, 30 px high: hard only
    let dt = line("Car", 0.0, 0, [100.0, 100.0, 200.0, 150.0], Some(0.9))
        + &line("Car", 0.0, 0, [300.0, 100.0, 400.0, 160.0], Some(0.95)) // on the Van: ignored
        + &line("Car", 0.0, 0, [520.0, 110.0, 600.0, 190.0], Some(0.97)) // in DontCare: not a FP
        + &line("Car", 0.0, 0, [800.0, 100.0, 900.0, 130.0], Some(0.6));
    let g = [frame("f", &gt)];
    let d = [frame("f", &dt)];
    let easy = evaluate_class(&g, &d, "Car", 0, 0.7);
    // one valid GT: one threshold (0.9); the two higher-scored detections on the Van and in
    // DontCare would make precision 1/3 if they counted as false positives
    assert_eq!(easy.num_valid_gt, 1);
    assert!((easy.precision[0] - 1.0).abs() < 1e-12, "{easy:?}");
    assert!(
        (easy.ap_r11.unwrap() - 100.0 / 11.0).abs() < 1e-9,
        "{easy:?}"
    );
    assert_eq!(easy.ap_r40, Some(0.0));
    // hard admits the occluded car: thresholds [0.9, 0.6], precision [1, 1]
    let hard = evaluate_class(&g, &d, "Car", 2, 0.7);
    assert_eq!(hard.num_valid_gt, 2);
    assert!((hard.ap_r40.unwrap() - 2.5).abs() < 1e-9, "{hard:?}");
    let ped = evaluate_class(&g, &d, "Pedestrian", 1, 0.5);
    assert_eq!(ped.num_valid_gt, 0);
    assert_eq!(ped.ap_r40, None);
}

#[test]
fn bad_label_lines_name_file_and_line() {
    let e = parse_label(
        "Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0\nCar 0 0 x\n",
        Path::new("000007.txt"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("000007.txt") && e.contains("line 2") && e.contains("15 fields"),
        "{e}"
    );
    let e = parse_label("Car 0 zero 0 1 2 3 4 1 1 1 1 1 1 0\n", Path::new("a.txt"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 1") && e.contains("`occluded`") && e.contains("`zero`"),
        "{e}"
    );
    let e = load_folder(Path::new("/no/such/folder"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/no/such/folder"), "{e}");
}
