//! The engine's resource limits, in one place (docs/reliability.md lists them). Every size a
//! user's input can set (a weight file's config, a mesh, a text, a request, a dataset) is
//! checked against these before any work or allocation that it sizes, so that no input can
//! exhaust memory or run for hours by accident. Each limit is far above what the shipped models
//! and the `paper` config use; a value above one is refused with [`Error::Limit`], which names
//! the value, the limit and this module, where a build that needs more can raise it.

use crate::error::{Error, Result};

/// Frames per sequence (a model's N, a request's frames, a dataset's frames). `paper` uses 150.
pub const MAX_FRAMES: usize = 4096;

/// Object surface points (a model's M, ManiVAE's points, a dataset's label points). Both
/// configs use 1024.
pub const MAX_POINTS: usize = 65_536;

/// Any width of a model config (hidden sizes, latents, attention width, MLP widths, PointNet++
/// centres and neighbours). `paper` uses d = 512.
pub const MAX_WIDTH: usize = 16_384;

/// Layer count of a model config's transformer sections (DualFormer and ProxiRefine blocks,
/// PointNet++ levels and MLP layers). `paper` uses 8 blocks.
pub const MAX_LAYERS: usize = 256;

/// The MLP width ratio of a transformer block (4 in both configs).
pub const MAX_MLP_RATIO: usize = 64;

/// Diffusion steps T of a schedule (1000 in both configs).
pub const MAX_DIFFUSION_STEPS: usize = 100_000;

/// Samples one `generate` run may ask for (`--samples`).
pub const MAX_SAMPLES: usize = 10_000;

/// The most requests one sampling batch holds (`duethoi batch --batch-size`).
pub const MAX_BATCH: usize = 256;

/// Sequences one `synth` run may make (`--sequences`).
pub const MAX_SEQUENCES: usize = 10_000_000;

/// Sequences in one shard of a synthetic dataset (`--shard-size`); a shard is built in memory,
/// about 100 KB per sequence at 64 frames and 1024 points.
pub const MAX_SHARD_SEQUENCES: usize = 8192;

/// Vertices of one mesh read from a file (an OBJ part, a hand rig).
pub const MAX_MESH_VERTICES: usize = 10_000_000;

/// Triangles of one mesh read from a file, after polygons are split into triangles.
pub const MAX_MESH_FACES: usize = 20_000_000;

/// Vertices of a hand rig (MANO has 778, the procedural rig about 1000); each carries 135 pose
/// correctives, so a rig's memory grows by 2 KiB per vertex.
pub const MAX_HAND_VERTICES: usize = 100_000;

/// How far from the origin an object's vertex, pivot or placement may lie, metres. Objects are
/// hand-sized; beyond this, products of coordinates (areas, volumes) leave `f32`'s range.
pub const MAX_COORDINATE_M: f32 = 1.0e4;

/// Bytes of an instruction text, checked before it is tokenised.
pub const MAX_TEXT_BYTES: usize = 16_384;

/// Bytes of a file the engine reads whole into memory (a weight file, a motion, a spec, an index).
pub const MAX_FILE_BYTES: u64 = 16 << 30;

/// Bytes of placeholder tensors a weight loader may hand out for tensors the file lacks or holds
/// in another shape (the load fails anyway, and reports them); past this it stops early.
pub const MAX_PLACEHOLDER_BYTES: usize = 256 << 20;

/// Fails with [`Error::Limit`] if `value` exceeds `max`; `what` names the value as the user gave
/// it (a config field, a command-line option, a file).
pub fn check(what: impl Into<String>, value: usize, max: usize, limit: &'static str) -> Result<()> {
    if value <= max {
        return Ok(());
    }
    Err(Error::Limit { what: what.into(), value: value.to_string(), max: max.to_string(), limit })
}

/// Like [`check`] for a `u64` (file sizes).
pub fn check_u64(what: impl Into<String>, value: u64, max: u64, limit: &'static str) -> Result<()> {
    if value <= max {
        return Ok(());
    }
    Err(Error::Limit { what: what.into(), value: value.to_string(), max: max.to_string(), limit })
}

/// Fails if the file at `path` is larger than [`MAX_FILE_BYTES`] or than the memory available to
/// hold it ([`check_memory`]), before it is read.
pub fn check_file_size(path: &std::path::Path) -> Result<()> {
    let len = std::fs::metadata(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?.len();
    check_u64(path.display().to_string(), len, MAX_FILE_BYTES, "MAX_FILE_BYTES")?;
    check_memory(format!("reading {}", path.display()), len)
}

/// Bytes of memory the system can still give without swapping: Linux's `MemAvailable`; `None`
/// where it is not known (another system, no `/proc`).
pub fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib.saturating_mul(1024))
}

/// Fails with [`Error::OutOfMemory`] where `bytes` (an estimate of what `what` will hold at
/// once) exceeds the [`available_memory`]; passes where that is not known.
pub fn check_memory(what: impl Into<String>, bytes: u64) -> Result<()> {
    match available_memory() {
        Some(available) if bytes > available => Err(Error::OutOfMemory {
            what: what.into(),
            needed_mib: bytes >> 20,
            available_mib: available >> 20,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_at_the_limit_passes_and_one_above_names_value_limit_and_constant() {
        assert!(check("frames", MAX_FRAMES, MAX_FRAMES, "MAX_FRAMES").is_ok());
        let err = check("frames", MAX_FRAMES + 1, MAX_FRAMES, "MAX_FRAMES").unwrap_err().to_string();
        assert!(err.contains("frames") && err.contains("4097") && err.contains("4096"), "{err}");
        assert!(err.contains("MAX_FRAMES") && err.contains("src/limits.rs"), "{err}");
    }
}
