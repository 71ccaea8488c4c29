//! rosbag2 directories (what `ros2 bag record` writes): `metadata.yaml` and the storage files
//! it lists (`relative_file_paths`), read in order as one recording by
//! [`crate::mcap::read_dwells_files`]. Storage `mcap` or `sqlite3` (`.db3` files, see
//! [`crate::db3`]); each file is read by its magic bytes.

use std::path::{Component, Path, PathBuf};

/// A problem with a bag directory (names the directory or its `metadata.yaml`).
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct BagError {
    /// The directory or metadata file.
    pub file: String,
    /// What is wrong.
    pub message: String,
}

/// Is `path` a recording kincal reads as joint data: a directory (a rosbag2 directory; one
/// without `metadata.yaml` is refused by [`bag_files`] naming it, never read as a CSV), an
/// `.mcap` or a `.db3` file (by extension, case-insensitive)?
pub fn is_recording(path: &Path) -> bool {
    path.is_dir()
        || path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap") || e.eq_ignore_ascii_case("db3"))
}

/// The storage files of a recording: those of a bag directory ([`bag_files`]), or the file
/// itself.
pub fn recording_files(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    if path.is_dir() {
        bag_files(path)
    } else {
        Ok(vec![path.to_path_buf()])
    }
}

/// Is `path` a rosbag2 directory (a directory with a `metadata.yaml`)?
pub fn is_bag_dir(path: &Path) -> bool {
    path.is_dir() && path.join("metadata.yaml").is_file()
}

/// The storage files of the bag directory `dir`, in recording order: `relative_file_paths` of
/// `metadata.yaml` (`rosbag2_bagfile_information`), each inside `dir`; storage `mcap` or
/// `sqlite3`.
pub fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let meta = dir.join("metadata.yaml");
    let err = |message: String| BagError {
        file: meta.display().to_string(),
        message,
    };
    if !meta.is_file() {
        return Err(BagError {
            file: dir.display().to_string(),
            message: format!(
                "a directory without metadata.yaml (no {} in it): not a rosbag2 recording (give an \
                 .mcap file, a CSV file or a bag directory as written by `ros2 bag record`)",
                meta.display()
            ),
        });
    }
    let text = kincal_model::input::read_text_bounded(&meta, kincal_model::input::MAX_YAML_BYTES)
        .map_err(|e| err(format!("cannot read: {e}")))?;
    let v: serde_yaml::Value =
        kincal_model::input::from_yaml_str(&text).map_err(|e| err(e.to_string()))?;
    let info = v.get("rosbag2_bagfile_information").ok_or_else(|| {
        err("no `rosbag2_bagfile_information`: not a rosbag2 metadata file".into())
    })?;
    let storage = info
        .get("storage_identifier")
        .and_then(|s| s.as_str())
        .unwrap_or("mcap");
    if storage != "mcap" && storage != "sqlite3" {
        return Err(err(format!(
            "storage_identifier `{}`: only mcap and sqlite3 bags are read (convert with `ros2 bag convert` to mcap storage)",
            kincal_model::input::shorten(storage)
        )));
    }
    let list = info
        .get("relative_file_paths")
        .and_then(|l| l.as_sequence())
        .ok_or_else(|| err("`relative_file_paths` missing or not a list".into()))?;
    if list.is_empty() {
        return Err(err(
            "`relative_file_paths` is empty: the bag has no files".into()
        ));
    }
    let mut files = Vec::with_capacity(list.len());
    for (i, p) in list.iter().enumerate() {
        let p = p
            .as_str()
            .ok_or_else(|| err(format!("relative_file_paths[{i}]: not a string")))?;
        let rel = Path::new(p);
        if !rel.components().all(|c| matches!(c, Component::Normal(_))) {
            return Err(err(format!(
                "relative_file_paths[{i}]: `{}` must be a file name inside the bag directory",
                kincal_model::input::shorten(p)
            )));
        }
        let full = dir.join(rel);
        if !full.is_file() {
            return Err(err(format!(
                "relative_file_paths[{i}]: `{}` is not in the bag directory",
                kincal_model::input::shorten(p)
            )));
        }
        if files.contains(&full) {
            return Err(err(format!(
                "relative_file_paths[{i}]: `{}` is listed twice",
                kincal_model::input::shorten(p)
            )));
        }
        files.push(full);
    }
    Ok(files)
}
