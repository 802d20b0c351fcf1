// Linear layer: y[rows, out] = act(x[rows, inp] · w[out, inp]ᵀ + b[out]).
// Composed after activation.wgsl and one of linear_weights_f32.wgsl / linear_weights_f16.wgsl,
// which set `Weight`, the element type `w` is stored in: f32, or f16 where the device has
// `shader-f16` and the weight was uploaded as one (`Backend::upload_weight`). Products and sums
// are f32 either way: an f16 weight is widened where it is multiplied.
// Tiled matrix product: a workgroup of 16×16 threads computes a 64×64 output tile, each thread a
// 4×4 block, stepping through `inp` in slices of 16 that are staged in workgroup memory. Every
// load and store is bounds-checked, so any shape works (tiles past the edge read zeros).

// Row r of x starts at x_offset + r · x_stride (a view of another tensor's columns is read in
// place; a dense x has offset 0 and stride inp).
struct LinearParams {
    rows: u32,
    inp: u32,
    out: u32,
    x_offset: u32,
    x_stride: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Variants, set at pipeline creation: whether `b` is read, and which activation is fused
// (0 none, 1 GELU, 2 SiLU).
override HAS_BIAS: bool = true;
override ACT: u32 = 0u;

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<Weight>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<uniform> p: LinearParams;

const TILE_M: u32 = 64u;
const TILE_N: u32 = 64u;
const TILE_K: u32 = 16u;

// Staged slices, k-major: xs[k * TILE_M + m], ws[k * TILE_N + n].
var<workgroup> xs: array<f32, 1024>;
var<workgroup> ws: array<Weight, 1024>;

// One row of a thread's 4×4 output block: bias, activation, bounds-checked stores.
fn store_row(r: u32, c0: u32, v: vec4<f32>) {
    if (r >= p.rows) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let c = c0 + j;
        if (c < p.out) {
            var o = v[j];
            if (HAS_BIAS) {
                o += b[c];
            }
            y[r * p.out + c] = activate(o, ACT);
        }
    }
}

@compute @workgroup_size(16, 16, 1)
fn linear(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let row0 = wg.y * TILE_M;
    let col0 = wg.x * TILE_N;
    // The 4×4 block in four vector registers, one per row (no indexed array, which compilers
    // may keep in memory rather than registers).
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);

    for (var k0 = 0u; k0 < p.inp; k0 += TILE_K) {
        // 256 threads stage 64×16 elements of x and of w each: 4 apiece, consecutive threads
        // reading consecutive k.
        for (var t = 0u; t < 4u; t++) {
            let e = li + t * 256u;
            let mn = e / TILE_K;
            let kk = e % TILE_K;
            let k = k0 + kk;
            let r = row0 + mn;
            var xv = 0.0;
            if (r < p.rows && k < p.inp) {
                xv = x[p.x_offset + r * p.x_stride + k];
            }
            xs[kk * TILE_M + mn] = xv;
            let c = col0 + mn;
            var wv = Weight(0.0);
            if (c < p.out && k < p.inp) {
                wv = w[c * p.inp + k];
            }
            ws[kk * TILE_N + mn] = wv;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TILE_K; kk++) {
            let xb = kk * TILE_M + lid.y * 4u;
            let wb = kk * TILE_N + lid.x * 4u;
            let bv = vec4<f32>(f32(ws[wb]), f32(ws[wb + 1u]), f32(ws[wb + 2u]), f32(ws[wb + 3u]));
            acc0 = fma(vec4<f32>(xs[xb]), bv, acc0);
            acc1 = fma(vec4<f32>(xs[xb + 1u]), bv, acc1);
            acc2 = fma(vec4<f32>(xs[xb + 2u]), bv, acc2);
            acc3 = fma(vec4<f32>(xs[xb + 3u]), bv, acc3);
        }
        workgroupBarrier();
    }

    let r0 = row0 + lid.y * 4u;
    let c0 = col0 + lid.x * 4u;
    store_row(r0, c0, acc0);
    store_row(r0 + 1u, c0, acc1);
    store_row(r0 + 2u, c0, acc2);
    store_row(r0 + 3u, c0, acc3);
}
