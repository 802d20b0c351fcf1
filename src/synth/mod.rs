//! The synthetic data generator (`duethoi synth`, docs/synth.md): scripted, contact-consistent
//! hand–object sequences with language on the engine's own objects and hand rig.

pub mod dataset;
pub mod grasp;
pub(crate) mod kinematics;
pub(crate) mod labels;
pub mod language;
mod progress;
pub mod report;
pub(crate) mod scene;
pub mod script;
pub mod sequence;
pub(crate) mod timing;

pub use dataset::{
    synthesize, DatasetIndex, Embedder, SequenceEntry, Split, SynthOptions, SynthSummary, INDEX_FILE,
    OBJECTS_DIR, SYNTH_FORMAT,
};
pub use report::{report, Report, ReportRow};
pub use script::Mode;
pub use sequence::SequenceReader;
