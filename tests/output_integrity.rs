//! The output directory is one unit: after a SIGKILL at any instant, concurrent runs, or a run
//! that does not converge, the directory holds one complete set of one run (or the previous
//! one), nothing is left behind by the next run, and file modes follow the umask.

use kincal::simulate::Rng;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

const KINCAL: &str = env!("CARGO_BIN_EXE_kincal");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const SET: [&str; 7] = [
    "calibrated.dh.yaml",
    "calibrated.urdf",
    "distances.svg",
    "report.html",
    "report.json",
    "report.md",
    "residuals.svg",
];

/// A simulated experiment (`points` x `poses`) in `dir`; returns its config.
fn simulate(dir: &Path, points: usize, poses: usize) -> PathBuf {
    std::fs::copy(
        Path::new(ROOT).join("robots/ur10e.dh.yaml"),
        dir.join("ur10e.dh.yaml"),
    )
    .unwrap();
    let spec = dir.join("spec.yaml");
    std::fs::write(
        &spec,
        format!(
            "robot: {{dh: ur10e.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntruth: {{length: 0.5, angle: 0.05}}\ntool: [0, 0, 120]\npoints: {points}\nposes_per_point: {poses}\norientation_spread: 50\npointing_noise: 0.05\nseed: 11\n"
        ),
    )
    .unwrap();
    let sim = dir.join("sim");
    let o = Command::new(KINCAL)
        .args(["--quiet", "simulate", spec.to_str().unwrap(), "--out"])
        .arg(&sim)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    sim.join("config.yaml")
}

fn calibrate(cfg: &Path, out: &Path) -> Command {
    let mut c = Command::new(KINCAL);
    c.args(["--quiet", "calibrate"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn names(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

/// The run id of a complete set in `out`, or a panic saying what is mixed or missing.
fn whole_set(out: &Path) -> String {
    let want: BTreeSet<String> = SET.iter().map(|s| s.to_string()).collect();
    assert_eq!(names(out), want, "{}: not one complete set", out.display());
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let id = rep["run_id"].as_str().unwrap().to_string();
    assert!(!id.is_empty());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains(&format!("run: `{id}`")),
        "report.md of another run"
    );
    for svg in ["distances.svg", "residuals.svg"] {
        let s = std::fs::read_to_string(out.join(svg)).unwrap();
        assert!(
            s.starts_with(&format!("<!-- kincal run {id} -->")),
            "{svg} of another run"
        );
        assert!(s.trim_end().ends_with("</svg>"), "{svg} truncated");
    }
    // the exported model of this run reloads
    kincal::model::DhModel::load(&out.join("calibrated.dh.yaml")).unwrap();
    id
}

/// Only the output directory and its lock remain beside it.
fn no_leftovers(parent: &Path, name: &str) {
    let got = names(parent);
    let extra: Vec<&String> = got
        .iter()
        .filter(|n| *n != name && **n != format!(".{name}.lock") && *n != "sim")
        .filter(|n| *n != "spec.yaml" && *n != "ur10e.dh.yaml")
        .collect();
    assert!(extra.is_empty(), "left behind: {extra:?}");
}

/// The staging directories of output `name` in `parent` (a run is publishing while one exists).
fn staging_dirs(parent: &Path, name: &str) -> Vec<String> {
    let prefix = format!(".{name}.staging-");
    names(parent)
        .into_iter()
        .filter(|n| n.starts_with(&prefix))
        .collect()
}

/// Polls `parent` every 100 us while `child` runs: the instants (since `t0`) at which a staging
/// directory of `out` was first and last seen, `None` if the run ended before one was seen.
fn watch_staging(
    child: &mut std::process::Child,
    parent: &Path,
    t0: Instant,
    stop_at_first: bool,
) -> Option<(std::time::Duration, std::time::Duration)> {
    let mut seen: Option<(std::time::Duration, std::time::Duration)> = None;
    loop {
        if !staging_dirs(parent, "out").is_empty() {
            let t = t0.elapsed();
            seen = Some(seen.map_or((t, t), |(a, _)| (a, t)));
            if stop_at_first {
                return seen;
            }
        }
        if child.try_wait().unwrap().is_some() {
            return seen;
        }
        std::thread::sleep(std::time::Duration::from_micros(100));
    }
}

/// SIGKILL at any instant of a run, and SIGKILL while the set is being published (a staging
/// directory exists): the output directory always holds one complete set, the previous one or
/// the killed run's. The kills of the second kind are checked to have landed inside the publish
/// window (the killed run left its staging directory behind), so the test cannot pass by
/// killing only before or after the publish.
#[cfg(unix)]
#[test]
fn sigkill_at_any_instant_leaves_one_complete_set() {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    let cfg = simulate(dir.path(), 8, 400);
    let out = dir.path().join("out");
    // the duration of an undisturbed run and its publish window (the time a staging directory
    // was seen), each the shortest of three
    let mut full = std::time::Duration::MAX;
    let mut window = std::time::Duration::MAX;
    for _ in 0..3 {
        let t0 = Instant::now();
        let mut child = calibrate(&cfg, &out).spawn().unwrap();
        let seen = watch_staging(&mut child, dir.path(), t0, false);
        assert!(child.wait().unwrap().success());
        full = full.min(t0.elapsed());
        let (a, b) = seen.expect("a run publishes through a staging directory");
        window = window.min(b - a);
    }
    let mut ids = BTreeSet::from([whole_set(&out)]);
    let mut rng = Rng::new(30);
    let (mut killed, mut finished) = (0, 0);
    let (mut aimed, mut mid_publish, mut new_sets) = (0, 0, 0);
    for trial in 0..30 {
        let before = whole_set(&out);
        let mut child = calibrate(&cfg, &out).spawn().unwrap();
        let t0 = Instant::now();
        let aim = trial % 2 == 1;
        if aim {
            // into the publish window: once the staging directory exists, within the window
            aimed += 1;
            if watch_staging(&mut child, dir.path(), t0, true).is_some() {
                std::thread::sleep(window.mul_f64(rng.range(0.0, 1.0)));
            }
        } else {
            // uniform over the whole run (and beyond: runs are slower on a loaded machine)
            std::thread::sleep(full.mul_f64(rng.range(0.0, 1.5)));
        }
        let _ = child.kill(); // SIGKILL
        let status = child.wait().unwrap();
        let was_killed = status.signal() == Some(9);
        if was_killed {
            killed += 1;
        } else {
            assert!(status.success(), "{status:?}");
            finished += 1;
        }
        // killed with its staging directory still there: the kill landed mid-publish
        if aim && was_killed && !staging_dirs(dir.path(), "out").is_empty() {
            mid_publish += 1;
        }
        // one complete set: the previous one, or the killed run's if it got past the switch
        let id = whole_set(&out);
        if id != before {
            assert!(!ids.contains(&id), "an older set came back: {id}");
            new_sets += 1;
        }
        ids.insert(id);
    }
    eprintln!(
        "30 SIGKILL trials: {killed} killed, {finished} finished before the kill; run {full:?}, publish window {window:?}; {mid_publish} of {aimed} aimed kills landed mid-publish; {new_sets} new sets"
    );
    // measured 2026-12-23 on a loaded 2-core machine: 15 of 15 in four runs (guard: 13, two
    // misses allowed for a machine slower than during the three timing runs)
    assert!(
        mid_publish >= 13,
        "{mid_publish} of {aimed} kills mid-publish"
    );
    // the next run cleans up whatever the killed ones left
    let o = calibrate(&cfg, &out).output().unwrap();
    assert!(o.status.success());
    whole_set(&out);
    no_leftovers(dir.path(), "out");
}

#[test]
fn ten_concurrent_runs_into_one_directory_leave_one_set() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = simulate(dir.path(), 4, 40);
    let out = dir.path().join("out");
    let children: Vec<_> = (0..10)
        .map(|_| calibrate(&cfg, &out).spawn().unwrap())
        .collect();
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    whole_set(&out);
    no_leftovers(dir.path(), "out");
}

#[test]
fn a_run_that_does_not_converge_leaves_the_good_set_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = simulate(dir.path(), 3, 30);
    let out = dir.path().join("out");
    let o = calibrate(&cfg, &out).output().unwrap();
    assert!(o.status.success());
    let good = whole_set(&out);
    let before: Vec<Vec<u8>> = SET
        .iter()
        .map(|f| std::fs::read(out.join(f)).unwrap())
        .collect();
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("max_iterations: 100", "max_iterations: 1");
    let bad_cfg = cfg.with_file_name("one-iteration.yaml");
    std::fs::write(&bad_cfg, text).unwrap();
    let o = calibrate(&bad_cfg, &out).output().unwrap();
    assert!(!o.status.success(), "one iteration cannot converge");
    let err = String::from_utf8_lossy(&o.stderr);
    let failed = dir.path().join("out.failed");
    assert!(
        err.contains("did not converge") && err.contains(&failed.display().to_string()),
        "{err}"
    );
    assert_eq!(whole_set(&out), good);
    for (f, b) in SET.iter().zip(&before) {
        assert_eq!(&std::fs::read(out.join(f)).unwrap(), b, "{f} changed");
    }
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(failed.join("report.json")).unwrap())
            .unwrap();
    assert_ne!(rep["status"], "converged");
    assert_ne!(whole_set(&failed), good);
}

#[cfg(unix)]
#[test]
fn file_modes_follow_the_umask() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let cfg = simulate(dir.path(), 3, 20);
    for (umask, file_mode, dir_mode) in [("022", 0o644, 0o755), ("027", 0o640, 0o750)] {
        let out = dir.path().join(format!("out{umask}"));
        let st = Command::new("sh")
            .arg("-c")
            .arg(format!(
                "umask {umask}; exec \"$0\" --quiet calibrate \"$1\" --out \"$2\""
            ))
            .arg(KINCAL)
            .arg(&cfg)
            .arg(&out)
            .status()
            .unwrap();
        assert!(st.success());
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&out), dir_mode, "umask {umask}: the directory");
        for f in SET {
            assert_eq!(mode(&out.join(f)), file_mode, "umask {umask}: {f}");
        }
    }
}

#[test]
fn an_existing_directory_with_foreign_files_is_refused_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = simulate(dir.path(), 3, 20);
    let out = dir.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("thesis.tex"), b"keep me").unwrap();
    let o = calibrate(&cfg, &out).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("thesis.tex"), "{err}");
    assert_eq!(names(&out), BTreeSet::from(["thesis.tex".to_string()]));
}
