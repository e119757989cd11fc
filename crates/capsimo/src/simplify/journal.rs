//! The resume journal: every finished chain is appended to a JSON-lines file
//! and fsynced, so an interrupted generation (Ctrl-C, a killed process) loses
//! no finished chain and a rerun only simulates what is missing.

use super::chain::ChainResult;
use crate::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// An open journal file.
pub struct Journal {
    path: PathBuf,
    file: File,
}

impl Journal {
    /// Open (creating folders and file as needed) and read the chains finished
    /// so far. A last line cut short by a kill is dropped from the file.
    pub fn open(path: &Path) -> Result<(Journal, Vec<ChainResult>)> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let mut text = String::new();
        file.read_to_string(&mut text).map_err(|e| Error::io(path, e))?;
        let complete = text.rfind('\n').map_or(0, |i| i + 1);
        if complete < text.len() {
            file.set_len(complete as u64).map_err(|e| Error::io(path, e))?;
            file.seek(SeekFrom::End(0)).map_err(|e| Error::io(path, e))?;
        }
        let mut done = Vec::new();
        for (i, line) in text[..complete].lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let r: ChainResult = serde_json::from_str(line).map_err(|e| Error::Parse {
                file: path.to_path_buf(),
                line: i + 1,
                message: format!("corrupt journal entry ({e}); delete the file to start over"),
            })?;
            done.push(r);
        }
        Ok((
            Journal {
                path: path.to_path_buf(),
                file,
            },
            done,
        ))
    }

    /// Append one finished chain and make it durable before returning.
    pub fn append(&mut self, r: &ChainResult) -> Result<()> {
        let mut line = serde_json::to_string(r).map_err(|e| Error::Serialize {
            what: "journal entry".into(),
            message: e.to_string(),
        })?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.sync_data())
            .map_err(|e| Error::io(&self.path, e))
    }
}
