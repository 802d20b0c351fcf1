//! [`PointCloudOps`] for the CPU and GPU backends.

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{CpuBackend, CpuTensor};
use crate::backend::gpu::{grid_1d, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// Largest index a point-cloud op handles (exact in `f32`).
const MAX_POINTS: usize = 1 << 24;
/// Threads per workgroup of `ball_query` (one per centre).
const BALL_QUERY_THREADS: u32 = 64;

/// The point-cloud ops of PointNet++.
pub trait PointCloudOps: Backend {
    /// Farthest point sampling of `points: [batch, n, 3]`: `[batch, m]` indices, starting at point
    /// 0 and each next the point farthest from those chosen (ties go to the lowest index), as in
    /// the reference PointNet++ kernels.
    fn farthest_point_sample(&self, points: &Self::Tensor, m: usize) -> Result<Self::Tensor>;

    /// For each centre `[batch, m, 3]`, the first `k` indices (in index order) of `points: [batch,
    /// n, 3]` within `radius` metres (inclusive), padded with the first one found, or with `-1`
    /// everywhere when none is within reach: `[batch, m, k]`.
    fn ball_query(
        &self,
        points: &Self::Tensor,
        centres: &Self::Tensor,
        radius: f32,
        k: usize,
    ) -> Result<Self::Tensor>;

    /// Rows of `x: [batch, n, c]` picked by `index: [batch, ...]` per batch element:
    /// `[batch, ..., c]`. An index outside `0..n` (such as ball query's `-1`) gives a row of zeros.
    fn gather_rows(&self, x: &Self::Tensor, index: &Self::Tensor) -> Result<Self::Tensor>;

    /// Maximum over the second-to-last axis: `[.., k, c] → [.., c]`.
    fn max_pool(&self, x: &Self::Tensor) -> Result<Self::Tensor>;
}

fn check_points(op: &'static str, p: &[usize]) -> Result<(usize, usize)> {
    if p.len() != 3 || p[2] != 3 {
        return Err(Error::shape(op, format!("points must be [batch, n, 3], got {p:?}")));
    }
    if p[1] > MAX_POINTS {
        return Err(Error::invalid(op, format!("{} points exceed the limit of {MAX_POINTS}", p[1])));
    }
    Ok((p[0], p[1]))
}

fn check_fps(p: &[usize], m: usize) -> Result<(usize, usize)> {
    let (b, n) = check_points("farthest_point_sample", p)?;
    if m == 0 || m > n {
        return Err(Error::invalid("farthest_point_sample", format!("cannot pick {m} of {n} points")));
    }
    Ok((b, n))
}

fn check_ball(p: &[usize], c: &[usize], radius: f32, k: usize) -> Result<(usize, usize, usize)> {
    let (b, n) = check_points("ball_query", p)?;
    if c.len() != 3 || c[0] != b || c[2] != 3 {
        return Err(Error::shape("ball_query", format!("centres must be [{b}, m, 3], got {c:?}")));
    }
    if k == 0 || !(radius > 0.0) || !radius.is_finite() {
        return Err(Error::invalid(
            "ball_query",
            format!("needs k ≥ 1 and a finite radius > 0, got k {k}, radius {radius}"),
        ));
    }
    Ok((b, n, c[1]))
}

fn check_gather(x: &[usize], idx: &[usize]) -> Result<(usize, usize, usize, usize, Vec<usize>)> {
    if x.len() != 3 || idx.is_empty() || idx[0] != x[0] {
        return Err(Error::shape(
            "gather_rows",
            format!("x must be [batch, n, c] and index [batch, ..], got {x:?} and {idx:?}"),
        ));
    }
    let per_batch: usize = idx[1..].iter().product();
    let mut out = idx.to_vec();
    out.push(x[2]);
    Ok((x[0], x[1], x[2], per_batch, out))
}

fn check_pool(x: &[usize]) -> Result<(usize, usize, usize, Vec<usize>)> {
    if x.len() < 2 || x[x.len() - 2] == 0 {
        return Err(Error::shape("max_pool", format!("needs [.., k ≥ 1, c], got {x:?}")));
    }
    let (k, c) = (x[x.len() - 2], x[x.len() - 1]);
    let groups = x[..x.len() - 2].iter().product();
    let mut out = x[..x.len() - 2].to_vec();
    out.push(c);
    Ok((groups, k, c, out))
}

fn dist2(a: &[f32], b: &[f32]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

impl PointCloudOps for CpuBackend {
    fn farthest_point_sample(&self, points: &CpuTensor, m: usize) -> Result<CpuTensor> {
        let (b, n) = check_fps(points.shape(), m)?;
        let out: Vec<f32> = (0..b)
            .into_par_iter()
            .flat_map_iter(|bi| {
                let p = &points.data()[bi * n * 3..(bi + 1) * n * 3];
                let mut nearest = vec![f32::INFINITY; n];
                let mut chosen = Vec::with_capacity(m);
                let mut last = 0usize;
                chosen.push(0.0);
                for _ in 1..m {
                    let mut best = (f32::NEG_INFINITY, 0usize);
                    for j in 0..n {
                        let d = dist2(&p[j * 3..j * 3 + 3], &p[last * 3..last * 3 + 3]);
                        nearest[j] = nearest[j].min(d);
                        if nearest[j] > best.0 {
                            best = (nearest[j], j);
                        }
                    }
                    last = best.1;
                    chosen.push(last as f32);
                }
                chosen
            })
            .collect();
        self.upload(&HostTensor::new(&[b, m], out)?)
    }

    fn ball_query(
        &self,
        points: &CpuTensor,
        centres: &CpuTensor,
        radius: f32,
        k: usize,
    ) -> Result<CpuTensor> {
        let (b, n, m) = check_ball(points.shape(), centres.shape(), radius, k)?;
        let r2 = radius * radius;
        let out: Vec<f32> = (0..b * m)
            .into_par_iter()
            .flat_map_iter(|bm| {
                let bi = bm / m;
                let c = &centres.data()[bm * 3..bm * 3 + 3];
                let p = &points.data()[bi * n * 3..(bi + 1) * n * 3];
                let mut found: Vec<f32> = (0..n)
                    .filter(|&j| dist2(&p[j * 3..j * 3 + 3], c) <= r2)
                    .take(k)
                    .map(|j| j as f32)
                    .collect();
                let pad = found.first().copied().unwrap_or(-1.0);
                found.resize(k, pad);
                found
            })
            .collect();
        self.upload(&HostTensor::new(&[b, m, k], out)?)
    }

    fn gather_rows(&self, x: &CpuTensor, index: &CpuTensor) -> Result<CpuTensor> {
        let (_, n, c, per_batch, shape) = check_gather(x.shape(), index.shape())?;
        let mut out = Vec::with_capacity(index.data().len() * c);
        for (i, &ix) in index.data().iter().enumerate() {
            let bi = i / per_batch.max(1);
            if ix < 0.0 || ix as usize >= n {
                out.extend(std::iter::repeat_n(0.0, c));
            } else {
                let j = ix as usize;
                out.extend_from_slice(&x.data()[(bi * n + j) * c..(bi * n + j + 1) * c]);
            }
        }
        self.upload(&HostTensor::new(&shape, out)?)
    }

    fn max_pool(&self, x: &CpuTensor) -> Result<CpuTensor> {
        let (groups, k, c, shape) = check_pool(x.shape())?;
        let mut out = vec![f32::NEG_INFINITY; groups * c];
        for g in 0..groups {
            for r in 0..k {
                let row = &x.data()[(g * k + r) * c..(g * k + r + 1) * c];
                out[g * c..(g + 1) * c].iter_mut().zip(row).for_each(|(o, &v)| *o = o.max(v));
            }
        }
        self.upload(&HostTensor::new(&shape, out)?)
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PointParams {
    batch: u32,
    n: u32,
    m: u32,
    k: u32,
    c: u32,
    per_batch: u32,
    radius2: f32,
    _pad: u32,
}

fn params(
    batch: usize,
    n: usize,
    m: usize,
    k: usize,
    c: usize,
    per_batch: usize,
    radius: f32,
) -> Result<PointParams> {
    let u = |v: usize| {
        u32::try_from(v).map_err(|_| Error::invalid("point-cloud op", format!("{v} exceeds 32-bit indexing")))
    };
    Ok(PointParams {
        batch: u(batch)?,
        n: u(n)?,
        m: u(m)?,
        k: u(k)?,
        c: u(c)?,
        per_batch: u(per_batch)?,
        radius2: radius * radius,
        _pad: 0,
    })
}
impl PointCloudOps for GpuBackend {
    fn farthest_point_sample(&self, points: &GpuTensor, m: usize) -> Result<GpuTensor> {
        let (b, n) = check_fps(points.shape(), m)?;
        let out = self.empty(&[b, m])?;
        let p = params(b, n, m, 0, 0, 0, 0.0)?;
        // Distances to the chosen set persist across iterations, one per point.
        let nearest = self.empty(&[b, n])?;
        self.launch(&Launch {
            kernel: Kernel::PointNet,
            entry: "farthest_point_sample",
            constants: &[],
            bindings: &[points, &nearest, &out],
            params: bytemuck::bytes_of(&p),
            // One workgroup per cloud, of the shader's own FPS_WG threads.
            grid: Grid::Groups { groups: grid_1d(b, 1)?, per_group: None },
        })?;
        Ok(out)
    }

    fn ball_query(
        &self,
        points: &GpuTensor,
        centres: &GpuTensor,
        radius: f32,
        k: usize,
    ) -> Result<GpuTensor> {
        let (b, n, m) = check_ball(points.shape(), centres.shape(), radius, k)?;
        let out = self.empty(&[b, m, k])?;
        self.launch(&Launch {
            kernel: Kernel::PointNet,
            entry: "ball_query",
            constants: &[],
            bindings: &[points, centres, &out],
            params: bytemuck::bytes_of(&params(b, n, m, k, 0, 0, radius)?),
            grid: Grid::Threads { threads: b * m, per_group: BALL_QUERY_THREADS },
        })?;
        Ok(out)
    }

    fn gather_rows(&self, x: &GpuTensor, index: &GpuTensor) -> Result<GpuTensor> {
        let (b, n, c, per_batch, shape) = check_gather(x.shape(), index.shape())?;
        let out = self.empty(&shape)?;
        let total = b * per_batch * c;
        self.launch(&Launch {
            kernel: Kernel::PointNet,
            entry: "gather_rows",
            constants: &[],
            bindings: &[x, index, &out],
            params: bytemuck::bytes_of(&params(b, n, 0, 0, c, per_batch, 0.0)?),
            grid: Grid::Threads { threads: total, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn max_pool(&self, x: &GpuTensor) -> Result<GpuTensor> {
        let (groups, k, c, shape) = check_pool(x.shape())?;
        let out = self.empty(&shape)?;
        self.launch(&Launch {
            kernel: Kernel::PointNet,
            entry: "max_pool",
            constants: &[],
            bindings: &[x, &out],
            params: bytemuck::bytes_of(&params(groups, 0, 0, k, c, 0, 0.0)?),
            grid: Grid::Threads { threads: groups * c, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }
}

// ---------------------------------------------------------------------------------------------
// Cases

/// PointNet++'s set abstraction as a chain of the four ops: farthest points of `x[0]`, their
/// coordinates, the balls around them, the features `x[1]` grouped by ball, and their max pool.
struct SetAbstractionCall {
    m: usize,
    radius: f32,
    k: usize,
}

impl OpCall for SetAbstractionCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let fps = b.farthest_point_sample(&x[0], self.m)?;
        let centres = b.gather_rows(&x[0], &fps)?;
        let ball = b.ball_query(&x[0], &centres, self.radius, self.k)?;
        let grouped = b.gather_rows(&x[1], &ball)?;
        let pooled = b.max_pool(&grouped)?;
        Ok(vec![fps, centres, ball, grouped, pooled])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    // Random clouds make exact distance ties vanishingly unlikely, so indices agree exactly, and
    // the gathers and the max pool copy: every output is exact.
    [(2, 1024, 256, 32, 0.1f32), (3, 300, 77, 16, 0.2), (1, 17, 17, 5, 0.5), (32, 1024, 256, 32, 0.1)]
        .into_iter()
        .map(|(batch, n, m, k, radius)| {
            let inputs = vec![random(&[batch, n, 3], n as u64, 0.3), random(&[batch, n, 35], 9, 1.0)];
            let moved = batch * (n * 38 + m * k * 36 + m * 35);
            let case = OpCase::new(
                "point cloud",
                format!("set abstraction {batch}x{n} -> {m} r={radius} k={k}"),
                inputs,
                SetAbstractionCall { m, radius, k },
            )
            // FPS: m rounds of a distance update over n points (about 8 operations each).
            .work(8.0 * (batch * n * m) as f64, 4.0 * moved as f64);
            if batch > 8 {
                case.bench()
            } else {
                case
            }
        })
        .collect()
}
