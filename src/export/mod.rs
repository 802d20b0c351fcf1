//! Writers for what the engine produces: glTF 2.0 binary (`.glb`) scenes with meshes, node
//! hierarchies, skins and keyframe animation (DESIGN.md §7). Files are written atomically.

mod glb;
mod hand;
mod motion;
mod object;

pub use glb::{AnimationChannel, GlbScene, MeshData, NodeData, SkinData};
pub use hand::{add_hand, HandExport};
pub use motion::{add_motion, motion_glb, LEFT_HAND_COLOR, RIGHT_HAND_COLOR};
pub use object::{add_object, BASE_COLOR, MOVING_COLOR};

use std::fs::{self, OpenOptions};
use std::io::{self, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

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
