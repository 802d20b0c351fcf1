//! duethoi: bimanual hand–object motion from a language instruction and an object (DuetHOI), on
//! hand-written WGSL compute shaders through wgpu, with a CPU reference path.
//!
//! The engine core: [`HostTensor`], the op interface [`Backend`] with its two implementations
//! [`CpuBackend`] and [`GpuBackend`], the counter-based RNG [`rng`], and weight loading
//! ([`weights`]). Model code is written once against [`Backend`].

pub mod backend;
pub mod batch;
pub mod diffusion;
pub mod error;
pub mod export;
pub mod files;
pub mod geometry;
pub mod hand;
pub mod interrupt;
pub mod limits;
pub mod metrics;
pub mod models;
pub mod nn;
pub mod object;
pub mod pipeline;
pub mod pointnet;
pub mod render;
pub mod rng;
pub mod synth;
pub mod tensor;
pub mod text;
pub mod view;
#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
pub mod web;
pub mod weights;

pub use backend::cpu::{CpuBackend, CpuTensor};
pub use backend::gpu::{GpuBackend, GpuTensor};
pub use backend::{Activation, AttentionAxis, Backend, BinaryOp};
pub use error::{Error, Result};
pub use tensor::HostTensor;
pub use weights::{save_weights, StoreDtype, WeightFile, WeightLoader};
