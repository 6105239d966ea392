//! The metric sweeps' exact values on fixed inputs, bit for bit: a change of summation order
//! anywhere in SSIM or the report shows here, where the fixture tests (1e-12 and looser)
//! would let it pass. The expected values were printed by this test's own loop at 773c09f
//! (before the blocked vertical pass and the AVX2 build); the later builds must
//! reproduce them exactly. Sizes include odd ones, so the blocked pass's remainder rows and
//! the uniform window run too.
#![allow(clippy::unwrap_used)]

use roadctx_fusion::metrics::{ssim, ssim_pair, MetricReport, Plane, SsimWindow};

#[test]
fn ssim_and_the_report_keep_their_exact_values() {
    // (width, height, bits of the fusion SSIM, bits of a uniform-window SSIM pair, report)
    let cases: [(usize, usize, u64, u64, &str); 5] = [
        (531, 257, 0x3ff0b79afa810529, 0x3fe25b6b4aca8c9e, "MetricReport { sd: Some(61.63569943288297), ag_vifb: Some(17.205675995929205), sf_vifb: Some(41.49878465241993), psnr_standard_db: Some(12.65072728057826), psnr_vifb_db: Some(56.151070363186406), cc: Some(0.6785964727415591), en_bits: Some(7.893001303705655), mi_nats: Some(1.6823309617387885), ssim_gaussian: Some(1.0448255334197916), notes: [] }"),
        (40, 30, 0x3ff0a9e77b41222c, 0x3fe25fad523cfe6b, "MetricReport { sd: Some(61.07320359390216), ag_vifb: Some(18.101754782393744), sf_vifb: Some(40.930074110202476), psnr_standard_db: Some(12.609910585291805), psnr_vifb_db: Some(45.85143002371748), cc: Some(0.6750650181336613), en_bits: Some(7.772930313699494), mi_nats: Some(7.182288454646323), ssim_gaussian: Some(1.0414805235506135), notes: [] }"),
        (1242, 375, 0x3ff0b7fdd650c466, 0x3fe25b9cd1f9df60, "MetricReport { sd: Some(61.630572232888554), ag_vifb: Some(17.159304562264435), sf_vifb: Some(41.52292862231814), psnr_standard_db: Some(12.65031170305205), psnr_vifb_db: Some(58.81648867020088), cc: Some(0.6785450069712412), en_bits: Some(7.893181653134478), mi_nats: Some(1.551882741073145), ssim_gaussian: Some(1.0449198123644918), notes: [] }"),
        (24, 13, 0x3ff0eab6962650bf, 0x3fe1f18772344d2a, "MetricReport { sd: Some(64.73575066784902), ag_vifb: Some(18.954407193292056), sf_vifb: Some(40.44059746191843), psnr_standard_db: Some(12.341116399307271), psnr_vifb_db: Some(42.791899670579305), cc: Some(0.6748182194980177), en_bits: Some(7.297766273869277), mi_nats: Some(8.869964913728733), ssim_gaussian: Some(1.0573030343266934), notes: [] }"),
        (17, 11, 0x3fed1d35d2719030, 0x3fe28e516c00465e, "MetricReport { sd: Some(51.388714736678715), ag_vifb: Some(20.55375826296264), sf_vifb: Some(42.233309205141765), psnr_standard_db: Some(12.749026421657081), psnr_vifb_db: Some(41.884289744344485), cc: Some(0.7111595086671041), en_bits: Some(6.768834503076354), mi_nats: Some(8.817016946458562), ssim_gaussian: Some(0.9098157034136474), notes: [] }"),
    ];
    for (w, h, gauss, uniform, report) in cases {
        let a = Plane::from_fn(w, h, |i, j| ((i * 7919 + j * 104729) % 256) as f64);
        let b = Plane::from_fn(w, h, |i, j| {
            (127.5 + 127.5 * (i as f64 / 9.0 + j as f64 / 5.0).sin()).floor()
        });
        let f = Plane::from_fn(w, h, |i, j| 0.4 * a.at(i, j) + 0.6 * b.at(i, j));
        let s = ssim(&a, &b, &f, SsimWindow::Gaussian, 255.0).unwrap();
        let u = ssim_pair(&a, &f, SsimWindow::Uniform7, 255.0).unwrap();
        assert_eq!(s.to_bits(), gauss, "{w}x{h}: SSIM {s}");
        assert_eq!(u.to_bits(), uniform, "{w}x{h}: uniform SSIM {u}");
        for r in [
            MetricReport::compute(&a, &b, &f).unwrap(),
            MetricReport::compute_one_thread(&a, &b, &f).unwrap(),
        ] {
            // Debug prints each f64 as its shortest round-trip form: equal text, equal bits
            assert_eq!(format!("{r:?}"), report, "{w}x{h}");
        }
    }
}
