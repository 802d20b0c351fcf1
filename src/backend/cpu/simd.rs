//! Plain loops at the widest vector width the CPU has.
//!
//! The backend's loops are ordinary Rust over slices, written so that the compiler can vectorise
//! them (independent lanes, no early exits). A default x86-64 build may only use SSE2, so
//! [`multiversion!`] compiles a function's body again with AVX-512 and with AVX2 + FMA enabled, and
//! runs the widest copy the CPU supports. The choice does not change results: Rust never fuses a
//! multiply and an add, or reorders float sums, on its own, so every copy rounds the same
//! operations in the same order. (Matrix products go through `gemm`, which picks its own kernels
//! the same way.) On AArch64 there is one copy, the baseline: NEON is part of that target, so
//! the compiler vectorises the loops with it, 4 lanes wide (`tests/aarch64.rs` runs the CPU suites
//! there under qemu).

use std::sync::OnceLock;

/// The instruction sets [`multiversion!`] compiles for, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Level {
    /// The target the crate is built for.
    Baseline,
    /// x86-64-v3: AVX2 and FMA.
    Avx2,
    /// x86-64-v4: AVX-512 (F, BW, DQ, VL) with AVX2 and FMA.
    Avx512,
}

impl Level {
    /// The name `DUETHOI_CPU_SIMD` takes for this level.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Level::Baseline => "baseline",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }
}

/// The widest [`Level`] this CPU supports, capped by the environment variable
/// `DUETHOI_CPU_SIMD` (`avx512`, `avx2` or `baseline`) for debugging and for measuring the
/// narrower copies. Decided once per process.
#[inline]
pub(crate) fn level() -> Level {
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let cap = match std::env::var("DUETHOI_CPU_SIMD").as_deref() {
            Err(_) | Ok("avx512") => Level::Avx512,
            Ok("avx2") => Level::Avx2,
            Ok("baseline") => Level::Baseline,
            Ok(other) => {
                eprintln!("duethoi: DUETHOI_CPU_SIMD={other:?} is not avx512, avx2 or baseline; ignored");
                Level::Avx512
            }
        };
        detected_level().min(cap)
    })
}

/// The widest [`Level`] the CPU reports.
fn detected_level() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        let avx2 = has!("avx2") && has!("fma") && has!("bmi1") && has!("bmi2") && has!("lzcnt");
        if avx2 && has!("avx512f") && has!("avx512bw") && has!("avx512dq") && has!("avx512vl") {
            return Level::Avx512;
        }
        if avx2 {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// Defines functions whose body is compiled once per [`Level`] and that run the copy for
/// [`level()`]. The body is inlined into each copy, together with anything it calls that is
/// `#[inline(always)]` (the shared math in `backend/ops/unary.rs` is), so mark helpers that way.
macro_rules! multiversion {
    ($(
        $(#[$meta:meta])*
        $vis:vis fn $name:ident $(<$($lt:lifetime),+>)? ($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)?
        $body:block
    )*) => {$(
        $(#[$meta])*
        $vis fn $name $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? $body

            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma,bmi1,bmi2,lzcnt")]
                fn avx512 $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt")]
                fn avx2 $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                match $crate::backend::cpu::simd::level() {
                    // SAFETY: `level()` reported every feature this copy is compiled for.
                    $crate::backend::cpu::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    $crate::backend::cpu::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::backend::cpu::simd::Level::Baseline => {}
                }
            }
            body($($arg),*)
        }
    )*};
}
pub(crate) use multiversion;

/// Lanes of the partial sums in [`sum`], [`sum_by`], [`dot`] and [`weighted_row_sum`]: one
/// AVX-512 register, two AVX2 ones.
const LANES: usize = 16;

/// Sum of `f(x)` over `v`, in [`LANES`] independent partial sums (one running sum would serialise
/// on the order of float additions and could not be vectorised).
#[inline(always)]
pub(crate) fn sum_by(v: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let (chunks, tail) = v.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for c in chunks {
        for i in 0..LANES {
            acc[i] += f(c[i]);
        }
    }
    reduce_lanes(acc) + tail.iter().map(|&x| f(x)).sum::<f32>()
}

/// Sum of `v` (see [`sum_by`]).
#[inline(always)]
pub(crate) fn sum(v: &[f32]) -> f32 {
    sum_by(v, |x| x)
}

/// Dot product of `a` and `b`, which have the same length, in [`LANES`] partial sums.
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let ((ca, ta), (cb, tb)) = (a.as_chunks::<LANES>(), b.as_chunks::<LANES>());
    let mut acc = [0.0f32; LANES];
    for (x, y) in ca.iter().zip(cb) {
        for i in 0..LANES {
            acc[i] += x[i] * y[i];
        }
    }
    reduce_lanes(acc) + ta.iter().zip(tb).map(|(x, y)| x * y).sum::<f32>()
}

/// `out[e] = Σ_r weights[r] · row(r)[e]`, a weighted sum of rows at least `out.len()` long,
/// vectorised along the rows. Each group of [`LANES`] outputs stays in registers while it sums
/// over all rows, in [`CHAINS`] interleaved partial sums so that the additions do not wait on
/// each other's latency.
#[inline(always)]
pub(crate) fn weighted_row_sum<'a>(out: &mut [f32], weights: &[f32], row: impl Fn(usize) -> &'a [f32]) {
    let (groups, rest) = weights.as_chunks::<CHAINS>();
    let (blocks, tail) = out.as_chunks_mut::<LANES>();
    for (b, out) in blocks.iter_mut().enumerate() {
        let lanes =
            |r: usize| -> &[f32; LANES] { row(r)[b * LANES..][..LANES].try_into().expect("LANES long") };
        let (mut a0, mut a1, mut a2, mut a3) =
            ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        for (g, w) in groups.iter().enumerate() {
            let r = g * CHAINS;
            let (x0, x1, x2, x3) = (lanes(r), lanes(r + 1), lanes(r + 2), lanes(r + 3));
            for i in 0..LANES {
                a0[i] += w[0] * x0[i];
                a1[i] += w[1] * x1[i];
                a2[i] += w[2] * x2[i];
                a3[i] += w[3] * x3[i];
            }
        }
        // The leftover rows go to the first chain.
        for (r, &w) in (groups.len() * CHAINS..).zip(rest) {
            let x = lanes(r);
            for i in 0..LANES {
                a0[i] += w * x[i];
            }
        }
        for i in 0..LANES {
            out[i] = (a0[i] + a1[i]) + (a2[i] + a3[i]);
        }
    }
    let done = blocks.len() * LANES;
    for (e, o) in (done..).zip(tail) {
        *o = weights.iter().enumerate().map(|(r, &w)| w * row(r)[e]).sum();
    }
}

/// Independent partial sums per group of lanes in [`weighted_row_sum`] (its four accumulators):
/// enough to hide an addition's latency of about four cycles at one multiply-add per cycle.
const CHAINS: usize = 4;

/// Largest element of `v` (−∞ for an empty slice; NaNs are ignored, as by `f32::max`).
#[inline(always)]
pub(crate) fn max(v: &[f32]) -> f32 {
    let (chunks, tail) = v.as_chunks::<LANES>();
    let mut acc = [f32::NEG_INFINITY; LANES];
    for c in chunks {
        for i in 0..LANES {
            acc[i] = acc[i].max(c[i]);
        }
    }
    acc.iter().chain(tail).copied().fold(f32::NEG_INFINITY, f32::max)
}

/// Sum of the lanes by halving (a tree the compiler turns into a few shuffles, where a running
/// sum over the lanes would take one scalar add each).
#[inline(always)]
fn reduce_lanes(mut acc: [f32; LANES]) -> f32 {
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            acc[i] += acc[i + width];
        }
        width /= 2;
    }
    acc[0]
}
