//! Point-cloud ops for PointNet++ set abstraction (DESIGN.md §5): farthest point sampling, ball
//! query, gathering grouped rows and max-pooling over a group, on both backends.
//!
//! Indices travel in `f32` tensors like everything else; they are exact integers below 2²⁴
//! (16 M points), far above any cloud the models use.

pub mod ops;

pub use ops::PointCloudOps;
