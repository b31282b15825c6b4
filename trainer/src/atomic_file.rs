//! Files replaced atomically: written to a temporary file beside the destination, flushed to
//! disk, then renamed over it. A reader, or a run resumed after a kill, sees the old content
//! or the new one, never a prefix. Every file the trainer and `export` rewrite in place goes
//! through [`write()`] (checkpoints, which are directories, do the same with a directory in
//! [`crate::checkpoint`]).

use std::io::Write;
use std::path::Path;

/// Replaces `path` with `contents` atomically (same directory, so the rename never crosses a
/// file system). The file gets the permissions a plain `File::create` would (0o666 less the
/// umask), not the temporary file's 0o600. On error the temporary file is removed and `path`
/// is untouched.
pub fn write(path: &Path, contents: impl AsRef<[u8]>) -> std::io::Result<()> {
    let mut builder = tempfile::Builder::new();
    builder.prefix(".").suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(directory_of(path))?;
    tmp.write_all(contents.as_ref())?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// Flushes every file directly in `dir` to disk (a directory about to be renamed into place).
pub fn sync_files_in(dir: &Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            std::fs::File::open(entry.path())?.sync_all()?;
        }
    }
    Ok(())
}

/// The directory `path` is in: `.` for a bare file name (whose `parent()` is `""`).
fn directory_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn replaces_the_content_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        write(&path, "first = 1\n").unwrap();
        write(&path, b"second = 2\n").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "second = 2\n");
        assert_eq!(names(dir.path()), ["config.toml"]);
    }

    #[cfg(unix)]
    #[test]
    fn gets_the_permissions_of_a_created_file_not_of_a_temporary_one() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (plain, atomic) = (dir.path().join("plain"), dir.path().join("atomic"));
        std::fs::write(&plain, "x").unwrap();
        write(&atomic, "x").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&atomic), mode(&plain)); // 0o644 under the usual umask, not 0o600
    }

    #[test]
    fn a_failed_rename_leaves_the_destination_and_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        // Renaming a file over a non-empty directory fails.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        assert!(write(&blocked, "x").is_err());
        assert!(blocked.join("inside").is_dir());
        assert_eq!(names(dir.path()), ["blocked"]);
    }

    #[test]
    fn a_bare_file_name_is_in_the_working_directory() {
        assert_eq!(directory_of(Path::new("weights.bin")), Path::new("."));
        assert_eq!(
            directory_of(Path::new("runs/a/done.json")),
            Path::new("runs/a")
        );
        assert_eq!(directory_of(Path::new("/done.json")), Path::new("/"));
    }
}
