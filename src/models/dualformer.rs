//! DualFormer (DuetHOI §3.4, docs/models.md): the x0-predicting denoiser over a token grid of five
//! semantic slots `[z_l, z_r, R_l, R_r, O]` per frame, with factorised slot and temporal attention
//! in adaLN-Zero blocks conditioned per frame.

use serde::{Deserialize, Serialize};

use super::{ModelConfig, PointNet2};
use crate::backend::{Activation, Backend, BinaryOp};
use crate::diffusion::{DiffusionOps, SamplingPlan};
use crate::error::{Error, Result};
use crate::nn::{angle_features, frame_encoding, DualBlock, Linear, LinearStack, ParamSource, MAX_PERIOD};
use crate::pointnet::PointCloudOps;
use crate::tensor::HostTensor;

/// The RNG stream of the initial noise x_T.
pub const INITIAL_NOISE_STREAM: u64 = u64::MAX;

/// The slots in grid order, by state-dict name.
pub const SLOT_NAMES: [&str; 5] = ["z_l", "z_r", "R_l", "R_r", "O"];

/// Widths of the five slots for hand tokens of `token` numbers: `[token, token, 3, 3,
/// OBJECT_DIM]`.
pub fn slot_widths(token: usize) -> [usize; 5] {
    [token, token, 3, 3, super::OBJECT_DIM]
}

/// Which slots are present, per (batch, frame): the attention key mask and the same mask spread
/// over each slot's entries, so absent entries of x_t and x̂0 are zeroed (docs/models.md: masking
/// keys alone would leak an absent slot's values through the concatenating output heads).
pub struct SlotPresence<B: Backend> {
    key_mask: B::Tensor,
    entry_mask: B::Tensor,
}

impl<B: Backend> SlotPresence<B> {
    /// From `present: [batch, frames, 5]` (1 = present, 0 = absent) for hand tokens of `token`.
    pub fn new(b: &B, present: &HostTensor, token: usize) -> Result<Self> {
        let s = present.shape();
        if s.len() != 3 || s[2] != SLOT_NAMES.len() {
            return Err(Error::shape(
                "DualFormer",
                format!("slot presence must be [batch, frames, 5], got {s:?}"),
            ));
        }
        let widths = slot_widths(token);
        let entries: Vec<f32> = present
            .data()
            .chunks_exact(SLOT_NAMES.len())
            .flat_map(|row| row.iter().zip(widths).flat_map(|(&p, w)| std::iter::repeat_n(p, w)))
            .collect();
        let width = widths.iter().sum();
        Ok(Self {
            key_mask: b.upload(present)?,
            entry_mask: b.upload(&HostTensor::new(&[s[0], s[1], width], entries)?)?,
        })
    }
}

/// DualFormer's part of the config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DualFormerConfig {
    pub dim: usize,
    pub blocks: usize,
    pub heads: usize,
    pub mlp_ratio: usize,
    #[serde(default)]
    pub flattened: bool,
    #[serde(default)]
    pub slot_restricted_heads: bool,
}

/// The denoiser, over slots of [`slot_widths`]`(token)`, with its own PointNet++ object encoder.
pub struct DualFormer<B: PointCloudOps> {
    object_encoder: PointNet2<B>,
    config: DualFormerConfig,
    widths: [usize; 5],
    /// Per slot, the training statistics `(mean, std)` that standardise it.
    stats: Vec<(HostTensor, HostTensor)>,
    in_proj: Vec<Linear<B>>,
    slot_embed: B::Tensor,
    text_proj: Linear<B>,
    object_proj: Linear<B>,
    time_mlp: LinearStack<B>,
    art_proj: Linear<B>,
    blocks: Vec<DualBlock<B>>,
    final_ada: Linear<B>,
    out_proj: Vec<Linear<B>>,
}

/// `x` and `y` (the same shape) one after the other along the first (batch) axis.
fn stack_batch<B: Backend>(b: &B, x: &B::Tensor, y: &B::Tensor) -> Result<B::Tensor> {
    stack_rows(b, &[x, y])
}

/// The two halves of `x` along its first (batch) axis: [`stack_batch`] undone.
fn unstack_batch<B: Backend>(b: &B, x: &B::Tensor) -> Result<[B::Tensor; 2]> {
    unstack_rows(b, x, 2)?
        .try_into()
        .map_err(|_| Error::invalid("DualFormer", "a split in two gives two halves"))
}

/// `xs` (each `[batch_k, …]`, the same trailing axes) one after the other along the first
/// (batch) axis; one tensor is returned as it is.
pub fn stack_rows<B: Backend>(b: &B, xs: &[&B::Tensor]) -> Result<B::Tensor> {
    let Some(first) = xs.first() else {
        return Err(Error::invalid("DualFormer", "nothing to stack"));
    };
    if xs.len() == 1 {
        return Ok((*first).clone());
    }
    let mut shape = b.shape(first).to_vec();
    let mut flat = Vec::with_capacity(xs.len());
    let mut rows = 0;
    for x in xs {
        let s = b.shape(x);
        if s.len() != shape.len() || s[1..] != shape[1..] {
            return Err(Error::shape("DualFormer", format!("cannot stack {s:?} under {shape:?}")));
        }
        rows += s[0];
        flat.push(b.reshape(x, &[1, s.iter().product()])?);
    }
    shape[0] = rows;
    b.reshape(&b.concat(&flat.iter().collect::<Vec<_>>())?, &shape)
}

/// `x: [n·k, …]` cut into `n` tensors `[k, …]` along its first axis: [`stack_rows`] undone.
pub fn unstack_rows<B: Backend>(b: &B, x: &B::Tensor, n: usize) -> Result<Vec<B::Tensor>> {
    let mut shape = b.shape(x).to_vec();
    if n == 0 || shape.is_empty() || shape[0] % n != 0 {
        return Err(Error::shape(
            "DualFormer",
            format!("cannot cut {shape:?} into {n} along its first axis"),
        ));
    }
    if n == 1 {
        return Ok(vec![x.clone()]);
    }
    let total: usize = shape.iter().product();
    shape[0] /= n;
    b.split(&b.reshape(x, &[1, total])?, &vec![total / n; n])?
        .iter()
        .map(|part| b.reshape(part, &shape))
        .collect()
}

/// Per-request conditions of one sampling run, computed once before the loop.
pub struct DualCondition<B: Backend> {
    /// Global part without the timestep: `text_proj(text) + object_proj(object)`, `[batch, d]`.
    global: B::Tensor,
    /// Per-frame part `art_proj([γ̄, sin γ̄, cos γ̄])`, `[batch, frames, d]`.
    per_frame: B::Tensor,
}

impl<B: Backend> DualCondition<B> {
    /// The conditions of several requests as one batch, in order (for sampling them together).
    pub fn stack(b: &B, conditions: &[&DualCondition<B>]) -> Result<Self> {
        let global: Vec<&B::Tensor> = conditions.iter().map(|c| &c.global).collect();
        let per_frame: Vec<&B::Tensor> = conditions.iter().map(|c| &c.per_frame).collect();
        Ok(DualCondition { global: stack_rows(b, &global)?, per_frame: stack_rows(b, &per_frame)? })
    }
}

impl<B: PointCloudOps> DualFormer<B> {
    /// Loads the parameters under `{prefix}.` (see docs/models.md, DualFormer) for `model`'s
    /// DualFormer, PointNet++, text and hand-token sizes.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, model: &ModelConfig) -> Result<Self> {
        let config = &model.dual;
        let (token, text_dim, object_dim) = (model.mani.latent, model.text_dim, model.pointnet.out_dim());
        let d = config.dim;
        if d == 0 || config.heads == 0 || d % config.heads != 0 || config.blocks == 0 {
            return Err(Error::invalid(
                "DualFormer config",
                format!("dim {d}, {} heads, {} blocks", config.heads, config.blocks),
            ));
        }
        let p = |name: &str| format!("{prefix}.{name}");
        let widths = slot_widths(token);
        let slots = SLOT_NAMES.iter().zip(widths);
        let stats = slots
            .clone()
            .map(|(name, w)| {
                Ok((
                    src.param(&p(&format!("stats.{name}.mean")), &[w])?,
                    src.param(&p(&format!("stats.{name}.std")), &[w])?,
                ))
            })
            .collect::<Result<_>>()?;
        let in_proj = slots
            .clone()
            .map(|(name, w)| Linear::load(b, src, &p(&format!("in_proj.{name}")), w, d, true))
            .collect::<Result<_>>()?;
        let head_in = if config.slot_restricted_heads { d } else { SLOT_NAMES.len() * d };
        let out_proj = slots
            .map(|(name, w)| Linear::load(b, src, &p(&format!("out_proj.{name}")), head_in, w, true))
            .collect::<Result<_>>()?;
        let object_encoder = PointNet2::load(b, src, &p("object_encoder"), &model.pointnet, 1)?;
        Ok(Self {
            object_encoder,
            widths,
            stats,
            in_proj,
            slot_embed: b.upload(&src.param(&p("slot_embed"), &[SLOT_NAMES.len(), d])?)?,
            text_proj: Linear::load(b, src, &p("text_proj"), text_dim, d, true)?,
            object_proj: Linear::load(b, src, &p("object_proj"), object_dim, d, true)?,
            time_mlp: LinearStack::load(b, src, &p("time_mlp"), &[d, d, d], Activation::Gelu, false)?,
            art_proj: Linear::load(b, src, &p("art_proj"), 3, d, true)?,
            blocks: (0..config.blocks)
                .map(|k| {
                    DualBlock::load(
                        b,
                        src,
                        &p(&format!("blocks.{k}")),
                        d,
                        config.heads,
                        config.mlp_ratio,
                        config.flattened,
                    )
                })
                .collect::<Result<_>>()?,
            final_ada: Linear::load(b, src, &p("final_ada"), d, 2 * d, true)?,
            out_proj,
            config: config.clone(),
        })
    }

    /// The object feature `[batch, object_dim]`: PointNet++ of `points: [batch, M, 3]` (metres,
    /// object frame at rest) with the contact probabilities `contact: [batch, M, 1]`.
    pub fn object_feature(&self, b: &B, points: &B::Tensor, contact: &B::Tensor) -> Result<B::Tensor> {
        self.object_encoder.forward(b, points, contact)
    }

    /// The timestep-free conditions: `text: [batch, text_dim]` (zeros for the unconditional
    /// branch of guidance), `object` from [`DualFormer::object_feature`], `art_reference:
    /// [batch, frames]` (ArtPlanner's γ̄, radians or metres).
    pub fn condition(
        &self,
        b: &B,
        text: &B::Tensor,
        object: &B::Tensor,
        art_reference: &B::Tensor,
    ) -> Result<DualCondition<B>> {
        let global = b.add(
            &self.text_proj.forward(b, text, Activation::None)?,
            &self.object_proj.forward(b, object, Activation::None)?,
        )?;
        let s = b.shape(art_reference);
        if s.len() != 2 {
            return Err(Error::shape(
                "DualFormer",
                format!("articulation reference must be [batch, frames], got {s:?}"),
            ));
        }
        let features = angle_features(b, art_reference)?;
        Ok(DualCondition { global, per_frame: self.art_proj.forward(b, &features, Activation::None)? })
    }

    /// Width of one frame of the diffusion target (the five slots concatenated).
    pub fn width(&self) -> usize {
        self.widths.iter().sum()
    }

    /// Per slot (in [`SLOT_NAMES`] order) the training mean and standard deviation, `[width]` each:
    /// diffusion runs on `(x − mean)/std`.
    pub fn stats(&self) -> &[(HostTensor, HostTensor)] {
        &self.stats
    }

    /// `x̂0 = D_θ(x_t, c)` for `x_t: [batch, frames, width]` (standardised slots, [`SLOT_NAMES`]
    /// order) at diffusion timesteps `t: [batch]`, with the slots' presence (all present when
    /// `None`): `denoise` of `train/duethoi_train/models.py`. Absent slots read and give zeros.
    pub fn denoise(
        &self,
        b: &B,
        x_t: &B::Tensor,
        t: &B::Tensor,
        cond: &DualCondition<B>,
        presence: Option<&SlotPresence<B>>,
    ) -> Result<B::Tensor> {
        let xs = b.shape(x_t);
        let width = self.width();
        if xs.len() != 3 || xs[2] != width {
            return Err(Error::shape(
                "DualFormer",
                format!("x_t must be [batch, frames, {width}], got {xs:?}"),
            ));
        }
        let masked = |x: &B::Tensor| match presence {
            Some(p) => b.mul(x, &p.entry_mask),
            None => Ok(x.clone()),
        };
        let mut tokens = self.tokens(b, &masked(x_t)?)?;
        let c = self.step_condition(b, t, cond)?;
        for block in &self.blocks {
            tokens = block.forward(b, &tokens, &c, presence.map(|p| &p.key_mask))?;
        }
        masked(&self.heads(b, &tokens, &c)?)
    }

    /// The token grid `[batch, frames, 5, d]` of `x: [batch, frames, width]`: each slot through
    /// its input projection, plus the frame encoding and the slot embedding.
    fn tokens(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let (batch, frames, d) = (b.shape(x)[0], b.shape(x)[1], self.config.dim);
        let projected: Vec<B::Tensor> = b
            .split(x, &self.widths)?
            .iter()
            .zip(&self.in_proj)
            .map(|(x, p)| p.forward(b, x, Activation::None))
            .collect::<Result<_>>()?;
        let grid = b.reshape(
            &b.concat(&projected.iter().collect::<Vec<_>>())?,
            &[batch, frames, SLOT_NAMES.len(), d],
        )?;
        b.add(&b.add(&grid, &frame_encoding(b, frames, d)?)?, &self.slot_embed)
    }

    /// `c_i` `[batch, frames, d]` at timesteps `t: [batch]`: the timestep-free conditions plus
    /// the timestep's embedding (`condition` of the reference).
    fn step_condition(&self, b: &B, t: &B::Tensor, cond: &DualCondition<B>) -> Result<B::Tensor> {
        let (batch, d) = (b.shape(t)[0], self.config.dim);
        let time = self.time_mlp.forward(b, &b.sinusoidal(t, d, MAX_PERIOD)?)?;
        let global = b.reshape(&b.add(&cond.global, &time)?, &[batch, 1, d])?;
        b.add(&cond.per_frame, &global)
    }

    /// x̂0 `[batch, frames, width]` of the blocks' tokens: the final adaLN (shift, scale from
    /// `c`), then per slot its output head, reading its own token (`slot_restricted_heads`) or
    /// the frame's five.
    fn heads(&self, b: &B, tokens: &B::Tensor, c: &B::Tensor) -> Result<B::Tensor> {
        let s = b.shape(tokens);
        let (batch, frames, d) = (s[0], s[1], self.config.dim);
        let [shift, scale]: [B::Tensor; 2] = b
            .split(&self.final_ada.forward(b, &b.silu(c)?, Activation::None)?, &[d, d])?
            .try_into()
            .map_err(|_| Error::invalid("DualFormer", "the final adaLN gives shift and scale"))?;
        let h = b.layer_norm_modulate(tokens, &shift, &scale, crate::nn::LAYER_NORM_EPS)?;
        let flat = b.reshape(&h, &[batch, frames, SLOT_NAMES.len() * d])?;
        let outs: Vec<B::Tensor> = if self.config.slot_restricted_heads {
            b.split(&flat, &[d; 5])?
                .iter()
                .zip(&self.out_proj)
                .map(|(h, p)| p.forward(b, h, Activation::None))
                .collect::<Result<_>>()?
        } else {
            self.out_proj.iter().map(|p| p.forward(b, &flat, Activation::None)).collect::<Result<_>>()?
        };
        b.concat(&outs.iter().collect::<Vec<_>>())
    }
}

impl<B: PointCloudOps + DiffusionOps> DualFormer<B> {
    /// Reverse diffusion in standardised units from `x_T` (`[batch, frames, width]`, e.g.
    /// `randn(seed, INITIAL_NOISE_STREAM)`) along `plan`, with classifier-free guidance
    /// `x̂0 = x̂0_u + g·(x̂0_c − x̂0_u)` when `unconditional` is given and `guidance ≠ 1`. Step i's
    /// noise is `rng::normal(seed, i, ·)` over the whole batch when `seeds` holds one seed, and
    /// over each batch row with its own seed when it holds one a row (so that row `r` of a batch
    /// of requests draws the noise the request would draw alone). Each step is submitted as one command buffer, and
    /// `on_step(i)` is called after step i is submitted (on the GPU, submitted is not yet run:
    /// nothing waits inside the loop). Returns the standardised sample.
    #[allow(clippy::too_many_arguments)]
    pub fn sample(
        &self,
        b: &B,
        x_t: B::Tensor,
        plan: &SamplingPlan,
        conditional: &DualCondition<B>,
        unconditional: Option<&DualCondition<B>>,
        guidance: f32,
        presence: Option<&SlotPresence<B>>,
        seeds: &[u64],
        on_step: &mut dyn FnMut(usize),
    ) -> Result<B::Tensor> {
        let batch = b.shape(&x_t).first().copied().unwrap_or(0);
        if seeds.len() != 1 && seeds.len() != batch {
            return Err(Error::invalid(
                "DualFormer",
                format!("sampling a batch of {batch} takes one seed or one a row, not {}", seeds.len()),
            ));
        }
        let table = b.upload(&plan.table())?;
        let g = b.upload(&HostTensor::new(&[1], vec![guidance])?)?;
        // With guidance both branches run as one evaluation of twice the batch (conditional
        // first): their conditions and presence are stacked once, before the loop.
        let guided = match unconditional {
            Some(u) if guidance != 1.0 => Some((
                DualCondition {
                    global: stack_batch(b, &conditional.global, &u.global)?,
                    per_frame: stack_batch(b, &conditional.per_frame, &u.per_frame)?,
                },
                presence
                    .map(|p| {
                        Ok::<_, Error>(SlotPresence {
                            key_mask: stack_batch(b, &p.key_mask, &p.key_mask)?,
                            entry_mask: stack_batch(b, &p.entry_mask, &p.entry_mask)?,
                        })
                    })
                    .transpose()?,
            )),
            _ => None,
        };
        let mut x = x_t;
        for (step, &t) in plan.timesteps.iter().enumerate() {
            let x0 = match &guided {
                Some((pair, pair_presence)) => {
                    let t = b.full(&[2 * batch], t as f32)?;
                    let both = self.denoise(b, &stack_batch(b, &x, &x)?, &t, pair, pair_presence.as_ref())?;
                    let [x0_c, x0_u] = unstack_batch(b, &both)?;
                    b.add(&x0_u, &b.mul(&g, &b.binary(BinaryOp::Sub, &x0_c, &x0_u)?)?)?
                }
                None => self.denoise(b, &x, &b.full(&[batch], t as f32)?, conditional, presence)?,
            };
            x = match seeds {
                [seed] => b.diffusion_step(&x, &x0, &table, step, *seed)?,
                _ => {
                    let rows = unstack_rows(b, &x, batch)?;
                    let rows0 = unstack_rows(b, &x0, batch)?;
                    let stepped = rows
                        .iter()
                        .zip(&rows0)
                        .zip(seeds)
                        .map(|((x, x0), &seed)| b.diffusion_step(x, x0, &table, step, seed))
                        .collect::<Result<Vec<_>>>()?;
                    stack_rows(b, &stepped.iter().collect::<Vec<_>>())?
                }
            };
            // One command buffer a step: the device starts on it while the next is recorded.
            b.submit();
            on_step(step);
        }
        Ok(x)
    }

    /// A standardised sample in the training units: `x·std + mean` per slot.
    pub fn destandardise(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let (std, mean): (Vec<f32>, Vec<f32>) = self
            .stats
            .iter()
            .flat_map(|(m, s)| s.data().iter().copied().zip(m.data().iter().copied()))
            .unzip();
        let w = std.len();
        let std = b.upload(&HostTensor::new(&[w], std)?)?;
        let mean = b.upload(&HostTensor::new(&[w], mean)?)?;
        b.add(&b.mul(x, &std)?, &mean)
    }
}
