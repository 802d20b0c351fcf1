//! The few numerical routines the rig generator needs, written with IEEE basic operations and
//! `sqrt` only (all correctly rounded), in `f64` and in a fixed order, so the generated file is
//! the same bytes on every platform: no `sin`/`cos` from the platform's libm (whose last bit
//! differs between libraries), no SIMD reductions, no threads.

/// `(sin x, cos x)` for `x` in radians, within 1e-15 for `|x| ≤ 2π` (the generator's angles).
/// Reduces to `|r| ≤ π/4` by quadrants of π/2 and sums the Taylor series to degree 17/18, whose
/// truncation error there is below 1e-17.
pub(super) fn sin_cos(x: f64) -> (f64, f64) {
    let quadrant = (x / std::f64::consts::FRAC_PI_2).round();
    let r = x - quadrant * std::f64::consts::FRAC_PI_2;
    let r2 = r * r;
    let (mut sin, mut cos) = (0.0, 0.0);
    // Horner from the highest term: sin r = r Σ (−r²)^k/(2k+1)!, cos r = Σ (−r²)^k/(2k)!.
    for k in (0..=8).rev() {
        let k = k as f64;
        sin = 1.0 - sin * r2 / ((2.0 * k + 2.0) * (2.0 * k + 3.0));
        cos = 1.0 - cos * r2 / ((2.0 * k + 1.0) * (2.0 * k + 2.0));
    }
    let sin = sin * r;
    match (quadrant as i64).rem_euclid(4) {
        0 => (sin, cos),
        1 => (cos, -sin),
        2 => (-sin, -cos),
        _ => (-cos, sin),
    }
}

/// The degrees-to-radians factor, spelled out so no conversion routine is involved.
pub(super) fn radians(degrees: f64) -> f64 {
    degrees * (std::f64::consts::PI / 180.0)
}

/// `3t² − 2t³` of `t` clamped to `[0, 1]`: 0 below, 1 above, a C¹ ramp between.
pub(super) fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A ramp from 0 at `from` to 1 at `to` ([`smoothstep`] of the fraction).
pub(super) fn ramp(x: f64, from: f64, to: f64) -> f64 {
    smoothstep((x - from) / (to - from))
}

/// Solves `a · x = b` for a square `a: [n, n]` (row-major) and `b: [n, m]` (row-major, `m`
/// right-hand sides) by Gaussian elimination with partial pivoting; returns `x: [n, m]`, or
/// `None` when `a` is singular to working precision.
pub(super) fn solve(mut a: Vec<f64>, mut b: Vec<f64>, n: usize, m: usize) -> Option<Vec<f64>> {
    let scale = a.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    for col in 0..n {
        let pivot = (col..n)
            .fold(col, |best, r| if a[r * n + col].abs() > a[best * n + col].abs() { r } else { best });
        let pivot_size = a[pivot * n + col].abs();
        if pivot_size.is_nan() || pivot_size <= 1e-12 * scale {
            return None;
        }
        for k in 0..n {
            a.swap(col * n + k, pivot * n + k);
        }
        for k in 0..m {
            b.swap(col * m + k, pivot * m + k);
        }
        for r in col + 1..n {
            let f = a[r * n + col] / a[col * n + col];
            for k in col..n {
                a[r * n + k] -= f * a[col * n + k];
            }
            for k in 0..m {
                b[r * m + k] -= f * b[col * m + k];
            }
        }
    }
    for col in (0..n).rev() {
        for k in 0..m {
            let tail: f64 = (col + 1..n).map(|c| a[col * n + c] * b[c * m + k]).sum();
            b[col * m + k] = (b[col * m + k] - tail) / a[col * n + col];
        }
    }
    Some(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_matches_the_library_to_rounding() {
        for i in -400..=400 {
            let x = i as f64 * (std::f64::consts::TAU / 400.0);
            let (s, c) = sin_cos(x);
            assert!((s - x.sin()).abs() < 1e-15 && (c - x.cos()).abs() < 1e-15, "x = {x}: {s} {c}");
        }
    }

    #[test]
    fn solve_inverts_a_well_posed_system_and_refuses_a_singular_one() {
        let a = vec![4.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 2.0];
        let x = [1.0, -2.0, 0.5];
        let b: Vec<f64> = (0..3).map(|r| (0..3).map(|c| a[r * 3 + c] * x[c]).sum()).collect();
        let got = solve(a, b, 3, 1).unwrap();
        assert!(got.iter().zip(x).all(|(g, w)| (g - w).abs() < 1e-14), "{got:?}");
        assert!(solve(vec![1.0, 2.0, 2.0, 4.0], vec![1.0, 1.0], 2, 1).is_none());
    }
}
