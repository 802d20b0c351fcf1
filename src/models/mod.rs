//! The DuetHOI modules, written once over the backend ops, following the contract in
//! docs/models.md (layers, parameter names, shapes) that the PyTorch reference in `train/` also
//! follows.

mod config;
mod dualformer;
mod pointnet2;

pub use config::{DiffusionConfig, ManiConfig, ModelConfig};
pub use dualformer::{
    slot_widths, DualCondition, DualFormer, DualFormerConfig, SlotPresence, INITIAL_NOISE_STREAM, SLOT_NAMES,
};
pub use pointnet2::{PointNet2, PointNet2Config, SetAbstraction};
