//! Robot models: URDF loading (edge cases and errors), DH YAML errors, URDF generation,
//! the DH form of a chain, and patching calibrated numbers into a user's URDF.

use kincal::kinematics::KinematicModel;
use kincal::model::dh_from_chain::dh_of_chain;
use kincal::model::urdf::{UrdfSource, chain_to_urdf, load_urdf, parse_urdf, patch_urdf, rpy_of};
use kincal::model::{Chain, DhModel, JointKind, ModelError};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use std::path::PathBuf;

fn robot(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("robots")
        .join(name)
}

const DH_ROBOTS: [&str; 2] = ["ur10e.dh.yaml", "prismatic.dh.yaml"];
const URDF_ROBOTS: [&str; 3] = ["ur10e.urdf", "skewed7.urdf", "prismatic.urdf"];

/// Pose difference at a 1 m lever: max distance of the frame origin and unit axis points.
fn pose_err(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    [Vector3::zeros(), Vector3::x(), Vector3::y(), Vector3::z()]
        .iter()
        .map(|p| ((a * Point3::from(*p)) - (b * Point3::from(*p))).norm())
        .fold(0.0, f64::max)
}

/// Joint values for a chain from raw random numbers in [-1, 1] (angles up to ±3.2 rad,
/// prismatic strokes up to ±0.3 m).
fn q_for(chain: &Chain, raw: &[f64]) -> Vec<f64> {
    chain
        .joints
        .iter()
        .zip(raw)
        .map(|(j, r)| match j.kind {
            JointKind::Revolute => 3.2 * r,
            JointKind::Prismatic => 0.3 * r,
        })
        .collect()
}

fn err_of(r: Result<UrdfSource, ModelError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(
            msg.contains(p),
            "error message `{msg}` should contain `{p}`"
        );
    }
}

/// A two-joint robot with the given joint bodies (XML inside the two `<joint>` elements).
fn two_joint(j1: &str, j1_type: &str, j2: &str, j2_type: &str) -> String {
    format!(
        r#"<robot name="t">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="j1" type="{j1_type}"><parent link="a"/><child link="b"/>{j1}</joint>
  <joint name="j2" type="{j2_type}"><parent link="b"/><child link="c"/>{j2}</joint>
</robot>"#
    )
}

// ---------------------------------------------------------------------------------------
// URDF loading

#[test]
fn urdf_continuous_joint_is_revolute_without_limits() {
    let t = two_joint(
        r#"<axis xyz="0 0 1"/>"#,
        "continuous",
        r#"<axis xyz="0 1 0"/><limit lower="-1" upper="2" effort="1" velocity="1"/>"#,
        "revolute",
    );
    let s = parse_urdf(&t, "c.urdf", None, None).unwrap();
    assert_eq!(s.chain.dof(), 2);
    let j = &s.chain.joints[0];
    assert_eq!(
        (j.kind, j.lower, j.upper),
        (JointKind::Revolute, None, None)
    );
    let j = &s.chain.joints[1];
    assert_eq!((j.lower, j.upper), (Some(-1.0), Some(2.0)));
    assert_eq!(
        (
            s.chain.base_link.as_str(),
            s.chain.tip_link.as_str(),
            s.chain.name.as_str()
        ),
        ("a", "c", "t")
    );
    assert_eq!(s.chain.tool, None);
    assert_eq!(s.robot_name, "t");
}

#[test]
fn urdf_prismatic_limits_and_kind() {
    let t = two_joint(
        r#"<axis xyz="1 0 0"/><limit lower="0" upper="0.3" effort="1" velocity="1"/>"#,
        "prismatic",
        r#"<axis xyz="0 0 1"/><limit effort="1" velocity="1"/>"#,
        "revolute",
    );
    let s = parse_urdf(&t, "p.urdf", None, None).unwrap();
    assert_eq!(s.chain.joints[0].kind, JointKind::Prismatic);
    assert_eq!(
        (s.chain.joints[0].lower, s.chain.joints[0].upper),
        (Some(0.0), Some(0.3))
    );
    // Limit attributes that are absent give no limit.
    assert_eq!(
        (s.chain.joints[1].lower, s.chain.joints[1].upper),
        (None, None)
    );
    let p = s.chain.tip_pose(&[0.25, 0.0]).translation.vector;
    assert!((p - Vector3::new(0.25, 0.0, 0.0)).norm() < 1e-15);
}

#[test]
fn urdf_zero_axis_is_an_error() {
    let t = two_joint(r#"<axis xyz="0 0 0"/>"#, "continuous", "", "fixed");
    let m = err_of(parse_urdf(&t, "zero.urdf", None, None));
    assert_names(&m, &["zero.urdf", "joint 'j1'", "line 3", "zero"]);
}

#[test]
fn urdf_axis_is_normalised() {
    let t = two_joint(r#"<axis xyz="0 3 4"/>"#, "continuous", "", "fixed");
    let s = parse_urdf(&t, "n.urdf", None, None).unwrap();
    assert!((s.chain.joints[0].axis - Vector3::new(0.0, 0.6, 0.8)).norm() < 1e-15);
    assert!((s.chain.joints[0].axis.norm() - 1.0).abs() < 1e-15);
}

#[test]
fn urdf_missing_origin_and_axis_use_defaults() {
    // No <origin>: identity; no <axis>: (1, 0, 0).
    let t = two_joint("", "continuous", r#"<origin xyz="0 0 1"/>"#, "fixed");
    let s = parse_urdf(&t, "d.urdf", None, None).unwrap();
    let j = &s.chain.joints[0];
    assert_eq!(j.origin, Isometry3::identity());
    assert_eq!(j.axis, Vector3::x());
    assert_eq!(s.movable[0].own_origin, Isometry3::identity());
    assert_eq!(s.tip_fixed, vec!["j2".to_string()]);
    assert!((s.chain.tip.translation.vector - Vector3::z()).norm() < 1e-15);
}

#[test]
fn urdf_floating_and_planar_joints_are_errors() {
    for kind in ["floating", "planar"] {
        let t = two_joint(r#"<axis xyz="0 0 1"/>"#, "continuous", "", kind);
        let m = err_of(parse_urdf(&t, "f.urdf", None, None));
        assert_names(&m, &["f.urdf", "joint 'j2'", kind, "not supported"]);
    }
}

#[test]
fn urdf_unknown_joint_type_is_an_error() {
    let t = two_joint(r#"<axis xyz="0 0 1"/>"#, "continuous", "", "hinge");
    let m = err_of(parse_urdf(&t, "u.urdf", None, None));
    assert_names(&m, &["u.urdf", "joint 'j2'", "hinge"]);
}

const TREE: &str = r#"<robot name="tree">
  <link name="world"/>
  <link name="base_link"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="camera"/>
  <link name="tool0"/>
  <joint name="world_joint" type="fixed"><parent link="world"/><child link="base_link"/><origin xyz="1 0 0"/></joint>
  <joint name="q1" type="continuous"><parent link="base_link"/><child link="l1"/><axis xyz="0 0 1"/><origin xyz="0 0 0.3"/></joint>
  <joint name="q2" type="continuous"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/><origin xyz="0 0 0.4"/></joint>
  <joint name="cam" type="fixed"><parent link="l1"/><child link="camera"/></joint>
  <joint name="t0" type="fixed"><parent link="l2"/><child link="tool0"/><origin xyz="0 0 0.1"/></joint>
</robot>"#;

#[test]
fn urdf_tree_with_several_leaves_lists_candidates() {
    let m = err_of(parse_urdf(TREE, "tree.urdf", None, None));
    assert_names(&m, &["tree.urdf", "camera", "tool0", "tip"]);
}

#[test]
fn urdf_explicit_base_and_tip_in_a_tree() {
    let s = parse_urdf(TREE, "tree.urdf", Some("base_link"), Some("tool0")).unwrap();
    assert_eq!(s.chain.joint_names(), vec!["q1", "q2"]);
    assert_eq!(
        (s.chain.base_link.as_str(), s.chain.tip_link.as_str()),
        ("base_link", "tool0")
    );
    assert!(
        (s.chain.tip_pose(&[0.0, 0.0]).translation.vector - Vector3::new(0.0, 0.0, 0.8)).norm()
            < 1e-15
    );
    // From the root, the fixed world joint is folded into q1's origin.
    let s = parse_urdf(TREE, "tree.urdf", None, Some("tool0")).unwrap();
    assert_eq!(s.chain.base_link, "world");
    assert!((s.movable[0].pre_fixed.translation.vector - Vector3::x()).norm() < 1e-15);
    assert!(
        (s.chain.joints[0].origin.translation.vector - Vector3::new(1.0, 0.0, 0.3)).norm() < 1e-15
    );
    // The camera branch as the tip.
    let s = parse_urdf(TREE, "tree.urdf", Some("base_link"), Some("camera")).unwrap();
    assert_eq!(s.chain.joint_names(), vec!["q1"]);
    assert_eq!(s.tip_fixed, vec!["cam".to_string()]);
}

#[test]
fn urdf_broken_chain_is_an_error() {
    // tip not below base
    let m = err_of(parse_urdf(TREE, "tree.urdf", Some("l2"), Some("camera")));
    assert_names(&m, &["tree.urdf", "link 'camera'", "not reachable", "'l2'"]);
    // base and tip with no movable joint in between
    let m = err_of(parse_urdf(TREE, "tree.urdf", Some("l2"), Some("tool0")));
    assert_names(&m, &["tree.urdf", "no movable joint"]);
}

#[test]
fn urdf_unknown_link_names_are_errors() {
    let m = err_of(parse_urdf(TREE, "tree.urdf", Some("nope"), None));
    assert_names(&m, &["tree.urdf", "link 'nope'", "unknown base link"]);
    let m = err_of(parse_urdf(TREE, "tree.urdf", None, Some("tool9")));
    assert_names(&m, &["tree.urdf", "link 'tool9'", "unknown tip link"]);
    let t = TREE.replace(r#"<child link="l2"/>"#, r#"<child link="l_two"/>"#);
    let m = err_of(parse_urdf(&t, "tree.urdf", None, Some("tool0")));
    assert_names(&m, &["tree.urdf", "joint 'q2'", "'l_two'", "not defined"]);
}

#[test]
fn urdf_nan_in_origin_is_an_error() {
    for (body, what) in [
        (r#"<origin xyz="0 NaN 0"/>"#, "xyz"),
        (r#"<origin rpy="0 0 nan"/>"#, "rpy"),
        (r#"<origin xyz="0 inf 0"/>"#, "xyz"),
        (r#"<origin xyz="0 0"/>"#, "xyz"),
        (r#"<origin xyz="0 zero 0"/>"#, "xyz"),
    ] {
        let t = two_joint(body, "continuous", "", "fixed");
        let m = err_of(parse_urdf(&t, "nan.urdf", None, None));
        assert_names(&m, &["nan.urdf", "joint 'j1'", "line 3", what]);
    }
    let t = two_joint(r#"<axis xyz="0 0 NaN"/>"#, "continuous", "", "fixed");
    assert_names(
        &err_of(parse_urdf(&t, "nan.urdf", None, None)),
        &["nan.urdf", "joint 'j1'", "axis"],
    );
    let t = two_joint(
        r#"<axis xyz="0 0 1"/><limit lower="nan" upper="1" effort="1" velocity="1"/>"#,
        "revolute",
        "",
        "fixed",
    );
    assert_names(
        &err_of(parse_urdf(&t, "nan.urdf", None, None)),
        &["nan.urdf", "joint 'j1'", "lower"],
    );
}

#[test]
fn urdf_malformed_xml_names_the_line() {
    let t = "<robot name=\"x\">\n  <link name=\"a\">\n  <link name=\"b\"/>\n</robot>\n";
    let m = err_of(parse_urdf(t, "bad.urdf", None, None));
    assert_names(&m, &["bad.urdf", "malformed XML", "line 4"]);
    let m = err_of(parse_urdf("", "empty.urdf", None, None));
    assert_names(&m, &["empty.urdf"]);
    let m = err_of(parse_urdf(
        "<sdf version=\"1.6\"/>",
        "model.sdf",
        None,
        None,
    ));
    assert_names(&m, &["model.sdf", "<robot>"]);
    let m = err_of(load_urdf(&robot("no_such_file.urdf"), None, None));
    assert_names(&m, &["no_such_file.urdf", "cannot read"]);
}

#[test]
fn urdf_structure_errors_name_the_element() {
    let t = TREE.replace(
        r#"<joint name="cam" type="fixed"><parent link="l1"/>"#,
        r#"<joint name="q1" type="fixed"><parent link="l1"/>"#,
    );
    assert_names(
        &err_of(parse_urdf(&t, "dup.urdf", None, None)),
        &["dup.urdf", "joint 'q1'", "duplicate"],
    );
    let t = TREE.replace(
        r#"<joint name="cam" type="fixed"><parent link="l1"/><child link="camera"/>"#,
        r#"<joint name="cam" type="fixed"><parent link="l1"/><child link="l2"/>"#,
    );
    assert_names(
        &err_of(parse_urdf(&t, "two.urdf", None, Some("tool0"))),
        &["two.urdf", "link 'l2'", "two joints"],
    );
    let t = TREE.replace(
        r#"<parent link="l1"/><child link="l2"/>"#,
        r#"<child link="l2"/>"#,
    );
    assert_names(
        &err_of(parse_urdf(&t, "np.urdf", None, Some("tool0"))),
        &["np.urdf", "joint 'q2'", "<parent"],
    );
    let x = r#"<robot name="x" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:include filename="a.xacro"/></robot>"#;
    assert_names(
        &err_of(parse_urdf(x, "r.urdf.xacro", None, None)),
        &["r.urdf.xacro", "xacro"],
    );
    let t = two_joint(
        r#"<axis xyz="0 0 1"/><mimic joint="j2"/>"#,
        "continuous",
        r#"<axis xyz="0 0 1"/>"#,
        "continuous",
    );
    assert_names(
        &err_of(parse_urdf(&t, "mimic.urdf", None, None)),
        &["mimic.urdf", "joint 'j1'", "mimic"],
    );
}

#[test]
fn urdf_fixed_joints_collapse() {
    let t = r#"<robot name="f">
  <link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/><link name="f"/>
  <joint name="f1" type="fixed"><parent link="a"/><child link="b"/><origin xyz="0 0 1" rpy="0 0 1.5707963267948966"/></joint>
  <joint name="f2" type="fixed"><parent link="b"/><child link="c"/><origin xyz="1 0 0"/></joint>
  <joint name="m" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0 0 0.5"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="f3" type="fixed"><parent link="d"/><child link="e"/><origin xyz="0.1 0 0"/></joint>
  <joint name="f4" type="fixed"><parent link="e"/><child link="f"/><origin xyz="0 0.2 0" rpy="0.3 0 0"/></joint>
</robot>"#;
    let s = parse_urdf(t, "f.urdf", None, None).unwrap();
    assert_eq!(s.chain.dof(), 1);
    assert_eq!(s.tip_fixed, vec!["f3".to_string(), "f4".to_string()]);
    // f1 * f2: z up 1, then 1 m along the rotated x (= world y).
    assert!(
        (s.movable[0].pre_fixed.translation.vector - Vector3::new(0.0, 1.0, 1.0)).norm() < 1e-15
    );
    assert!(
        (s.chain.joints[0].origin.translation.vector - Vector3::new(0.0, 1.0, 1.5)).norm() < 1e-15
    );
    assert_eq!(
        s.chain.joints[0].origin,
        s.movable[0].pre_fixed * s.movable[0].own_origin
    );
    assert!((s.chain.tip.translation.vector - Vector3::new(0.1, 0.2, 0.0)).norm() < 1e-15);
    assert!((s.chain.tip.rotation.angle() - 0.3).abs() < 1e-15);
}

#[test]
fn shipped_urdfs_load() {
    for name in URDF_ROBOTS {
        let s = load_urdf(&robot(name), None, None).unwrap();
        assert!(s.chain.dof() >= 4, "{name}");
        for (j, m) in s.chain.joints.iter().zip(&s.movable) {
            assert_eq!(j.origin, m.pre_fixed * m.own_origin);
            assert_eq!(j.name, m.name);
        }
    }
    let s = load_urdf(&robot("ur10e.urdf"), None, None).unwrap();
    assert_eq!(s.chain.tip_link, "tool0");
    assert_eq!(
        s.tip_fixed,
        vec![
            "wrist_3_flange_joint".to_string(),
            "flange_tool0_joint".to_string()
        ]
    );
    let s = load_urdf(&robot("skewed7.urdf"), None, None).unwrap();
    assert_eq!(s.chain.dof(), 7);
    assert_eq!(
        (s.chain.joints[6].lower, s.chain.joints[6].upper),
        (None, None)
    );
    assert!(s.movable[3].pre_fixed != Isometry3::identity());
}

// ---------------------------------------------------------------------------------------
// DH YAML errors

#[test]
fn dh_yaml_bad_input_names_file_and_key() {
    let good = "name: r\nconvention: dh\nunits: {length: mm, angle: deg}\njoints:\n  - {name: j1, theta: 0, d: 1, a: 2, alpha: 90}\n  - {name: j2, theta: 0, d: 0, a: 3, alpha: 0}\n";
    assert!(DhModel::parse(good, "r.dh.yaml").is_ok());
    let cases: [(String, &[&str]); 6] = [
        (
            "name: r\nconvention: dh\njoints: [ {name: j1, theta: 0\n".into(),
            &["bad.dh.yaml"],
        ),
        (
            good.replace("{name: j2,", "{name: j2, type: helical,"),
            &["bad.dh.yaml", "joints[1].type", "helical"],
        ),
        (
            good.replace("a: 3", "a: .nan"),
            &["bad.dh.yaml", "joints[1].a"],
        ),
        (
            good.replace("length: mm", "length: inch"),
            &["bad.dh.yaml", "units.length", "inch"],
        ),
        (
            good.replace("d: 1,", "d: 1, dd: 2,"),
            &["bad.dh.yaml", "dd"],
        ),
        (
            good.replace("convention: dh", "convention: xyz"),
            &["bad.dh.yaml", "convention"],
        ),
    ];
    for (text, parts) in cases.iter() {
        let e = DhModel::parse(text, "bad.dh.yaml")
            .expect_err(text)
            .to_string();
        assert_names(&e, parts);
    }
}

// ---------------------------------------------------------------------------------------
// Shipped robots: URDF == DH

#[test]
fn dh_tables_load_in_si() {
    let dh = DhModel::load(&robot("ur10e.dh.yaml")).unwrap();
    assert_eq!(dh.rows.len(), 6);
    assert!((dh.rows[1].a + 0.6127).abs() < 1e-15);
    assert!((dh.rows[0].alpha - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    assert_eq!(dh.tool, None);
    let names: Vec<&str> = dh.rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ]
    );
    let p = DhModel::load(&robot("prismatic.dh.yaml")).unwrap();
    assert_eq!(p.rows[2].kind, JointKind::Prismatic);
    assert_eq!(p.rows[2].upper, Some(0.15));
}

fn dh_chain(name: &str) -> Chain {
    DhModel::load(&robot(name)).unwrap().to_chain()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn ur10e_urdf_fk_equals_dh_fk(raw in prop::collection::vec(-1.0f64..1.0, 7)) {
        let dh = dh_chain("ur10e.dh.yaml");
        let u = load_urdf(&robot("ur10e.urdf"), None, None).unwrap().chain;
        prop_assert_eq!(u.joint_names(), dh.joint_names());
        let q = q_for(&dh, &raw);
        let e = pose_err(&u.tip_pose(&q), &dh.tip_pose(&q));
        prop_assert!(e < 1e-12, "tool0 vs DH frame 6: {e:e}");
    }

    #[test]
    fn prismatic_urdf_fk_equals_dh_fk(raw in prop::collection::vec(-1.0f64..1.0, 7)) {
        let dh = dh_chain("prismatic.dh.yaml");
        let u = load_urdf(&robot("prismatic.urdf"), None, None).unwrap().chain;
        prop_assert_eq!(u.joint_names(), dh.joint_names());
        let q = q_for(&dh, &raw);
        let e = pose_err(&u.tip_pose(&q), &dh.tip_pose(&q));
        prop_assert!(e < 1e-12, "{e:e}");
    }

    #[test]
    fn chain_to_urdf_reloads_with_identical_fk(raw in prop::collection::vec(-1.0f64..1.0, 7), tool in prop::array::uniform3(-0.2f64..0.2)) {
        for name in DH_ROBOTS {
            let mut dh = DhModel::load(&robot(name)).unwrap();
            for with_tool in [false, true] {
                dh.tool = with_tool.then(|| Vector3::from(tool));
                let chain = dh.to_chain();
                let text = chain_to_urdf(&chain, &dh.name);
                let q = q_for(&chain, &raw);
                // Flange frame.
                let back = parse_urdf(&text, "gen.urdf", Some("base_link"), Some("flange")).unwrap();
                prop_assert_eq!(back.chain.joint_names(), chain.joint_names());
                for (a, b) in back.chain.joints.iter().zip(&chain.joints) {
                    prop_assert_eq!((a.kind, a.lower, a.upper), (b.kind, b.lower, b.upper));
                }
                let e = pose_err(&back.chain.tip_pose(&q), &chain.tip_pose(&q));
                prop_assert!(e < 1e-12, "{name}: {e:e}");
                // Default tip: the TCP link if there is a tool.
                let back = parse_urdf(&text, "gen.urdf", None, None).unwrap();
                let expect_tip = if with_tool { "tcp" } else { "flange" };
                prop_assert_eq!(back.chain.tip_link.as_str(), expect_tip);
                let e = (back.chain.tip_pose(&q).translation.vector - chain.tool_point(&q)).norm();
                prop_assert!(e < 1e-12, "{name} tool point: {e:e}");
            }
        }
    }

    #[test]
    fn chain_to_urdf_of_urdf_chains_reloads(raw in prop::collection::vec(-1.0f64..1.0, 7)) {
        for name in URDF_ROBOTS {
            let chain = load_urdf(&robot(name), None, None).unwrap().chain;
            let back = parse_urdf(&chain_to_urdf(&chain, "x"), "gen.urdf", None, None).unwrap().chain;
            let q = q_for(&chain, &raw);
            let e = pose_err(&back.tip_pose(&q), &chain.tip_pose(&q));
            prop_assert!(e < 1e-12, "{name}: {e:e}");
        }
    }

    #[test]
    fn dh_of_chain_reproduces_shipped_robots(raw in prop::collection::vec(-1.0f64..1.0, 7)) {
        let mut chains: Vec<(String, Chain)> = URDF_ROBOTS.iter().map(|n| (n.to_string(), load_urdf(&robot(n), None, None).unwrap().chain)).collect();
        chains.extend(DH_ROBOTS.iter().map(|n| (n.to_string(), dh_chain(n))));
        for (name, chain) in chains {
            let (dh, flange, _notes) = dh_of_chain(&chain).unwrap();
            prop_assert_eq!(dh.rows.iter().map(|r| r.name.clone()).collect::<Vec<_>>(), chain.joint_names());
            let dc = dh.to_chain();
            let q = q_for(&chain, &raw);
            let e = pose_err(&(dc.tip_pose(&q) * flange), &chain.tip_pose(&q));
            prop_assert!(e < 1e-12, "{name}: {e:e}");
        }
    }

    #[test]
    fn rpy_round_trips_near_gimbal_lock(r in -3.1f64..3.1, y in -3.1f64..3.1, dp in -1e-6f64..1e-6, sign in prop::bool::ANY) {
        let p = if sign { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 } + dp;
        let q = UnitQuaternion::from_euler_angles(r, p, y);
        let [a, b, c] = rpy_of(&q);
        let back = UnitQuaternion::from_euler_angles(a, b, c);
        prop_assert!(back.angle_to(&q) < 1e-14, "{}", back.angle_to(&q));
    }

    #[test]
    fn parse_urdf_never_panics(pos in 0usize..10_000, len in 0usize..40, junk in "[ <>/=\"a-z0-9.\\-]{0,12}") {
        let text = std::fs::read_to_string(robot("ur10e.urdf")).unwrap();
        let mut start = pos.min(text.len());
        while !text.is_char_boundary(start) { start -= 1; }
        let mut end = (start + len).min(text.len());
        while !text.is_char_boundary(end) { end -= 1; }
        let mutated = format!("{}{}{}", &text[..start], junk, &text[end..]);
        let _ = parse_urdf(&mutated, "fuzz.urdf", None, None);
        let _ = parse_urdf(&mutated, "fuzz.urdf", Some("base_link"), Some("flange"));
    }
}

#[test]
fn dh_of_chain_ur10e_is_the_paper_table() {
    // The UR10e URDF's DH form is the paper's table (up to rounding), with identity base and flange.
    let chain = load_urdf(&robot("ur10e.urdf"), None, None).unwrap().chain;
    let (dh, flange, notes) = dh_of_chain(&chain).unwrap();
    let table = DhModel::load(&robot("ur10e.dh.yaml")).unwrap();
    assert!(
        pose_err(&dh.base, &Isometry3::identity()) < 1e-12,
        "{:?}",
        dh.base
    );
    assert!(
        pose_err(&flange, &Isometry3::identity()) < 1e-12,
        "{flange:?}"
    );
    // Joints 2-3-4 are parallel: d is not unique (the paper puts it all in d4, as does this).
    assert!(notes.iter().any(|n| n.contains("parallel")), "{notes:?}");
    for (a, b) in dh.rows.iter().zip(&table.rows) {
        for (x, y, what) in [
            (a.theta, b.theta, "theta"),
            (a.d, b.d, "d"),
            (a.a, b.a, "a"),
            (a.alpha, b.alpha, "alpha"),
        ] {
            assert!((x - y).abs() < 1e-12, "{} {what}: {x} vs {y}", a.name);
        }
    }
}

fn chain_of(joints: &[(Isometry3<f64>, Vector3<f64>, JointKind)], tip: Isometry3<f64>) -> Chain {
    Chain {
        name: "g".into(),
        base_link: "b".into(),
        tip_link: "t".into(),
        joints: joints
            .iter()
            .enumerate()
            .map(|(i, (o, a, k))| kincal::model::Joint {
                name: format!("j{i}"),
                kind: *k,
                axis: *a,
                origin: *o,
                lower: None,
                upper: None,
            })
            .collect(),
        tip,
        tool: Some(Vector3::new(0.0, 0.0, 0.1)),
    }
}

#[test]
fn dh_of_chain_special_geometries() {
    let iso = |x: f64, y: f64, z: f64, r: f64, p: f64, w: f64| {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    };
    let (rv, pr) = (JointKind::Revolute, JointKind::Prismatic);
    let cases: Vec<(&str, Chain)> = vec![
        // Coincident axes, then intersecting axes, off-base first axis.
        (
            "coincident",
            chain_of(
                &[
                    (iso(0.3, 0.2, 0.1, 0.2, 0.0, 0.0), Vector3::z(), rv),
                    (iso(0.0, 0.0, 0.4, 0.0, 0.0, 0.7), Vector3::z(), rv),
                    (iso(0.0, 0.0, 0.2, 0.0, 1.0, 0.0), Vector3::z(), rv),
                ],
                iso(0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
            ),
        ),
        // Anti-parallel axes and a non-principal axis.
        (
            "antiparallel",
            chain_of(
                &[
                    (iso(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), Vector3::y(), rv),
                    (
                        iso(0.5, 0.0, 0.0, std::f64::consts::PI, 0.0, 0.0),
                        Vector3::y(),
                        rv,
                    ),
                    (
                        iso(0.0, 0.1, 0.3, 0.0, 0.0, 0.0),
                        Vector3::new(0.0, 0.6, 0.8),
                        rv,
                    ),
                ],
                iso(0.0, 0.0, 0.2, 0.5, 0.2, 0.1),
            ),
        ),
        // Prismatic first, prismatic parallel to the previous axis, prismatic last.
        (
            "prismatic",
            chain_of(
                &[
                    (iso(0.2, 0.1, 0.0, 0.0, 0.0, 0.0), Vector3::x(), pr),
                    (iso(0.0, 0.0, 0.3, 0.0, 0.0, 0.0), Vector3::x(), pr),
                    (iso(0.0, 0.2, 0.1, 0.3, 0.0, 0.0), Vector3::z(), rv),
                    (iso(0.1, 0.0, 0.0, 0.0, 0.0, 0.0), Vector3::y(), pr),
                ],
                iso(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            ),
        ),
        // Tip z normal to the last axis; single joint.
        (
            "single",
            chain_of(
                &[(
                    iso(0.0, 0.0, 0.5, 0.4, 0.0, 0.0),
                    Vector3::new(1.0, 1.0, 0.0).normalize(),
                    rv,
                )],
                iso(0.1, 0.2, 0.3, 0.0, std::f64::consts::FRAC_PI_2, 0.0),
            ),
        ),
    ];
    let mut rng = 1u64;
    let mut next = move || {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((rng >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    for (name, chain) in cases {
        let (dh, flange, notes) = dh_of_chain(&chain).unwrap();
        assert_eq!(dh.tool, chain.tool, "{name}");
        if name == "coincident" {
            assert!(notes.iter().any(|n| n.contains("coincident")), "{notes:?}");
        }
        if name == "prismatic" {
            assert!(notes.iter().any(|n| n.contains("prismatic")), "{notes:?}");
        }
        let dc = dh.to_chain();
        for _ in 0..50 {
            let raw: Vec<f64> = (0..chain.dof()).map(|_| next()).collect();
            let q = q_for(&chain, &raw);
            let e = pose_err(&(dc.tip_pose(&q) * flange), &chain.tip_pose(&q));
            assert!(e < 1e-12, "{name}: {e:e}");
        }
    }
    assert!(dh_of_chain(&chain_of(&[], Isometry3::identity())).is_err());
}

// ---------------------------------------------------------------------------------------
// Patching a user's URDF

/// Byte ranges of all `<origin>` xyz/rpy attribute values, in document order.
fn origin_value_ranges(text: &str) -> Vec<std::ops::Range<usize>> {
    let doc = roxmltree::Document::parse(text).unwrap();
    let mut out = Vec::new();
    for n in doc.descendants().filter(|n| n.has_tag_name("origin")) {
        for a in ["xyz", "rpy"] {
            if let Some(at) = n.attribute_node(a) {
                out.push(at.range_value());
            }
        }
    }
    out
}

/// The text outside the given ranges, as segments.
fn outside<'a>(text: &'a str, ranges: &[std::ops::Range<usize>]) -> Vec<&'a str> {
    let mut out = Vec::new();
    let mut at = 0;
    for r in ranges {
        out.push(&text[at..r.start]);
        at = r.end;
    }
    out.push(&text[at..]);
    out
}

/// Remove the TCP block `patch_urdf` inserts, asserting its shape.
fn strip_tcp_block(text: &str, tip: &str) -> String {
    let start = text
        .find(&format!("<joint name=\"{tip}_tcp_joint\""))
        .expect("tcp joint");
    let line_start = text[..start].rfind('\n').unwrap() + 1;
    let end_tag = format!("<link name=\"{tip}_tcp\"/>\n");
    let end = text[start..].find(&end_tag).unwrap() + start + end_tag.len();
    let block = &text[line_start..end];
    assert!(
        block.contains(&format!("<parent link=\"{tip}\"/>")),
        "{block}"
    );
    assert!(
        block.contains(&format!("<child link=\"{tip}_tcp\"/>")),
        "{block}"
    );
    format!("{}{}", &text[..line_start], &text[end..])
}

fn small(seed: &mut u64, t: f64, r: f64) -> Isometry3<f64> {
    let mut next = || {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let v = Vector3::new(next(), next(), next()) * t;
    let w = Vector3::new(next(), next(), next()) * r;
    Isometry3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(w))
}

#[test]
fn patch_urdf_changes_only_origin_values() {
    for name in URDF_ROBOTS {
        let src = load_urdf(&robot(name), None, None).unwrap();
        let mut seed = 7u64;
        let mut cal = src.chain.clone();
        for j in &mut cal.joints {
            j.origin *= small(&mut seed, 2e-3, 2e-3);
        }
        cal.tip *= small(&mut seed, 1e-3, 1e-3);
        let tcp = Vector3::new(0.01, -0.02, 0.15);
        let out = patch_urdf(&src, &cal, Some(tcp)).unwrap();
        assert_ne!(out, src.text);
        // Byte-identical outside origin values (and the TCP block).
        let stripped = strip_tcp_block(&out, &src.chain.tip_link);
        let a = outside(&src.text, &origin_value_ranges(&src.text));
        let b = outside(&stripped, &origin_value_ranges(&stripped));
        assert_eq!(a, b, "{name}");
        // Reload reproduces the calibrated FK, at the tip and at the TCP.
        let back = parse_urdf(
            &out,
            &src.file,
            Some(&src.chain.base_link),
            Some(&src.chain.tip_link),
        )
        .unwrap();
        let tcp_back = parse_urdf(&out, &src.file, None, None).unwrap();
        assert_eq!(
            tcp_back.chain.tip_link,
            format!("{}_tcp", src.chain.tip_link)
        );
        for _ in 0..100 {
            let raw: Vec<f64> = (0..cal.dof())
                .map(|_| small(&mut seed, 1.0, 0.0).translation.x)
                .collect();
            let q = q_for(&cal, &raw);
            let e = pose_err(&back.chain.tip_pose(&q), &cal.tip_pose(&q));
            assert!(e < 1e-12, "{name}: {e:e}");
            let p = cal.tip_pose(&q) * Point3::from(tcp);
            let e = (tcp_back.chain.tip_pose(&q).translation.vector - p.coords).norm();
            assert!(e < 1e-12, "{name} tcp: {e:e}");
        }
        // Patching with the nominal chain and no TCP changes nothing.
        assert_eq!(
            patch_urdf(&src, &src.chain, None).unwrap(),
            src.text,
            "{name}"
        );
    }
}

#[test]
fn patch_urdf_of_full_model_calibration_reproduces_the_model() {
    for name in URDF_ROBOTS {
        let src = load_urdf(&robot(name), None, None).unwrap();
        let model = KinematicModel::full(&src.chain);
        let mut p = model.params.nominals();
        let mut seed = 11u64;
        for (i, v) in p.iter_mut().enumerate() {
            *v += small(&mut seed, 1e-3, 0.0).translation.x + if i % 7 == 6 { 0.01 } else { 0.0 };
        }
        let tp = model.tool_params;
        p[tp[0]] = 0.02;
        p[tp[1]] = -0.01;
        p[tp[2]] = 0.12;
        // At the nominal parameters the file is reproduced byte for byte.
        let nominal = model.calibrated_chain(&model.params.nominals());
        assert_eq!(
            patch_urdf(&src, &nominal, None).unwrap(),
            src.text,
            "{name}"
        );
        let cal = model.calibrated_chain(&p);
        let out = patch_urdf(&src, &cal, cal.tool).unwrap();
        let back = parse_urdf(&out, "calibrated.urdf", None, None).unwrap();
        assert_eq!(back.chain.tip_link, format!("{}_tcp", src.chain.tip_link));
        let prep = model.prepare(&p);
        for _ in 0..100 {
            let raw: Vec<f64> = (0..cal.dof())
                .map(|_| small(&mut seed, 1.0, 0.0).translation.x)
                .collect();
            let q = q_for(&cal, &raw);
            let want = prep.pose(&q).position;
            let e = (back.chain.tip_pose(&q).translation.vector - want).norm();
            assert!(e < 1e-12, "{name}: {e:e}");
        }
        // Patching the patched file again updates the existing TCP joint instead of adding one.
        let src2 = parse_urdf(&out, "calibrated.urdf", None, Some(&src.chain.tip_link)).unwrap();
        let out2 = patch_urdf(&src2, &src2.chain, Some(Vector3::new(0.0, 0.0, 0.2))).unwrap();
        assert_eq!(out2.matches("_tcp_joint").count(), 1);
        let back2 = parse_urdf(&out2, "c2.urdf", None, None).unwrap();
        let q = vec![0.3; cal.dof()];
        let want = src2.chain.tip_pose(&q) * Point3::new(0.0, 0.0, 0.2);
        assert!((back2.chain.tip_pose(&q).translation.vector - want.coords).norm() < 1e-12);
    }
}

#[test]
fn patch_urdf_inserts_a_missing_origin() {
    let t = "<robot name=\"t\">\n  <link name=\"a\"/>\n  <link name=\"b\"/>\n  <joint name=\"j\" type=\"continuous\">\n    <parent link=\"a\"/>\n    <child link=\"b\"/>\n    <axis xyz=\"0 0 1\"/>\n  </joint>\n  <joint name=\"f\" type=\"fixed\">\n    <parent link=\"b\"/>\n    <child link=\"c\"/>\n    <origin rpy=\"0 0 0.5\"/>\n  </joint>\n  <link name=\"c\"/>\n</robot>\n";
    let src = parse_urdf(t, "m.urdf", None, None).unwrap();
    let mut cal = src.chain.clone();
    cal.joints[0].origin = Isometry3::from_parts(
        Translation3::new(0.1, 0.0, 0.2),
        UnitQuaternion::from_euler_angles(0.01, 0.0, 0.0),
    );
    cal.tip = Isometry3::from_parts(Translation3::new(0.0, 0.05, 0.0), cal.tip.rotation);
    let out = patch_urdf(&src, &cal, None).unwrap();
    assert!(out.contains("  <joint name=\"j\" type=\"continuous\">\n    <origin xyz=\"0.1 0 0.2\" rpy=\"0.01 0 0\"/>\n    <parent link=\"a\"/>"), "{out}");
    // The fixed joint had rpy only: xyz is added, rpy kept.
    assert!(
        out.contains("<origin xyz=\"0 0.05 0\" rpy=\"0 0 0.5\"/>"),
        "{out}"
    );
    let back = parse_urdf(&out, "m.urdf", None, None).unwrap();
    assert!(pose_err(&back.chain.tip_pose(&[0.4]), &cal.tip_pose(&[0.4])) < 1e-12);
}

#[test]
fn patch_urdf_flange_change_without_fixed_joint_is_an_error() {
    let t = two_joint(
        r#"<axis xyz="0 0 1"/>"#,
        "continuous",
        r#"<axis xyz="0 1 0"/>"#,
        "continuous",
    );
    let src = parse_urdf(&t, "nf.urdf", None, None).unwrap();
    assert!(src.tip_fixed.is_empty());
    let mut cal = src.chain.clone();
    cal.tip = Isometry3::translation(0.0, 0.0, 0.01);
    let m = patch_urdf(&src, &cal, None).unwrap_err().to_string();
    assert_names(&m, &["nf.urdf", "link 'c'", "cannot be represented"]);
    // Origins alone are fine.
    let mut cal = src.chain.clone();
    cal.joints[1].origin = Isometry3::translation(0.0, 0.0, 0.01);
    assert!(patch_urdf(&src, &cal, None).is_ok());
    // A chain that does not match is an error, not a panic.
    let mut cal = src.chain.clone();
    cal.joints.pop();
    assert!(patch_urdf(&src, &cal, None).is_err());
    let mut cal = src.chain.clone();
    cal.joints[0].origin.translation.x = f64::NAN;
    assert!(patch_urdf(&src, &cal, None).is_err());
}

#[test]
fn urdf_quat_xyzw_origin_is_read_and_patched() {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let t = format!(
        "<robot name=\"q\" version=\"1.1\">\n  <link name=\"a\"/><link name=\"b\"/>\n  <joint name=\"j\" type=\"continuous\">\n    <parent link=\"a\"/><child link=\"b\"/>\n    <origin xyz=\"0 0 1\" quat_xyzw=\"{h} 0 0 {h}\"/>\n    <axis xyz=\"0 0 1\"/>\n  </joint>\n</robot>\n"
    );
    let src = parse_urdf(&t, "q.urdf", None, None).unwrap();
    let want = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    assert!(src.chain.joints[0].origin.rotation.angle_to(&want) < 1e-12);
    let mut cal = src.chain.clone();
    cal.joints[0].origin.rotation = UnitQuaternion::from_euler_angles(0.2, 0.1, 0.0);
    let out = patch_urdf(&src, &cal, None).unwrap();
    assert!(
        out.contains("quat_xyzw=\"") && !out.contains("rpy="),
        "{out}"
    );
    let back = parse_urdf(&out, "q.urdf", None, None).unwrap();
    assert!(pose_err(&back.chain.tip_pose(&[0.3]), &cal.tip_pose(&[0.3])) < 1e-12);
}
