// Activation functions shared by kernels; the engine prepends this file to linear.wgsl and
// elementwise.wgsl. Codes: 0 identity, 1 GELU (erf form), 2 SiLU, 3 sigmoid, 4 exp, 5 sin,
// 6 cos.

// Numerical Recipes' erfc Chebyshev fit (|error| < 1.2e-7); the CPU backend uses the same.
fn erf_approx(v: f32) -> f32 {
    let z = abs(v);
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418
        + t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587
        + t * (-0.82215223 + t * 0.17087277))))))));
    let erfc = t * exp(poly);
    return select(erfc - 1.0, 1.0 - erfc, v >= 0.0);
}

fn activate(v: f32, act: u32) -> f32 {
    if (act == 1u) {
        return 0.5 * v * (1.0 + erf_approx(v * 0.70710678118654752));
    }
    if (act == 2u) {
        return v / (1.0 + exp(-v));
    }
    if (act == 3u) {
        return 1.0 / (1.0 + exp(-v));
    }
    if (act == 4u) {
        return exp(v);
    }
    if (act == 5u) {
        return sin(v);
    }
    if (act == 6u) {
        return cos(v);
    }
    return v;
}
