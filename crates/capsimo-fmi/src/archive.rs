//! The FMU file as a zip archive: safe extraction into a temporary directory,
//! and writing an archive from files on disk or in memory (for export).

use crate::{FmiError, Result};
use std::io::{Read, Write};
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
        let mut out = std::fs::File::create(&target).map_err(|e| FmiError::io(&target, e))?;
        let mut buf = Vec::with_capacity(entry.size() as usize);
        entry
            .read_to_end(&mut buf)
            .map_err(|e| not_fmu(format!("zip entry '{}' unreadable ({e})", rel.display())))?;
        out.write_all(&buf).map_err(|e| FmiError::io(&target, e))?;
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

/// Write `entries` as a deflated zip archive to `out` (replaced if it exists).
pub fn write(out: &Path, entries: &[Entry]) -> Result<()> {
    let file = std::fs::File::create(out).map_err(|e| FmiError::io(out, e))?;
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
