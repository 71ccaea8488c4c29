//! xacro robot files (`*.xacro`, `*.urdf.xacro`): expanded by the `xacro` command (ROS'
//! `ros-<distro>-xacro`, or `pip install xacro`) when it is on `PATH`.
//!
//! The command is run directly (never through a shell): `xacro <file> [name:=value ...]`, stdin
//! closed, its output bounded by [`crate::model::urdf::MAX_URDF_BYTES`] and its run time by
//! [`TIMEOUT`]; it is killed past either. Its stderr (the first [`MAX_STDERR`] bytes) is quoted
//! when it fails.

use std::ffi::{OsStr, OsString};
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::model::ModelError;

/// Longest a `xacro` run may take.
pub const TIMEOUT: Duration = Duration::from_secs(60);

/// Bytes of `xacro`'s stderr kept for an error message.
pub const MAX_STDERR: usize = 16 * 1024;

/// Is `path` a xacro file (by its name: `.xacro`, case-insensitive)?
pub fn is_xacro(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("xacro"))
}

/// Expand the xacro file `path` with the `xacro` command on `PATH` and the xacro arguments
/// `args` (`name:=value`). See [`expand_with`].
pub fn expand(path: &Path, args: &[(String, String)]) -> Result<String, ModelError> {
    expand_with(path, args, OsStr::new("xacro"), TIMEOUT)
}

/// Read at most `limit` bytes of `r` into the result; past it, set `over` and stop (`drain`:
/// read on and discard instead, so the writer never blocks).
fn read_bounded(mut r: impl Read, limit: usize, over: &AtomicBool, drain: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    loop {
        match r.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                let room = limit.saturating_sub(out.len());
                out.extend_from_slice(&buf[..n.min(room)]);
                if n > room {
                    over.store(true, Ordering::SeqCst);
                    if !drain {
                        break;
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
    out
}

/// [`expand`] with another program (a path or a name looked up on `PATH`) and time limit.
///
/// Errors (naming the file): the program is not installed (saying what to install), cannot
/// be run, runs longer than `timeout`, writes more than `MAX_URDF_BYTES`, fails (quoting its
/// stderr) or writes text that is not UTF-8; an argument name that is not a xacro name.
pub fn expand_with(
    path: &Path,
    args: &[(String, String)],
    program: &OsStr,
    timeout: Duration,
) -> Result<String, ModelError> {
    let file = path.display().to_string();
    let err = |message: String| ModelError::Parse {
        file: file.clone(),
        message,
    };
    for (k, _) in args {
        if k.is_empty()
            || !k
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            || k.starts_with('-')
        {
            return Err(err(format!(
                "xacro argument name `{}`: use letters, digits, `_` and `-`",
                crate::input::shorten(k)
            )));
        }
    }
    // A file name starting with `-` would read as an option.
    let mut arg: OsString = path.as_os_str().to_owned();
    if path.to_string_lossy().starts_with('-') {
        arg = Path::new(".").join(path).into_os_string();
    }
    let mut child = Command::new(program)
        .arg(&arg)
        .args(args.iter().map(|(k, v)| format!("{k}:={v}")))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                err(format!(
                    "a xacro file, and the `{}` command is not installed (not on PATH): install it \
                     (`apt install ros-$ROS_DISTRO-xacro` in a ROS 2 environment, or `pip install xacro`), \
                     or expand the file yourself (`xacro {} > robot.urdf`) and give the URDF",
                    program.to_string_lossy(),
                    path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default()
                ))
            } else {
                err(format!("cannot run `{}`: {e}", program.to_string_lossy()))
            }
        })?;
    let over = Arc::new(AtomicBool::new(false));
    let limit = crate::model::urdf::MAX_URDF_BYTES;
    let out_thread = child.stdout.take().map(|s| {
        let over = over.clone();
        std::thread::spawn(move || read_bounded(s, limit, &over, false))
    });
    let err_thread = child.stderr.take().map(|s| {
        std::thread::spawn(move || read_bounded(s, MAX_STDERR, &AtomicBool::new(false), true))
    });
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) => {}
            Err(e) => return Err(err(format!("cannot wait for `xacro`: {e}"))),
        }
        let late = start.elapsed() > timeout;
        if late || over.load(Ordering::SeqCst) {
            let _ = child.kill();
            let _ = child.wait();
            return Err(err(if late {
                format!(
                    "`xacro` did not finish within {} s: killed",
                    timeout.as_secs_f64()
                )
            } else {
                format!(
                    "`xacro` wrote more than {} MiB: killed (not a robot description)",
                    limit >> 20
                )
            }));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let stdout = out_thread.and_then(|t| t.join().ok()).unwrap_or_default();
    let stderr = err_thread.and_then(|t| t.join().ok()).unwrap_or_default();
    if over.load(Ordering::SeqCst) {
        return Err(err(format!(
            "`xacro` wrote more than {} MiB (not a robot description)",
            limit >> 20
        )));
    }
    if !status.success() {
        let text = String::from_utf8_lossy(&stderr);
        return Err(err(format!(
            "`xacro` failed ({status}): {}",
            crate::input::bound_message(text.trim())
        )));
    }
    String::from_utf8(stdout).map_err(|_| err("`xacro` wrote text that is not UTF-8".into()))
}
