//! The DuetHOI modules, written once over the backend ops, following the contract in
//! docs/models.md (layers, parameter names, shapes) that the PyTorch reference in `train/` also
//! follows.

mod dualformer;
mod pointnet2;

pub use dualformer::{DualCondition, DualFormer, DualFormerConfig, SLOTS, TARGET_WIDTH};
pub use pointnet2::{PointNet2, PointNet2Config, SetAbstraction};
