//! Shared helpers of the integration tests.
#![allow(dead_code)]

pub mod build_plugins;
pub mod elastic;

use kincal::model::DhModel;

/// The seed paper's nominal UR10e DH table (mm, deg), with no tool.
pub const UR10E_DH: &str = "name: ur10e
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint, theta: 0, d: 180.7, a: 0, alpha: 90}
  - {name: shoulder_lift_joint, theta: 0, d: 0, a: -612.7, alpha: 0}
  - {name: elbow_joint, theta: 0, d: 0, a: -571.5, alpha: 0}
  - {name: wrist_1_joint, theta: 0, d: 174.1, a: 0, alpha: 90}
  - {name: wrist_2_joint, theta: 0, d: 119.8, a: 0, alpha: -90}
  - {name: wrist_3_joint, theta: 0, d: 116.5, a: 0, alpha: 0}
";

/// A 7-joint arm with skewed (non-orthogonal) consecutive axes and a prismatic-free MDH form.
pub const SKEWED7_MDH: &str = "name: skewed7
convention: mdh
units: {length: mm, angle: deg}
joints:
  - {name: j1, theta: 0, d: 340, a: 0, alpha: 0}
  - {name: j2, theta: 10, d: 0, a: 20, alpha: -75}
  - {name: j3, theta: 0, d: 400, a: 0, alpha: 60}
  - {name: j4, theta: -5, d: 0, a: 30, alpha: 80}
  - {name: j5, theta: 0, d: 390, a: -25, alpha: -70}
  - {name: j6, theta: 0, d: 0, a: 0, alpha: 75}
  - {name: j7, theta: 0, d: 120, a: 10, alpha: -65}
tool: {xyz: [5, -10, 110]}
";

/// A chain with a prismatic joint (SCARA-like).
pub const PRISMATIC_DH: &str = "name: scara
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: j1, theta: 0, d: 400, a: 325, alpha: 0}
  - {name: j2, theta: 0, d: 0, a: 275, alpha: 180}
  - {name: j3, type: prismatic, theta: 0, d: 0, a: 0, alpha: 0, lower: 0, upper: 200}
  - {name: j4, theta: 0, d: 50, a: 0, alpha: 0}
tool: {xyz: [0, 20, 80]}
";

/// Parse an inline DH table.
pub fn dh(text: &str) -> DhModel {
    DhModel::parse(text, "inline").expect("inline DH table parses")
}

/// A small deterministic PRNG (xorshift) for tests that must not depend on a crate.
pub struct Rng(pub u64);

impl Rng {
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Write probe series as the project's CSV (`series` column `p0`, `p1`, ... + joint columns,
/// full precision).
pub fn write_series_csv(path: &std::path::Path, names: &[String], series: &[Vec<Vec<f64>>]) {
    let mut csv = format!("series,{}\n", names.join(","));
    for (i, s) in series.iter().enumerate() {
        for q in s {
            let row: Vec<String> = q.iter().map(|v| format!("{v:.17e}")).collect();
            csv.push_str(&format!("p{i},{}\n", row.join(",")));
        }
    }
    std::fs::write(path, csv).unwrap();
}

/// What a run of the `kincal` binary gave.
pub struct Ran {
    /// Exit code (-1: ended by a signal).
    pub code: i32,
    /// Its stdout.
    pub out: String,
    /// Its stderr.
    pub err: String,
}

impl Ran {
    /// Whether it succeeded (exit code 0).
    pub fn ok(&self) -> bool {
        self.code == 0
    }

    /// `(succeeded, stdout, stderr)`.
    pub fn split(self) -> (bool, String, String) {
        (self.ok(), self.out, self.err)
    }

    /// `(exit code, stdout, stderr)`.
    pub fn coded(self) -> (i32, String, String) {
        (self.code, self.out, self.err)
    }
}

/// Run the `kincal` binary with `args` in `cwd` (the test's own directory when `None`), the
/// variables `env` set and `KINCAL_PLUGIN_PATH` removed (a test sees only the plugins it names).
pub fn kincal_run(
    args: &[&str],
    cwd: Option<&std::path::Path>,
    env: &[(&str, &std::path::Path)],
) -> Ran {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"));
    c.args(args).env_remove("KINCAL_PLUGIN_PATH");
    if let Some(d) = cwd {
        c.current_dir(d);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().expect("kincal runs");
    Ran {
        code: o.status.code().unwrap_or(-1),
        out: String::from_utf8_lossy(&o.stdout).into_owned(),
        err: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Run the `kincal` binary with `args`, asserting it succeeds: its stdout and stderr.
pub fn kincal_ok(args: &[&str]) -> (String, String) {
    let r = kincal_run(args, None, &[]);
    assert!(r.ok(), "kincal {args:?}: {}", r.err);
    (r.out, r.err)
}
