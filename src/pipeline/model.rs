//! The whole DuetHOI model: the text encoder, the hand rig and the five modules, loaded from one
//! whole-model weight file (docs/models.md, "Weight files").

use std::path::{Path, PathBuf};

use crate::backend::ops::proximity::ProximityOps;
use crate::diffusion::{DiffusionOps, Schedule};
use crate::error::{Error, Result};
use crate::hand::{HandModel, HandOps};
use crate::models::{ArtPlanner, ContactVae, DualFormer, ManiVae, ModelConfig, ProxiRefine};
use crate::nn::ParamSource;
use crate::pointnet::PointCloudOps;
use crate::text::{MiniLm, TextEncoder};
use crate::weights::{WeightFile, WeightLoader};

pub use crate::weights::{
    DEFAULT_HAND_RIG, DEFAULT_MODEL_FILE, TEXT_ENCODER_DIR, TEXT_WEIGHTS_FILE, TOKENIZER_FILE,
};

/// What the model runs on: a backend with the point-cloud, diffusion, hand-forward and
/// proximity ops (both [`crate::CpuBackend`] and [`crate::GpuBackend`]).
pub trait ModelBackend: PointCloudOps + DiffusionOps + HandOps + ProximityOps + 'static {}

impl<B: PointCloudOps + DiffusionOps + HandOps + ProximityOps + 'static> ModelBackend for B {}

/// The files a [`Model`] loads.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelFiles {
    /// The whole-model weight file (config in its metadata).
    pub model: PathBuf,
    /// The text encoder's folder (`minilm-l6-v2.safetensors`, `tokenizer.json`).
    pub text_dir: PathBuf,
    /// The hand rig (`duethoi.hand/1`, either side).
    pub hand_rig: PathBuf,
}

/// A model's three files held in memory ([`Model::from_memory`]): the whole-model weight file,
/// the text encoder's weight file and `tokenizer.json`, and the hand rig.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ModelBytes {
    pub model: Vec<u8>,
    pub text_weights: Vec<u8>,
    pub tokenizer: Vec<u8>,
    pub hand_rig: Vec<u8>,
}

impl ModelFiles {
    /// The shipped layout under the weights folder `dir`: [`DEFAULT_MODEL_FILE`],
    /// [`TEXT_ENCODER_DIR`] and [`DEFAULT_HAND_RIG`].
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            model: dir.join(DEFAULT_MODEL_FILE),
            text_dir: dir.join(TEXT_ENCODER_DIR),
            hand_rig: dir.join(DEFAULT_HAND_RIG),
        }
    }
}

impl Default for ModelFiles {
    /// [`ModelFiles::in_dir`] of [`crate::weights::default_dir`] (`$DUETHOI_WEIGHTS` or the
    /// checkout's `weights/`).
    fn default() -> Self {
        Self::in_dir(&crate::weights::default_dir())
    }
}

/// DuetHOI ready to generate: ContactVAE → ArtPlanner → DualFormer with ManiVAE hand tokens →
/// ProxiRefine, less the modules the config's ablation removes, with the text encoder and the
/// hand rig. Modules live on the backend `B` they were loaded on; pass the same backend to
/// [`Model::generate`].
pub struct Model<B: ModelBackend> {
    pub(super) config: ModelConfig,
    pub(super) text: Box<dyn TextEncoder<B>>,
    pub(super) hands: HandModel,
    /// `hands` on the backend, for the hand forward inside the pipeline.
    pub(super) rig: B::HandRig,
    pub(super) contact: Option<ContactVae<B>>,
    pub(super) art: Option<ArtPlanner<B>>,
    pub(super) mani: ManiVae<B>,
    pub(super) dual: DualFormer<B>,
    pub(super) refine: Option<ProxiRefine<B>>,
    pub(super) schedule: Schedule,
}

impl<B: ModelBackend> Model<B> {
    /// Loads the whole-model file, the text encoder and the hand rig of `files` onto `b`. Every
    /// missing file is named in one [`Error::InvalidArgument`]; a weight file that does not fit
    /// its config lists every problem ([`Error::WeightMismatch`]).
    pub fn load(b: &B, files: &ModelFiles) -> Result<Self> {
        let missing: Vec<String> = [
            ("model weights", &files.model),
            ("text encoder folder", &files.text_dir),
            ("hand rig", &files.hand_rig),
        ]
        .into_iter()
        .filter(|(_, path)| !path.exists())
        .map(|(what, path)| format!("{what} {} does not exist", path.display()))
        .collect();
        if !missing.is_empty() {
            return Err(Error::invalid("model files", missing.join("; ")));
        }
        let file = WeightFile::open(&files.model)?;
        Self::from_weight_file(
            b,
            &file,
            || MiniLm::load_dir(b, &files.text_dir),
            || HandModel::load(&files.hand_rig),
        )
    }

    /// [`Model::load`] from the three files held in memory (a browser page fetches them, a game
    /// engine reads them from its asset packs): the same checks, with the shipped layout's
    /// names ([`DEFAULT_MODEL_FILE`], [`TEXT_ENCODER_DIR`], [`DEFAULT_HAND_RIG`]) standing for
    /// the paths in errors. Gives the same model as loading the same files from disk.
    pub fn from_memory(b: &B, bytes: ModelBytes) -> Result<Self> {
        let ModelBytes { model, text_weights, tokenizer, hand_rig } = bytes;
        let file = WeightFile::from_bytes(DEFAULT_MODEL_FILE, model)?;
        let text_dir = Path::new(TEXT_ENCODER_DIR);
        Self::from_weight_file(
            b,
            &file,
            || {
                let weights = WeightFile::from_bytes(text_dir.join(TEXT_WEIGHTS_FILE), text_weights)?;
                MiniLm::from_memory(b, &weights, &tokenizer, &text_dir.join(TOKENIZER_FILE))
            },
            || HandModel::from_file(&WeightFile::from_bytes(DEFAULT_HAND_RIG, hand_rig)?),
        )
    }

    /// The model of an opened whole-model file, with the text encoder and the hand rig that
    /// `text` and `hands` load (after the config is checked, so that a tampered size is an
    /// error before anything it sizes is allocated).
    fn from_weight_file(
        b: &B,
        file: &WeightFile,
        text: impl FnOnce() -> Result<MiniLm<B>>,
        hands: impl FnOnce() -> Result<HandModel>,
    ) -> Result<Self> {
        let config: ModelConfig = file.config_as()?;
        config
            .check_limits()
            .map_err(|e| Error::Config { path: file.path().to_path_buf(), message: e.to_string() })?;
        let text = text()?;
        let hands = hands()?;
        let mut loader = WeightLoader::new(file);
        let built = Self::from_params(b, config, &mut loader, Box::new(text), hands);
        // The loader's report names every bad tensor; it comes first when both fail. A loader
        // that stopped early (a config far larger than the file) has already made that report.
        if let Err(stopped @ Error::WeightMismatch { .. }) = built {
            return Err(stopped);
        }
        loader.finish()?;
        built
    }

    /// A model of `config` whose module parameters come from `src` (a [`WeightLoader`] over a
    /// whole-model file, or [`crate::nn::RandomParams`] for tests), with a text encoder and a
    /// hand rig. Fails if the text encoder's width is not the config's `text_dim` or the config
    /// is inconsistent (no frames or points, more ManiVAE points than surface points).
    pub fn from_params(
        b: &B,
        config: ModelConfig,
        src: &mut dyn ParamSource,
        text: Box<dyn TextEncoder<B>>,
        hands: HandModel,
    ) -> Result<Self> {
        let bad = |message: String| Error::invalid("model config", message);
        config.check_limits()?;
        if text.dim() != config.text_dim {
            return Err(bad(format!(
                "the text encoder gives {}-wide embeddings but the model reads text_dim = {}",
                text.dim(),
                config.text_dim
            )));
        }
        if config.frames == 0 || config.points == 0 || !(config.fps.is_finite() && config.fps > 0.0) {
            return Err(bad(format!(
                "frames {}, points {}, fps {}: each must be positive",
                config.frames, config.points, config.fps
            )));
        }
        if config.mani.points == 0 || config.mani.points > config.points {
            return Err(bad(format!(
                "mani.points = {} must lie in 1..={} (the surface points)",
                config.mani.points, config.points
            )));
        }
        let ablation = config.ablation.clone();
        let contact =
            (!ablation.no_contact).then(|| ContactVae::load(b, src, "contact", &config)).transpose()?;
        let art = (!ablation.no_art).then(|| ArtPlanner::load(b, src, "art", &config)).transpose()?;
        let mani = ManiVae::load(b, src, "mani", &config)?;
        let dual = DualFormer::load(b, src, "dual", &config)?;
        let refine =
            (!ablation.no_refine).then(|| ProxiRefine::load(b, src, "refine", &config)).transpose()?;
        let schedule = Schedule::cosine(config.diffusion.steps)?;
        let rig = b.upload_hand_rig(&hands)?;
        Ok(Self { config, text, hands, rig, contact, art, mani, dual, refine, schedule })
    }

    /// The model's config (frames N, fps, widths, ablations).
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The hand rig (right, and its mirror image for left hands).
    pub fn hand_model(&self) -> &HandModel {
        &self.hands
    }
}

/// A motion's hands skinned on the backend ([`Model::skinned_hands`]).
#[derive(Clone, Debug)]
pub struct SkinnedHands<T> {
    /// The hands, in the order of the tensors' hand axis (left before right).
    pub sides: Vec<crate::hand::Side>,
    /// `joints_m: [frames, hands, 21, 3]` and `vertices_m: [frames, hands, V, 3]`, metres, in the
    /// motion's world frame; triangles are the rig's faces (mirrored for a left hand).
    pub tensors: crate::hand::HandTensors<T>,
}

impl<B: ModelBackend> Model<B> {
    /// The hands of `motion` skinned on `b` with this model's rig, for a host renderer: on a
    /// [`crate::GpuBackend`] the vertices stay on the device, and
    /// `tensors.vertices_m.buffer()` is a wgpu storage buffer (`STORAGE | COPY_SRC`) holding
    /// `frames × hands × V × 3` row-major `f32`s from offset 0, which a render pass can read as a
    /// storage buffer in its vertex stage or copy into a vertex buffer of its own. Frame `f` of
    /// hand `h` starts at float `(f · hands + h) · V · 3`. The skinning is submitted to the
    /// queue before this returns, so a pass the host submits afterwards reads the finished
    /// vertices; nothing is read back or waited for. Keep the returned tensors while the host
    /// uses the buffer: a dropped tensor's buffer goes back to the engine's pool. Fails on a
    /// motion without hands or with a non-finite pose or wrist.
    pub fn skinned_hands(&self, b: &B, motion: &super::Motion) -> Result<SkinnedHands<B::Tensor>> {
        use crate::hand::{HandTrack, Side};
        let hands: Vec<(Side, &super::HandMotion)> =
            [Side::Left, Side::Right].into_iter().filter_map(|s| motion.hand(s).map(|h| (s, h))).collect();
        if hands.is_empty() {
            return Err(Error::invalid("skinned_hands", "the motion has no hands"));
        }
        let (mut pose, mut wrist) = (Vec::new(), Vec::new());
        for f in 0..motion.frames() {
            for (_, hand) in &hands {
                pose.extend(hand.poses[f].to_rot6d());
                wrist.extend(hand.wrist_m[f].to_array());
            }
        }
        let tracks: Vec<HandTrack> =
            hands.iter().map(|&(side, h)| HandTrack { side, betas: h.betas }).collect();
        let tensors = self.forward_hands(b, tracks, motion.frames(), pose, wrist)?;
        b.submit();
        Ok(SkinnedHands { sides: hands.iter().map(|&(s, _)| s).collect(), tensors })
    }

    /// The hand forward on `b` with this model's rig of `tracks` over `frames` frames, from the
    /// rot6d poses `[frames, hands, 16·6]` and world wrists `[frames, hands, 3]` (frame-major,
    /// then hand, flattened). The host batch checks shapes and values (naming a non-finite
    /// frame and hand) for every backend before anything is uploaded.
    pub(crate) fn forward_hands(
        &self,
        b: &B,
        tracks: Vec<crate::hand::HandTrack>,
        frames: usize,
        pose: Vec<f32>,
        wrist: Vec<f32>,
    ) -> Result<crate::hand::HandTensors<B::Tensor>> {
        use crate::hand::{HandBatch, POSE_ROT6D_LEN};
        use crate::tensor::HostTensor;
        let count = tracks.len();
        let batch = HandBatch::new(
            tracks,
            HostTensor::new(&[frames, count, POSE_ROT6D_LEN], pose)?,
            HostTensor::new(&[frames, count, 3], wrist)?,
        )?;
        let (pose, wrist) = (b.upload(batch.pose_rot6d())?, b.upload(batch.wrist_m())?);
        b.hand_forward(&self.rig, batch.tracks(), &pose, &wrist)
    }
}
