//! An output directory as one unit: a run's files appear together or not at all.
//!
//! [`publish`] writes every file of a run into a staging directory beside the output directory
//! (same parent: `.<name>.staging-<run id>`), flushes it, and switches it into place:
//!
//! - Linux: `renameat2(RENAME_EXCHANGE)` swaps the staging and the output directory in one
//!   atomic step; the staging name then holds the previous set, which is removed.
//! - Elsewhere (or where the file system refuses the exchange): the old directory is renamed to
//!   `.<name>.old-<run id>`, then the staging directory to `<name>`. A kill between the two
//!   renames leaves no `<name>`; the next run puts `.<name>.old-*` back before anything else.
//!
//! A kill at any instant therefore leaves either the previous complete set or the new complete
//! set under `<name>`, never a mix. A lock on `.<name>.lock` in the parent (an advisory
//! `flock`, held for the whole switch and released by the kernel when a process dies)
//! serialises runs into the same directory: a second run waits. Whoever holds the lock first
//! removes what killed runs left behind (`.<name>.staging-*`, `.<name>.old-*`); the lock file
//! itself stays. Files are created with mode `0666` and directories `0777` minus the umask
//! (`0644`/`0755` with the usual umask 022).
//!
//! An existing output directory is replaced as a whole, so it may hold only files kincal writes
//! ([`is_output_name`]); anything else there is refused with an error naming it.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why an output set could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// A file-system operation failed.
    #[error("output dir `{dir}`: {what}: {source}")]
    Io {
        /// The output directory.
        dir: String,
        /// What was being done (names the file).
        what: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The output directory cannot be used as a unit.
    #[error("output dir `{dir}`: {message}")]
    Refused {
        /// The output directory.
        dir: String,
        /// Why.
        message: String,
    },
    /// What the caller writes into the staging directory ([`publish`]'s `extra`) failed.
    #[error("output dir `{dir}`: {source}")]
    Extra {
        /// The output directory.
        dir: String,
        /// The caller's error.
        source: ExtraError,
    },
}

/// The error of [`publish`]'s `extra` (any error; a message converts with `?` or `.into()`).
pub type ExtraError = Box<dyn std::error::Error + Send + Sync>;

/// A new run id: UTC time, process id and 32 random bits, e.g.
/// `20250101T120000.123Z-4242-9f86d081`. Unique across concurrent runs.
pub fn new_run_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(now.as_nanos());
    h.write_u32(std::process::id());
    let secs = now.as_secs();
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}.{:03}Z-{}-{:08x}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60,
        now.subsec_millis(),
        std::process::id(),
        h.finish() as u32
    )
}

/// Gregorian date of a day count since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Whether `name` is a file kincal writes into an output directory.
pub fn is_output_name(name: &str) -> bool {
    matches!(
        name,
        "report.json"
            | "report.md"
            | "report.html"
            | "calibrated.urdf"
            | "calibrated.dh.yaml"
            | "distances.svg"
            | "residuals.svg"
            | "result.mcap"
            | "ur_kinematics.yaml"
            | "extensions.yaml"
    ) || ((name.starts_with("residuals-")
        || name.starts_with("reprojection-")
        || name.starts_with("image-plane-"))
        && name.ends_with(".svg"))
        || (name.ends_with(".camera_info.yaml") && name.len() > ".camera_info.yaml".len())
        || (name.ends_with("_frame.yaml") && name.len() > "_frame.yaml".len())
}

/// Refuse an output directory that cannot be replaced as a whole: one that exists and is not
/// a directory, or holds anything kincal did not write — a file of another name, or a
/// directory (or link) even under the name of an output (`report.json/`). Nothing is changed;
/// `calibrate` calls it before the solve, [`publish`] again under the lock.
pub fn check_reusable(dir: &Path) -> Result<(), PublishError> {
    let shown = dir.display().to_string();
    if !(dir.exists() || dir.is_symlink()) {
        return Ok(());
    }
    if !dir.is_dir() {
        return Err(PublishError::Refused {
            dir: shown,
            message: "exists and is not a directory".into(),
        });
    }
    let entries = fs::read_dir(dir).map_err(|source| PublishError::Io {
        dir: shown.clone(),
        what: "cannot list it".into(),
        source,
    })?;
    let mut foreign: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let file = e.file_type().is_ok_and(|t| t.is_file());
            match (is_output_name(&n), file) {
                (true, true) => None,
                (true, false) => Some(format!("{n}/ (not a file)")),
                (false, _) => Some(n),
            }
        })
        .collect();
    if foreign.is_empty() {
        return Ok(());
    }
    foreign.sort();
    let n = foreign.len();
    Err(PublishError::Refused {
        dir: shown,
        message: format!(
            "holds {n} entr{} kincal did not write ({}{}); the directory is replaced as a whole, so give an empty or kincal-only directory",
            if n == 1 { "y" } else { "ies" },
            foreign
                .iter()
                .take(5)
                .cloned()
                .collect::<Vec<_>>()
                .join(", "),
            if n > 5 { ", ..." } else { "" }
        ),
    })
}

/// The parent and the file name of an output directory (symlinks resolved).
fn split(dir: &Path) -> Result<(PathBuf, String), PublishError> {
    let refused = |message: String| PublishError::Refused {
        dir: dir.display().to_string(),
        message,
    };
    let dir = if dir.is_symlink() {
        fs::canonicalize(dir).map_err(|source| PublishError::Io {
            dir: dir.display().to_string(),
            what: "cannot resolve the symbolic link".into(),
            source,
        })?
    } else {
        dir.to_path_buf()
    };
    let name = match dir.file_name().and_then(|n| n.to_str()) {
        Some(n) if n != "." && n != ".." => n.to_string(),
        _ => {
            return Err(refused(
                "needs a directory name of its own (not `.`, `..` or `/`): it is replaced as a whole".into(),
            ));
        }
    };
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

/// Write `files` (name, bytes) as one output set into `dir`, plus whatever `extra` writes into
/// the staging directory it is given (returning the names it wrote). Returns the paths of the
/// files under `dir`. On error, `dir` is untouched and the staging directory removed. Unless
/// `quiet`, waiting for another run's lock is said on stderr (when it is a terminal).
pub fn publish(
    quiet: bool,
    dir: &Path,
    files: &[(String, Vec<u8>)],
    extra: impl FnOnce(&Path) -> Result<Vec<String>, ExtraError>,
) -> Result<Vec<PathBuf>, PublishError> {
    let (parent, name) = split(dir)?;
    let shown = dir.display().to_string();
    let io = |what: String| {
        let shown = shown.clone();
        move |source| PublishError::Io {
            dir: shown,
            what,
            source,
        }
    };
    fs::create_dir_all(&parent).map_err(io(format!(
        "cannot create the parent directory `{}`",
        parent.display()
    )))?;
    let target = parent.join(&name);
    // The lock serialises runs into the same directory (released on drop or death).
    let lock_path = parent.join(format!(".{name}.lock"));
    let lock = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(io(format!(
            "cannot open the lock `{}`",
            lock_path.display()
        )))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => {
            if crate::progress_enabled(quiet) {
                eprintln!(
                    "waiting for another kincal run writing into {} (lock {})",
                    target.display(),
                    lock_path.display()
                );
            }
            lock.lock()
                .map_err(io(format!("cannot lock `{}`", lock_path.display())))?;
        }
        Err(fs::TryLockError::Error(e)) => {
            return Err(io(format!("cannot lock `{}`", lock_path.display()))(e));
        }
    }
    recover(&parent, &name).map_err(io("cannot clean up after an earlier run".into()))?;
    check_reusable(dir)?;
    let run_tag = new_run_id();
    let staging = parent.join(format!(".{name}.staging-{run_tag}"));
    fs::create_dir(&staging).map_err(io(format!(
        "cannot create the staging directory `{}`",
        staging.display()
    )))?;
    let result = (|| {
        let mut names = Vec::new();
        for (n, bytes) in files {
            let p = staging.join(n);
            let mut f = fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&p)
                .map_err(io(format!("cannot create `{n}`")))?;
            f.write_all(bytes)
                .and_then(|()| f.sync_all())
                .map_err(io(format!("cannot write `{n}`")))?;
            names.push(n.clone());
        }
        let more = extra(&staging).map_err(|source| PublishError::Extra {
            dir: shown.clone(),
            source,
        })?;
        names.extend(more);
        sync_dir(&staging);
        switch(&staging, &target, &parent, &name, &run_tag)
            .map_err(io("cannot switch the new set into place".into()))?;
        sync_dir(&parent);
        Ok(names)
    })();
    match result {
        Ok(names) => Ok(names.into_iter().map(|n| dir.join(n)).collect()),
        Err(e) => {
            let _ = fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

/// Flush a directory's entries to disk where the platform allows it.
fn sync_dir(dir: &Path) {
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Put `staging` in place of `target`; the previous set (if any) is removed.
fn switch(
    staging: &Path,
    target: &Path,
    parent: &Path,
    name: &str,
    run_tag: &str,
) -> std::io::Result<()> {
    if !target.exists() {
        return fs::rename(staging, target);
    }
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{CWD, RenameFlags, renameat_with};
        match renameat_with(CWD, staging, CWD, target, RenameFlags::EXCHANGE) {
            Ok(()) => {
                // `staging` now holds the previous set.
                let _ = fs::remove_dir_all(staging);
                return Ok(());
            }
            Err(e)
                if e == rustix::io::Errno::INVAL
                    || e == rustix::io::Errno::NOSYS
                    || e == rustix::io::Errno::NOTSUP => {}
            Err(e) => return Err(e.into()),
        }
    }
    let old = parent.join(format!(".{name}.old-{run_tag}"));
    fs::rename(target, &old)?;
    if let Err(e) = fs::rename(staging, target) {
        let _ = fs::rename(&old, target);
        return Err(e);
    }
    let _ = fs::remove_dir_all(&old);
    Ok(())
}

/// Undo what a killed run left: put a moved-away previous set back if the output directory is
/// missing, remove staging directories and other moved-away sets. Call with the lock held.
fn recover(parent: &Path, name: &str) -> std::io::Result<()> {
    let staging = format!(".{name}.staging-");
    let old = format!(".{name}.old-");
    let target = parent.join(name);
    for e in fs::read_dir(parent)? {
        let e = e?;
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(&old) && !target.exists() {
            fs::rename(e.path(), &target)?;
        } else if n.starts_with(&staging) || n.starts_with(&old) {
            fs::remove_dir_all(e.path())?;
        }
    }
    Ok(())
}

/// [`check_reusable`] for an output directory and its `.failed` sibling ([`failed_dir`],
/// where a rejected run goes): best called before the solve.
pub fn check_targets(out_dir: &Path) -> Result<(), PublishError> {
    check_reusable(out_dir)?;
    check_reusable(&failed_dir(out_dir))
}

/// Where the outputs of a run that must not be used go: the sibling `<out>.failed` of the
/// output directory `out` (the last good set stays untouched).
pub fn failed_dir(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".failed");
    out.with_file_name(name)
}

#[cfg(test)]
mod tests {
    #[test]
    fn frame_files_are_outputs_and_look_alikes_are_not() {
        assert!(super::is_output_name("trk_frame.yaml"));
        assert!(super::is_output_name("residuals-trk.svg"));
        assert!(!super::is_output_name("_frame.yaml"));
        assert!(!super::is_output_name("frame.yaml"));
        assert!(!super::is_output_name("notes.txt"));
    }

    use super::*;

    fn set(tag: &str) -> Vec<(String, Vec<u8>)> {
        ["report.json", "report.md", "distances.svg"]
            .iter()
            .map(|n| (n.to_string(), format!("{n} {tag}").into_bytes()))
            .collect()
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn publish_replaces_the_whole_set() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        publish(false, &out, &set("a"), |d| {
            fs::write(d.join("result.mcap"), b"m").unwrap();
            Ok(vec!["result.mcap".into()])
        })
        .unwrap();
        assert_eq!(
            names(&out),
            ["distances.svg", "report.json", "report.md", "result.mcap"]
        );
        let files = publish(false, &out, &set("b")[..2], |_| Ok(vec![])).unwrap();
        assert_eq!(files, [out.join("report.json"), out.join("report.md")]);
        // the old set is gone as a whole: no distances.svg or result.mcap of run a
        assert_eq!(names(&out), ["report.json", "report.md"]);
        assert_eq!(fs::read(out.join("report.md")).unwrap(), b"report.md b");
        assert_eq!(names(root.path()), [".out.lock", "out"]);
    }

    #[test]
    fn a_failing_extra_leaves_the_old_set_and_no_staging() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        publish(false, &out, &set("a"), |_| Ok(vec![])).unwrap();
        let e = publish(false, &out, &set("b"), |_| Err("mcap failed".into())).unwrap_err();
        assert!(e.to_string().contains("mcap failed"), "{e}");
        assert_eq!(fs::read(out.join("report.md")).unwrap(), b"report.md a");
        assert_eq!(names(root.path()), [".out.lock", "out"]);
    }

    #[test]
    fn foreign_files_and_bad_names_are_refused() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        fs::create_dir(&out).unwrap();
        fs::write(out.join("notes.txt"), b"mine").unwrap();
        let e = publish(false, &out, &set("a"), |_| Ok(vec![])).unwrap_err();
        assert!(e.to_string().contains("notes.txt"), "{e}");
        assert_eq!(names(&out), ["notes.txt"]);
        // a directory under an output's name is foreign too (issue 23)
        fs::remove_file(out.join("notes.txt")).unwrap();
        fs::create_dir(out.join("report.json")).unwrap();
        fs::write(out.join("report.json/mine"), b"keep").unwrap();
        let e = publish(false, &out, &set("a"), |_| Ok(vec![])).unwrap_err();
        assert!(e.to_string().contains("report.json/ (not a file)"), "{e}");
        assert_eq!(fs::read(out.join("report.json/mine")).unwrap(), b"keep");
        for bad in [Path::new("/"), Path::new("..")] {
            let e = publish(false, bad, &set("a"), |_| Ok(vec![])).unwrap_err();
            assert!(e.to_string().contains("directory name"), "{e}");
        }
        let file = root.path().join("plain");
        fs::write(&file, b"x").unwrap();
        let e = publish(false, &file, &set("a"), |_| Ok(vec![])).unwrap_err();
        assert!(e.to_string().contains("not a directory"), "{e}");
    }

    #[test]
    fn leftovers_of_a_killed_run_are_cleaned_or_restored() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        // killed between the two renames of the fallback: only the moved-away set exists
        let old = root.path().join(".out.old-x");
        fs::create_dir(&old).unwrap();
        fs::write(old.join("report.md"), b"old").unwrap();
        let st = root.path().join(".out.staging-y");
        fs::create_dir(&st).unwrap();
        fs::write(st.join("report.md"), b"partial").unwrap();
        recover(root.path(), "out").unwrap();
        assert_eq!(fs::read(out.join("report.md")).unwrap(), b"old");
        assert_eq!(names(root.path()), ["out"]);
        // and a publish cleans everything else
        fs::create_dir(&st).unwrap();
        publish(false, &out, &set("n"), |_| Ok(vec![])).unwrap();
        assert_eq!(names(root.path()), [".out.lock", "out"]);
    }

    #[test]
    fn run_ids_differ_and_look_like_time() {
        let a = new_run_id();
        let b = new_run_id();
        assert_ne!(a, b);
        assert!(
            a.starts_with("20") && a.contains('T') && a.contains('Z'),
            "{a}"
        );
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(19_723), (2024, 1, 1));
    }
}
