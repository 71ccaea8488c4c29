//! Against the published calibrations of other Pandas (issue 13's "hidden real data"): the
//! MUKCa repository (platonics-delft/kinematics_calibration, MIT licence) ships recordings of
//! more Pandas than `../shared/data` and, for five of them, the calibrated URDF the project
//! published (`calibrated_urdf/<robot>/panda_calibrated.urdf`). This test needs a checkout of
//! that repository: `KINCAL_MUKCA_REPO=/path/to/kinematics_calibration cargo test --release
//! --test kincal mukca_published -- --nocapture` (and `../shared/data` for the link masses); without
//! it the test is reported as ignored.
//!
//! Protocol, like for like: kincal is trained on the placement the published model was trained
//! on (`config.yaml`'s `data_path` where the repository gives it, else the placement on which
//! the published model is most consistent), through the CLI exactly as a user would, with the
//! elastostatic extension (link masses from the shared masses file, compliances bounded to
//! [0, 1e-4] rad/(N*m)), and both models are scored by `kincal score` (which applies the
//! `extensions.yaml` beside kincal's URDF) on every other placement of that robot: socket
//! consistency, the MUKCa figure of merit. Asserted: the geometric mean of kincal / published
//! over those held-out placements is at most 0.95, and kincal's rigid result (the same run
//! without the extension) is no worse than the published one by more than 5 % (our rigid
//! calibration reproduces theirs).

use std::path::{Path, PathBuf};

fn placements(data: &Path) -> Vec<String> {
    let mut p: Vec<String> = std::fs::read_dir(data)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("hole_0.csv").exists() && e.path().join("hole_1.csv").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    p.sort();
    p
}

fn series(data: &Path, place: &str) -> String {
    (0..2)
        .map(|h| {
            format!(
                "      - {{name: hole_{h}, file: {}/{place}/hole_{h}.csv}}\n",
                data.display()
            )
        })
        .collect()
}

/// A run config trained on `train` with every other placement as an `evaluate:` set, the
/// extension block `ext` and its parameter rules `rules`.
fn config(
    urdf: &Path,
    data: &Path,
    train: &str,
    places: &[String],
    (ext, rules): (&str, &str),
    out: &Path,
) -> String {
    let mut s = format!(
        "robot: {{urdf: {}, base: panda_link0, tip: ball_link}}\nmodel: full\ntool: {{xyz: [0, 0, 0]}}\nparameters:\n  - {{match: \"*\", status: identify}}\n{}measurements:\n  - name: train\n    type: probe-point\n    series:\n{}  - {{name: bar, type: distance, between: [train/hole_0, train/hole_1], length: 0.050}}\n{ext}solver: {{method: lm, max_iterations: 200}}\noutput: {{dir: {}}}\nevaluate:\n",
        urdf.display(),
        rules,
        series(data, train),
        out.display()
    );
    for p in places.iter().filter(|p| *p != train) {
        s.push_str(&format!(
            "  - name: {p}\n    series:\n{}    length: 0.050\n",
            series(data, p)
        ));
    }
    s
}

/// `kincal score CONFIG --json --model NAME=FILE...`: consistency per (model, set).
fn score(cfg: &Path, models: &[(&str, &Path)]) -> Vec<(String, String, f64)> {
    let mut args = vec![
        "score".to_string(),
        cfg.display().to_string(),
        "--json".into(),
    ];
    for (n, f) in models {
        args.push("--model".into());
        args.push(format!("{n}={}", f.display()));
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (out, _) = crate::common::kincal_ok(&args);
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    (j["rows"].as_array().unwrap().iter())
        .map(|r| {
            (
                r["model"].as_str().unwrap().to_string(),
                r["set"].as_str().unwrap().to_string(),
                r["metrics"]["consistency"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
#[cfg_attr(
    not(all(kincal_mukca_repo, kincal_shared_data)),
    ignore = "needs KINCAL_MUKCA_REPO (a checkout of platonics-delft/kinematics_calibration) and ../shared/data"
)]
fn elastostatic_beats_the_published_calibrations_of_other_pandas_on_held_out_placements() {
    let repo = PathBuf::from(std::env::var("KINCAL_MUKCA_REPO").unwrap());
    let masses = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mukca/panda-link-masses.yaml")
        .canonicalize()
        .unwrap();
    let urdf = repo.join("urdf/panda.urdf");
    let dir = tempfile::tempdir().unwrap();
    // compliances alone, and with the lost-motion term (2 N*m)
    let ext = format!(
        "  - {{name: elastic, type: elastostatic, link_masses: {}}}\n",
        masses.display()
    );
    let ext_lm = ext.replace("}\n", ", lost_motion: 2}\n");
    let variants = [
        ("rigid", ("", "")),
        (
            "elastic",
            (
                ext.as_str(),
                "  - {match: \"elastic.*\", bounds: [0, 1.0e-4]}\n",
            ),
        ),
        (
            "lost",
            (
                ext_lm.as_str(),
                "  - {match: \"elastic.*.compliance\", bounds: [0, 1.0e-4]}\n  - {match: \"elastic.*.lost_motion\", bounds: [0, 1.0e-3]}\n",
            ),
        ),
    ];
    let mut robots: Vec<String> = std::fs::read_dir(repo.join("calibrated_urdf"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("panda_calibrated.urdf").exists())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|r| repo.join("data").join(r).is_dir())
        .collect();
    robots.sort();
    assert!(
        !robots.is_empty(),
        "no calibrated_urdf/<robot> with data in {}",
        repo.display()
    );
    let (mut log_rigid, mut log_ext, mut log_lost, mut n) = (0.0, 0.0, 0.0, 0usize);
    for robot in &robots {
        let data = repo.join("data").join(robot);
        let places = placements(&data);
        if places.len() < 2 {
            continue;
        }
        let published = repo
            .join("calibrated_urdf")
            .join(robot)
            .join("panda_calibrated.urdf");
        // the published model's training placement
        let given =
            std::fs::read_to_string(repo.join("calibrated_urdf").join(robot).join("config.yaml"))
                .ok()
                .and_then(|s| {
                    let v: serde_yaml::Value = serde_yaml::from_str(&s).ok()?;
                    let p = v
                        .get("data_path")?
                        .as_str()?
                        .trim_end_matches('/')
                        .to_string();
                    Some(p.rsplit('/').next()?.to_string())
                })
                .filter(|p| places.contains(p));
        let train = match given {
            Some(p) => p,
            None => {
                // score it on every placement (the first one as the run's own measurement)
                let cfg = dir.path().join(format!("{robot}-all.yaml"));
                let all = config(
                    &urdf,
                    &data,
                    &places[0],
                    &places,
                    ("", ""),
                    &dir.path().join("none"),
                );
                std::fs::write(&cfg, all).unwrap();
                let s = score(&cfg, &[("published", &published)]);
                let best = s.iter().min_by(|a, b| a.2.total_cmp(&b.2)).unwrap();
                if best.1 == "train" {
                    places[0].clone()
                } else {
                    best.1.clone()
                }
            }
        };
        let mut dirs = Vec::new();
        for (tag, e) in variants {
            let out = dir.path().join(format!("{robot}-{tag}"));
            let cfg = dir.path().join(format!("{robot}-{tag}.yaml"));
            std::fs::write(&cfg, config(&urdf, &data, &train, &places, e, &out)).unwrap();
            crate::common::kincal_ok(&["calibrate", cfg.to_str().unwrap(), "--quiet"]);
            dirs.push((cfg, out.join("calibrated.urdf")));
        }
        assert!(dirs[1].1.with_file_name("extensions.yaml").exists());
        assert!(dirs[2].1.with_file_name("extensions.yaml").exists());
        let rows = score(
            &dirs[0].0,
            &[
                ("published", &published),
                ("rigid", &dirs[0].1),
                ("elastic", &dirs[1].1),
                ("lost", &dirs[2].1),
            ],
        );
        let get = |m: &str, s: &str| rows.iter().find(|r| r.0 == m && r.1 == s).unwrap().2;
        for p in places.iter().filter(|p| **p != train) {
            let pu = get("published", p);
            let (ri, el, lo) = (get("rigid", p), get("elastic", p), get("lost", p));
            eprintln!(
                "{robot} trained on {train}, held out {p:<13} consistency: published {:.4} mm; kincal rigid {:.3}x, + compliance {:.3}x, + compliance and lost motion {:.3}x",
                pu * 1e3,
                ri / pu,
                el / pu,
                lo / pu
            );
            log_rigid += (ri / pu).ln();
            log_ext += (el / pu).ln();
            log_lost += (lo / pu).ln();
            n += 1;
        }
    }
    let gm = |l: f64| (l / n as f64).exp();
    let (gm_rigid, gm_ext, gm_lost) = (gm(log_rigid), gm(log_ext), gm(log_lost));
    eprintln!(
        "{n} held-out placements of {}: geometric mean / published: kincal rigid {gm_rigid:.3}, + compliance {gm_ext:.3}, + compliance and lost motion {gm_lost:.3}",
        robots.join(", ")
    );
    assert!(n >= 3, "{n}");
    assert!(gm_ext <= 0.95 && gm_lost <= 0.95, "{gm_ext} {gm_lost}");
    assert!(gm_rigid <= 1.05, "{gm_rigid}");
}
