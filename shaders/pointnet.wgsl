// Point-cloud kernels for PointNet++ set abstraction (see src/pointnet). Indices are stored as
// f32 (exact below 2^24).
//   farthest_point_sample: one workgroup per batch element; m−1 rounds of "update each point's
//                          distance to the chosen set, then a workgroup argmax" (ties: lowest index)
//   ball_query:            one thread per centre; the first k points within the radius, padded
//   gather_rows:           one thread per output element
//   max_pool:              one thread per (group, channel)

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

fn dist2(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let d = a - b;
    return d.x * d.x + d.y * d.y + d.z * d.z;
}

// ---- farthest point sampling ----------------------------------------------------------------

@group(0) @binding(0) var<storage, read> f_points: array<f32>;
@group(0) @binding(1) var<storage, read_write> f_nearest: array<f32>;
@group(0) @binding(2) var<storage, read_write> f_out: array<f32>;
@group(0) @binding(3) var<uniform> f_p: PointParams;

// Threads per cloud; each round's argmax is `workgroup_argmax` (reduce_shared.wgsl or
// reduce_subgroup.wgsl).
const FPS_WG: u32 = 256u;

fn point(base: u32, j: u32) -> vec3<f32> {
    return vec3<f32>(f_points[base + j * 3u], f_points[base + j * 3u + 1u], f_points[base + j * 3u + 2u]);
}

@compute @workgroup_size(256, 1, 1)
fn farthest_point_sample(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    lanes: Lanes,
) {
    let b = wg.y * nwg.x + wg.x;
    if (b >= f_p.batch) {
        return;
    }
    let lid = lanes.index;
    let base = b * f_p.n * 3u;
    for (var j = lid; j < f_p.n; j += FPS_WG) {
        f_nearest[b * f_p.n + j] = F32_MAX;
    }
    if (lid == 0u) {
        f_out[b * f_p.m] = 0.0;
    }
    var last = 0u;
    for (var round = 1u; round < f_p.m; round++) {
        let anchor = point(base, last);
        var d_best = -1.0;
        var i_best = 0u;
        for (var j = lid; j < f_p.n; j += FPS_WG) {
            let d = min(f_nearest[b * f_p.n + j], dist2(point(base, j), anchor));
            f_nearest[b * f_p.n + j] = d;
            if (d > d_best) {
                d_best = d;
                i_best = j;
            }
        }
        last = workgroup_argmax(lanes, FPS_WG, d_best, i_best);
        if (lid == 0u) {
            f_out[b * f_p.m + round] = f32(last);
        }
    }
}

// ---- ball query -----------------------------------------------------------------------------

@group(0) @binding(0) var<storage, read> q_points: array<f32>;
@group(0) @binding(1) var<storage, read> q_centres: array<f32>;
@group(0) @binding(2) var<storage, read_write> q_out: array<f32>;
@group(0) @binding(3) var<uniform> q_p: PointParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn ball_query(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let t = flat_index(wg, nwg, lid);
    if (t >= q_p.batch * q_p.m) {
        return;
    }
    let b = t / q_p.m;
    let c = vec3<f32>(q_centres[t * 3u], q_centres[t * 3u + 1u], q_centres[t * 3u + 2u]);
    let base = b * q_p.n * 3u;
    let out = t * q_p.k;
    var found = 0u;
    for (var j = 0u; j < q_p.n && found < q_p.k; j++) {
        let p = vec3<f32>(q_points[base + j * 3u], q_points[base + j * 3u + 1u], q_points[base + j * 3u + 2u]);
        if (dist2(p, c) <= q_p.radius2) {
            q_out[out + found] = f32(j);
            found++;
        }
    }
    let pad = select(-1.0, q_out[out], found > 0u);
    for (var s = found; s < q_p.k; s++) {
        q_out[out + s] = pad;
    }
}

// ---- gather rows ----------------------------------------------------------------------------

@group(0) @binding(0) var<storage, read> g_x: array<f32>;
@group(0) @binding(1) var<storage, read> g_index: array<f32>;
@group(0) @binding(2) var<storage, read_write> g_out: array<f32>;
@group(0) @binding(3) var<uniform> g_p: PointParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn gather_rows(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let e = flat_index(wg, nwg, lid);
    if (e >= g_p.batch * g_p.per_batch * g_p.c) {
        return;
    }
    let row = e / g_p.c;
    let col = e % g_p.c;
    let b = row / max(g_p.per_batch, 1u);
    let ix = g_index[row];
    var v = 0.0;
    if (ix >= 0.0 && ix < f32(g_p.n)) {
        v = g_x[(b * g_p.n + u32(ix)) * g_p.c + col];
    }
    g_out[e] = v;
}

// ---- max pool over groups -------------------------------------------------------------------

@group(0) @binding(0) var<storage, read> m_x: array<f32>;
@group(0) @binding(1) var<storage, read_write> m_out: array<f32>;
@group(0) @binding(2) var<uniform> m_p: PointParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn max_pool(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let e = flat_index(wg, nwg, lid);
    if (e >= m_p.batch * m_p.c) {
        return;
    }
    let g = e / m_p.c;
    let col = e % m_p.c;
    var v = -F32_MAX;
    for (var r = 0u; r < m_p.k; r++) {
        v = max(v, m_x[(g * m_p.k + r) * m_p.c + col]);
    }
    m_out[e] = v;
}
