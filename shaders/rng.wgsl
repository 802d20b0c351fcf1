// Counter-based Gaussian noise: Philox4x32-10 keyed by a 64-bit seed, counter (element index,
// 0, stream lo, stream hi), then Box–Muller on the first two outputs. Mirrors src/rng.rs exactly,
// so both backends draw the same numbers.

struct RngParams {
    n: u32,
    seed_lo: u32,
    seed_hi: u32,
    stream_lo: u32,
    stream_hi: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read_write> out: array<f32>;
@group(0) @binding(1) var<uniform> p: RngParams;

// (high, low) 32-bit halves of the 64-bit product a·b, from 16-bit limbs (WGSL has no u64).
fn mul_hi_lo(a: u32, b: u32) -> vec2<u32> {
    let a_lo = a & 0xffffu;
    let a_hi = a >> 16u;
    let b_lo = b & 0xffffu;
    let b_hi = b >> 16u;
    let ll = a_lo * b_lo;
    let hl = a_hi * b_lo;
    let lh = a_lo * b_hi;
    let hh = a_hi * b_hi;
    let cross = (ll >> 16u) + (hl & 0xffffu) + lh;
    let hi = hh + (hl >> 16u) + (cross >> 16u);
    let lo = (cross << 16u) | (ll & 0xffffu);
    return vec2<u32>(hi, lo);
}

fn philox4x32_10(counter: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    var c = counter;
    var k = key;
    for (var round = 0u; round < 10u; round++) {
        if (round > 0u) {
            k = k + vec2<u32>(0x9E3779B9u, 0xBB67AE85u);
        }
        let p0 = mul_hi_lo(0xD2511F53u, c.x);
        let p1 = mul_hi_lo(0xCD9E8D57u, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k.x, p1.y, p0.x ^ c.w ^ k.y, p0.y);
    }
    return c;
}

// Standard normal sample of element `index` of stream (lo, hi) under seed (lo, hi).
fn philox_normal(index: u32, stream: vec2<u32>, seed: vec2<u32>) -> f32 {
    let r = philox4x32_10(vec4<u32>(index, 0u, stream.x, stream.y), seed);
    let u1 = f32((r.x >> 8u) + 1u) * (1.0 / 16777216.0);
    let u2 = f32(r.y >> 8u) * (1.0 / 16777216.0);
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn randn(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= p.n) {
        return;
    }
    out[i] = philox_normal(i, vec2<u32>(p.stream_lo, p.stream_hi), vec2<u32>(p.seed_lo, p.seed_hi));
}
