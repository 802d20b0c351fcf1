//! The CPU backend against independent, naive f64 formulas (the GPU parity tests compare against
//! the CPU backend, so the CPU backend itself must be right), plus the shape errors every op
//! returns instead of panicking.

mod common;

use common::{assert_close, rand_mask, rand_tensor};
use duethoi::{Activation, AttentionAxis, Backend, BinaryOp, CpuBackend, Error, HostTensor};

fn cpu() -> CpuBackend {
    CpuBackend::new()
}

fn run1(t: duethoi::Result<duethoi::CpuTensor>) -> HostTensor {
    cpu().to_host(&t.unwrap()).unwrap()
}

fn up(t: &HostTensor) -> duethoi::CpuTensor {
    cpu().upload(t).unwrap()
}

#[test]
fn linear_equals_the_triple_loop() {
    // f64 reference; the f32 GEMM differs by summation-order rounding, ~sqrt(K)·eps.
    for &(rows, inp, out) in &[(1, 1, 1), (5, 3, 7), (70, 130, 65), (300, 256, 96)] {
        let x = rand_tensor(&[rows, inp], 1, 1.0);
        let w = rand_tensor(&[out, inp], 2, 1.0);
        let b = rand_tensor(&[out], 3, 1.0);
        for act in [Activation::None, Activation::Gelu, Activation::Silu] {
            let got = run1(cpu().linear(&up(&x), &up(&w), Some(&up(&b)), act));
            let mut want = vec![0.0f32; rows * out];
            for r in 0..rows {
                for o in 0..out {
                    let mut s = f64::from(b.data()[o]);
                    for i in 0..inp {
                        s += f64::from(x.data()[r * inp + i]) * f64::from(w.data()[o * inp + i]);
                    }
                    want[r * out + o] = match act {
                        Activation::None => s as f32,
                        Activation::Gelu => duethoi::backend::gelu(s as f32),
                        Activation::Silu => (s / (1.0 + (-s).exp())) as f32,
                    };
                }
            }
            let want = HostTensor::new(&[rows, out], want).unwrap();
            assert_close(
                &format!("linear {rows}x{inp}x{out} {act:?}"),
                &got,
                &want,
                1e-5 * (inp as f32).sqrt(),
                1e-5,
            );
        }
    }
}

#[test]
fn gelu_erf_matches_known_values() {
    // GELU(x) = x·Φ(x); values of Φ from tables (to 1e-7).
    for (x, phi) in [
        (0.0f32, 0.5f64),
        (1.0, 0.841_344_75),
        (-1.0, 0.158_655_25),
        (2.5, 0.993_790_33),
        (-3.0, 0.001_349_90),
    ] {
        let want = f64::from(x) * phi;
        assert!((f64::from(duethoi::backend::gelu(x)) - want).abs() < 3e-7, "gelu({x})");
    }
    for (x, want) in [(0.5f32, 0.520_499_88f64), (-2.0, -0.995_322_27), (0.0, 0.0)] {
        assert!((f64::from(duethoi::backend::erf(x)) - want).abs() < 2e-7, "erf({x})");
    }
}

/// `erf(x)` in f64 from its Maclaurin series, to about 1e-11 for |x| ≤ 4; ±1 beyond (1.6e-8 off).
fn erf_series(x: f64) -> f64 {
    if x.abs() > 4.0 {
        return x.signum();
    }
    let (mut term, mut sum) = (x, x);
    for n in 1..200 {
        term *= -x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}

#[test]
fn erf_and_gelu_stay_within_their_stated_error_over_the_line() {
    // docs: erf within 4.5e-7 everywhere, so GELU within 0.5·|x|·4.5e-7 plus rounding.
    let (mut worst_erf, mut worst_gelu) = (0.0f64, 0.0f64);
    for i in -12_000..=12_000 {
        let x = i as f32 * 5e-4;
        let want = erf_series(f64::from(x));
        let got = f64::from(duethoi::backend::erf(x));
        assert!(got.abs() <= 1.0, "erf({x}) = {got}");
        worst_erf = worst_erf.max((got - want).abs());
        let gelu_want =
            0.5 * f64::from(x) * (1.0 + erf_series(f64::from(x) * std::f64::consts::FRAC_1_SQRT_2));
        let err = (f64::from(duethoi::backend::gelu(x)) - gelu_want).abs();
        worst_gelu =
            worst_gelu.max(err / (0.5 * f64::from(x.abs()) * 4.5e-7 + 1e-6 * gelu_want.abs() + 1e-9));
    }
    assert!(worst_erf < 4.5e-7, "erf off by {worst_erf}");
    assert!(worst_gelu < 1.0, "gelu off by {worst_gelu} of its bound");
    assert!(duethoi::backend::erf(f32::NAN).is_nan() && duethoi::backend::gelu(f32::NAN).is_nan());
}

#[test]
fn layer_norm_and_modulation_follow_their_formulas() {
    let x = rand_tensor(&[2, 3, 4, 10], 5, 3.0);
    let shift = rand_tensor(&[2, 3, 10], 6, 1.0);
    let scale = rand_tensor(&[2, 3, 10], 7, 1.0);
    let gamma = rand_tensor(&[10], 8, 1.0);
    let beta = rand_tensor(&[10], 9, 1.0);
    let eps = 1e-5f64;
    let norm = |row: &[f32]| -> Vec<f64> {
        let n = row.len() as f64;
        let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = row.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n;
        row.iter().map(|&v| (f64::from(v) - mean) / (var + eps).sqrt()).collect()
    };
    let ln = run1(cpu().layer_norm(&up(&x), Some(&up(&gamma)), Some(&up(&beta)), eps as f32));
    let lnm = run1(cpu().layer_norm_modulate(&up(&x), &up(&shift), &up(&scale), eps as f32));
    let m = run1(cpu().modulate(&up(&x), &up(&shift), &up(&scale)));
    let gr = run1(cpu().gated_residual(&up(&x), &up(&shift), &up(&lnm)));
    for row in 0..24 {
        let frame = row / 4; // modulation row: one per (batch, frame), shared by its 4 slots
        let xr = &x.data()[row * 10..row * 10 + 10];
        let nr = norm(xr);
        for j in 0..10 {
            let (sh, sc) = (f64::from(shift.data()[frame * 10 + j]), f64::from(scale.data()[frame * 10 + j]));
            let i = row * 10 + j;
            let close = |got: f32, want: f64| (f64::from(got) - want).abs() < 1e-5 * (1.0 + want.abs());
            assert!(close(ln.data()[i], nr[j] * f64::from(gamma.data()[j]) + f64::from(beta.data()[j])));
            assert!(close(lnm.data()[i], nr[j] * (1.0 + sc) + sh));
            assert!(close(m.data()[i], f64::from(xr[j]) * (1.0 + sc) + sh));
            assert!(close(gr.data()[i], f64::from(xr[j]) + sh * f64::from(lnm.data()[i])));
        }
    }
}

/// Naive attention: for every (sequence, head, query), explicit scores, softmax and sum, with
/// the grid's index arithmetic written out per axis.
fn naive_attention(
    q: &HostTensor,
    k: &HostTensor,
    v: &HostTensor,
    heads: usize,
    axis: AttentionAxis,
    mask: &HostTensor,
) -> HostTensor {
    let s4 = q.shape();
    let (b, n, s, d) = (s4[0], s4[1], s4[2], s4[3]);
    let hd = d / heads;
    let mut out = vec![0.0f32; q.numel()];
    // Token lists of every sequence.
    let mut seqs: Vec<Vec<usize>> = Vec::new();
    for bi in 0..b {
        match axis {
            AttentionAxis::Slot => {
                (0..n).for_each(|ni| seqs.push((0..s).map(|si| (bi * n + ni) * s + si).collect()))
            }
            AttentionAxis::Temporal => {
                (0..s).for_each(|si| seqs.push((0..n).map(|ni| (bi * n + ni) * s + si).collect()))
            }
            AttentionAxis::Full => seqs.push((0..n * s).map(|t| bi * n * s + t).collect()),
        }
    }
    for toks in &seqs {
        for h in 0..heads {
            for &qt in toks {
                let keys: Vec<usize> = toks.iter().copied().filter(|&t| mask.data()[t] != 0.0).collect();
                if keys.is_empty() {
                    continue;
                }
                let scores: Vec<f64> = keys
                    .iter()
                    .map(|&kt| {
                        (0..hd)
                            .map(|e| {
                                f64::from(q.data()[qt * d + h * hd + e])
                                    * f64::from(k.data()[kt * d + h * hd + e])
                            })
                            .sum::<f64>()
                            / (hd as f64).sqrt()
                    })
                    .collect();
                let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let denom: f64 = scores.iter().map(|s| (s - max).exp()).sum();
                for e in 0..hd {
                    let o: f64 = keys
                        .iter()
                        .zip(&scores)
                        .map(|(&kt, s)| (s - max).exp() / denom * f64::from(v.data()[kt * d + h * hd + e]))
                        .sum();
                    out[qt * d + h * hd + e] = o as f32;
                }
            }
        }
    }
    HostTensor::new(s4, out).unwrap()
}

#[test]
fn attention_equals_the_naive_formula_on_every_axis() {
    // 14 frames: fewer than the 16 short sequences the CPU attends at once.
    attention_matches_the_naive_formula([2, 7, 5, 12]);
    // 70 frames: four full sets of 16 and a part.
    attention_matches_the_naive_formula([2, 35, 5, 12]);
}

fn attention_matches_the_naive_formula(shape: [usize; 4]) {
    let q = rand_tensor(&shape, 11, 1.0);
    let k = rand_tensor(&shape, 12, 1.0);
    let v = rand_tensor(&shape, 13, 1.0);
    let mask = rand_mask(&shape[..3], 14, 0.4);
    let ones = HostTensor::full(&shape[..3], 1.0);
    for axis in [AttentionAxis::Slot, AttentionAxis::Temporal, AttentionAxis::Full] {
        for heads in [1, 3] {
            let got = run1(cpu().attention(&up(&q), &up(&k), &up(&v), heads, axis, Some(&up(&mask))));
            assert_close(
                &format!("{axis:?} h={heads} masked"),
                &got,
                &naive_attention(&q, &k, &v, heads, axis, &mask),
                1e-6,
                1e-5,
            );
            let got = run1(cpu().attention(&up(&q), &up(&k), &up(&v), heads, axis, None));
            assert_close(
                &format!("{axis:?} h={heads}"),
                &got,
                &naive_attention(&q, &k, &v, heads, axis, &ones),
                1e-6,
                1e-5,
            );
        }
    }
}

#[test]
fn softmax_concat_split_broadcast_sinusoidal_randn() {
    let x = rand_tensor(&[3, 9], 20, 5.0);
    let sm = run1(cpu().softmax(&up(&x)));
    for r in 0..3 {
        let row = &sm.data()[r * 9..r * 9 + 9];
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let xr = &x.data()[r * 9..r * 9 + 9];
        // Ratios of probabilities are exponentials of logit differences.
        assert!(((row[1] / row[0]).ln() - (xr[1] - xr[0])).abs() < 1e-4);
    }

    let a = HostTensor::new(&[2, 2], vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    let b = HostTensor::new(&[2, 1], vec![5.0, 6.0]).unwrap();
    let cat = run1(cpu().concat(&[&up(&a), &up(&b)]));
    assert_eq!(cat.data(), &[1.0, 2.0, 5.0, 3.0, 4.0, 6.0]);
    let parts = cpu().split(&up(&cat), &[1, 2]).unwrap();
    assert_eq!(cpu().to_host(&parts[0]).unwrap().data(), &[1.0, 3.0]);
    assert_eq!(cpu().to_host(&parts[1]).unwrap().data(), &[2.0, 5.0, 4.0, 6.0]);

    let row = HostTensor::new(&[3], vec![10.0, 20.0, 30.0]).unwrap();
    let col = HostTensor::new(&[2, 1], vec![1.0, 2.0]).unwrap();
    assert_eq!(run1(cpu().add(&up(&col), &up(&row))).data(), &[11.0, 21.0, 31.0, 12.0, 22.0, 32.0]);
    assert_eq!(
        run1(cpu().binary(BinaryOp::Sub, &up(&row), &up(&col))).data(),
        &[9.0, 19.0, 29.0, 8.0, 18.0, 28.0]
    );
    assert_eq!(run1(cpu().mul(&up(&col), &up(&row))).shape(), &[2, 3]);

    let pos = HostTensor::new(&[2], vec![0.0, 3.0]).unwrap();
    let emb = run1(cpu().sinusoidal(&up(&pos), 5, 10_000.0));
    // half = 2: frequencies 1 and 10000^(-1/2) = 0.01; odd dim pads a zero column.
    let want = [1.0, 1.0, 0.0, 0.0, 0.0, 3f32.cos(), 0.03f32.cos(), 3f32.sin(), 0.03f32.sin(), 0.0];
    for (g, w) in emb.data().iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{:?}", emb.data());
    }

    let r = run1(cpu().randn(&[4, 5], 9, 2));
    for (i, v) in r.data().iter().enumerate() {
        assert_eq!(*v, duethoi::rng::normal(9, 2, i as u64));
    }
}

#[test]
fn ops_reject_mismatched_shapes_with_errors() {
    let c = cpu();
    let t = |s: &[usize]| up(&HostTensor::zeros(s));
    let shape_err = |r: duethoi::Result<duethoi::CpuTensor>| {
        matches!(r, Err(Error::Shape { .. }) | Err(Error::InvalidArgument { .. }))
    };
    assert!(shape_err(c.linear(&t(&[3, 4]), &t(&[5, 3]), None, Activation::None)));
    assert!(shape_err(c.linear(&t(&[3, 4]), &t(&[5, 4]), Some(&t(&[4])), Activation::None)));
    assert!(shape_err(c.linear(&t(&[]), &t(&[5, 4]), None, Activation::None)));
    assert!(shape_err(c.layer_norm(&t(&[3, 4]), Some(&t(&[3])), None, 1e-5)));
    assert!(shape_err(c.modulate(&t(&[2, 3, 4]), &t(&[3, 4]), &t(&[3, 4]))));
    assert!(shape_err(c.modulate(&t(&[2, 3, 4]), &t(&[2, 4]), &t(&[2, 3, 4]))));
    assert!(shape_err(c.gated_residual(&t(&[2, 3, 4]), &t(&[2, 4]), &t(&[2, 3, 5]))));
    assert!(shape_err(c.attention(
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        3,
        AttentionAxis::Slot,
        None
    )));
    assert!(shape_err(c.attention(
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        0,
        AttentionAxis::Slot,
        None
    )));
    assert!(shape_err(c.attention(
        &t(&[2, 3, 8]),
        &t(&[2, 3, 8]),
        &t(&[2, 3, 8]),
        2,
        AttentionAxis::Slot,
        None
    )));
    assert!(shape_err(c.attention(
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        &t(&[1, 2, 3, 8]),
        2,
        AttentionAxis::Slot,
        Some(&t(&[1, 3, 2]))
    )));
    assert!(shape_err(c.add(&t(&[2, 3]), &t(&[4]))));
    assert!(shape_err(c.concat(&[&t(&[2, 3]), &t(&[3, 3])])));
    assert!(shape_err(c.concat(&[])));
    assert!(c.split(&t(&[2, 6]), &[2, 3]).is_err());
    assert!(shape_err(c.sinusoidal(&t(&[2, 1]), 8, 1e4)));
    assert!(shape_err(c.sinusoidal(&t(&[2]), 1, 1e4)));
    assert!(c.reshape(&t(&[2, 6]), &[5, 2]).is_err());
    // The message names the op and both shapes.
    let msg = c.linear(&t(&[3, 4]), &t(&[5, 3]), None, Activation::None).unwrap_err().to_string();
    assert!(msg.contains("linear") && msg.contains("[5, 3]"), "{msg}");
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();

#[test]
fn split_pieces_are_views_that_every_op_reads_as_it_would_their_copies() {
    // A fused projection's output, split the way the models split it: q, k, v of attention
    // and adaLN's (shift, scale, gate). The pieces are views of the parent's storage; each op
    // that reads a view in place must give what it gives for the piece copied out.
    let b = cpu();
    let (batch, frames, slots, d) = (2, 20, 5, 32);
    let fused = up(&rand_tensor(&[batch, frames, slots, 3 * d], 11, 1.0));
    let pieces = b.split(&fused, &[d, d, d]).unwrap();
    assert!(pieces.iter().all(|p| p.is_view()), "split copies its pieces");
    let copies: Vec<_> = pieces.iter().map(|p| up(&b.to_host(p).unwrap())).collect();
    assert!(copies.iter().all(|p| !p.is_view()));
    let close = |what: &str, got: duethoi::CpuTensor, want: duethoi::CpuTensor| {
        assert_close(what, &b.to_host(&got).unwrap(), &b.to_host(&want).unwrap(), 1e-6, 1e-6)
    };
    let mask = up(&rand_mask(&[batch, frames, slots], 12, 0.3));
    for axis in [AttentionAxis::Slot, AttentionAxis::Temporal, AttentionAxis::Full] {
        for m in [None, Some(&mask)] {
            let what = format!("attention {axis:?} of views, masked: {}", m.is_some());
            let got = b.attention(&pieces[0], &pieces[1], &pieces[2], 4, axis, m).unwrap();
            close(&what, got, b.attention(&copies[0], &copies[1], &copies[2], 4, axis, m).unwrap());
        }
    }
    let w = up(&rand_tensor(&[24, d], 13, 1.0));
    let bias = up(&rand_tensor(&[24], 14, 1.0));
    let got = b.linear(&pieces[1], &w, Some(&bias), Activation::Gelu).unwrap();
    close("linear of a view", got, b.linear(&copies[1], &w, Some(&bias), Activation::Gelu).unwrap());

    // Per-frame modulations [batch, frames, d] cut from one [batch, frames, 3d] projection; a
    // view of a view (a piece of a piece) included.
    let x = up(&rand_tensor(&[batch, frames, slots, d], 15, 1.0));
    let y = up(&rand_tensor(&[batch, frames, slots, d], 16, 1.0));
    let ada = up(&rand_tensor(&[batch, frames, 4 * d], 17, 0.5));
    let halves = b.split(&ada, &[2 * d, 2 * d]).unwrap();
    let mut m = b.split(&halves[0], &[d, d]).unwrap();
    m.extend(b.split(&halves[1], &[d, d]).unwrap());
    let mc: Vec<_> = m.iter().map(|p| up(&b.to_host(p).unwrap())).collect();
    assert_eq!(&b.to_host(&m[2]).unwrap().data()[..d], &b.to_host(&ada).unwrap().data()[2 * d..3 * d]);
    close(
        "layer_norm_modulate of views",
        b.layer_norm_modulate(&x, &m[0], &m[1], 1e-6).unwrap(),
        b.layer_norm_modulate(&x, &mc[0], &mc[1], 1e-6).unwrap(),
    );
    close(
        "modulate of views",
        b.modulate(&x, &m[2], &m[3]).unwrap(),
        b.modulate(&x, &mc[2], &mc[3]).unwrap(),
    );
    close(
        "gated_residual of a view",
        b.gated_residual(&x, &m[3], &y).unwrap(),
        b.gated_residual(&x, &mc[3], &y).unwrap(),
    );
    close("concat of views", b.concat(&[&m[3], &m[0]]).unwrap(), b.concat(&[&mc[3], &mc[0]]).unwrap());
    // Any other op reads the view's elements row-major; a reshape keeps a view while the last
    // axis stays, and copies it out otherwise.
    close("add of views", b.add(&m[0], &m[1]).unwrap(), b.add(&mc[0], &mc[1]).unwrap());
    let rows = b.reshape(&m[1], &[batch * frames, d]).unwrap();
    assert!(rows.is_view());
    close("a view reshaped", rows, b.reshape(&mc[1], &[batch * frames, d]).unwrap());
    let flat = b.reshape(&m[1], &[batch * frames * d]).unwrap();
    assert!(!flat.is_view());
    close("a view flattened", flat, b.reshape(&mc[1], &[batch * frames * d]).unwrap());
}
