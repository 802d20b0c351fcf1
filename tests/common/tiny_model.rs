//! A tiny DuetHOI model for pipeline tests: the parity fixtures' config with MiniLM's text width,
//! random parameters, the real text encoder and the synthetic fixture rig.

use std::path::{Path, PathBuf};

use duethoi::hand::HandModel;
use duethoi::models::ModelConfig;
use duethoi::nn::RandomParams;
use duethoi::pipeline::{Model, ModelBackend};
use duethoi::text::MiniLm;

pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// Until the shipped procedural rig lands in weights/hand/, the tests use the converter's
/// synthetic fixture rig.
pub fn rig() -> PathBuf {
    repo("tests/fixtures/mano_synthetic_right.safetensors")
}

/// The parity fixtures' tiny config (train/: `ModelConfig.tiny()`), but with MiniLM's 384-wide
/// text so the real text encoder drives it, and with `ablation` as given.
pub fn tiny_config(ablation: serde_json::Value) -> ModelConfig {
    serde_json::from_value(serde_json::json!({
        "name": "duethoi-tiny", "frames": 8, "fps": 20, "points": 64, "text_dim": 384,
        "pointnet": {
            "sa": [{"centres": 16, "radius": 0.05, "k": 8, "widths": [16, 16]},
                   {"centres": 4, "radius": 0.1, "k": 8, "widths": [16, 32]}],
            "global_mlp": [32, 48]
        },
        "contact": {"latent": 8, "hidden": 32, "point_hidden": 16, "text_proj": 8},
        "art": {"latent": 4, "hidden": 32},
        "mani": {"latent": 6, "hidden": 32, "points": 16, "point_hidden": 8, "point_feat": 16},
        "dual": {"dim": 32, "blocks": 2, "heads": 2, "mlp_ratio": 4},
        "refine": {"dim": 32, "blocks": 2, "heads": 2, "mlp_ratio": 4, "eta": 100.0, "mask_distance": 0.02},
        "diffusion": {"steps": 1000},
        "ablation": ablation
    }))
    .unwrap()
}

/// A tiny model on `b` with every parameter drawn by `RandomParams(seed 7)`: unlike the shipped
/// seed weights, no head is zero, so every module shapes the output.
pub fn tiny_model<B: ModelBackend>(b: &B, ablation: serde_json::Value) -> Model<B> {
    let text = MiniLm::load_dir(b, &repo("weights/text")).unwrap();
    Model::from_params(
        b,
        tiny_config(ablation),
        &mut RandomParams::new(7),
        Box::new(text),
        HandModel::load(rig()).unwrap(),
    )
    .unwrap()
}
