//! Safe output: atomic file writes and output-directory checks.

use std::io::Write;
use std::path::{Component, Path, PathBuf};

/// `path` with `.` components dropped and every `dir/..` pair removed where that is the same
/// place on disk: `configs/../out/x` -> `out/x`. A `..` after a symbolic link (whose parent is
/// elsewhere) or after another `..` is kept, so the result always names the same file; an empty
/// result is `.`. Used for every path kincal resolves from a config and prints.
pub fn normalize_path(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    let mut normals = 0usize; // trailing Normal components of `out` that a `..` may cancel
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if normals > 0 && !out.symlink_metadata().is_ok_and(|m| m.is_symlink()) =>
            {
                out.pop();
                normals -= 1;
            }
            Component::ParentDir => {
                // `/..` is `/`
                if !matches!(out.components().next_back(), Some(Component::RootDir)) {
                    out.push("..");
                }
            }
            Component::Normal(n) => {
                out.push(n);
                normals += 1;
            }
            other => {
                out.push(other.as_os_str());
                normals = 0;
            }
        }
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    out
}

fn named(path: &Path, what: &str, e: std::io::Error) -> std::io::Error {
    std::io::Error::new(e.kind(), format!("{what} `{}`: {e}", path.display()))
}

/// Write `bytes` to `path` atomically: the data go to a temporary file in the same directory,
/// which is flushed to disk and then renamed over `path`. Readers see either the old file or the
/// complete new one, never a half-written file; on failure `path` is left untouched and the
/// temporary file is removed. The error message names the path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] of what `fill` writes (buffered), so that a large file is never held in
/// memory whole. On an error of `fill` (or of the write) `path` is left untouched.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if path.file_name().is_none() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("cannot write `{}`: not a file path", path.display()),
        ));
    }
    let mut builder = tempfile::Builder::new();
    // Mode 0666 minus the umask (0644 with umask 022), like any file a program creates; the
    // mode goes to open(2), which applies the umask.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder
        .tempfile_in(dir)
        .map_err(|e| named(path, "cannot write", e))?;
    {
        let mut w = std::io::BufWriter::with_capacity(1 << 16, tmp.as_file_mut());
        fill(&mut w).map_err(|e| named(path, "cannot write", e))?;
        w.flush().map_err(|e| named(path, "cannot write", e))?;
    }
    tmp.as_file()
        .sync_all()
        .map_err(|e| named(path, "cannot write", e))?;
    tmp.persist(path)
        .map_err(|e| named(path, "cannot write", e.error))?;
    // Make the rename itself durable where the platform allows opening a directory.
    #[cfg(unix)]
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Make sure `dir` exists (creating it and its parents if needed) and that files can be created
/// in it, by creating and removing a temporary file. The error message names the directory.
pub fn ensure_writable_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| named(dir, "cannot create output directory", e))?;
    if !dir.is_dir() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::NotADirectory,
            format!("output directory `{}` is not a directory", dir.display()),
        ));
    }
    let tmp = tempfile::NamedTempFile::new_in(dir)
        .map_err(|e| named(dir, "output directory is not writable:", e))?;
    tmp.close()
        .map_err(|e| named(dir, "output directory: cannot remove a test file in", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn write_atomic_writes_and_replaces() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("report.json");
        write_atomic(&p, b"first").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"first");
        write_atomic(&p, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second, longer");
        assert_eq!(entries(dir.path()), vec!["report.json"]);
    }

    #[test]
    fn write_atomic_with_streams_and_a_failing_writer_leaves_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.csv");
        write_atomic(&p, b"old").unwrap();
        // more than the buffer, in many small writes
        write_atomic_with(&p, |w| {
            for i in 0..20_000 {
                writeln!(w, "{i}")?;
            }
            Ok(())
        })
        .unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 20_000);
        assert!(text.ends_with("19999\n"));
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("the data ran out"))
        })
        .unwrap_err();
        assert!(
            e.to_string().contains("big.csv") && e.to_string().contains("ran out"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&p).unwrap(), text);
        assert_eq!(entries(dir.path()), vec!["big.csv"]);
    }

    #[test]
    fn write_atomic_failure_leaves_nothing_and_names_path() {
        let dir = tempfile::tempdir().unwrap();
        let not_dir = dir.path().join("plain-file");
        std::fs::write(&not_dir, b"keep").unwrap();
        let target = not_dir.join("out.svg");
        let e = write_atomic(&target, b"data").unwrap_err();
        assert!(e.to_string().contains(&target.display().to_string()), "{e}");
        assert_eq!(entries(dir.path()), vec!["plain-file"]);
        assert_eq!(std::fs::read(&not_dir).unwrap(), b"keep");
    }

    #[test]
    fn write_atomic_onto_a_directory_keeps_it() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sub");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("inside"), b"x").unwrap();
        let e = write_atomic(&target, b"data").unwrap_err();
        assert!(e.to_string().contains(&target.display().to_string()), "{e}");
        assert!(target.is_dir());
        assert_eq!(entries(dir.path()), vec!["sub"]);
    }

    #[test]
    fn paths_are_normalised_lexically() {
        for (given, want) in [
            ("configs/../out/x", "out/x"),
            ("./configs/./data/a.csv", "configs/data/a.csv"),
            ("configs/../../shared/data", "../shared/data"),
            ("a/b/../../..", ".."),
            ("a/..", "."),
            ("../../x", "../../x"),
            ("/a/../b", "/b"),
            ("/..", "/"),
        ] {
            assert_eq!(normalize_path(Path::new(given)), Path::new(want), "{given}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn a_dotdot_after_a_symlink_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("real/deep")).unwrap();
        std::os::unix::fs::symlink(dir.path().join("real/deep"), dir.path().join("link")).unwrap();
        let p = dir.path().join("link/../x");
        assert_eq!(normalize_path(&p), p);
        let q = dir.path().join("real/deep/../x");
        assert_eq!(normalize_path(&q), dir.path().join("real/x"));
    }

    #[test]
    fn ensure_writable_dir_creates_and_checks() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a/b/c");
        ensure_writable_dir(&out).unwrap();
        assert!(out.is_dir());
        assert!(entries(&out).is_empty());
        ensure_writable_dir(&out).unwrap();
    }

    #[test]
    fn ensure_writable_dir_under_a_file_fails_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("file");
        std::fs::write(&f, b"").unwrap();
        for bad in [f.join("out"), f.clone()] {
            let e = ensure_writable_dir(&bad).unwrap_err();
            assert!(e.to_string().contains(&bad.display().to_string()), "{e}");
        }
        assert_eq!(entries(dir.path()), vec!["file"]);
    }
}
