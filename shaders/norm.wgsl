// Row-wise normalisations over the last axis, one workgroup per row.
// layer_norm, with its two variants:
//   affine:   y = (x - mean) / sqrt(var + eps) · gamma + beta      (gamma, beta optional)
//   modulate: y = (x - mean) / sqrt(var + eps) · (1 + scale) + shift (adaLN; one shift/scale row
//             per group of `rows_per_group` consecutive rows, e.g. all slots of one frame)
// Mean and variance are two passes over the row (stable for large means).
// softmax: max, then sum of exponentials, then scale.
// l2_normalize: y = x / max(‖x‖₂, eps), one workgroup per row.
// masked_mean: y[g, c] = Σ_r mask[g, r] · x[g, r, c] / max(Σ_r mask[g, r], 1e-9), a thread per output.

// Row g of p0 starts at p0_offset + g · p0_stride, and likewise for p1 (views of another
// tensor's columns are read in place; gamma and beta have one row).
struct NormParams {
    rows: u32,
    dim: u32,
    rows_per_group: u32,
    eps: f32,
    p0_offset: u32,
    p0_stride: u32,
    p1_offset: u32,
    p1_stride: u32,
}

// 0: affine (gamma/beta read per HAS_GAMMA/HAS_BETA), 1: modulate (p0 = shift, p1 = scale).
override MODE: u32 = 0u;
override HAS_GAMMA: bool = false;
override HAS_BETA: bool = false;

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> p0: array<f32>;
@group(0) @binding(2) var<storage, read> p1: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<uniform> p: NormParams;

// Threads per row; `workgroup_reduce` (reduce_shared.wgsl or reduce_subgroup.wgsl) combines
// their partial results.
const WG: u32 = 128u;

@compute @workgroup_size(128, 1, 1)
fn layer_norm(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    lanes: Lanes,
) {
    let row = wg.y * nwg.x + wg.x;
    if (row >= p.rows) {
        return;
    }
    let lid = lanes.index;
    let base = row * p.dim;
    var s = 0.0;
    for (var j = lid; j < p.dim; j += WG) {
        s += x[base + j];
    }
    let mean = workgroup_reduce(lanes, WG, s, false) / f32(p.dim);
    var s2 = 0.0;
    for (var j = lid; j < p.dim; j += WG) {
        let d = x[base + j] - mean;
        s2 += d * d;
    }
    let inv = inverseSqrt(workgroup_reduce(lanes, WG, s2, false) / f32(p.dim) + p.eps);
    let group = row / max(p.rows_per_group, 1u);
    let row0 = p.p0_offset + group * p.p0_stride;
    let row1 = p.p1_offset + group * p.p1_stride;
    for (var j = lid; j < p.dim; j += WG) {
        var v = (x[base + j] - mean) * inv;
        if (MODE == 1u) {
            v = v * (1.0 + p1[row1 + j]) + p0[row0 + j];
        } else {
            if (HAS_GAMMA) {
                v *= p0[p.p0_offset + j];
            }
            if (HAS_BETA) {
                v += p1[p.p1_offset + j];
            }
        }
        y[base + j] = v;
    }
}

struct SoftmaxParams {
    rows: u32,
    dim: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> s_x: array<f32>;
@group(0) @binding(1) var<storage, read_write> s_y: array<f32>;
@group(0) @binding(2) var<uniform> s_p: SoftmaxParams;

@compute @workgroup_size(128, 1, 1)
fn softmax(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    lanes: Lanes,
) {
    let row = wg.y * nwg.x + wg.x;
    if (row >= s_p.rows) {
        return;
    }
    let lid = lanes.index;
    let base = row * s_p.dim;
    var m = -F32_MAX;
    for (var j = lid; j < s_p.dim; j += WG) {
        m = max(m, s_x[base + j]);
    }
    let row_max = workgroup_reduce(lanes, WG, m, true);
    var s = 0.0;
    for (var j = lid; j < s_p.dim; j += WG) {
        s += exp(s_x[base + j] - row_max);
    }
    let denom = workgroup_reduce(lanes, WG, s, false);
    for (var j = lid; j < s_p.dim; j += WG) {
        s_y[base + j] = exp(s_x[base + j] - row_max) / denom;
    }
}

// ---- sentence pooling -----------------------------------------------------------------------

struct L2Params {
    rows: u32,
    dim: u32,
    eps: f32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> l_x: array<f32>;
@group(0) @binding(1) var<storage, read_write> l_y: array<f32>;
@group(0) @binding(2) var<uniform> l_p: L2Params;

@compute @workgroup_size(128, 1, 1)
fn l2_normalize(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    lanes: Lanes,
) {
    let row = wg.y * nwg.x + wg.x;
    if (row >= l_p.rows) {
        return;
    }
    let lid = lanes.index;
    let base = row * l_p.dim;
    var s = 0.0;
    for (var j = lid; j < l_p.dim; j += WG) {
        s += l_x[base + j] * l_x[base + j];
    }
    let norm = max(sqrt(workgroup_reduce(lanes, WG, s, false)), l_p.eps);
    for (var j = lid; j < l_p.dim; j += WG) {
        l_y[base + j] = l_x[base + j] / norm;
    }
}

struct MaskedMeanParams {
    groups: u32,
    k: u32,
    c: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> mm_x: array<f32>;
@group(0) @binding(1) var<storage, read> mm_mask: array<f32>;
@group(0) @binding(2) var<storage, read_write> mm_y: array<f32>;
@group(0) @binding(3) var<uniform> mm_p: MaskedMeanParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn masked_mean(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= mm_p.groups * mm_p.c) {
        return;
    }
    let g = i / mm_p.c;
    let ch = i % mm_p.c;
    var s = 0.0;
    var count = 0.0;
    for (var r = 0u; r < mm_p.k; r++) {
        let w = mm_mask[g * mm_p.k + r];
        if (w != 0.0) {
            s += w * mm_x[(g * mm_p.k + r) * mm_p.c + ch];
        }
        count += w;
    }
    mm_y[i] = s / max(count, 1e-9);
}
