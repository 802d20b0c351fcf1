//! Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11), keyed by a 64-bit seed, with
//! a 128-bit counter made of a 64-bit element index and a 64-bit stream (for diffusion: the step).
//! Any element can be drawn on its own, so the CPU and the GPU kernel (`shaders/rng.wgsl`) produce the
//! same numbers with no shared state.

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// Philox4x32 with 10 rounds: four 32-bit outputs for one counter and key.
pub fn philox4x32_10(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let (mut c, mut k) = (counter, key);
    for round in 0..10 {
        if round > 0 {
            k = [k[0].wrapping_add(W0), k[1].wrapping_add(W1)];
        }
        let p0 = u64::from(M0) * u64::from(c[0]);
        let p1 = u64::from(M1) * u64::from(c[2]);
        let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
        let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
        c = [hi1 ^ c[1] ^ k[0], lo1, hi0 ^ c[3] ^ k[1], lo0];
    }
    c
}

/// The Philox counter and key of element `index` of stream `stream` under `seed`.
fn counter_key(seed: u64, stream: u64, index: u64) -> ([u32; 4], [u32; 2]) {
    (
        [index as u32, (index >> 32) as u32, stream as u32, (stream >> 32) as u32],
        [seed as u32, (seed >> 32) as u32],
    )
}

/// A uniform sample in `[0, 1)` with 24 random bits (element `index` of `stream` under `seed`).
pub fn uniform(seed: u64, stream: u64, index: u64) -> f32 {
    let (c, k) = counter_key(seed, stream, index);
    (philox4x32_10(c, k)[0] >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A standard normal sample (Box–Muller on the first two Philox outputs, in `f32` as on the GPU).
pub fn normal(seed: u64, stream: u64, index: u64) -> f32 {
    let (c, k) = counter_key(seed, stream, index);
    let r = philox4x32_10(c, k);
    let u1 = ((r[0] >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
    let u2 = (r[1] >> 8) as f32 * (1.0 / 16_777_216.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known-answer vectors of Philox4x32-10 from the Random123 distribution (`kat_vectors`).
    #[test]
    fn philox_known_answers() {
        assert_eq!(philox4x32_10([0; 4], [0; 2]), [0x6627_e8d5, 0xe169_c58d, 0xbc57_ac4c, 0x9b00_dbd8]);
        assert_eq!(
            philox4x32_10([u32::MAX; 4], [u32::MAX; 2]),
            [0x408f_276d, 0x41c8_3b0e, 0xa20b_c7c6, 0x6d54_51fd]
        );
        assert_eq!(
            philox4x32_10([0x243f_6a88, 0x85a3_08d3, 0x1319_8a2e, 0x0370_7344], [0xa409_3822, 0x299f_31d0]),
            [0xd16c_fe09, 0x94fd_cceb, 0x5001_e420, 0x2412_6ea1]
        );
    }

    #[test]
    fn normal_has_unit_moments_and_streams_differ() {
        let n = 200_000u64;
        let xs: Vec<f64> = (0..n).map(|i| f64::from(normal(7, 3, i))).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors at n = 2e5: mean 0.0022, variance 0.0032; bounds are about 5 of them.
        assert!(mean.abs() < 0.012, "mean {mean}");
        assert!((var - 1.0).abs() < 0.016, "variance {var}");
        assert!(xs.iter().all(|x| x.is_finite()));
        assert_ne!(normal(7, 3, 0), normal(7, 4, 0));
        assert_ne!(normal(7, 3, 0), normal(8, 3, 0));
        assert_eq!(normal(7, 3, 11), normal(7, 3, 11));
    }

    #[test]
    fn uniform_stays_in_unit_interval() {
        for i in 0..10_000 {
            let u = uniform(1, 2, i);
            assert!((0.0..1.0).contains(&u));
        }
    }
}
