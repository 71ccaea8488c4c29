//! Hostile robot and joint names survive `calibrated.dh.yaml` (DH write -> load) and
//! `kincal convert` in both directions (DH YAML -> URDF -> DH YAML).

use kincal::model::DhModel;
use std::path::Path;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// 24 names that break naive YAML or XML writers.
const HOSTILE: [&str; 24] = [
    "a: b",
    "j #1",
    "j,1",
    "[j1]",
    "*b",
    "- x",
    "j{1}",
    "&a",
    "'q'",
    "\"dq\"",
    "yes",
    "null",
    "1.5",
    "~",
    "!tag",
    "%x",
    "@at",
    "`bt`",
    "j\\1",
    "ünï cødé ✓",
    "<x&y>",
    "--",
    "?q",
    "| l",
];

/// The UR10e table with robot and joint names taken from `names` (robot first).
fn ur10e_named(names: &[&str]) -> DhModel {
    let mut dh = DhModel::load(&Path::new(ROOT).join("robots/ur10e.dh.yaml")).unwrap();
    dh.name = names[0].to_string();
    for (r, n) in dh.rows.iter_mut().zip(&names[1..]) {
        r.name = n.to_string();
    }
    dh
}

fn same_table(a: &DhModel, b: &DhModel, tol: f64) {
    assert_eq!(a.rows.len(), b.rows.len());
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(x.name, y.name);
        for (u, v) in [
            (x.theta, y.theta),
            (x.d, y.d),
            (x.a, y.a),
            (x.alpha, y.alpha),
        ] {
            assert!((u - v).abs() < tol, "{}: {u} vs {v}", x.name);
        }
    }
}

#[test]
fn hostile_names_round_trip_through_the_dh_writer() {
    // every name as the robot name and as a joint name, with line breaks and tabs too
    let mut all: Vec<String> = HOSTILE.iter().map(|s| s.to_string()).collect();
    all.extend([
        "tab\there".into(),
        "new\nline".into(),
        " lead".into(),
        "trail ".into(),
        "".into(),
    ]);
    for chunk in all.chunks(7) {
        let fillers = ["f1", "f2", "f3", "f4", "f5", "f6", "f7"];
        let mut names: Vec<&str> = chunk.iter().map(String::as_str).collect();
        for f in fillers {
            if names.len() < 7 {
                names.push(f);
            }
        }
        let dh = ur10e_named(&names);
        let text = dh.to_yaml();
        let back =
            DhModel::parse(&text, "calibrated.dh.yaml").unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(back.name, dh.name, "{text}");
        same_table(&dh, &back, 1e-12);
        // human-readable: one flow mapping per joint
        assert_eq!(text.matches("  - {name: ").count(), 6, "{text}");
    }
    // simple names stay unquoted
    let plain = DhModel::load(&Path::new(ROOT).join("robots/ur10e.dh.yaml")).unwrap();
    assert!(plain.to_yaml().contains("name: ur10e\n"));
    assert!(plain.to_yaml().contains("{name: shoulder_pan_joint,"));
}

#[test]
fn hostile_names_round_trip_through_convert_both_ways() {
    let kincal = env!("CARGO_BIN_EXE_kincal");
    let dir = tempfile::tempdir().unwrap();
    for (c, chunk) in HOSTILE.chunks(6).enumerate() {
        // robot name from the list too (rotated), joints the chunk
        let mut names = vec![HOSTILE[(c * 5 + 3) % HOSTILE.len()]];
        names.extend(chunk);
        let dh = ur10e_named(&names);
        let src = dir.path().join(format!("r{c}.dh.yaml"));
        std::fs::write(&src, dh.to_yaml()).unwrap();
        let urdf = dir.path().join(format!("r{c}.urdf"));
        let back = dir.path().join(format!("r{c}.back.dh.yaml"));
        for (input, to, output) in [(&src, "urdf", &urdf), (&urdf, "dh", &back)] {
            let o = Command::new(kincal)
                .args([
                    "convert",
                    input.to_str().unwrap(),
                    "--to",
                    to,
                    "-o",
                    output.to_str().unwrap(),
                ])
                .output()
                .unwrap();
            assert!(
                o.status.success(),
                "{names:?}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        let text = std::fs::read_to_string(&urdf).unwrap();
        roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{names:?}: {e}\n{text}"));
        let urdf_model = kincal::model::urdf::load_urdf(&urdf, None, None).unwrap();
        let joint_names: Vec<&str> = urdf_model
            .chain
            .joints
            .iter()
            .map(|j| j.name.as_str())
            .collect();
        assert_eq!(joint_names, &names[1..], "URDF joint names");
        let b = DhModel::load(&back).unwrap();
        let got: Vec<&str> = b.rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(got, &names[1..], "DH joint names after URDF -> DH");
        assert_eq!(b.name, names[0], "robot name after DH -> URDF -> DH");
        same_table(&dh, &DhModel::load(&src).unwrap(), 1e-12);
    }
}
