#[test]
fn preview() {
    let before: Vec<f64> = (0..630).map(|i| 3.0 + 6.0 * ((i as f64) * 0.37).sin().abs()).collect();
    let after: Vec<f64> = (0..630).map(|i| 0.1 + 0.3 * ((i as f64) * 0.91).cos().abs()).collect();
    std::fs::write("/tmp/p_dist.svg", kincal::plot::distances_svg("UR10e: distances in all 630 pairs", &before, &after).unwrap()).unwrap();
    std::fs::write("/tmp/p_dist_lin.svg", kincal::plot::distances_svg("small ratio", &[1.0, 2.0, 1.5, f64::NAN], &[0.5, 0.9, 0.7]).unwrap()).unwrap();
    let s: Vec<(String, Vec<f64>, Vec<f64>)> = (0..6).map(|g| (format!("panda_2/placement_{g}/hole_{}", g % 2),
        (0..30).map(|i| 5.0 + 6.0 * ((i * (g + 1)) as f64 * 0.3).sin().abs()).collect(),
        (0..30).map(|i| 0.1 + 0.3 * ((i * (g + 2)) as f64 * 0.7).cos().abs()).collect())).collect();
    std::fs::write("/tmp/p_res.svg", kincal::plot::residuals_svg("Residuals per series", &s).unwrap()).unwrap();
    let m: Vec<(String, Vec<f64>)> = ["controller", "nominal", "calibrated"].iter().enumerate().map(|(k, n)| (n.to_string(), (0..13).map(|i| (3.0 - k as f64) * (1.0 + 0.3 * (i as f64).sin())).collect())).collect();
    std::fs::write("/tmp/p_dev.svg", kincal::plot::deviations_svg("Validation against the tracker", &m).unwrap()).unwrap();
}
