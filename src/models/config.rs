//! The model config: one nested JSON object (docs/models.md, "Config"), stored in every weight
//! file under the metadata key `config`. The engine reads the sections its modules use and
//! ignores the rest (the training-only `loss` section, for one).

use serde::{Deserialize, Serialize};

use super::{DualFormerConfig, PointNet2Config};
use crate::error::Result;
use crate::limits::{
    self, MAX_DIFFUSION_STEPS, MAX_FRAMES, MAX_LAYERS, MAX_MLP_RATIO, MAX_POINTS, MAX_WIDTH,
};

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

impl ModelConfig {
    /// Checks every size in the config against the engine's resource limits ([`crate::limits`]),
    /// before anything it sizes is allocated: a tampered config (`dual.dim = 2^31`,
    /// `diffusion.steps = 1e11`) is an [`crate::Error::Limit`] naming the field, not an abort.
    pub fn check_limits(&self) -> Result<()> {
        let mut sizes: Vec<(String, usize, usize, &'static str)> = vec![
            ("frames".into(), self.frames, MAX_FRAMES, "MAX_FRAMES"),
            ("points".into(), self.points, MAX_POINTS, "MAX_POINTS"),
            ("mani.points".into(), self.mani.points, MAX_POINTS, "MAX_POINTS"),
            ("diffusion.steps".into(), self.diffusion.steps, MAX_DIFFUSION_STEPS, "MAX_DIFFUSION_STEPS"),
            ("pointnet.sa (levels)".into(), self.pointnet.sa.len(), MAX_LAYERS, "MAX_LAYERS"),
            ("pointnet.global_mlp (layers)".into(), self.pointnet.global_mlp.len(), MAX_LAYERS, "MAX_LAYERS"),
            ("dual.blocks".into(), self.dual.blocks, MAX_LAYERS, "MAX_LAYERS"),
            ("dual.mlp_ratio".into(), self.dual.mlp_ratio, MAX_MLP_RATIO, "MAX_MLP_RATIO"),
            ("refine.blocks".into(), self.refine.blocks, MAX_LAYERS, "MAX_LAYERS"),
            ("refine.mlp_ratio".into(), self.refine.mlp_ratio, MAX_MLP_RATIO, "MAX_MLP_RATIO"),
        ];
        let widths = [
            ("text_dim", self.text_dim),
            ("contact.latent", self.contact.latent),
            ("contact.hidden", self.contact.hidden),
            ("contact.point_hidden", self.contact.point_hidden),
            ("contact.text_proj", self.contact.text_proj),
            ("art.latent", self.art.latent),
            ("art.hidden", self.art.hidden),
            ("mani.latent", self.mani.latent),
            ("mani.hidden", self.mani.hidden),
            ("mani.point_hidden", self.mani.point_hidden),
            ("mani.point_feat", self.mani.point_feat),
            ("dual.dim", self.dual.dim),
            ("dual.heads", self.dual.heads),
            ("refine.dim", self.refine.dim),
            ("refine.heads", self.refine.heads),
        ];
        sizes.extend(widths.into_iter().map(|(what, v)| (what.to_owned(), v, MAX_WIDTH, "MAX_WIDTH")));
        for (l, level) in self.pointnet.sa.iter().enumerate() {
            sizes.push((format!("pointnet.sa[{l}].centres"), level.centres, MAX_POINTS, "MAX_POINTS"));
            sizes.push((format!("pointnet.sa[{l}].k"), level.k, MAX_WIDTH, "MAX_WIDTH"));
            sizes.push((
                format!("pointnet.sa[{l}].widths (layers)"),
                level.widths.len(),
                MAX_LAYERS,
                "MAX_LAYERS",
            ));
            for (i, &w) in level.widths.iter().enumerate() {
                sizes.push((format!("pointnet.sa[{l}].widths[{i}]"), w, MAX_WIDTH, "MAX_WIDTH"));
            }
        }
        for (i, &w) in self.pointnet.global_mlp.iter().enumerate() {
            sizes.push((format!("pointnet.global_mlp[{i}]"), w, MAX_WIDTH, "MAX_WIDTH"));
        }
        sizes.into_iter().try_for_each(|(what, value, max, limit)| limits::check(what, value, max, limit))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> ModelConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/duethoi-small.safetensors");
        crate::weights::WeightFile::open(path).unwrap().config_as().unwrap()
    }

    #[test]
    fn the_shipped_config_is_within_the_limits() {
        config().check_limits().unwrap();
    }

    #[test]
    fn each_oversized_field_is_named() {
        type Tamper = fn(&mut ModelConfig);
        let cases: [(&str, Tamper); 5] = [
            ("dual.dim", |c| c.dual.dim = 1 << 31),
            ("diffusion.steps", |c| c.diffusion.steps = 100_000_000_000),
            ("frames", |c| c.frames = 1_000_000_000),
            ("points", |c| c.points = 10_000_000_000),
            ("pointnet.sa[1].widths[0]", |c| c.pointnet.sa[1].widths[0] = 1 << 20),
        ];
        for (field, tamper) in cases {
            let mut c = config();
            tamper(&mut c);
            let err = c.check_limits().unwrap_err().to_string();
            assert!(err.starts_with(&format!("{field} = ")), "{field}: {err}");
        }
    }
}
