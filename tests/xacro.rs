//! xacro robot files: expanded through the `xacro` command when it is on PATH (a fake `xacro`
//! script on a temporary PATH here), a clear message naming the file and what to install when
//! it is not; arguments passed as `name:=value` without a shell; bounded run time and output.

use std::ffi::OsStr;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use kincal::model::xacro::expand_with;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn script(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    p
}

/// A directory with `robot.urdf.xacro` (xacro text), `expanded.urdf` (robots/ur10e.urdf) and
/// a config using the xacro file with arguments.
fn setup() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("robot.urdf.xacro"),
        r#"<robot name="ur" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:include filename="ur_macro.xacro"/></robot>"#,
    )
    .unwrap();
    std::fs::copy(
        root().join("robots/ur10e.urdf"),
        dir.path().join("expanded.urdf"),
    )
    .unwrap();
    std::fs::create_dir(dir.path().join("data")).unwrap();
    std::fs::copy(
        root().join("configs/data/ur10e-probe.csv"),
        dir.path().join("data/p.csv"),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("run.yaml"),
        "robot: {urdf: robot.urdf.xacro, xacro_args: {ur_type: ur10e, safety_limits: false, name: \"my ur\"}}\n\
         units: {length: mm, angle: deg}\ntool: {init: pivot}\n\
         measurements:\n  - {name: s, type: probe-point, file: data/p.csv}\n",
    )
    .unwrap();
    dir
}

fn check(dir: &Path, path_env: &OsStr) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["check", "run.yaml", "--quiet"])
        .current_dir(dir)
        .env("PATH", path_env)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Without `xacro` on PATH: one clear message naming the file and what to install.
#[test]
fn without_xacro_on_path_the_message_names_the_file_and_the_install() {
    let dir = setup();
    let empty = tempfile::tempdir().unwrap();
    let (ok, _, err) = check(dir.path(), empty.path().as_os_str());
    assert!(!ok);
    assert!(err.contains("robot.urdf.xacro"), "{err}");
    assert!(err.contains("not installed"), "{err}");
    assert!(
        err.contains("ros-$ROS_DISTRO-xacro") && err.contains("pip install xacro"),
        "{err}"
    );
}

/// A fake `xacro` on a temporary PATH: its output is the robot (the same model as the plain
/// URDF), it got the file and the arguments as separate `name:=value` words (a value with a
/// space stays one argument: no shell).
#[test]
fn a_xacro_on_path_expands_the_file_with_its_arguments() {
    let dir = setup();
    let bin = tempfile::tempdir().unwrap();
    let log = dir.path().join("args.txt");
    script(
        bin.path(),
        "xacro",
        &format!(
            "for a in \"$@\"; do printf '%s\\n' \"$a\" >> '{}'; done\ncat '{}'",
            log.display(),
            dir.path().join("expanded.urdf").display()
        ),
    );
    let path =
        std::env::join_paths([bin.path(), Path::new("/usr/bin"), Path::new("/bin")]).unwrap();
    let (ok, out, err) = check(dir.path(), &path);
    assert!(ok, "{out}\n{err}");
    let args = std::fs::read_to_string(&log).unwrap();
    let args: Vec<&str> = args.lines().collect();
    assert_eq!(
        args,
        [
            "robot.urdf.xacro",
            "name:=my ur",
            "safety_limits:=false",
            "ur_type:=ur10e"
        ]
    );
    // The library path: the expanded robot equals the plain URDF's chain.
    let a = kincal::model::urdf::parse_urdf(
        &expand_with(
            &dir.path().join("robot.urdf.xacro"),
            &[],
            bin.path().join("xacro").as_os_str(),
            Duration::from_secs(20),
        )
        .unwrap(),
        "x",
        None,
        None,
    )
    .unwrap();
    let b = kincal::model::urdf::load_urdf(&root().join("robots/ur10e.urdf"), None, None).unwrap();
    assert_eq!(a.chain, b.chain);
}

/// A failing, hanging or flooding `xacro`: an error naming the file (with its stderr, the time
/// limit, the size limit), and the process is killed.
#[test]
fn failing_hanging_or_flooding_xacro_is_an_error() {
    let dir = setup();
    let bin = tempfile::tempdir().unwrap();
    let file = dir.path().join("robot.urdf.xacro");
    let name = file.display().to_string();
    let run = |body: &str, secs: u64| {
        let p = script(bin.path(), &format!("x{}", body.len()), body);
        expand_with(&file, &[], p.as_os_str(), Duration::from_secs(secs))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    let e = run("echo 'No such file: ur_macro.xacro' >&2; exit 2", 20);
    assert!(
        e.contains(&name) && e.contains("No such file: ur_macro.xacro") && e.contains("failed"),
        "{e}"
    );
    let t = Instant::now();
    let e = run("exec sleep 30", 1);
    assert!(
        e.contains(&name) && e.contains("did not finish within 1 s"),
        "{e}"
    );
    assert!(t.elapsed() < Duration::from_secs(10));
    let e = run("exec yes '<robot>'", 60);
    assert!(e.contains(&name) && e.contains("more than 64 MiB"), "{e}");
    let e = run("printf '\\377\\376'", 20);
    assert!(e.contains("not UTF-8"), "{e}");
    // An argument name that could be an option is refused before anything runs.
    let e = expand_with(
        &file,
        &[("-o".into(), "x".into())],
        OsStr::new("xacro"),
        Duration::from_secs(1),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("argument name `-o`"), "{e}");
}

/// Whether process `pid` is gone (or a zombie waiting for its reaper).
fn gone(pid: &str) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit(')')
            .next()
            .is_some_and(|r| r.trim_start().starts_with('Z')),
    }
}

/// Regression (issue 23): a `xacro` that prints a valid URDF and exits while a child it started
/// keeps its output open stalled kincal until the child ended (past the 60 s limit). The
/// command's process group is killed once it has exited: the run goes on at once, and the
/// child is gone.
#[test]
fn a_xacro_whose_child_keeps_the_output_open_does_not_stall_the_run() {
    let dir = setup();
    let bin = tempfile::tempdir().unwrap();
    let pid_file = dir.path().join("child.pid");
    script(
        bin.path(),
        "xacro",
        &format!(
            "cat '{}'\nsleep 120 &\necho $! > '{}'\nexit 0",
            dir.path().join("expanded.urdf").display(),
            pid_file.display()
        ),
    );
    let path =
        std::env::join_paths([bin.path(), Path::new("/usr/bin"), Path::new("/bin")]).unwrap();
    let t = Instant::now();
    let (ok, out, err) = check(dir.path(), &path);
    let took = t.elapsed();
    let pid = std::fs::read_to_string(&pid_file).unwrap();
    let pid = pid.trim();
    let child_gone = gone(pid);
    if !child_gone {
        let _ = Command::new("kill").args(["-9", pid]).status();
    }
    eprintln!("check with a lingering xacro child: {took:?}, exit ok {ok}");
    assert!(ok, "{out}\n{err}");
    // measured 0.4 s (the check itself); the old code waited for the child's 120 s
    assert!(took < Duration::from_secs(20), "{took:?}");
    assert!(child_gone, "the child {pid} outlived the xacro run");
}

/// A child that left the process group (`setsid`) and keeps the output open is not waited for
/// beyond the grace period: the URDF already written is used.
#[test]
fn a_child_outside_the_group_is_not_waited_for_beyond_the_grace() {
    let dir = setup();
    let bin = tempfile::tempdir().unwrap();
    let pid_file = dir.path().join("child.pid");
    let p = script(
        bin.path(),
        "xacro",
        &format!(
            "cat '{}'\nsetsid sleep 120 &\necho $! > '{}'\nsleep 0.5\nexit 0",
            dir.path().join("expanded.urdf").display(),
            pid_file.display()
        ),
    );
    let t = Instant::now();
    let r = expand_with(
        &dir.path().join("robot.urdf.xacro"),
        &[],
        p.as_os_str(),
        Duration::from_secs(60),
    );
    let took = t.elapsed();
    if let Ok(pid) = std::fs::read_to_string(&pid_file) {
        let _ = Command::new("kill").args(["-9", pid.trim()]).status();
    }
    let text = r.unwrap();
    assert!(text.contains("<robot"), "{}", &text[..text.len().min(200)]);
    eprintln!("expansion with an escaped child: {took:?}");
    // the grace is 2 s; measured 2.5 s (0.5 s of it the script itself)
    assert!(took < Duration::from_secs(8), "{took:?}");
}

/// Regression (issue 23): a failing expansion of a file using `$(find PKG)` names the package
/// (xacro's own message may only say that a module is missing).
#[test]
fn a_failing_find_names_the_package() {
    let dir = setup();
    std::fs::write(
        dir.path().join("robot.urdf.xacro"),
        r#"<robot name="ur" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:include filename="$(find ur_description)/urdf/ur_macro.xacro"/></robot>"#,
    )
    .unwrap();
    let bin = tempfile::tempdir().unwrap();
    script(
        bin.path(),
        "xacro",
        "echo \"No module named 'ament_index_python'\" >&2; exit 2",
    );
    let path =
        std::env::join_paths([bin.path(), Path::new("/usr/bin"), Path::new("/bin")]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["check", "run.yaml", "--quiet"])
        .current_dir(dir.path())
        .env("PATH", &path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("robot.urdf.xacro")
            && err.contains("`ur_description`")
            && err.contains("ament_index_python"),
        "{err}"
    );
    assert_eq!(
        kincal::model::xacro::find_packages("$(find a_pkg)/x $(find  b-pkg) $(find a_pkg)"),
        ["a_pkg", "b-pkg"]
    );
}
