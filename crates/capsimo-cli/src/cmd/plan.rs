//! The output folder of a command: locked and staged, its files replacing the
//! previous run's when the command has written them all (the estimate of the
//! study is the library's: `capsimo::pipeline::estimate`).

use std::path::Path;

use capsimo::io::OutputDir;

/// Locks `root` for this run and opens its staging folder.
pub fn open_out(root: &Path) -> anyhow::Result<OutputDir> {
    Ok(OutputDir::open(root)?)
}

/// Moves the run's files into place and says what was replaced.
pub fn commit(out: OutputDir) -> anyhow::Result<()> {
    let root = out.root().to_path_buf();
    let r = out.commit()?;
    if !r.removed.is_empty() {
        eprintln!(
            "{}: {} file(s) of the previous run that this run did not write were removed",
            root.display(),
            r.removed.len()
        );
    }
    let foreign: Vec<String> = r
        .foreign
        .iter()
        .filter(|p| p.as_os_str() != "cache")
        .map(|p| p.display().to_string())
        .collect();
    if !foreign.is_empty() {
        eprintln!(
            "{}: left alone (not written by a capsimo run): {}",
            root.display(),
            foreign.join(", ")
        );
    }
    Ok(())
}
