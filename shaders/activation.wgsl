// Activation functions shared by kernels; the engine prepends this file to linear.wgsl and
// elementwise.wgsl. Codes: 0 identity, 1 GELU (erf form), 2 SiLU, 3 sigmoid, 4 exp, 5 sin,
// 6 cos.

// Eigen's rational minimax fit of erf on [-4, 4] (|error| < 4.5e-7), clamped to +-1; the CPU
// backend uses the same (`erf` in src/backend/ops/unary.rs).
fn erf_approx(v: f32) -> f32 {
    let c = clamp(v, -4.0, 4.0);
    let c2 = c * c;
    var p = -2.7261424e-10;
    p = p * c2 + 2.7706815e-8;
    p = p * c2 - 2.101024e-6;
    p = p * c2 - 5.6925062e-5;
    p = p * c2 - 7.3499064e-4;
    p = p * c2 - 2.9546e-3;
    p = p * c2 - 1.6096033e-2;
    var q = -1.45660715e-5;
    q = q * c2 - 2.1337405e-4;
    q = q * c2 - 1.682827e-3;
    q = q * c2 - 7.3733293e-3;
    q = q * c2 - 1.4264739e-2;
    return clamp(c * p / q, -1.0, 1.0);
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
