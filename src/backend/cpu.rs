//! The CPU backend: the readable reference every GPU kernel is tested against, and the path for
//! machines without a GPU. Matrix products go through the `gemm` crate; row-wise ops and attention
//! are split over rayon's thread pool.

use std::sync::Arc;

use rayon::prelude::*;

use super::{
    broadcast_shapes, broadcast_strides, check_affine, check_attention, check_concat, check_grouped,
    check_linear, check_same, check_sinusoidal, check_split, gelu, linear_out_shape, silu, Activation,
    AttentionAxis, Backend, BinaryOp, GroupDims,
};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};

/// Rows per rayon task in row-wise ops; small enough to balance, large enough to amortise.
const ROWS_PER_TASK: usize = 64;

/// A CPU tensor: shared, immutable row-major storage plus a shape (cloning and reshaping are free).
#[derive(Clone, Debug)]
pub struct CpuTensor {
    shape: Vec<usize>,
    data: Arc<Vec<f32>>,
}

impl CpuTensor {
    fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(numel(&shape), data.len());
        Self { shape, data: Arc::new(data) }
    }

    /// The row-major elements.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
}

/// The CPU backend. Threads come from rayon's global pool (`RAYON_NUM_THREADS` sets their number).
#[derive(Clone, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    /// A CPU backend on rayon's global thread pool.
    pub fn new() -> Self {
        CpuBackend
    }
}

fn apply_activation(v: &mut [f32], act: Activation) {
    match act {
        Activation::None => {}
        Activation::Gelu => v.iter_mut().for_each(|x| *x = gelu(*x)),
        Activation::Silu => v.iter_mut().for_each(|x| *x = silu(*x)),
    }
}

/// Mean and biased variance of one row, in f64 accumulation for a stable reference.
fn row_moments(row: &[f32]) -> (f32, f32) {
    let n = row.len() as f64;
    let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = row.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n;
    (mean as f32, var as f32)
}

fn map_unary(x: &CpuTensor, f: fn(f32) -> f32) -> CpuTensor {
    let mut out = x.data.as_ref().clone();
    out.par_chunks_mut(4096).for_each(|c| c.iter_mut().for_each(|v| *v = f(*v)));
    CpuTensor::new(x.shape.clone(), out)
}

impl CpuBackend {
    /// Row-wise op over `x`: `f(row, group, x_row, out_row)`, where `group` picks the modulation
    /// row of that row.
    fn grouped(
        &self,
        x: &CpuTensor,
        g: GroupDims,
        f: impl Fn(usize, usize, &[f32], &mut [f32]) + Sync,
    ) -> CpuTensor {
        let mut out = vec![0.0f32; x.data.len()];
        if g.dim > 0 {
            out.par_chunks_mut(g.dim * ROWS_PER_TASK).enumerate().for_each(|(task, chunk)| {
                for (i, o) in chunk.chunks_mut(g.dim).enumerate() {
                    let row = task * ROWS_PER_TASK + i;
                    let group = if g.rows_per_group == 0 { 0 } else { row / g.rows_per_group };
                    f(row, group, &x.data[row * g.dim..(row + 1) * g.dim], o);
                }
            });
        }
        CpuTensor::new(x.shape.clone(), out)
    }
}

impl Backend for CpuBackend {
    type Tensor = CpuTensor;

    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn upload(&self, t: &HostTensor) -> Result<CpuTensor> {
        Ok(CpuTensor::new(t.shape().to_vec(), t.data().to_vec()))
    }

    fn to_host(&self, t: &CpuTensor) -> Result<HostTensor> {
        HostTensor::new(&t.shape, t.data.as_ref().clone())
    }

    fn shape<'a>(&self, t: &'a CpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &CpuTensor, shape: &[usize]) -> Result<CpuTensor> {
        if numel(shape) != t.data.len() {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        Ok(CpuTensor { shape: shape.to_vec(), data: t.data.clone() })
    }

    fn sync(&self) -> Result<()> {
        Ok(())
    }

    fn linear(
        &self,
        x: &CpuTensor,
        weight: &CpuTensor,
        bias: Option<&CpuTensor>,
        act: Activation,
    ) -> Result<CpuTensor> {
        let d = check_linear(&x.shape, &weight.shape, bias.map(|b| b.shape.as_slice()))?;
        let mut out = vec![0.0f32; d.rows * d.out];
        if d.rows > 0 && d.out > 0 && d.inp > 0 {
            // Threads pay only for large products: at 64×512·512×512 one thread was measured
            // faster than two (docs/benchmarks.md).
            let parallelism = if d.rows * d.out * d.inp >= 1 << 25 {
                gemm::Parallelism::Rayon(0)
            } else {
                gemm::Parallelism::None
            };
            // SAFETY: the pointers cover `rows·out`, `rows·inp` and `out·inp` elements, matching
            // the strides given: dst row-major [rows, out], lhs row-major [rows, inp], and rhs the
            // transpose of the row-major [out, inp] weight.
            unsafe {
                gemm::gemm(
                    d.rows,
                    d.out,
                    d.inp,
                    out.as_mut_ptr(),
                    1,
                    d.out as isize,
                    false,
                    x.data.as_ptr(),
                    1,
                    d.inp as isize,
                    weight.data.as_ptr(),
                    d.inp as isize,
                    1,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    parallelism,
                );
            }
        }
        if d.out > 0 {
            out.par_chunks_mut(d.out * ROWS_PER_TASK).for_each(|chunk| {
                for row in chunk.chunks_mut(d.out) {
                    if let Some(b) = bias {
                        row.iter_mut().zip(b.data.iter()).for_each(|(v, b)| *v += b);
                    }
                    apply_activation(row, act);
                }
            });
        }
        Ok(CpuTensor::new(linear_out_shape(&x.shape, d.out), out))
    }

    fn layer_norm(
        &self,
        x: &CpuTensor,
        gamma: Option<&CpuTensor>,
        beta: Option<&CpuTensor>,
        eps: f32,
    ) -> Result<CpuTensor> {
        check_affine("layer_norm", &x.shape, gamma.map(|g| g.shape.as_slice()))?;
        check_affine("layer_norm", &x.shape, beta.map(|b| b.shape.as_slice()))?;
        let dim = rows_cols(&x.shape).1;
        let g = GroupDims { rows_per_group: 1, dim };
        Ok(self.grouped(x, g, |_, _, row, o| {
            let (mean, var) = row_moments(row);
            let inv = 1.0 / (var + eps).sqrt();
            for j in 0..dim {
                let mut y = (row[j] - mean) * inv;
                if let Some(gm) = gamma {
                    y *= gm.data[j];
                }
                if let Some(bt) = beta {
                    y += bt.data[j];
                }
                o[j] = y;
            }
        }))
    }

    fn layer_norm_modulate(
        &self,
        x: &CpuTensor,
        shift: &CpuTensor,
        scale: &CpuTensor,
        eps: f32,
    ) -> Result<CpuTensor> {
        let g = check_grouped("layer_norm_modulate", &x.shape, &shift.shape)?;
        check_same("layer_norm_modulate", &shift.shape, &scale.shape)?;
        Ok(self.grouped(x, g, |_, group, row, o| {
            let (mean, var) = row_moments(row);
            let inv = 1.0 / (var + eps).sqrt();
            let sh = &shift.data[group * g.dim..(group + 1) * g.dim];
            let sc = &scale.data[group * g.dim..(group + 1) * g.dim];
            for j in 0..g.dim {
                o[j] = (row[j] - mean) * inv * (1.0 + sc[j]) + sh[j];
            }
        }))
    }

    fn modulate(&self, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
        let g = check_grouped("modulate", &x.shape, &shift.shape)?;
        check_same("modulate", &shift.shape, &scale.shape)?;
        Ok(self.grouped(x, g, |_, group, row, o| {
            let sh = &shift.data[group * g.dim..(group + 1) * g.dim];
            let sc = &scale.data[group * g.dim..(group + 1) * g.dim];
            for j in 0..g.dim {
                o[j] = row[j] * (1.0 + sc[j]) + sh[j];
            }
        }))
    }

    fn gated_residual(&self, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
        let g = check_grouped("gated_residual", &x.shape, &gate.shape)?;
        check_same("gated_residual", &x.shape, &y.shape)?;
        Ok(self.grouped(x, g, |r, group, row, o| {
            let gt = &gate.data[group * g.dim..(group + 1) * g.dim];
            let yr = &y.data[r * g.dim..(r + 1) * g.dim];
            for j in 0..g.dim {
                o[j] = row[j] + gt[j] * yr[j];
            }
        }))
    }

    fn attention(
        &self,
        q: &CpuTensor,
        k: &CpuTensor,
        v: &CpuTensor,
        heads: usize,
        axis: AttentionAxis,
        key_mask: Option<&CpuTensor>,
    ) -> Result<CpuTensor> {
        let l =
            check_attention(&q.shape, &k.shape, &v.shape, heads, axis, key_mask.map(|m| m.shape.as_slice()))?;
        let dim = l.heads * l.head_dim;
        let hd = l.head_dim;
        let scale = 1.0 / (hd as f32).sqrt();
        // One task per sequence, all heads: gather the valid keys' K and V rows of a head into
        // contiguous buffers, then per query a small mat-vec for the scores, a softmax, and a
        // weighted sum of V rows.
        let per_seq: Vec<Vec<f32>> = (0..l.sequences)
            .into_par_iter()
            .map(|seq| {
                let valid: Vec<usize> =
                    (0..l.len).filter(|&p| key_mask.is_none_or(|m| m.data[l.token(seq, p)] != 0.0)).collect();
                let mut out = vec![0.0f32; l.len * dim];
                if valid.is_empty() {
                    return out;
                }
                let mut keys = vec![0.0f32; valid.len() * hd];
                let mut values = vec![0.0f32; valid.len() * hd];
                let mut scores = vec![0.0f32; valid.len()];
                for head in 0..l.heads {
                    for (j, &p) in valid.iter().enumerate() {
                        let base = l.token(seq, p) * dim + head * hd;
                        keys[j * hd..(j + 1) * hd].copy_from_slice(&k.data[base..base + hd]);
                        values[j * hd..(j + 1) * hd].copy_from_slice(&v.data[base..base + hd]);
                    }
                    for qp in 0..l.len {
                        let qbase = l.token(seq, qp) * dim + head * hd;
                        let qv = &q.data[qbase..qbase + hd];
                        for (s, krow) in scores.iter_mut().zip(keys.chunks_exact(hd)) {
                            *s = dot(qv, krow) * scale;
                        }
                        let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let mut denom = 0.0f32;
                        for s in scores.iter_mut() {
                            *s = (*s - max).exp();
                            denom += *s;
                        }
                        let o = &mut out[qp * dim + head * hd..qp * dim + (head + 1) * hd];
                        for (s, vrow) in scores.iter().zip(values.chunks_exact(hd)) {
                            let w = s / denom;
                            o.iter_mut().zip(vrow).for_each(|(o, v)| *o += w * v);
                        }
                    }
                }
                out
            })
            .collect();
        let mut out = vec![0.0f32; q.data.len()];
        for (seq, vals) in per_seq.iter().enumerate() {
            for pos in 0..l.len {
                let base = l.token(seq, pos) * dim;
                out[base..base + dim].copy_from_slice(&vals[pos * dim..(pos + 1) * dim]);
            }
        }
        Ok(CpuTensor::new(q.shape.clone(), out))
    }

    fn softmax(&self, x: &CpuTensor) -> Result<CpuTensor> {
        check_affine("softmax", &x.shape, None)?;
        let dim = rows_cols(&x.shape).1;
        Ok(self.grouped(x, GroupDims { rows_per_group: 1, dim }, |_, _, row, o| {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut denom = 0.0f32;
            for (o, &v) in o.iter_mut().zip(row) {
                *o = (v - max).exp();
                denom += *o;
            }
            o.iter_mut().for_each(|o| *o /= denom);
        }))
    }

    fn gelu(&self, x: &CpuTensor) -> Result<CpuTensor> {
        Ok(map_unary(x, gelu))
    }

    fn silu(&self, x: &CpuTensor) -> Result<CpuTensor> {
        Ok(map_unary(x, silu))
    }

    fn binary(&self, op: BinaryOp, a: &CpuTensor, b: &CpuTensor) -> Result<CpuTensor> {
        let shape = broadcast_shapes(&a.shape, &b.shape)?;
        let (sa, sb) = (broadcast_strides(&a.shape, &shape), broadcast_strides(&b.shape, &shape));
        let f = match op {
            BinaryOp::Add => |x: f32, y: f32| x + y,
            BinaryOp::Sub => |x: f32, y: f32| x - y,
            BinaryOp::Mul => |x: f32, y: f32| x * y,
        };
        let mut out = vec![0.0f32; numel(&shape)];
        out.par_chunks_mut(4096).enumerate().for_each(|(c, chunk)| {
            for (i, o) in chunk.iter_mut().enumerate() {
                let mut rem = c * 4096 + i;
                let (mut ia, mut ib) = (0, 0);
                for ax in (0..shape.len()).rev() {
                    let idx = rem % shape[ax];
                    rem /= shape[ax];
                    ia += idx * sa[ax];
                    ib += idx * sb[ax];
                }
                *o = f(a.data[ia], b.data[ib]);
            }
        });
        Ok(CpuTensor::new(shape, out))
    }

    fn concat(&self, parts: &[&CpuTensor]) -> Result<CpuTensor> {
        let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape.as_slice()).collect();
        let (shape, widths) = check_concat(&shapes)?;
        let (rows, total) = rows_cols(&shape);
        let mut out = Vec::with_capacity(rows * total);
        for r in 0..rows {
            for (p, &w) in parts.iter().zip(&widths) {
                out.extend_from_slice(&p.data[r * w..(r + 1) * w]);
            }
        }
        Ok(CpuTensor::new(shape, out))
    }

    fn split(&self, x: &CpuTensor, widths: &[usize]) -> Result<Vec<CpuTensor>> {
        check_split(&x.shape, widths)?;
        let (rows, total) = rows_cols(&x.shape);
        let mut offset = 0;
        let mut outs = Vec::with_capacity(widths.len());
        for &w in widths {
            let mut data = Vec::with_capacity(rows * w);
            for r in 0..rows {
                data.extend_from_slice(&x.data[r * total + offset..r * total + offset + w]);
            }
            let mut shape = x.shape.clone();
            *shape.last_mut().expect("checked") = w;
            outs.push(CpuTensor::new(shape, data));
            offset += w;
        }
        Ok(outs)
    }

    fn sinusoidal(&self, positions: &CpuTensor, dim: usize, max_period: f32) -> Result<CpuTensor> {
        let n = check_sinusoidal(&positions.shape, dim)?;
        let half = dim / 2;
        let mut out = vec![0.0f32; n * dim];
        for (i, &p) in positions.data.iter().enumerate() {
            for j in 0..half {
                let arg = p * sinusoidal_frequency(j, half, max_period);
                out[i * dim + j] = arg.cos();
                out[i * dim + half + j] = arg.sin();
            }
        }
        Ok(CpuTensor::new(vec![n, dim], out))
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<CpuTensor> {
        let n = numel(shape);
        let data = (0..n as u64).into_par_iter().map(|i| crate::rng::normal(seed, stream, i)).collect();
        Ok(CpuTensor::new(shape.to_vec(), data))
    }
}

/// Dot product with eight independent partial sums, so the compiler can keep them in one SIMD
/// register (a single running sum would serialise on float addition order).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Frequency `max_period^(-j/half)` of column `j` of a sinusoidal embedding (in `f32`, as the
/// kernel computes it).
pub(crate) fn sinusoidal_frequency(j: usize, half: usize, max_period: f32) -> f32 {
    (-max_period.ln() * j as f32 / half as f32).exp()
}
