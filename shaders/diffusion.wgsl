// One reverse-diffusion step for an x0-predicting model (DDPM or DDIM; see src/diffusion):
//   x_prev[i] = a·x0[i] + b·x_t[i] + σ·z[i],  [a, b, σ, _] = coefficients[step],
// with z[i] the Philox normal of (seed, stream = step, element i). Composed after rng.wgsl.

struct StepParams {
    n: u32,
    step: u32,
    seed_lo: u32,
    seed_hi: u32,
}

@group(0) @binding(0) var<storage, read> x_t: array<f32>;
@group(0) @binding(1) var<storage, read> x0: array<f32>;
@group(0) @binding(2) var<storage, read> coefficients: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> x_prev: array<f32>;
@group(0) @binding(4) var<uniform> step_params: StepParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn diffusion_step(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= step_params.n) {
        return;
    }
    let c = coefficients[step_params.step];
    var noise = 0.0;
    if (c.z != 0.0) {
        let seed = vec2<u32>(step_params.seed_lo, step_params.seed_hi);
        noise = c.z * philox_normal(i, vec2<u32>(step_params.step, 0u), seed);
    }
    x_prev[i] = c.x * x0[i] + c.y * x_t[i] + noise;
}
