//! Safe file output and bounded input: every result file is written through a
//! temporary file that is flushed to disk and renamed over its target (a crash
//! or a full disk never leaves a truncated file where a reader would find it);
//! an output folder is locked for one run at a time, written through a staging
//! folder, and the previous run's files are replaced as a whole when the new
//! set is complete; input files are size-checked before they are read.

use std::collections::BTreeSet;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Largest input text file (cycle, trace, map, study) read into memory [bytes]:
/// 1 GiB. A 10 Hz cycle of a whole year is 315 M rows, about 6 GB of text, so
/// no real drive cycle, trace or map comes near it; the cap keeps a wrong path
/// (a disk image, a log) from being read whole before its first line is checked.
pub const MAX_INPUT_BYTES: u64 = 1 << 30;

/// Name of the lock file in an output folder.
pub const LOCK_FILE: &str = ".capsimo.lock";
/// Name of the manifest (the files the last run wrote) in an output folder.
pub const MANIFEST_FILE: &str = ".capsimo-manifest.json";
/// Prefix of the staging folders inside an output folder.
const STAGING_PREFIX: &str = ".capsimo-staging-";

/// Writes `bytes` to `path` atomically: a temporary file in the same folder is
/// written, flushed to disk (`fsync`) and renamed over `path`. On any failure
/// (a full disk, a read-only folder) `path` keeps its old content (or stays
/// absent) and the temporary file is removed. The folder must exist.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] for content produced by a writer (streamed through a
/// buffer, so a large file is never held in memory as a whole).
pub fn write_atomic_with(path: &Path, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = temp_builder().tempfile_in(dir).map_err(|e| Error::io(path, e))?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file());
        fill(&mut w).map_err(|e| Error::io(path, e))?;
        w.flush().map_err(|e| Error::io(path, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// The builder of the temporary files [`write_atomic`] renames into place.
/// A temporary file is made owner-only (0600) by default; a result file must
/// get the mode any new file of the user gets (0666 less the umask, as
/// `File::create` does), so that colleagues can read a shared output folder.
pub fn temp_builder() -> tempfile::Builder<'static, 'static> {
    let mut b = tempfile::Builder::new();
    b.prefix(".capsimo-tmp-");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666));
    }
    b
}

/// Reads a text file after checking its size against [`MAX_INPUT_BYTES`]; the
/// error names the file and its size. `what` says what the file is for.
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_file() && meta.len() > MAX_INPUT_BYTES {
        return Err(Error::Parse {
            file: path.to_path_buf(),
            line: 0,
            message: format!(
                "{} bytes is too large for a {what} (at most {MAX_INPUT_BYTES} bytes are read); is this the right file?",
                meta.len()
            ),
        });
    }
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Reads a binary file after the same size check as [`read_text`].
pub fn read_bytes(path: &Path, what: &str) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_file() && meta.len() > MAX_INPUT_BYTES {
        return Err(Error::Parse {
            file: path.to_path_buf(),
            line: 0,
            message: format!(
                "{} bytes is too large for a {what} (at most {MAX_INPUT_BYTES} bytes are read); is this the right file?",
                meta.len()
            ),
        });
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// An output folder held by one run.
///
/// * **Lock**: [`OutputDir::open`] takes an exclusive lock on `<root>/.capsimo.lock`
///   (released when the value is dropped, or by the OS when the process dies); a
///   second run into the same folder fails at once with an error naming it.
/// * **Staging**: the run writes into [`OutputDir::path`], a fresh hidden folder
///   inside `root`. Nothing in `root` changes until [`OutputDir::commit`]; a run
///   that fails or dies leaves the previous outputs as they were (a staging folder
///   left by a killed run is removed by the next `open`).
/// * **Replacement**: `commit` moves every staged file into `root` (each rename is
///   atomic), then removes the files the previous run listed in its manifest
///   (`<root>/.capsimo-manifest.json`) that this run did not write, and writes the
///   new manifest. Files capsimo never wrote (the map cache, the user's own) are
///   left alone; entries of `root` that no manifest names are reported.
#[derive(Debug)]
pub struct OutputDir {
    root: PathBuf,
    staging: Option<tempfile::TempDir>,
    _lock: File,
}

/// What [`OutputDir::commit`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CommitReport {
    /// Files written (relative to the output folder).
    pub written: Vec<PathBuf>,
    /// Files of the previous run that this run did not write, removed.
    pub removed: Vec<PathBuf>,
    /// Top-level entries no capsimo run listed (kept), e.g. a cache folder or the user's files.
    pub foreign: Vec<PathBuf>,
}

#[derive(serde::Serialize, serde::Deserialize, Default)]
struct Manifest {
    tool: String,
    files: Vec<PathBuf>,
}

impl OutputDir {
    /// The files the previous capsimo run wrote into `root`, as its manifest
    /// lists them (relative paths; empty when there is none), so that a
    /// command can refuse to replace another command's outputs.
    pub fn previous_files(root: &Path) -> Vec<PathBuf> {
        match std::fs::read_to_string(root.join(MANIFEST_FILE)) {
            Ok(t) => serde_json::from_str::<Manifest>(&t)
                .map(|m| m.files)
                .unwrap_or_default(),
            Err(_) => Vec::new(),
        }
    }

    /// Creates `root` if needed, locks it and opens a staging folder in it.
    pub fn open(root: &Path) -> Result<OutputDir> {
        std::fs::create_dir_all(root).map_err(|e| Error::io(root, e))?;
        let lock_path = root.join(LOCK_FILE);
        let lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(|e| Error::io(&lock_path, e))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(Error::Busy {
                    folder: root.to_path_buf(),
                    lock: LOCK_FILE.to_string(),
                })
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&lock_path, e)),
        }
        // We hold the lock: any staging folder here was left by a run that died.
        if let Ok(entries) = std::fs::read_dir(root) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(STAGING_PREFIX) {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let staging = tempfile::Builder::new()
            .prefix(STAGING_PREFIX)
            .tempdir_in(root)
            .map_err(|e| Error::io(root, e))?;
        Ok(OutputDir {
            root: root.to_path_buf(),
            staging: Some(staging),
            _lock: lock,
        })
    }

    /// The folder to write this run's outputs into (the staging folder).
    pub fn path(&self) -> &Path {
        self.staging.as_ref().map_or(self.root.as_path(), |s| s.path())
    }

    /// The output folder itself (where the files are once committed).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Moves the staged files into the output folder and removes the previous
    /// run's files that this run did not write (see [`OutputDir`]).
    pub fn commit(mut self) -> Result<CommitReport> {
        let Some(staging) = self.staging.take() else {
            return Ok(CommitReport::default());
        };
        let mut new_files = Vec::new();
        list_files(staging.path(), Path::new(""), &mut new_files).map_err(|e| Error::io(staging.path(), e))?;
        new_files.sort();
        let manifest_path = self.root.join(MANIFEST_FILE);
        let old: Manifest = match std::fs::read_to_string(&manifest_path) {
            Ok(t) => serde_json::from_str(&t).unwrap_or_default(),
            Err(_) => Manifest::default(),
        };
        for rel in &new_files {
            let to = self.root.join(rel);
            if let Some(parent) = to.parent() {
                // A previous run's file may stand where this run needs a folder.
                if parent.is_file() {
                    std::fs::remove_file(parent).map_err(|e| Error::io(parent, e))?;
                }
                std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
            }
            if to.is_dir() {
                std::fs::remove_dir_all(&to).map_err(|e| Error::io(&to, e))?;
            }
            std::fs::rename(staging.path().join(rel), &to).map_err(|e| Error::io(&to, e))?;
        }
        let keep: BTreeSet<&PathBuf> = new_files.iter().collect();
        let mut removed = Vec::new();
        for rel in &old.files {
            // Only plain relative paths below root, as this code writes them.
            let safe = rel.components().all(|c| matches!(c, std::path::Component::Normal(_)));
            if !safe || keep.contains(rel) {
                continue;
            }
            let p = self.root.join(rel);
            if p.is_file() && std::fs::remove_file(&p).is_ok() {
                removed.push(rel.clone());
                // Remove the folders the old file leaves empty (never root itself).
                let mut dir = p.parent();
                while let Some(d) = dir {
                    if d == self.root || std::fs::remove_dir(d).is_err() {
                        break;
                    }
                    dir = d.parent();
                }
            }
        }
        let manifest = Manifest {
            tool: format!("capsimo {}", env!("CARGO_PKG_VERSION")),
            files: new_files.clone(),
        };
        let text = serde_json::to_string_pretty(&manifest).map_err(|e| Error::Serialize {
            what: "the output manifest".into(),
            message: e.to_string(),
        })?;
        write_atomic(&manifest_path, text.as_bytes())?;
        drop(staging);
        let tops: BTreeSet<PathBuf> = new_files
            .iter()
            .filter_map(|f| f.components().next().map(|c| PathBuf::from(c.as_os_str())))
            .collect();
        let mut foreign = Vec::new();
        if let Ok(entries) = std::fs::read_dir(&self.root) {
            for e in entries.flatten() {
                let name = PathBuf::from(e.file_name());
                let hidden = name.to_string_lossy().starts_with('.');
                if !hidden && !tops.contains(&name) {
                    foreign.push(name);
                }
            }
        }
        foreign.sort();
        Ok(CommitReport {
            written: new_files,
            removed,
            foreign,
        })
    }
}

fn list_files(base: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in std::fs::read_dir(base.join(rel))? {
        let e = e?;
        let r = rel.join(e.file_name());
        if e.file_type()?.is_dir() {
            list_files(base, &r, out)?;
        } else {
            out.push(r);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A result file gets the mode `File::create` gives a new file (0666 less
    /// the umask), not the temporary file's owner-only 0600.
    #[cfg(unix)]
    #[test]
    fn atomic_files_get_the_mode_of_a_new_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let plain = dir.path().join("plain.txt");
        std::fs::write(&plain, "x").unwrap();
        let atomic = dir.path().join("atomic.txt");
        write_atomic(&atomic, b"x").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&atomic), mode(&plain), "{:o} vs {:o}", mode(&atomic), mode(&plain));
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        write_atomic(&p, b"complete").unwrap();
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(
            e.to_string().contains("a.txt") && e.to_string().contains("disk full"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "complete");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_second_run_into_a_locked_folder_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let a = OutputDir::open(d.path()).unwrap();
        let e = OutputDir::open(d.path()).unwrap_err().to_string();
        assert!(e.contains("another capsimo run"), "{e}");
        drop(a);
        OutputDir::open(d.path()).unwrap();
    }

    #[test]
    fn commit_replaces_the_previous_set_and_keeps_foreign_files() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("notes.txt"), "mine").unwrap();
        let o = OutputDir::open(d.path()).unwrap();
        std::fs::create_dir_all(o.path().join("old_config")).unwrap();
        std::fs::write(o.path().join("old_config/f_ice.json"), "1").unwrap();
        std::fs::write(o.path().join("results.json"), "first").unwrap();
        assert!(
            !d.path().join("results.json").exists(),
            "nothing shows before the commit"
        );
        let r = o.commit().unwrap();
        assert_eq!(r.written.len(), 2);
        assert_eq!(r.foreign, vec![PathBuf::from("notes.txt")]);
        // A second study: another configuration; the old one's folder goes.
        let o = OutputDir::open(d.path()).unwrap();
        std::fs::create_dir_all(o.path().join("new_config")).unwrap();
        std::fs::write(o.path().join("new_config/f_ice.json"), "2").unwrap();
        std::fs::write(o.path().join("results.json"), "second").unwrap();
        let r = o.commit().unwrap();
        assert_eq!(r.removed, vec![PathBuf::from("old_config/f_ice.json")]);
        assert!(!d.path().join("old_config").exists());
        assert_eq!(
            std::fs::read_to_string(d.path().join("results.json")).unwrap(),
            "second"
        );
        assert_eq!(std::fs::read_to_string(d.path().join("notes.txt")).unwrap(), "mine");
        // A run that fails (dropped without commit) changes nothing.
        let o = OutputDir::open(d.path()).unwrap();
        std::fs::write(o.path().join("results.json"), "partial").unwrap();
        drop(o);
        assert_eq!(
            std::fs::read_to_string(d.path().join("results.json")).unwrap(),
            "second"
        );
        let hidden: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(STAGING_PREFIX))
            .collect();
        assert!(hidden.is_empty(), "staging removed");
    }

    #[test]
    fn oversized_inputs_are_refused_before_reading() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("big.csv");
        let f = File::create(&p).unwrap();
        f.set_len(MAX_INPUT_BYTES + 1).unwrap(); // sparse: no disk used
        let e = read_text(&p, "drive cycle").unwrap_err().to_string();
        assert!(e.contains("big.csv") && e.contains("too large"), "{e}");
    }
}
