//! Stored dataset sequences as [`Motion`]s, the type generated motion has: the ground truth that
//! `duethoi eval` measures next to what the model generates, with the same code.

use std::path::{Path, PathBuf};

use super::dataset::{DatasetIndex, SequenceEntry};
use super::report::{Shard, Stored};
use crate::error::{Error, Result};
use crate::object::{library, ArticulatedObject};
use crate::pipeline::{HandMotion, Motion, MotionObject, ObjectOrigin, Placement};

/// Reads sequences of one dataset, keeping the last shard it read (sequences of one split lie
/// in few shards, in order).
pub struct SequenceReader {
    dir: PathBuf,
    index: DatasetIndex,
    shard: Option<(usize, Shard)>,
}

impl SequenceReader {
    /// Opens the dataset in `dir` (its `index.json`).
    pub fn open(dir: &Path) -> Result<Self> {
        Ok(Self { dir: dir.to_path_buf(), index: DatasetIndex::read(dir)?, shard: None })
    }

    /// The dataset's index.
    pub fn index(&self) -> &DatasetIndex {
        &self.index
    }

    /// The object of `entry`: the built-in of its name, or the user spec it was loaded from.
    pub fn object(&self, entry: &SequenceEntry) -> Result<ArticulatedObject> {
        let object = match entry.source.as_str() {
            "builtin" => library::builtin(&entry.object)?,
            spec => ArticulatedObject::load(Path::new(spec))?,
        };
        if object.name() != entry.object {
            return Err(Error::invalid(
                "synth dataset",
                format!(
                    "sequence {}: its source {:?} loads {:?}, not {:?}",
                    entry.id,
                    entry.source,
                    object.name(),
                    entry.object
                ),
            ));
        }
        Ok(object)
    }

    /// Sequence `entry` (one of this dataset's) as a motion in the canonical frame, with no
    /// placement; the hands' β as stored.
    pub fn motion(&mut self, entry: &SequenceEntry) -> Result<Motion> {
        let (frames, points) = (self.index.frames, self.index.points);
        let bad = |m: String| {
            Error::invalid("synth dataset", format!("{}: sequence {}: {m}", self.dir.display(), entry.id))
        };
        let shard_entry = self
            .index
            .shards
            .get(entry.shard)
            .ok_or_else(|| bad(format!("shard {} is not listed", entry.shard)))?;
        if entry.row >= shard_entry.sequences {
            return Err(bad(format!(
                "row {} is past the shard's {} sequences",
                entry.row, shard_entry.sequences
            )));
        }
        if self.shard.as_ref().map(|(i, _)| *i) != Some(entry.shard) {
            let path = self.dir.join(&shard_entry.file);
            self.shard = Some((entry.shard, Shard::read(&path, shard_entry.sequences, frames, points)?));
        }
        let (_, shard) = self.shard.as_ref().expect("read above");
        let stored = Stored::from_shard(shard, entry.row, frames, points)?;
        let [left, right] = [0, 1].map(|k| {
            stored.hands[k].as_ref().map(|frames| HandMotion {
                betas: stored.betas[k],
                wrist_m: frames.iter().map(|(w, _, _)| *w).collect(),
                poses: frames.iter().map(|(_, p, _)| *p).collect(),
                joints_m: None,
            })
        });
        Ok(Motion {
            fps: self.index.fps,
            text: entry.text.clone(),
            model: format!(
                "{} (dataset seed {}, sequence {})",
                self.index.generator, self.index.seed, entry.id
            ),
            seed: self.index.seed,
            object: MotionObject {
                name: entry.object.clone(),
                origin: if entry.source == "builtin" { ObjectOrigin::Builtin } else { ObjectOrigin::User },
                placement: Placement::IDENTITY,
            },
            object_states: stored.states,
            left,
            right,
        })
    }
}
