//! The FMU file as a zip archive: safe extraction into a temporary directory,
//! and writing an archive from files on disk or in memory (for export).

use crate::{FmiError, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Extract `fmu` into the fresh directory `into`. Entries that would escape
/// `into` (absolute paths, `..`) make the archive invalid.
pub fn extract(fmu: &Path, into: &Path) -> Result<()> {
    let file = std::fs::File::open(fmu).map_err(|e| FmiError::io(fmu, e))?;
    let not_fmu = |message: String| FmiError::NotAnFmu {
        path: fmu.to_path_buf(),
        message,
    };
    let mut zip = zip::ZipArchive::new(file).map_err(|e| not_fmu(format!("not a zip archive ({e})")))?;
    for i in 0..zip.len() {
        let mut entry = zip
            .by_index(i)
            .map_err(|e| not_fmu(format!("zip entry #{i} unreadable ({e})")))?;
        let rel: PathBuf = entry
            .enclosed_name()
            .ok_or_else(|| not_fmu(format!("zip entry '{}' points outside the archive", entry.name())))?;
        let target = into.join(&rel);
        if entry.is_dir() {
            std::fs::create_dir_all(&target).map_err(|e| FmiError::io(&target, e))?;
            continue;
        }
        if let Some(parent) = target.parent() {
            std::fs::create_dir_all(parent).map_err(|e| FmiError::io(parent, e))?;
        }
        // Streamed: nothing is allocated by the size the archive declares (a
        // crafted header may claim exabytes).
        let mut out = std::fs::File::create(&target).map_err(|e| FmiError::io(&target, e))?;
        std::io::copy(&mut entry, &mut out).map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData | std::io::ErrorKind::UnexpectedEof => {
                not_fmu(format!("zip entry '{}' unreadable ({e})", rel.display()))
            }
            _ => FmiError::io(&target, e),
        })?;
    }
    Ok(())
}

/// Names of the entries of a zip archive, in archive order.
pub fn list(path: &Path) -> Result<Vec<String>> {
    let file = std::fs::File::open(path).map_err(|e| FmiError::io(path, e))?;
    let zip = zip::ZipArchive::new(file).map_err(|e| FmiError::NotAnFmu {
        path: path.to_path_buf(),
        message: format!("not a zip archive ({e})"),
    })?;
    Ok(zip.file_names().map(str::to_string).collect())
}

/// One file to put in an archive.
pub enum Entry {
    /// Bytes held in memory.
    Bytes { name: String, data: Vec<u8> },
    /// A file on disk, stored under `name`.
    File { name: String, path: PathBuf },
}

/// Writes `path` atomically: `fill` writes a temporary file in the same folder,
/// which is flushed to disk and renamed over `path`; on any failure (a full
/// disk) `path` keeps its old content, or stays absent, and the temporary file
/// is removed.
pub(crate) fn write_replacing(path: &Path, fill: impl FnOnce(&mut std::fs::File) -> Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = capsimo::io::temp_builder()
        .tempfile_in(dir)
        .map_err(|e| FmiError::io(path, e))?;
    fill(tmp.as_file_mut())?;
    tmp.as_file().sync_all().map_err(|e| FmiError::io(path, e))?;
    tmp.persist(path).map_err(|e| FmiError::io(path, e.error))?;
    Ok(())
}

/// Write `entries` as a deflated zip archive to `out` (replaced atomically if it exists).
pub fn write(out: &Path, entries: &[Entry]) -> Result<()> {
    write_replacing(out, |file| write_zip(file, out, entries))
}

fn write_zip(file: &mut std::fs::File, out: &Path, entries: &[Entry]) -> Result<()> {
    let mut zip = zip::ZipWriter::new(file);
    let text_opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    // Files from disk are binaries (tens of MB with debug info): stored, not
    // deflated, so that export stays fast.
    let file_opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .unix_permissions(0o755);
    let zerr = |e: zip::result::ZipError| FmiError::io(out, std::io::Error::other(e));
    for entry in entries {
        let (name, data, opts) = match entry {
            Entry::Bytes { name, data } => (name, data.clone(), text_opts),
            Entry::File { name, path } => (name, std::fs::read(path).map_err(|e| FmiError::io(path, e))?, file_opts),
        };
        zip.start_file(name.as_str(), opts).map_err(zerr)?;
        zip.write_all(&data).map_err(|e| FmiError::io(out, e))?;
    }
    zip.finish().map_err(zerr)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that fails half way (a full disk) leaves the old file whole and no
    /// temporary file behind; a good one replaces it.
    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.csv");
        std::fs::write(&p, "old\n").unwrap();
        let e = write_replacing(&p, |f| {
            f.write_all(b"new, half").map_err(|e| FmiError::io(&p, e))?;
            Err(FmiError::io(&p, std::io::Error::other("no space left on device")))
        })
        .unwrap_err();
        assert!(e.to_string().contains("no space"), "{e}");
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old\n");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary file left"
        );
        write_replacing(&p, |f| f.write_all(b"new\n").map_err(|e| FmiError::io(&p, e))).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn round_trip_and_non_zip() {
        let dir = tempfile::tempdir().unwrap();
        let z = dir.path().join("a.zip");
        write(
            &z,
            &[Entry::Bytes {
                name: "x/y.txt".into(),
                data: b"hello".to_vec(),
            }],
        )
        .unwrap();
        let into = dir.path().join("out");
        std::fs::create_dir(&into).unwrap();
        extract(&z, &into).unwrap();
        assert_eq!(std::fs::read(into.join("x/y.txt")).unwrap(), b"hello");

        let bad = dir.path().join("b.fmu");
        std::fs::write(&bad, b"this is not a zip").unwrap();
        let e = extract(&bad, &into).unwrap_err().to_string();
        assert!(e.contains("b.fmu") && e.contains("not a zip"), "{e}");
    }
}
