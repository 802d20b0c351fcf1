//! PointNet++ (Qi et al. 2017) set abstraction as docs/models.md specifies: levels of farthest
//! point sampling, ball-query grouping, a shared MLP on `[xyz − centre, features]` and a max over
//! each group, then a global MLP and a max over the remaining centres.

use serde::{Deserialize, Serialize};

use crate::backend::{Activation, BinaryOp};
use crate::error::{Error, Result};
use crate::nn::{LinearStack, ParamSource};
use crate::pointnet::PointCloudOps;

/// One set-abstraction level: `centres` picked by FPS, neighbours within `radius` metres (at most
/// `k`), MLP widths after the `3 + C_in` input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetAbstraction {
    pub centres: usize,
    pub radius: f32,
    pub k: usize,
    pub widths: Vec<usize>,
}

/// PointNet++ config: the levels and the global MLP widths (after the `3 + C` input).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointNet2Config {
    pub sa: Vec<SetAbstraction>,
    pub global_mlp: Vec<usize>,
}

impl PointNet2Config {
    /// Width of the global feature.
    pub fn out_dim(&self) -> usize {
        *self.global_mlp.last().unwrap_or(&0)
    }
}

/// PointNet++ with `features` extra channels per input point.
pub struct PointNet2<B: PointCloudOps> {
    config: PointNet2Config,
    levels: Vec<LinearStack<B>>,
    global: LinearStack<B>,
}

impl<B: PointCloudOps> PointNet2<B> {
    /// Loads `{prefix}.sa{ℓ}.mlp` (ℓ from 1) and `{prefix}.global_mlp`.
    pub fn load(
        b: &B,
        src: &mut dyn ParamSource,
        prefix: &str,
        config: &PointNet2Config,
        features: usize,
    ) -> Result<Self> {
        if config.sa.is_empty()
            || config.global_mlp.is_empty()
            || config.sa.iter().any(|l| l.widths.is_empty())
        {
            return Err(Error::invalid(
                "PointNet++ config",
                "needs at least one level and MLP widths everywhere",
            ));
        }
        let mut channels = features;
        let mut levels = Vec::with_capacity(config.sa.len());
        for (i, level) in config.sa.iter().enumerate() {
            let mut widths = vec![3 + channels];
            widths.extend(&level.widths);
            levels.push(LinearStack::load(
                b,
                src,
                &format!("{prefix}.sa{}.mlp", i + 1),
                &widths,
                Activation::Gelu,
                true,
            )?);
            channels = *level.widths.last().expect("checked non-empty");
        }
        let mut widths = vec![3 + channels];
        widths.extend(&config.global_mlp);
        let global =
            LinearStack::load(b, src, &format!("{prefix}.global_mlp"), &widths, Activation::Gelu, true)?;
        Ok(Self { config: config.clone(), levels, global })
    }

    /// `points: [batch, m, 3]` in metres, `features: [batch, m, F]` → `[batch, out_dim]`.
    pub fn forward(&self, b: &B, points: &B::Tensor, features: &B::Tensor) -> Result<B::Tensor> {
        let mut xyz = points.clone();
        let mut feats = features.clone();
        for (level, mlp) in self.config.sa.iter().zip(&self.levels) {
            let ps = b.shape(&xyz).to_vec();
            let centre_idx = b.farthest_point_sample(&xyz, level.centres.min(ps[1]))?;
            let centres = b.gather_rows(&xyz, &centre_idx)?;
            let neighbours = b.ball_query(&xyz, &centres, level.radius, level.k)?;
            let grouped_xyz = b.gather_rows(&xyz, &neighbours)?;
            let cs = b.shape(&centres).to_vec();
            let centres_b = b.reshape(&centres, &[cs[0], cs[1], 1, 3])?;
            let relative = b.binary(BinaryOp::Sub, &grouped_xyz, &centres_b)?;
            let grouped_feats = b.gather_rows(&feats, &neighbours)?;
            let h = mlp.forward(b, &b.concat(&[&relative, &grouped_feats])?)?;
            feats = b.max_pool(&h)?;
            xyz = centres;
        }
        let h = self.global.forward(b, &b.concat(&[&xyz, &feats])?)?;
        b.max_pool(&h)
    }
}
