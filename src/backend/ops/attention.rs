//! Multi-head scaled dot-product attention along one axis of a `[batch, frames, slots, dim]`
//! token grid, with an optional key mask ([`Backend::attention`](crate::Backend::attention)).
//! Kernels: `shaders/attention.wgsl`, `attention_small` (a thread per query, sequences up to 16
//! long) and `attention_tiled` (64-query blocks over key tiles in workgroup memory).

use bytemuck::{Pod, Zeroable};

use super::linear::{matmul, Strided};
use super::norm::softmax_in_place;
use super::unary::exp;
use crate::backend::cases::{random, random_mask, OpCall, OpCase, TableBackend};
use crate::backend::check_same;
use crate::backend::cpu::simd::{self, multiversion};
use crate::backend::cpu::{par_build_with, CpuTensor, Rows};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS};
use crate::error::{Error, Result};
use crate::tensor::numel;

/// Which tokens of a `[batch, frames, slots, dim]` grid attend to each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AttentionAxis {
    /// Within one frame: the `slots` tokens of each (batch, frame) attend to each other.
    Slot,
    /// Within one slot: the `frames` tokens of each (batch, slot) attend to each other.
    Temporal,
    /// All `frames · slots` tokens of one batch element attend to each other (the flattened variant).
    Full,
}

/// The sequences an [`AttentionAxis`] cuts out of a `[batch, frames, slots, dim]` grid, in token
/// units: sequence `g` starts at token `(g / inner_count) · outer_stride + (g % inner_count) ·
/// inner_stride`, and its positions are `pos_stride` tokens apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionLayout {
    pub sequences: usize,
    pub len: usize,
    pub pos_stride: usize,
    pub inner_count: usize,
    pub inner_stride: usize,
    pub outer_stride: usize,
    pub heads: usize,
    pub head_dim: usize,
}

impl AttentionLayout {
    /// Token index of position `pos` of sequence `seq`.
    pub fn token(&self, seq: usize, pos: usize) -> usize {
        (seq / self.inner_count) * self.outer_stride
            + (seq % self.inner_count) * self.inner_stride
            + pos * self.pos_stride
    }
}

/// The shape rule of `attention`: `q`, `k`, `v` one `[b, n, s, d]` grid, `heads` dividing `d`,
/// the mask `[b, n, s]`.
pub(crate) fn check_attention(
    q: &[usize],
    k: &[usize],
    v: &[usize],
    heads: usize,
    axis: AttentionAxis,
    mask: Option<&[usize]>,
) -> Result<AttentionLayout> {
    let op = "attention";
    if q.len() != 4 {
        return Err(Error::shape(op, format!("q must be [batch, frames, slots, dim], got {q:?}")));
    }
    check_same(op, q, k)?;
    check_same(op, q, v)?;
    let (b, n, s, d) = (q[0], q[1], q[2], q[3]);
    if heads == 0 || d % heads != 0 {
        return Err(Error::invalid("attention heads", format!("{heads} heads do not divide dim {d}")));
    }
    if let Some(m) = mask {
        if m != [b, n, s] {
            return Err(Error::shape(op, format!("key mask must be [{b}, {n}, {s}], got {m:?}")));
        }
    }
    let (sequences, len, pos_stride, inner_count, inner_stride, outer_stride) = match axis {
        AttentionAxis::Slot => (b * n, s, 1, 1, 0, s),
        AttentionAxis::Temporal => (b * s, n, s, s, 1, n * s),
        AttentionAxis::Full => (b, n * s, 1, 1, 0, n * s),
    };
    Ok(AttentionLayout {
        sequences,
        len,
        pos_stride,
        inner_count: inner_count.max(1),
        inner_stride,
        outer_stride,
        heads,
        head_dim: d / heads,
    })
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn attention_cpu(
    q: &CpuTensor,
    k: &CpuTensor,
    v: &CpuTensor,
    heads: usize,
    axis: AttentionAxis,
    key_mask: Option<&CpuTensor>,
) -> Result<CpuTensor> {
    let l = check_attention(q.shape(), k.shape(), v.shape(), heads, axis, key_mask.map(|m| m.shape()))?;
    // Tasks own whole blocks of `outer_stride` tokens (a frame for slot attention, a batch
    // element otherwise), so each writes its sequences' outputs straight into its own block.
    let block = l.outer_stride * l.heads * l.head_dim;
    let mask = key_mask.map(|m| m.data());
    // q, k and v may be views (the pieces of a fused qkv projection's split), read in place.
    let (qr, kr, vr) = (q.rows(), k.rows(), v.rows());
    if l.len <= MAX_LANE_LEN && l.inner_count == 1 && l.pos_stride == 1 && l.outer_stride == l.len {
        // Short sequences of consecutive tokens (slot attention's frames): SEQUENCE_LANES of
        // them at a time, one per vector lane.
        let chunk = SEQUENCE_LANES * block;
        let out = par_build_with(numel(q.shape()), chunk, Vec::new, |scratch, c, out| {
            attend_short_sequences(qr, kr, vr, mask, l, c * SEQUENCE_LANES, scratch, out);
        });
        return Ok(CpuTensor::new(q.shape().to_vec(), out));
    }
    let out = par_build_with(numel(q.shape()), block, AttentionScratch::default, |scratch, b, out| {
        for seq in b * l.inner_count..(b + 1) * l.inner_count {
            attend_sequence(qr, kr, vr, mask, l, seq, scratch, out);
        }
    });
    Ok(CpuTensor::new(q.shape().to_vec(), out))
}

/// Per-task buffers of [`attend_sequence`], kept across the sequences a task handles.
#[derive(Default)]
struct AttentionScratch {
    /// Token indices of the sequence's keys that may be attended.
    keys: Vec<usize>,
    /// One head's keys and values, `[keys, head_dim]` each, gathered when some keys are masked.
    gathered_k: Vec<f32>,
    gathered_v: Vec<f32>,
    /// Scores, then softmax weights: `[queries, keys]` (one query's at a time for short sequences).
    scores: Vec<f32>,
}

/// From this many keys on, a sequence's scores and outputs are two matrix products per head
/// through `gemm`; below it, one query at a time with dot products, where `gemm`'s set-up per
/// call would cost more than the products.
const MIN_KEYS_MATMUL: usize = 16;

/// Head `head`'s `hd` features of token `token` in `r`.
#[inline(always)]
fn head_part<'a>(r: &Rows<'a>, token: usize, head: usize, hd: usize) -> &'a [f32] {
    &r.row(token)[head * hd..][..hd]
}

/// Sequences up to this long, of consecutive tokens, are attended [`SEQUENCE_LANES`] at a time.
const MAX_LANE_LEN: usize = 8;

/// Sequences attended together by [`attend_short_sequences`]: one AVX-512 register of `f32`.
const SEQUENCE_LANES: usize = 16;

/// `rows` (one per lane, `dim` features each) into `lanes: [dim][SEQUENCE_LANES]`, the rows of
/// lanes that are not `kept` as zeros where `zero_masked`. Kept out of the vectorised kernel on
/// purpose: compiled for AVX-512 this transpose became gathers, slower than plain moves.
#[inline(never)]
fn to_lanes(
    rows: &[&[f32]; SEQUENCE_LANES],
    kept: &[bool; SEQUENCE_LANES],
    zero_masked: bool,
    lanes: &mut [f32],
) {
    for (f, row) in rows.iter().enumerate() {
        let zero = zero_masked && !kept[f];
        for (c, &x) in row.iter().enumerate() {
            lanes[c * SEQUENCE_LANES + f] = if zero { 0.0 } else { x };
        }
    }
}

/// The first `count` lanes of `lanes: [width][SEQUENCE_LANES]` back into `count` rows of
/// `width` in `out` (the transpose of [`to_lanes`], kept out of the vectorised kernel likewise).
#[inline(never)]
fn from_lanes(lanes: &[f32], count: usize, width: usize, out: &mut [f32]) {
    for (f, row) in out.chunks_exact_mut(width).take(count).enumerate() {
        for (c, o) in row.iter_mut().enumerate() {
            *o = lanes[c * SEQUENCE_LANES + f];
        }
    }
}

multiversion! {
    /// Attention of up to [`SEQUENCE_LANES`] short sequences of layout `l` (each `l.len`
    /// consecutive tokens, from sequence `first`) into `out`, their tokens' outputs. Each
    /// sequence takes one lane of every vector: q, k and v are first transposed into
    /// `[position][feature][lane]` in `scratch`, so scores, softmax and the weighted sum are
    /// plain lane-wise arithmetic, with no horizontal sums. Masked keys get weight 0 and are
    /// read as zeros (a NaN in them goes nowhere); a sequence with every key masked gets zeros.
    #[allow(clippy::too_many_arguments)]
    fn attend_short_sequences(
        q: Rows<'_>,
        k: Rows<'_>,
        v: Rows<'_>,
        mask: Option<&[f32]>,
        l: AttentionLayout,
        first: usize,
        scratch: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        const F: usize = SEQUENCE_LANES;
        let (len, hd, dim) = (l.len, l.head_dim, l.heads * l.head_dim);
        if len == 0 || dim == 0 {
            return;
        }
        let count = out.len() / (len * dim);
        let plane = len * dim * F;
        scratch.resize(3 * plane + len * F, 0.0);
        let (qt, rest) = scratch.split_at_mut(plane);
        let (kt, rest) = rest.split_at_mut(plane);
        let (vt, keep) = rest.split_at_mut(plane);
        for p in 0..len {
            // Position p of each lane's sequence (an unused lane reads the first sequence's,
            // with every key masked).
            let token = |f: usize| (first + if f < count { f } else { 0 }) * l.outer_stride + p;
            let kept: [bool; F] =
                std::array::from_fn(|f| f < count && mask.is_none_or(|m| m[token(f)] != 0.0));
            for f in 0..F {
                keep[p * F + f] = if kept[f] { 1.0 } else { 0.0 };
            }
            for (x, xt, zero_masked) in [(&q, &mut *qt, false), (&k, &mut *kt, false), (&v, &mut *vt, true)] {
                let rows: [&[f32]; F] = std::array::from_fn(|f| &x.row(token(f))[..dim]);
                to_lanes(&rows, &kept, zero_masked, &mut xt[p * dim * F..][..dim * F]);
            }
        }
        let scale = 1.0 / (hd as f32).sqrt();
        let mut weights = [[0.0f32; F]; MAX_LANE_LEN];
        for head in 0..l.heads {
            let features = head * hd..(head + 1) * hd;
            for p in 0..len {
                for (j, w) in weights[..len].iter_mut().enumerate() {
                    let mut acc = [0.0f32; F];
                    for c in features.clone() {
                        let (qa, ka) = (&qt[(p * dim + c) * F..][..F], &kt[(j * dim + c) * F..][..F]);
                        for f in 0..F {
                            acc[f] += qa[f] * ka[f];
                        }
                    }
                    let kept = &keep[j * F..][..F];
                    for f in 0..F {
                        w[f] = if kept[f] != 0.0 { acc[f] * scale } else { f32::NEG_INFINITY };
                    }
                }
                let mut max = [f32::NEG_INFINITY; F];
                for w in &weights[..len] {
                    for f in 0..F {
                        max[f] = max[f].max(w[f]);
                    }
                }
                let mut denom = [0.0f32; F];
                for (j, w) in weights[..len].iter_mut().enumerate() {
                    let kept = &keep[j * F..][..F];
                    for f in 0..F {
                        w[f] = if kept[f] != 0.0 { exp(w[f] - max[f]) } else { 0.0 };
                        denom[f] += w[f];
                    }
                }
                for w in &mut weights[..len] {
                    for f in 0..F {
                        // 0 only when every key is masked (the largest kept weight is 1); a NaN
                        // stays NaN.
                        w[f] = if denom[f] == 0.0 { 0.0 } else { w[f] / denom[f] };
                    }
                }
                // Query p's outputs replace its q features of this head, which no later
                // query reads.
                for c in features.clone() {
                    let mut o = [0.0f32; F];
                    for (j, w) in weights[..len].iter().enumerate() {
                        let va = &vt[(j * dim + c) * F..][..F];
                        for f in 0..F {
                            o[f] += w[f] * va[f];
                        }
                    }
                    qt[(p * dim + c) * F..][..F].copy_from_slice(&o);
                }
            }
        }
        from_lanes(qt, count, len * dim, out);
    }
}

multiversion! {
    /// Attention of sequence `seq` of layout `l`, all heads, into `out`: the block of
    /// `l.outer_stride` tokens that holds the sequence. Masked keys are left out, not scored.
    #[allow(clippy::too_many_arguments)]
    fn attend_sequence(
        q: Rows<'_>,
        k: Rows<'_>,
        v: Rows<'_>,
        mask: Option<&[f32]>,
        l: AttentionLayout,
        seq: usize,
        scratch: &mut AttentionScratch,
        out: &mut [f32],
    ) {
        let (hd, dim) = (l.head_dim, l.heads * l.head_dim);
        let block_start = (seq / l.inner_count) * l.outer_stride;
        let scale = 1.0 / (hd as f32).sqrt();
        let AttentionScratch { keys, gathered_k, gathered_v, scores } = scratch;
        keys.clear();
        keys.extend((0..l.len).map(|p| l.token(seq, p)).filter(|&t| mask.is_none_or(|m| m[t] != 0.0)));
        let n_keys = keys.len();
        // The sequence's tokens, one head's slice of each, as a matrix in rows `r` of q, k or v.
        let tokens = |r: &Rows<'_>, head: usize, first_token: usize| Strided {
            offset: r.offset + first_token * r.row_stride + head * hd,
            rows: l.len,
            cols: hd,
            row_stride: l.pos_stride * r.row_stride,
        };
        let first = l.token(seq, 0);
        if n_keys >= MIN_KEYS_MATMUL {
            scores.resize(l.len * n_keys, 0.0);
            let sm = Strided::dense(l.len, n_keys);
            // The output block is dense, `dim` wide.
            let om = |head: usize| Strided {
                offset: (first - block_start) * dim + head * hd,
                rows: l.len,
                cols: hd,
                row_stride: l.pos_stride * dim,
            };
            for head in 0..l.heads {
                let qm = tokens(&q, head, first);
                let (km, vm) = if n_keys == l.len {
                    (tokens(&k, head, first), tokens(&v, head, first))
                } else {
                    gathered_k.clear();
                    gathered_v.clear();
                    for &key in keys.iter() {
                        gathered_k.extend_from_slice(&k.row(key)[head * hd..][..hd]);
                        gathered_v.extend_from_slice(&v.row(key)[head * hd..][..hd]);
                    }
                    (Strided::dense(n_keys, hd), Strided::dense(n_keys, hd))
                };
                let (kd, vd) =
                    if n_keys == l.len { (k.data, v.data) } else { (&gathered_k[..], &gathered_v[..]) };
                matmul(scores, sm, q.data, qm, kd, km, true, scale);
                for row in scores.chunks_exact_mut(n_keys) {
                    softmax_in_place(row);
                }
                matmul(out, om(head), scores, sm, vd, vm, false, 1.0);
            }
            return;
        }
        scores.resize(n_keys, 0.0);
        for head in 0..l.heads {
            for p in 0..l.len {
                let token = l.token(seq, p);
                let o = &mut out[(token - block_start) * dim + head * hd..][..hd];
                if n_keys == 0 {
                    o.fill(0.0);
                    continue;
                }
                let query = head_part(&q, token, head, hd);
                for (s, &key) in scores.iter_mut().zip(keys.iter()) {
                    *s = simd::dot(query, head_part(&k, key, head, hd)) * scale;
                }
                softmax_in_place(scores);
                simd::weighted_row_sum(o, scores, |j| head_part(&v, keys[j], head, hd));
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GPU

/// Attention sequences up to this length use the one-thread-per-query kernel.
const SMALL_ATTENTION_LEN: usize = 16;
/// Threads per workgroup of `attention_small` (one per query).
const SMALL_ATTENTION_THREADS: u32 = 64;
/// Queries per workgroup of `attention_tiled` (`QUERIES_PER_GROUP` in the shader).
const TILED_QUERIES: usize = 64;
/// Largest head dimension the attention kernels hold in registers (`MAX_HEAD_DIM` in the shader).
const MAX_HEAD_DIM: usize = 128;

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
    /// Where q's, k's and v's rows lie (views of the qkv product's columns are read in place).
    q_rows: [u32; 2],
    k_rows: [u32; 2],
    v_rows: [u32; 2],
    _pad: u32,
}

pub(crate) fn attention_gpu(
    b: &GpuBackend,
    q: &GpuTensor,
    k: &GpuTensor,
    v: &GpuTensor,
    heads: usize,
    axis: AttentionAxis,
    key_mask: Option<&GpuTensor>,
) -> Result<GpuTensor> {
    let l = check_attention(q.shape(), k.shape(), v.shape(), heads, axis, key_mask.map(|m| m.shape()))?;
    if l.head_dim > MAX_HEAD_DIM {
        return Err(Error::invalid(
            "attention heads",
            format!("head dim {} exceeds the GPU kernels' maximum of {MAX_HEAD_DIM}", l.head_dim),
        ));
    }
    u32_of("tensor size", numel(q.shape()))?;
    let out = b.empty(q.shape())?;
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
        q_rows: q.row_params()?,
        k_rows: k.row_params()?,
        v_rows: v.row_params()?,
        _pad: 0,
    };
    let (entry, grid) = if l.len <= SMALL_ATTENTION_LEN {
        (
            "attention_small",
            Grid::Threads { threads: l.sequences * l.heads * l.len, per_group: SMALL_ATTENTION_THREADS },
        )
    } else {
        let pairs = l.sequences * l.heads;
        let (y, z) = (pairs.min(MAX_GROUPS_PER_AXIS as usize), pairs.div_ceil(MAX_GROUPS_PER_AXIS as usize));
        let x = l.len.div_ceil(TILED_QUERIES);
        if z > MAX_GROUPS_PER_AXIS as usize || x > MAX_GROUPS_PER_AXIS as usize {
            return Err(Error::invalid("attention", "too many sequences for one dispatch"));
        }
        ("attention_tiled", Grid::Groups { groups: [x as u32, y as u32, z as u32], per_group: None })
    };
    if l.head_dim == 0 || l.len == 0 {
        return Ok(out);
    }
    b.launch_reading_views(
        &Launch {
            kernel: Kernel::Attention,
            entry,
            constants: &[("HAS_MASK", u32::from(key_mask.is_some()))],
            bindings: &[q, k, v, key_mask.unwrap_or(b.unused_binding()), &out],
            params: bytemuck::bytes_of(&params),
            grid,
        },
        &[0, 1, 2],
    )?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

/// Attention of `x[0..3]` with the mask `x[3]` when `masked`.
pub(crate) struct AttentionCall {
    pub heads: usize,
    pub axis: AttentionAxis,
    pub masked: bool,
}

impl OpCall for AttentionCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let mask = self.masked.then(|| &x[3]);
        Ok(vec![b.attention(&x[0], &x[1], &x[2], self.heads, self.axis, mask)?])
    }
}

/// QKᵀ and AV: 2·len·dim multiply-adds per token each.
fn attention_flops(shape: [usize; 4], axis: AttentionAxis) -> f64 {
    let len = match axis {
        AttentionAxis::Slot => shape[2],
        AttentionAxis::Temporal => shape[1],
        AttentionAxis::Full => shape[1] * shape[2],
    };
    4.0 * (numel(&shape) * len) as f64
}

pub(crate) fn cases() -> Vec<OpCase> {
    // Online (GPU) vs two-pass (CPU) softmax and dot products of length head_dim ≤ 64 over O(1)
    // inputs: outputs are convex combinations of V rows and agree to ~1e-6; 2e-5 leaves margin.
    let grids: [([usize; 4], usize); 6] = [
        ([1, 1, 1, 4], 1),
        ([2, 6, 5, 16], 4),  // DualFormer-like: 5 slots
        ([3, 20, 5, 24], 3), // temporal length 20 > the small-kernel cut-off
        ([2, 70, 3, 32], 2), // temporal length 70: two query blocks, several key tiles
        ([1, 1, 37, 64], 2), // a text-encoder-like single row of 37 tokens, head_dim 32
        ([2, 9, 4, 128], 1), // head_dim 128 (the kernels' maximum)
    ];
    let mut cases = Vec::new();
    let make = |shape: [usize; 4], heads, axis, masked, seed: u64, name: String| {
        let inputs = vec![
            random(&shape, seed, 1.0),
            random(&shape, seed + 1, 1.0),
            random(&shape, seed + 2, 1.0),
            random_mask(&shape[..3], seed + 3, 0.3),
        ];
        let bytes = 4.0 * (4 * numel(&shape)) as f64;
        OpCase::new("attention", name, inputs, AttentionCall { heads, axis, masked })
            .tolerance(2e-5, 1e-5)
            .work(attention_flops(shape, axis), bytes)
    };
    for (i, &(shape, heads)) in grids.iter().enumerate() {
        for axis in [AttentionAxis::Slot, AttentionAxis::Temporal, AttentionAxis::Full] {
            for masked in [false, true] {
                let name = format!("attention {shape:?} heads={heads} {axis:?} masked={masked}");
                cases.push(make(shape, heads, axis, masked, 2000 + i as u64 * 10, name));
            }
        }
    }
    // The DualFormer grid at batch 32.
    let shape = [32, 64, 5, 128];
    cases.push(
        make(shape, 4, AttentionAxis::Slot, false, 4, "attention slot [32,64,5,128] h4".into()).bench(),
    );
    cases.push(
        make(shape, 4, AttentionAxis::Temporal, false, 4, "attention temporal [32,64,5,128] h4".into())
            .bench(),
    );
    cases
}
