//! [`Backend`] for [`GpuBackend`]: validates shapes (through the shared `check_*` rules), packs
//! each kernel's uniform parameters and records the dispatch.

use bytemuck::{Pod, Zeroable};

use super::{
    grid_1d, u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS, THREADS_PER_GROUP,
};
use crate::backend::{
    broadcast_shapes, broadcast_strides, check_affine, check_attention, check_concat, check_grouped,
    check_linear, check_same, check_sinusoidal, check_split, linear_out_shape, Activation, AttentionAxis,
    Backend, BinaryOp, GroupDims,
};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};

/// Attention sequences up to this length use the one-thread-per-query kernel.
const SMALL_ATTENTION_LEN: usize = 16;
/// Threads per workgroup of `attention_small` (one per query).
const SMALL_ATTENTION_THREADS: u32 = 64;
/// Largest head dimension the attention kernels hold in registers (`MAX_HEAD_DIM` in the shader).
const MAX_HEAD_DIM: usize = 128;
/// Largest rank the broadcasting kernel takes (`BinaryParams` in the shader).
const MAX_BROADCAST_RANK: usize = 8;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LinearParams {
    rows: u32,
    inp: u32,
    out: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NormParams {
    rows: u32,
    dim: u32,
    rows_per_group: u32,
    eps: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RowsParams {
    rows: u32,
    dim: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RampParams {
    n: u32,
    start: f32,
    step: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CountParams {
    n: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BinaryParams {
    n: u32,
    rank: u32,
    _pad: [u32; 2],
    shape: [u32; MAX_BROADCAST_RANK],
    a_strides: [u32; MAX_BROADCAST_RANK],
    b_strides: [u32; MAX_BROADCAST_RANK],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GroupParams {
    n: u32,
    dim: u32,
    rows_per_group: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CopyParams {
    rows: u32,
    width: u32,
    src_width: u32,
    src_offset: u32,
    dst_width: u32,
    dst_offset: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AttentionParams {
    sequences: u32,
    len: u32,
    pos_stride: u32,
    inner_count: u32,
    inner_stride: u32,
    outer_stride: u32,
    heads: u32,
    head_dim: u32,
    scale: f32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SinusoidalParams {
    n: u32,
    dim: u32,
    half: u32,
    ln_max_period: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RngParams {
    n: u32,
    seed_lo: u32,
    seed_hi: u32,
    stream_lo: u32,
    stream_hi: u32,
    _pad: [u32; 3],
}
fn act_code(act: Activation) -> u32 {
    match act {
        Activation::None => 0,
        Activation::Gelu => 1,
        Activation::Silu => 2,
    }
}

/// A grid with one workgroup per row, folded onto two axes.
fn row_grid(rows: usize) -> Result<[u32; 3]> {
    grid_1d(rows, 1)
}

impl GpuBackend {
    fn grouped_elementwise(
        &self,
        entry: &'static str,
        x: &GpuTensor,
        g: GroupDims,
        a: &GpuTensor,
        b: &GpuTensor,
    ) -> Result<GpuTensor> {
        let out = self.empty(&x.shape)?;
        let n = numel(&x.shape);
        let params = GroupParams {
            n: u32_of("tensor size", n)?,
            dim: u32_of("dim", g.dim)?,
            rows_per_group: u32_of("rows", g.rows_per_group)?,
            _pad: 0,
        };
        self.launch(&Launch {
            kernel: Kernel::Elementwise,
            entry,
            constants: &[],
            bindings: &[x.buffer(), a.buffer(), b.buffer(), out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn norm(
        &self,
        x: &GpuTensor,
        p0: Option<&GpuTensor>,
        p1: Option<&GpuTensor>,
        rows_per_group: usize,
        eps: f32,
        constants: &[(&'static str, u32)],
    ) -> Result<GpuTensor> {
        let (rows, dim) = rows_cols(&x.shape);
        let out = self.empty(&x.shape)?;
        let params = NormParams {
            rows: u32_of("rows", rows)?,
            dim: u32_of("dim", dim)?,
            rows_per_group: u32_of("rows", rows_per_group)?,
            eps,
        };
        let unused = self.unused_binding();
        self.launch(&Launch {
            kernel: Kernel::Norm,
            entry: "layer_norm",
            constants,
            bindings: &[
                x.buffer(),
                p0.map_or(unused, |t| t.buffer()),
                p1.map_or(unused, |t| t.buffer()),
                out.buffer(),
            ],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Groups {
                groups: if dim == 0 { [0, 0, 0] } else { row_grid(rows)? },
                per_group: None,
            },
        })?;
        Ok(out)
    }

    fn unary(&self, x: &GpuTensor, act: Activation) -> Result<GpuTensor> {
        let out = self.empty(&x.shape)?;
        let n = numel(&x.shape);
        let params = CountParams { n: u32_of("tensor size", n)?, _pad: [0; 3] };
        self.launch(&Launch {
            kernel: Kernel::Elementwise,
            entry: "unary",
            constants: &[("ACT", act_code(act))],
            bindings: &[x.buffer(), out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    #[allow(clippy::too_many_arguments)]
    fn copy_columns(
        &self,
        src: &GpuTensor,
        dst: &GpuTensor,
        rows: usize,
        width: usize,
        src_width: usize,
        src_offset: usize,
        dst_width: usize,
        dst_offset: usize,
    ) -> Result<()> {
        let params = CopyParams {
            rows: u32_of("rows", rows)?,
            width: u32_of("width", width)?,
            src_width: u32_of("width", src_width)?,
            src_offset: u32_of("offset", src_offset)?,
            dst_width: u32_of("width", dst_width)?,
            dst_offset: u32_of("offset", dst_offset)?,
            _pad: [0; 2],
        };
        u32_of("tensor size", rows * width)?;
        self.launch(&Launch {
            kernel: Kernel::Elementwise,
            entry: "copy_columns",
            constants: &[],
            bindings: &[src.buffer(), dst.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: rows * width, per_group: THREADS_PER_GROUP },
        })?;
        Ok(())
    }
}

impl Backend for GpuBackend {
    type Tensor = GpuTensor;

    fn name(&self) -> String {
        format!("gpu: {}", self.description())
    }

    fn upload(&self, t: &HostTensor) -> Result<GpuTensor> {
        self.upload_host(t)
    }

    fn to_host(&self, t: &GpuTensor) -> Result<HostTensor> {
        self.download(t)
    }

    fn shape<'a>(&self, t: &'a GpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &GpuTensor, shape: &[usize]) -> Result<GpuTensor> {
        if numel(shape) != numel(&t.shape) {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        Ok(self.view(t, shape))
    }

    fn sync(&self) -> Result<()> {
        self.submit_and_wait()
    }

    fn linear(
        &self,
        x: &GpuTensor,
        weight: &GpuTensor,
        bias: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        let d = check_linear(&x.shape, &weight.shape, bias.map(|b| b.shape.as_slice()))?;
        let out = self.empty(&linear_out_shape(&x.shape, d.out))?;
        let params = LinearParams {
            rows: u32_of("rows", d.rows)?,
            inp: u32_of("in features", d.inp)?,
            out: u32_of("out features", d.out)?,
            _pad: 0,
        };
        u32_of("tensor size", d.rows * d.inp.max(d.out))?;
        let groups = [d.out.div_ceil(64), d.rows.div_ceil(64)];
        if groups.iter().any(|&g| g > MAX_GROUPS_PER_AXIS as usize) {
            return Err(Error::invalid(
                "linear",
                format!("{} rows × {} outputs exceed the dispatch limit", d.rows, d.out),
            ));
        }
        self.launch(&Launch {
            kernel: Kernel::Linear,
            entry: "linear",
            constants: &[("HAS_BIAS", u32::from(bias.is_some())), ("ACT", act_code(act))],
            bindings: &[
                x.buffer(),
                weight.buffer(),
                bias.map_or(self.unused_binding(), |b| b.buffer()),
                out.buffer(),
            ],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Groups { groups: [groups[0] as u32, groups[1] as u32, 1], per_group: None },
        })?;
        Ok(out)
    }

    fn layer_norm(
        &self,
        x: &GpuTensor,
        gamma: Option<&GpuTensor>,
        beta: Option<&GpuTensor>,
        eps: f32,
    ) -> Result<GpuTensor> {
        check_affine("layer_norm", &x.shape, gamma.map(|g| g.shape.as_slice()))?;
        check_affine("layer_norm", &x.shape, beta.map(|b| b.shape.as_slice()))?;
        let constants =
            [("MODE", 0), ("HAS_GAMMA", u32::from(gamma.is_some())), ("HAS_BETA", u32::from(beta.is_some()))];
        self.norm(x, gamma, beta, 1, eps, &constants)
    }

    fn layer_norm_modulate(
        &self,
        x: &GpuTensor,
        shift: &GpuTensor,
        scale: &GpuTensor,
        eps: f32,
    ) -> Result<GpuTensor> {
        let g = check_grouped("layer_norm_modulate", &x.shape, &shift.shape)?;
        check_same("layer_norm_modulate", &shift.shape, &scale.shape)?;
        self.norm(x, Some(shift), Some(scale), g.rows_per_group, eps, &[("MODE", 1)])
    }

    fn modulate(&self, x: &GpuTensor, shift: &GpuTensor, scale: &GpuTensor) -> Result<GpuTensor> {
        let g = check_grouped("modulate", &x.shape, &shift.shape)?;
        check_same("modulate", &shift.shape, &scale.shape)?;
        self.grouped_elementwise("modulate", x, g, shift, scale)
    }

    fn gated_residual(&self, x: &GpuTensor, gate: &GpuTensor, y: &GpuTensor) -> Result<GpuTensor> {
        let g = check_grouped("gated_residual", &x.shape, &gate.shape)?;
        check_same("gated_residual", &x.shape, &y.shape)?;
        self.grouped_elementwise("gated_residual", x, g, gate, y)
    }

    fn attention(
        &self,
        q: &GpuTensor,
        k: &GpuTensor,
        v: &GpuTensor,
        heads: usize,
        axis: AttentionAxis,
        key_mask: Option<&GpuTensor>,
    ) -> Result<GpuTensor> {
        let l =
            check_attention(&q.shape, &k.shape, &v.shape, heads, axis, key_mask.map(|m| m.shape.as_slice()))?;
        if l.head_dim > MAX_HEAD_DIM {
            return Err(Error::invalid(
                "attention heads",
                format!("head dim {} exceeds the GPU kernels' maximum of {MAX_HEAD_DIM}", l.head_dim),
            ));
        }
        u32_of("tensor size", numel(&q.shape))?;
        let out = self.empty(&q.shape)?;
        let params = AttentionParams {
            sequences: u32_of("sequences", l.sequences)?,
            len: u32_of("sequence length", l.len)?,
            pos_stride: l.pos_stride as u32,
            inner_count: l.inner_count as u32,
            inner_stride: l.inner_stride as u32,
            outer_stride: l.outer_stride as u32,
            heads: l.heads as u32,
            head_dim: l.head_dim as u32,
            scale: 1.0 / (l.head_dim as f32).sqrt(),
            _pad: [0; 3],
        };
        let (entry, grid) = if l.len <= SMALL_ATTENTION_LEN {
            (
                "attention_small",
                Grid::Threads { threads: l.sequences * l.heads * l.len, per_group: SMALL_ATTENTION_THREADS },
            )
        } else {
            let pairs = l.sequences * l.heads;
            let (y, z) =
                (pairs.min(MAX_GROUPS_PER_AXIS as usize), pairs.div_ceil(MAX_GROUPS_PER_AXIS as usize));
            let x = l.len.div_ceil(64);
            if z > MAX_GROUPS_PER_AXIS as usize || x > MAX_GROUPS_PER_AXIS as usize {
                return Err(Error::invalid("attention", "too many sequences for one dispatch"));
            }
            ("attention_tiled", Grid::Groups { groups: [x as u32, y as u32, z as u32], per_group: None })
        };
        if l.head_dim == 0 || l.len == 0 {
            return Ok(out);
        }
        self.launch(&Launch {
            kernel: Kernel::Attention,
            entry,
            constants: &[("HAS_MASK", u32::from(key_mask.is_some()))],
            bindings: &[
                q.buffer(),
                k.buffer(),
                v.buffer(),
                key_mask.map_or(self.unused_binding(), |m| m.buffer()),
                out.buffer(),
            ],
            params: bytemuck::bytes_of(&params),
            grid,
        })?;
        Ok(out)
    }

    fn softmax(&self, x: &GpuTensor) -> Result<GpuTensor> {
        check_affine("softmax", &x.shape, None)?;
        let (rows, dim) = rows_cols(&x.shape);
        let out = self.empty(&x.shape)?;
        let params = RowsParams { rows: u32_of("rows", rows)?, dim: u32_of("dim", dim)?, _pad: [0; 2] };
        self.launch(&Launch {
            kernel: Kernel::Norm,
            entry: "softmax",
            constants: &[],
            bindings: &[x.buffer(), out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Groups {
                groups: if dim == 0 { [0, 0, 0] } else { row_grid(rows)? },
                per_group: None,
            },
        })?;
        Ok(out)
    }

    fn gelu(&self, x: &GpuTensor) -> Result<GpuTensor> {
        self.unary(x, Activation::Gelu)
    }

    fn silu(&self, x: &GpuTensor) -> Result<GpuTensor> {
        self.unary(x, Activation::Silu)
    }

    fn binary(&self, op: BinaryOp, a: &GpuTensor, b: &GpuTensor) -> Result<GpuTensor> {
        let shape = broadcast_shapes(&a.shape, &b.shape)?;
        if shape.len() > MAX_BROADCAST_RANK {
            return Err(Error::shape("binary", format!("rank {} exceeds {MAX_BROADCAST_RANK}", shape.len())));
        }
        let n = numel(&shape);
        let mut params = BinaryParams {
            n: u32_of("tensor size", n)?,
            rank: shape.len() as u32,
            _pad: [0; 2],
            shape: [1; MAX_BROADCAST_RANK],
            a_strides: [0; MAX_BROADCAST_RANK],
            b_strides: [0; MAX_BROADCAST_RANK],
        };
        for (i, ((&s, sa), sb)) in shape
            .iter()
            .zip(broadcast_strides(&a.shape, &shape))
            .zip(broadcast_strides(&b.shape, &shape))
            .enumerate()
        {
            params.shape[i] = s as u32;
            params.a_strides[i] = sa as u32;
            params.b_strides[i] = sb as u32;
        }
        let code = match op {
            BinaryOp::Add => 0,
            BinaryOp::Sub => 1,
            BinaryOp::Mul => 2,
        };
        let out = self.empty(&shape)?;
        self.launch(&Launch {
            kernel: Kernel::Elementwise,
            entry: "binary",
            constants: &[("OP", code)],
            bindings: &[a.buffer(), b.buffer(), out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn concat(&self, parts: &[&GpuTensor]) -> Result<GpuTensor> {
        let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape.as_slice()).collect();
        let (shape, widths) = check_concat(&shapes)?;
        let (rows, total) = rows_cols(&shape);
        let out = self.empty(&shape)?;
        let mut offset = 0;
        for (p, &w) in parts.iter().zip(&widths) {
            self.copy_columns(p, &out, rows, w, w, 0, total, offset)?;
            offset += w;
        }
        Ok(out)
    }

    fn split(&self, x: &GpuTensor, widths: &[usize]) -> Result<Vec<GpuTensor>> {
        check_split(&x.shape, widths)?;
        let (rows, total) = rows_cols(&x.shape);
        let mut offset = 0;
        let mut outs = Vec::with_capacity(widths.len());
        for &w in widths {
            let mut shape = x.shape.clone();
            *shape.last_mut().expect("checked") = w;
            let out = self.empty(&shape)?;
            self.copy_columns(x, &out, rows, w, total, offset, w, 0)?;
            outs.push(out);
            offset += w;
        }
        Ok(outs)
    }

    fn sinusoidal(&self, positions: &GpuTensor, dim: usize, max_period: f32) -> Result<GpuTensor> {
        let n = check_sinusoidal(&positions.shape, dim)?;
        let out = self.empty(&[n, dim])?;
        let params = SinusoidalParams {
            n: u32_of("positions", n)?,
            dim: u32_of("dim", dim)?,
            half: (dim / 2) as u32,
            ln_max_period: max_period.ln(),
        };
        u32_of("tensor size", n * dim)?;
        self.launch(&Launch {
            kernel: Kernel::Embedding,
            entry: "sinusoidal",
            constants: &[],
            bindings: &[positions.buffer(), out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n * dim, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn ramp(&self, shape: &[usize], start: f32, step: f32) -> Result<GpuTensor> {
        crate::backend::check_ramp(start, step)?;
        let n = numel(shape);
        let out = self.empty(shape)?;
        let params = RampParams { n: u32_of("tensor size", n)?, start, step, _pad: 0 };
        self.launch(&Launch {
            kernel: Kernel::Elementwise,
            entry: "ramp",
            constants: &[],
            bindings: &[out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<GpuTensor> {
        let n = numel(shape);
        let out = self.empty(shape)?;
        let params = RngParams {
            n: u32_of("tensor size", n)?,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            stream_lo: stream as u32,
            stream_hi: (stream >> 32) as u32,
            _pad: [0; 3],
        };
        self.launch(&Launch {
            kernel: Kernel::Rng,
            entry: "randn",
            constants: &[],
            bindings: &[out.buffer()],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }
}
