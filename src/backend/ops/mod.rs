//! The backend's core ops, one module per op family. Each module holds, in this order, the
//! family's shape rules (shared by both backends, so they cannot disagree on what an op accepts),
//! its CPU code, its GPU parameters and launches, and its cases in the op table
//! ([`crate::backend::cases`]). The [`Backend`](crate::Backend) impls of the two backends only
//! forward to these functions.
//!
//! Families outside the model's core keep the same layout with a trait of their own:
//! [`crate::pointnet::ops`] (point clouds), [`crate::diffusion::ops`] (the sampler's step).

pub mod attention;
pub mod binary;
pub mod embedding;
pub mod layout;
pub mod linear;
pub mod modulation;
pub mod norm;
pub mod pooling;
pub mod proximity;
pub mod random;
pub mod unary;
