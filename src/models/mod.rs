//! The DuetHOI modules, written once over the backend ops, following the contract in
//! docs/models.md (layers, parameter names, shapes) that the PyTorch reference in `train/` also
//! follows.

mod art_planner;
mod config;
mod contact_vae;
mod dualformer;
mod mani_vae;
mod pointnet2;
mod proxi_refine;
mod vae;

pub use art_planner::{ArtPlanner, ART_PRIOR_STREAM};
pub use config::{
    AblationConfig, ArtConfig, ContactConfig, DiffusionConfig, ManiConfig, ModelConfig, RefineConfig,
};
pub use contact_vae::{ContactVae, CONTACT_LATENT_STREAM};
pub use dualformer::{
    slot_widths, stack_rows, unstack_rows, DualCondition, DualFormer, DualFormerConfig, SlotPresence,
    INITIAL_NOISE_STREAM, SLOT_NAMES,
};
pub use mani_vae::ManiVae;
pub use pointnet2::{PointNet2, PointNet2Config, SetAbstraction};
pub use proxi_refine::{ProxiRefine, Refined, HAND_CUE_WIDTH};
pub use vae::Gaussian;

/// Width of a hand pose `P`: 16 joint rotations in rot6d (`POSE_DIM` of
/// `train/duethoi_train/models.py`).
pub const POSE_DIM: usize = crate::hand::POSE_ROT6D_LEN;

/// Width of an object state `[α (3), β (6, rot6d), γ]` (`OBJECT_DIM` of the reference).
pub const OBJECT_DIM: usize = 10;
