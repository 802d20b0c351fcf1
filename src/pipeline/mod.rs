//! The generation pipeline (DuetHOI §3, docs/pipeline.md): a [`Model`] loaded from one
//! whole-model weight file turns [`Request`]s (object, instruction, hands, seed, sampler,
//! guidance, initial articulation, placement) into [`Motion`]s (the object track and both hand
//! tracks, world frame, metres and radians).
//!
//! ```no_run
//! # fn main() -> duethoi::Result<()> {
//! use duethoi::pipeline::{Model, ModelFiles, Request};
//! let b = duethoi::CpuBackend::new();
//! let model = Model::load(&b, &ModelFiles::default())?;
//! let motions = model.generate(&b, &[Request::builtin("laptop", "open the laptop with both hands")])?;
//! assert_eq!(motions[0].frames(), model.config().frames);
//! # Ok(()) }
//! ```

mod fit;
mod generate;
mod model;
mod motion;
mod motion_file;
mod request;

pub use fit::{fit_contacts, FitParams, FitReport};
pub use generate::{DeviceMotion, Progress, Stage, SURFACE_POINTS_SEED};
pub use model::{
    Model, ModelBackend, ModelBytes, ModelFiles, SkinnedHands, DEFAULT_HAND_RIG, DEFAULT_MODEL_FILE,
    TEXT_ENCODER_DIR, TEXT_WEIGHTS_FILE, TOKENIZER_FILE,
};
pub use motion::{HandMotion, Motion, MotionObject, ObjectOrigin};
pub use motion_file::MOTION_FORMAT;
pub use request::{
    Hands, ObjectSource, Placement, Request, DEFAULT_DDIM_STEPS, DEFAULT_GUIDANCE, MAX_FRAMES, MAX_GUIDANCE,
};
