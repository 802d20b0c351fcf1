//! Neural-network building blocks written once over [`Backend`]: the layers the DuetHOI modules
//! and the text encoder are made of. Parameter names follow PyTorch `state_dict` conventions so
//! the reference in `train/` exports straight into them.

mod dual_block;
mod layers;

pub use dual_block::DualBlock;

/// The epsilon of every layer norm in the models (`LAYER_NORM_EPS` of
/// `train/duethoi_train/ops.py`).
pub const LAYER_NORM_EPS: f32 = 1e-6;

/// The longest period of the models' sinusoidal embeddings, of timesteps and of frame indices
/// (`MAX_PERIOD` of `train/duethoi_train/ops.py`).
pub const MAX_PERIOD: f32 = 10_000.0;

/// The sinusoidal encoding of frame indices `0..frames`, `[1, frames, 1, dim]`, to add to a
/// `[batch, frames, slots, dim]` token grid (`frame_encoding` of
/// `train/duethoi_train/models.py`).
pub fn frame_encoding<B: Backend>(b: &B, frames: usize, dim: usize) -> Result<B::Tensor> {
    b.reshape(&b.sinusoidal(&b.arange(frames)?, dim, MAX_PERIOD)?, &[1, frames, 1, dim])
}

/// `[γ, sin γ, cos γ]` per articulation value of `gamma` (radians or metres), `shape ++ [3]`
/// for `gamma` of `shape` (`angle_features` of `train/duethoi_train/models.py`), on the backend.
pub fn angle_features<B: Backend>(b: &B, gamma: &B::Tensor) -> Result<B::Tensor> {
    let shape = b.shape(gamma).to_vec();
    let g = b.reshape(gamma, &[&shape[..], &[1][..]].concat())?;
    b.concat(&[&g, &b.unary(UnaryOp::Sin, &g)?, &b.unary(UnaryOp::Cos, &g)?])
}
pub use layers::{LayerNorm, Linear, LinearStack, Mlp, SelfAttention};

use crate::backend::{Backend, UnaryOp};
use crate::error::Result;
use crate::tensor::HostTensor;

/// Where a model's parameters come from: a checked weight file, or seeded random values for
/// tests and benchmarks. Names are full `state_dict` keys; shapes are what the model expects.
pub trait ParamSource {
    /// The tensor `name` of `shape`. Implementations that collect problems (missing, misshapen)
    /// may return a placeholder and report every problem together later.
    /// Fails only where the source cannot hand out `shape` at all (a weight file whose config
    /// asks for far more than it holds, [`crate::WeightLoader::try_take`]).
    fn param(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor>;

    /// The 2-D tensor `name` of `shape` as a lookup table whose rows are read one at a time; a
    /// source may keep it in its stored width (a weight file's f16 table stays f16).
    fn table(&mut self, name: &str, shape: [usize; 2]) -> Result<crate::weights::RowTable> {
        crate::weights::RowTable::from_tensor(self.param(name, &shape)?)
    }
}

/// PyTorch-style random parameters from the engine's counter-based RNG: weights and biases of a
/// layer with fan-in `f` uniform in `[-1/sqrt(f), 1/sqrt(f))` (as `nn.Linear`'s default init),
/// layer-norm weights 1 and biases 0. Deterministic given the seed and names.
pub struct RandomParams {
    seed: u64,
    counter: u64,
    last_fan_in: usize,
}

impl RandomParams {
    /// Random parameters under `seed`.
    pub fn new(seed: u64) -> Self {
        Self { seed, counter: 0, last_fan_in: 1 }
    }
}

impl ParamSource for RandomParams {
    fn param(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor> {
        self.counter += 1;
        if name.ends_with("norm.weight") {
            return Ok(HostTensor::full(shape, 1.0));
        }
        if name.ends_with("norm.bias") {
            return Ok(HostTensor::zeros(shape));
        }
        // A weight's fan-in is its last axis; a bias is requested right after its weight and
        // shares that fan-in, as in `nn.Linear`.
        if shape.len() >= 2 {
            self.last_fan_in = shape[shape.len() - 1].max(1);
        }
        let fan_in = self.last_fan_in;
        let bound = 1.0 / (fan_in as f32).sqrt();
        let n: usize = shape.iter().product();
        let data = (0..n as u64)
            .map(|i| (crate::rng::uniform(self.seed, self.counter, i) * 2.0 - 1.0) * bound)
            .collect();
        Ok(HostTensor::new(shape, data).expect("element count matches shape"))
    }
}

/// Uploads a parameter to the backend.
pub(crate) fn upload_param<B: Backend>(
    b: &B,
    src: &mut dyn ParamSource,
    name: &str,
    shape: &[usize],
) -> Result<B::Tensor> {
    b.upload(&src.param(name, shape)?)
}

impl ParamSource for crate::weights::WeightLoader<'_> {
    fn param(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor> {
        self.try_take(name, shape)
    }

    fn table(&mut self, name: &str, shape: [usize; 2]) -> Result<crate::weights::RowTable> {
        self.take_table(name, shape)
    }
}

/// Records every parameter requested from an inner source, under its name: used to write a
/// model's parameters into a weight file, and to list the names a model expects.
pub struct RecordingParams<'a> {
    inner: &'a mut dyn ParamSource,
    /// Every parameter requested so far, by `state_dict` name.
    pub recorded: std::collections::BTreeMap<String, HostTensor>,
}

impl<'a> RecordingParams<'a> {
    /// Records what `inner` hands out.
    pub fn new(inner: &'a mut dyn ParamSource) -> Self {
        Self { inner, recorded: Default::default() }
    }
}

impl ParamSource for RecordingParams<'_> {
    fn param(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor> {
        let t = self.inner.param(name, shape)?;
        self.recorded.insert(name.to_string(), t.clone());
        Ok(t)
    }
}
