//! The model config: one nested JSON object (docs/models.md, "Config"), stored in every weight
//! file under the metadata key `config`. The engine reads the sections its modules use and
//! ignores the rest (the training-only `loss` section, for one).

use serde::{Deserialize, Serialize};

use super::{DualFormerConfig, PointNet2Config};

/// ContactVAE's section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactConfig {
    pub latent: usize,
    pub hidden: usize,
    pub point_hidden: usize,
    pub text_proj: usize,
}

/// ArtPlanner's section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArtConfig {
    pub latent: usize,
    pub hidden: usize,
}

/// ManiVAE's section; the hand-token width `latent` also sizes DualFormer's z slots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManiConfig {
    pub latent: usize,
    pub hidden: usize,
    /// Object points given to ManiVAE (picked by FPS from the M, once per object).
    pub points: usize,
    pub point_hidden: usize,
    pub point_feat: usize,
}

/// ProxiRefine's section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RefineConfig {
    pub dim: usize,
    pub blocks: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    /// η of the proximity cue, m⁻¹.
    pub eta: f32,
    /// Distance below which a joint counts as near the surface, metres.
    pub mask_distance: f32,
}

/// The diffusion section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiffusionConfig {
    /// T, the number of steps of the cosine schedule.
    pub steps: usize,
}

/// The pipeline ablations (docs/models.md, "Ablations"). A removed module is absent from the
/// weight file; a config without this section has none removed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AblationConfig {
    /// No ContactVAE: the object encoders read Ĉ = 0.
    #[serde(default)]
    pub no_contact: bool,
    /// No ArtPlanner: DualFormer's articulation reference is γ_1 for every frame.
    #[serde(default)]
    pub no_art: bool,
    /// No ProxiRefine: the output is DualFormer's, decoded by ManiVAE.
    #[serde(default)]
    pub no_refine: bool,
}

/// The whole model's config (the parts the engine reads).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub name: String,
    /// N, frames per sequence.
    pub frames: usize,
    pub fps: f32,
    /// M, object surface points.
    pub points: usize,
    pub text_dim: usize,
    pub pointnet: PointNet2Config,
    pub contact: ContactConfig,
    pub art: ArtConfig,
    pub mani: ManiConfig,
    pub dual: DualFormerConfig,
    pub refine: RefineConfig,
    pub diffusion: DiffusionConfig,
    #[serde(default)]
    pub ablation: AblationConfig,
}
