//! xacro robot files (`*.xacro`, `*.urdf.xacro`): expanded by the `xacro` command (ROS'
//! `ros-<distro>-xacro`, or `pip install xacro`) when it is on `PATH`.
//!
//! The command is run directly (never through a shell): `xacro <file> [name:=value ...]`, stdin
//! closed, its output bounded by [`crate::input::MAX_URDF_BYTES`] and its run time by
//! [`TIMEOUT`]; it is killed past either. Its stderr (the first [`MAX_STDERR`] bytes) is quoted
//! when it fails; a failing file that uses `$(find PKG)` names the packages.
//!
//! On Unix the command runs in its own process group, and the whole group is killed at the
//! limits and as soon as the command itself has exited (a process it left behind would keep
//! the output pipe open); its output is read for at most [`EXIT_GRACE`] after that, never
//! until an EOF that may not come.

use std::ffi::{OsStr, OsString};
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::ModelError;

/// Longest a `xacro` run may take.
pub const TIMEOUT: Duration = Duration::from_secs(60);

/// Bytes of `xacro`'s stderr kept for an error message.
pub const MAX_STDERR: usize = 16 * 1024;

/// How long the output is still read after the command has exited (its process group killed).
pub const EXIT_GRACE: Duration = Duration::from_secs(2);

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

/// What a reader thread has read so far, and whether it has seen the end.
#[derive(Default)]
struct Sink {
    bytes: Mutex<Vec<u8>>,
    done: AtomicBool,
}

impl Sink {
    fn take(&self) -> Vec<u8> {
        std::mem::take(&mut *self.bytes.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

/// Read at most `limit` bytes of `r` into `sink`; past it, set `over` and stop (`drain`: read
/// on and discard instead, so the writer never blocks).
fn read_bounded(mut r: impl Read, limit: usize, over: &AtomicBool, drain: bool, sink: &Sink) {
    let mut buf = [0u8; 64 * 1024];
    loop {
        match r.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                let mut out = sink.bytes.lock().unwrap_or_else(|e| e.into_inner());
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
    sink.done.store(true, Ordering::SeqCst);
}

/// The command's process group (Unix): killed when dropped, so that no process it started
/// outlives the expansion, whichever way it ends.
struct Group(#[cfg_attr(not(unix), allow(dead_code))] u32);

impl Group {
    /// Kill every process of the group (SIGKILL). While the leader is unreaped (running or a
    /// zombie, see [`exited`]) its id cannot name another group.
    fn kill(&self) {
        #[cfg(unix)]
        if let Ok(pid) = libc::pid_t::try_from(self.0) {
            // SAFETY: kill(2) with a negative pid signals the group; no memory is involved.
            unsafe {
                libc::kill(-pid, libc::SIGKILL);
            }
        }
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Whether the child has exited, without reaping it (Unix: `waitid(WNOWAIT)`, so its process
/// group id stays reserved until [`std::process::Child::wait`]); elsewhere by `try_wait`.
fn exited(child: &mut std::process::Child) -> std::io::Result<bool> {
    #[cfg(unix)]
    {
        let pid: libc::id_t = child.id();
        // SAFETY: an all-zero siginfo_t is a valid value; waitid only writes into it.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        loop {
            // SAFETY: `info` is a valid, writable siginfo_t for the call's duration.
            let r = unsafe {
                libc::waitid(
                    libc::P_PID,
                    pid,
                    &mut info,
                    libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
                )
            };
            if r == 0 {
                // SAFETY: si_pid is set by a successful waitid (0 while the child runs).
                return Ok(unsafe { info.si_pid() } != 0);
            }
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
    }
    #[cfg(not(unix))]
    {
        child.try_wait().map(|s| s.is_some())
    }
}

/// The `$(find PKG)` packages of a xacro text, in order, each once.
pub fn find_packages(text: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for part in text.split("$(find").skip(1) {
        let name: String = part
            .trim_start()
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
            .collect();
        if !name.is_empty() && !out.contains(&name) {
            out.push(crate::input::shorten(&name));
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
    let mut cmd = Command::new(program);
    cmd.arg(&arg)
        .args(args.iter().map(|(k, v)| format!("{k}:={v}")))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    #[cfg(unix)]
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    let mut child = cmd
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
    let group = Group(child.id());
    let over = Arc::new(AtomicBool::new(false));
    let limit = crate::input::MAX_URDF_BYTES;
    let (out_sink, err_sink) = (Arc::new(Sink::default()), Arc::new(Sink::default()));
    if let Some(s) = child.stdout.take() {
        let (over, sink) = (over.clone(), out_sink.clone());
        std::thread::spawn(move || read_bounded(s, limit, &over, false, &sink));
    }
    if let Some(s) = child.stderr.take() {
        let sink = err_sink.clone();
        std::thread::spawn(move || {
            read_bounded(s, MAX_STDERR, &AtomicBool::new(false), true, &sink)
        });
    }
    let start = Instant::now();
    loop {
        match exited(&mut child) {
            Ok(true) => break,
            Ok(false) => {}
            Err(e) => return Err(err(format!("cannot wait for `xacro`: {e}"))),
        }
        let late = start.elapsed() > timeout;
        if late || over.load(Ordering::SeqCst) {
            group.kill();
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
    }
    // The command has exited: what it started goes with it (the leader is a zombie until the
    // wait below, so the group id is still its own); the pipes then close, or are given up
    // after a short grace if something outside the group holds them.
    group.kill();
    let status = child
        .wait()
        .map_err(|e| err(format!("cannot wait for `xacro`: {e}")))?;
    let end = Instant::now() + EXIT_GRACE;
    while !(out_sink.done.load(Ordering::SeqCst) && err_sink.done.load(Ordering::SeqCst))
        && Instant::now() < end
    {
        std::thread::sleep(Duration::from_millis(2));
    }
    let (stdout, stderr) = (out_sink.take(), err_sink.take());
    if over.load(Ordering::SeqCst) {
        return Err(err(format!(
            "`xacro` wrote more than {} MiB (not a robot description)",
            limit >> 20
        )));
    }
    if !status.success() {
        let text = String::from_utf8_lossy(&stderr);
        // `$(find PKG)` needs the package in the environment; xacro's own message may not
        // say which one
        let packages = match path.is_file() {
            true => crate::input::read_text_bounded(path, limit as u64)
                .map(|t| find_packages(&t))
                .unwrap_or_default(),
            false => Vec::new(),
        };
        let hint = match packages.as_slice() {
            [] => String::new(),
            p => format!(
                " (the file uses `$(find ...)` for the package{} {}: each must be found by \
                 xacro, e.g. after `source install/setup.bash` of the ROS 2 workspace that has \
                 it, or on AMENT_PREFIX_PATH / ROS_PACKAGE_PATH)",
                if p.len() > 1 { "s" } else { "" },
                p.iter()
                    .map(|n| format!("`{n}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        return Err(err(format!(
            "`xacro` failed ({status}){hint}: {}",
            crate::input::bound_message(text.trim())
        )));
    }
    String::from_utf8(stdout).map_err(|_| err("`xacro` wrote text that is not UTF-8".into()))
}
