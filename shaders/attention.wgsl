// Multi-head scaled dot-product attention over sequences cut out of a [batch, frames, slots, dim]
// token grid (slot, temporal or full attention; see AttentionLayout in src/backend/mod.rs).
// Sequence g starts at token (g / inner_count) · outer_stride + (g % inner_count) · inner_stride and
// its positions are pos_stride tokens apart. Keys whose mask is 0 are skipped; a query with no
// valid key writes zeros. Softmax is computed online (running max and sum), one query per thread.
//   attention_small: one thread per (sequence, head, query), K and V read from global memory;
//                    for short sequences (slot attention).
//   attention_tiled: a workgroup per (sequence, head, 64 queries); K and V are staged in
//                    workgroup memory a tile of keys at a time (temporal and full attention).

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
    // Token t's row of q starts at q_offset + t · q_stride, and likewise for k and v (views of
    // the qkv product's columns are read in place).
    q_offset: u32,
    q_stride: u32,
    k_offset: u32,
    k_stride: u32,
    v_offset: u32,
    v_stride: u32,
    _pad0: u32,
}

override HAS_MASK: bool = false;

@group(0) @binding(0) var<storage, read> q: array<f32>;
@group(0) @binding(1) var<storage, read> k: array<f32>;
@group(0) @binding(2) var<storage, read> v: array<f32>;
@group(0) @binding(3) var<storage, read> key_mask: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<uniform> p: AttentionParams;

// Largest head_dim the kernels accept (the engine checks before dispatch).
const MAX_HEAD_DIM: u32 = 128u;

fn token_index(seq: u32, pos: u32) -> u32 {
    return (seq / p.inner_count) * p.outer_stride + (seq % p.inner_count) * p.inner_stride
        + pos * p.pos_stride;
}

fn key_valid(seq: u32, pos: u32) -> bool {
    if (HAS_MASK) {
        return key_mask[token_index(seq, pos)] != 0.0;
    }
    return true;
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn attention_small(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let t = flat_index(wg, nwg, lid);
    if (t >= p.sequences * p.heads * p.len) {
        return;
    }
    let qpos = t % p.len;
    let head = (t / p.len) % p.heads;
    let seq = t / (p.len * p.heads);
    let dim = p.heads * p.head_dim;
    let hoff = head * p.head_dim;
    let qtoken = token_index(seq, qpos);
    let qbase = p.q_offset + qtoken * p.q_stride + hoff;
    let obase = qtoken * dim + hoff;

    var qv: array<f32, MAX_HEAD_DIM>;
    var acc: array<f32, MAX_HEAD_DIM>;
    for (var d = 0u; d < p.head_dim; d++) {
        qv[d] = q[qbase + d] * p.scale;
        acc[d] = 0.0;
    }
    var running_max = -F32_MAX;
    var denom = 0.0;
    for (var kp = 0u; kp < p.len; kp++) {
        if (!key_valid(seq, kp)) {
            continue;
        }
        let ktoken = token_index(seq, kp);
        let kbase = p.k_offset + ktoken * p.k_stride + hoff;
        let vbase = p.v_offset + ktoken * p.v_stride + hoff;
        var s = 0.0;
        for (var d = 0u; d < p.head_dim; d++) {
            s = fma(qv[d], k[kbase + d], s);
        }
        let new_max = max(running_max, s);
        let correction = exp(running_max - new_max);
        let w = exp(s - new_max);
        denom = denom * correction + w;
        for (var d = 0u; d < p.head_dim; d++) {
            acc[d] = acc[d] * correction + w * v[vbase + d];
        }
        running_max = new_max;
    }
    let inv = select(0.0, 1.0 / denom, denom > 0.0);
    for (var d = 0u; d < p.head_dim; d++) {
        out[obase + d] = acc[d] * inv;
    }
}

const QUERIES_PER_GROUP: u32 = 64u;
// Floats of K (and of V) staged per tile: 12 KiB for both, under the 16 KiB WebGPU default.
const TILE_FLOATS: u32 = 1536u;
var<workgroup> k_tile: array<f32, TILE_FLOATS>;
var<workgroup> v_tile: array<f32, TILE_FLOATS>;
var<workgroup> valid_tile: array<f32, QUERIES_PER_GROUP>;

@compute @workgroup_size(64, 1, 1)
fn attention_tiled(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid3: vec3<u32>,
) {
    // wg.x: query block; wg.y, wg.z: (sequence, head) pair split over two axes.
    let pair = wg.z * 65535u + wg.y;
    if (pair >= p.sequences * p.heads) {
        return;
    }
    let lid = lid3.x;
    let seq = pair / p.heads;
    let head = pair % p.heads;
    let dim = p.heads * p.head_dim;
    let hoff = head * p.head_dim;
    let qpos = wg.x * QUERIES_PER_GROUP + lid;
    let has_query = qpos < p.len;
    let tile_keys = min(QUERIES_PER_GROUP, TILE_FLOATS / p.head_dim);

    var qv: array<f32, MAX_HEAD_DIM>;
    var acc: array<f32, MAX_HEAD_DIM>;
    var qbase = 0u;
    var obase = 0u;
    if (has_query) {
        let qtoken = token_index(seq, qpos);
        qbase = p.q_offset + qtoken * p.q_stride + hoff;
        obase = qtoken * dim + hoff;
    }
    for (var d = 0u; d < p.head_dim; d++) {
        qv[d] = select(0.0, q[qbase + d] * p.scale, has_query);
        acc[d] = 0.0;
    }
    var running_max = -F32_MAX;
    var denom = 0.0;

    for (var k0 = 0u; k0 < p.len; k0 += tile_keys) {
        let count = min(tile_keys, p.len - k0);
        for (var e = lid; e < count * p.head_dim; e += QUERIES_PER_GROUP) {
            let ktoken = token_index(seq, k0 + e / p.head_dim);
            let c = hoff + e % p.head_dim;
            k_tile[e] = k[p.k_offset + ktoken * p.k_stride + c];
            v_tile[e] = v[p.v_offset + ktoken * p.v_stride + c];
        }
        if (lid < count) {
            valid_tile[lid] = select(0.0, 1.0, key_valid(seq, k0 + lid));
        }
        workgroupBarrier();
        if (has_query) {
            for (var j = 0u; j < count; j++) {
                if (valid_tile[j] == 0.0) {
                    continue;
                }
                var s = 0.0;
                for (var d = 0u; d < p.head_dim; d++) {
                    s = fma(qv[d], k_tile[j * p.head_dim + d], s);
                }
                let new_max = max(running_max, s);
                let correction = exp(running_max - new_max);
                let w = exp(s - new_max);
                denom = denom * correction + w;
                for (var d = 0u; d < p.head_dim; d++) {
                    acc[d] = acc[d] * correction + w * v_tile[j * p.head_dim + d];
                }
                running_max = new_max;
            }
        }
        workgroupBarrier();
    }
    if (has_query) {
        let inv = select(0.0, 1.0 / denom, denom > 0.0);
        for (var d = 0u; d < p.head_dim; d++) {
            out[obase + d] = acc[d] * inv;
        }
    }
}
