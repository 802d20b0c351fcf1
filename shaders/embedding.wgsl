// Sinusoidal embedding of positions (diffusion timesteps, frame indices):
// out[i, j] = cos(pos_i · f_j) for j < half, sin(pos_i · f_{j-half}) for half ≤ j < 2·half, and 0 in
// the last column when dim is odd; f_j = exp(-ln(max_period) · j / half).

struct SinusoidalParams {
    n: u32,
    dim: u32,
    half: u32,
    ln_max_period: f32,
}

@group(0) @binding(0) var<storage, read> positions: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<uniform> p: SinusoidalParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn sinusoidal(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let e = flat_index(wg, nwg, lid);
    if (e >= p.n * p.dim) {
        return;
    }
    let i = e / p.dim;
    let j = e % p.dim;
    var v = 0.0;
    if (j < 2u * p.half) {
        let k = j % p.half;
        let arg = positions[i] * exp(-p.ln_max_period * f32(k) / f32(p.half));
        v = select(sin(arg), cos(arg), j < p.half);
    }
    out[e] = v;
}
