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

/// What separates an output's name from the writing process's id in [`partial_path`] and in
/// [`write_atomically`]'s temporary siblings.
const PARTIAL_MARK: &str = ".partial-";

/// The temporary sibling that [`write_atomically`] writes `path` to in process `pid`, its
/// `save`-th save: `.NAME.partial-PID-SAVE`, so that [`remove_stale_partials`] finds one a killed
/// process left, as it finds a [`partial_path`].
fn temp_sibling(path: &Path, pid: u32, save: u64) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}{PARTIAL_MARK}{pid}-{save}"))
}

/// Removes the partial outputs of `outputs` ([`partial_path`]s, and [`write_atomically`]'s
/// temporary siblings) that processes no longer running left behind (a killed run cannot clean
/// up after itself); returns what it removed. Whether a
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
            // `PID`, or `PID-SAVE` for a temporary sibling of write_atomically.
            let pid = pid.split_once('-').map_or(pid, |(pid, _save)| pid);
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

    /// Writes output `index`'s bytes to its partial file, synced before it returns. The partial
    /// file is itself the staging name, so it is written in place: one cut short is never renamed
    /// into place, and a later run removes it ([`remove_stale_partials`]).
    pub fn write(&mut self, index: usize, bytes: &[u8]) -> Result<()> {
        let path = self.finals.get(index).ok_or_else(|| {
            Error::invalid("PartialOutputs::write", format!("output {index} of {}", self.finals.len()))
        })?;
        let partial = partial_path(path);
        let io_error = |source| Error::Io { path: partial.clone(), source };
        let mut file = fs::File::create(&partial).map_err(io_error)?;
        file.write_all(bytes).and_then(|()| file.sync_all()).map_err(io_error)?;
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

/// Writes `bytes` to a fresh temporary sibling of `path` (`.NAME.partial-PID-N`), syncs it, and
/// renames it over `path`, so a failed or interrupted write leaves no half-written file (the old
/// one, if any, stays). A sibling that a killed process left is removed by the next
/// [`remove_stale_partials`] of `path`.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    // Distinguishes concurrent saves from one process; the pid distinguishes processes.
    static SAVE_COUNTER: AtomicU64 = AtomicU64::new(0);
    let io_error = |source| Error::Io { path: path.to_path_buf(), source };
    if path.file_name().is_none() {
        return Err(io_error(io::Error::new(io::ErrorKind::InvalidInput, "not a file path")));
    }
    let temp = temp_sibling(path, std::process::id(), SAVE_COUNTER.fetch_add(1, Ordering::Relaxed));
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A pid that no process has: that of a child that has exited and been waited for.
    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    #[test]
    fn a_temporary_sibling_that_a_killed_write_left_is_removed_with_the_partials() {
        let dir = std::env::temp_dir().join(format!("duethoi-files-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let out = dir.join("job.glb");
        let dead = dead_pid();
        let left = temp_sibling(&out, dead, 3);
        fs::write(&left, b"half a scene").unwrap();
        let live = temp_sibling(&out, std::process::id(), 1 << 40);
        fs::write(&live, b"being written").unwrap();
        let other = temp_sibling(&dir.join("other.glb"), dead, 0);
        fs::write(&other, b"not asked for").unwrap();
        let removed = remove_stale_partials(std::slice::from_ref(&out)).unwrap();
        if cfg!(target_os = "linux") {
            assert_eq!(removed, [left.clone()]);
            assert!(!left.exists());
        }
        assert!(live.exists() && other.exists(), "only dead processes' temporaries of the output go");

        // A whole write leaves no temporary behind.
        fs::remove_file(&live).unwrap();
        write_atomically(&out, b"scene").unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"scene");
        let mut names: Vec<_> = fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names, [other.file_name().unwrap(), out.file_name().unwrap()]);
        fs::remove_dir_all(&dir).unwrap();
    }
}
