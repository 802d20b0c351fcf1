//! Writing files so that nothing is left half-written: [`write_atomically`] (a temporary sibling,
//! synced, renamed into place), [`PartialOutputs`] for outputs that land all together or not at
//! all, and [`remove_stale_partials`] for what a killed run left behind. Every module that writes a
//! file (exports, weights, object specs, renders, datasets, batch outputs) goes through here.

use std::collections::{BTreeMap, HashSet};
use std::fs::{self, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// The hidden sibling a partial output of this process stands under until it is complete:
/// `.NAME.partial-PID` beside `path` (a file or a folder).
pub fn partial_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}{PARTIAL_MARK}{}", std::process::id()))
}

/// What separates an output's name from the writing process's id in [`partial_path`].
const PARTIAL_MARK: &str = ".partial-";

/// Removes the partial outputs ([`partial_path`]) of `outputs` that processes no longer running
/// left behind (a killed run cannot clean up after itself); returns what it removed. Whether a
/// process runs is read from `/proc`, so elsewhere than on Linux nothing is removed.
pub fn remove_stale_partials(outputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut by_folder: BTreeMap<&Path, HashSet<String>> = BTreeMap::new();
    for path in outputs {
        let (Some(name), Some(folder)) = (path.file_name(), path.parent()) else { continue };
        let folder = if folder.as_os_str().is_empty() { Path::new(".") } else { folder };
        by_folder.entry(folder).or_default().insert(name.to_string_lossy().into_owned());
    }
    let mut removed = Vec::new();
    for (folder, names) in by_folder {
        let Ok(entries) = fs::read_dir(folder) else { continue };
        for entry in entries.flatten() {
            let file_name = entry.file_name().to_string_lossy().into_owned();
            let Some((name, pid)) = file_name.strip_prefix('.').and_then(|n| n.rsplit_once(PARTIAL_MARK))
            else {
                continue;
            };
            let Ok(pid) = pid.parse::<u32>() else { continue };
            let running = !cfg!(target_os = "linux") || Path::new(&format!("/proc/{pid}")).exists();
            if !names.contains(name) || pid == std::process::id() || running {
                continue;
            }
            let stale = entry.path();
            let gone = if stale.is_dir() { fs::remove_dir_all(&stale) } else { fs::remove_file(&stale) };
            gone.map_err(|source| Error::Io { path: stale.clone(), source })?;
            removed.push(stale);
        }
    }
    Ok(removed)
}

/// Outputs written all together or not at all (`duethoi generate --samples K`): each is written
/// to its [`partial_path`] as soon as it is done, and [`PartialOutputs::commit`] renames them all
/// into place. Dropped without a commit (an error, a signal), it removes the partial files.
#[derive(Debug)]
pub struct PartialOutputs {
    finals: Vec<PathBuf>,
    written: Vec<bool>,
}

impl PartialOutputs {
    /// Outputs to be written at `finals`; first removes partial files of them that killed runs
    /// left behind ([`remove_stale_partials`]).
    pub fn new(finals: &[PathBuf]) -> Result<Self> {
        remove_stale_partials(finals)?;
        Ok(Self { finals: finals.to_vec(), written: vec![false; finals.len()] })
    }

    /// Writes output `index`'s bytes to its partial file.
    pub fn write(&mut self, index: usize, bytes: &[u8]) -> Result<()> {
        let path = self.finals.get(index).ok_or_else(|| {
            Error::invalid("PartialOutputs::write", format!("output {index} of {}", self.finals.len()))
        })?;
        write_atomically(&partial_path(path), bytes)?;
        self.written[index] = true;
        Ok(())
    }

    /// Renames every partial file into place. Fails, writing nothing, unless all were written; if
    /// a rename fails, the outputs already moved are removed again with the rest.
    pub fn commit(mut self) -> Result<()> {
        if let Some(missing) = self.written.iter().position(|w| !w) {
            return Err(Error::invalid(
                "PartialOutputs::commit",
                format!("{} was never written", self.finals[missing].display()),
            ));
        }
        for k in 0..self.finals.len() {
            let (partial, path) = (partial_path(&self.finals[k]), &self.finals[k]);
            if let Err(source) = fs::rename(&partial, path) {
                for moved in &self.finals[..k] {
                    let _ = fs::remove_file(moved);
                }
                return Err(Error::Io { path: path.clone(), source });
            }
            self.written[k] = false;
        }
        Ok(())
    }
}

impl Drop for PartialOutputs {
    fn drop(&mut self) {
        for (path, written) in self.finals.iter().zip(&self.written) {
            if *written {
                let _ = fs::remove_file(partial_path(path));
            }
        }
    }
}

/// Writes `bytes` to a fresh temporary sibling of `path`, syncs it, and renames it over `path`,
/// so a failed or interrupted write leaves no half-written file (the old one, if any, stays).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    // Distinguishes concurrent saves from one process; the pid distinguishes processes.
    static SAVE_COUNTER: AtomicU64 = AtomicU64::new(0);
    let io_error = |source| Error::Io { path: path.to_path_buf(), source };
    let file_name = path
        .file_name()
        .ok_or_else(|| io_error(io::Error::new(io::ErrorKind::InvalidInput, "not a file path")))?;
    let temp = path.with_file_name(format!(
        ".{}.{}-{}.tmp",
        file_name.to_string_lossy(),
        std::process::id(),
        SAVE_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let written = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&temp)
        .and_then(|mut file| {
            file.write_all(bytes)?;
            // Synced before the rename so a crash cannot leave `path` naming an incomplete file.
            file.sync_all()
        })
        .and_then(|()| fs::rename(&temp, path));
    if written.is_err() {
        // Best effort: the write error is what the caller needs; a leftover temp file is harmless.
        let _ = fs::remove_file(&temp);
    }
    written.map_err(io_error)
}
