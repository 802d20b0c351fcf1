//! Every op of the GPU backend against the CPU reference, over random shapes (including sizes that
//! are not multiples of any workgroup tile), masks and batches > 1. Runs on whatever adapter
//! `GpuBackend::headless` finds (Mesa's lavapipe in CI). Tolerances sit beside each test with the
//! reason for them.

mod common;

use common::{assert_close, gpu, rand_mask, rand_size, rand_tensor};
use duethoi::{Activation, AttentionAxis, Backend, BinaryOp, CpuBackend, HostTensor, Result};

/// One op evaluated on a backend: uploads the inputs, runs, downloads every output.
trait Case {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>>;
}

fn run_case<B: Backend, C: Case>(b: &B, case: &C, inputs: &[HostTensor]) -> Vec<HostTensor> {
    let xs: Vec<B::Tensor> = inputs.iter().map(|t| b.upload(t).unwrap()).collect();
    let outs = case.run(b, &xs).unwrap();
    outs.iter().map(|t| b.to_host(t).unwrap()).collect()
}

/// Runs `case` on both backends and checks every output within the tolerance.
fn parity<C: Case>(what: &str, case: &C, inputs: &[HostTensor], atol: f32, rtol: f32) {
    let Some(gpu) = gpu() else { return };
    let want = run_case(&CpuBackend::new(), case, inputs);
    let got = run_case(gpu, case, inputs);
    assert_eq!(want.len(), got.len());
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_close(&format!("{what} output {i}"), g, w, atol, rtol);
    }
}

struct Linear {
    bias: bool,
    act: Activation,
}

impl Case for Linear {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.linear(&x[0], &x[1], self.bias.then(|| &x[2]), self.act)?])
    }
}

#[test]
fn linear_matches_cpu_on_gpu() {
    // Matrix products of length-K dot products: the two backends sum in different orders, so
    // errors grow like sqrt(K)·eps·|x||w|; inputs are scaled so outputs are O(1) and 2e-5 covers
    // K up to 600 with margin.
    let mut shapes = vec![(1, 1, 1), (1, 17, 3), (7, 64, 64), (65, 128, 65), (130, 200, 384), (64, 512, 512)];
    for s in 0..6 {
        shapes.push((rand_size(100 + s, 1, 300), rand_size(200 + s, 1, 300), rand_size(300 + s, 1, 300)));
    }
    for (i, &(rows, inp, out)) in shapes.iter().enumerate() {
        let seed = i as u64 * 10;
        let x = rand_tensor(&[rows, inp], seed, 1.0);
        let w = rand_tensor(&[out, inp], seed + 1, 1.0 / (inp as f32).sqrt());
        let b = rand_tensor(&[out], seed + 2, 0.5);
        for (bias, act) in [(true, Activation::None), (false, Activation::Gelu), (true, Activation::Silu)] {
            parity(
                &format!("linear {rows}x{inp}->{out} bias={bias} {act:?}"),
                &Linear { bias, act },
                &[x.clone(), w.clone(), b.clone()],
                2e-5,
                1e-5,
            );
        }
    }
    // Leading batch axes fold into rows.
    let x = rand_tensor(&[2, 3, 5, 33], 7, 1.0);
    let w = rand_tensor(&[20, 33], 8, 0.2);
    parity("linear [2,3,5,33]", &Linear { bias: false, act: Activation::None }, &[x, w], 2e-5, 1e-5);
}

struct LayerNorm {
    affine: (bool, bool),
}

impl Case for LayerNorm {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let gamma = self.affine.0.then(|| &x[1]);
        let beta = self.affine.1.then(|| &x[2]);
        Ok(vec![b.layer_norm(&x[0], gamma, beta, 1e-5)?])
    }
}

#[test]
fn layer_norm_matches_cpu_on_gpu() {
    // Both accumulate moments in f32, the CPU in two passes of lane-parallel sums, the GPU in tree
    // reductions: outputs are O(1) and agree to ~1e-6; 1e-5 leaves room for dim up to 1000 and an
    // offset mean.
    for (i, &(rows, dim)) in [(1, 1), (3, 7), (10, 128), (33, 129), (5, 384), (2, 1000)].iter().enumerate() {
        let mut x = rand_tensor(&[rows, dim], i as u64, 2.0);
        x.data_mut().iter_mut().for_each(|v| *v += 3.0);
        let g = rand_tensor(&[dim], 50 + i as u64, 1.0);
        let b = rand_tensor(&[dim], 60 + i as u64, 1.0);
        for affine in [(false, false), (true, false), (true, true), (false, true)] {
            parity(
                &format!("layer_norm {rows}x{dim} {affine:?}"),
                &LayerNorm { affine },
                &[x.clone(), g.clone(), b.clone()],
                1e-5,
                1e-5,
            );
        }
    }
}

struct Modulation {
    kind: u8,
}

impl Case for Modulation {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![match self.kind {
            0 => b.modulate(&x[0], &x[1], &x[2])?,
            1 => b.layer_norm_modulate(&x[0], &x[1], &x[2], 1e-6)?,
            _ => b.gated_residual(&x[0], &x[1], &x[2])?,
        }])
    }
}

#[test]
fn adaln_modulate_and_gated_residual_match_cpu_on_gpu() {
    // Elementwise multiply-adds of O(1) values: agreement to float rounding; 1e-5 also covers the
    // fused layer norm (see layer_norm_matches_cpu_on_gpu).
    let cases: [(&[usize], &[usize]); 4] = [
        (&[2, 6, 5, 16], &[2, 6, 16]), // per-frame condition, broadcast over slots
        (&[2, 6, 5, 16], &[2, 16]),    // global condition, broadcast over frames and slots
        (&[3, 7, 33], &[3, 7, 33]),    // one row per row
        (&[1, 64, 5, 130], &[1, 64, 130]),
    ];
    for (i, (xs, ms)) in cases.iter().enumerate() {
        let seed = 1000 + i as u64 * 10;
        let x = rand_tensor(xs, seed, 1.5);
        let shift = rand_tensor(ms, seed + 1, 1.0);
        let scale = rand_tensor(ms, seed + 2, 1.0);
        let y = rand_tensor(xs, seed + 3, 1.0);
        parity(
            &format!("modulate {xs:?} by {ms:?}"),
            &Modulation { kind: 0 },
            &[x.clone(), shift.clone(), scale.clone()],
            1e-5,
            1e-5,
        );
        parity(
            &format!("layer_norm_modulate {xs:?}"),
            &Modulation { kind: 1 },
            &[x.clone(), shift.clone(), scale],
            1e-5,
            1e-5,
        );
        parity(&format!("gated_residual {xs:?}"), &Modulation { kind: 2 }, &[x, shift, y], 1e-5, 1e-5);
    }
}

struct Attention {
    heads: usize,
    axis: AttentionAxis,
    masked: bool,
}

impl Case for Attention {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let mask = self.masked.then(|| &x[3]);
        Ok(vec![b.attention(&x[0], &x[1], &x[2], self.heads, self.axis, mask)?])
    }
}

#[test]
fn attention_matches_cpu_on_gpu_along_every_axis() {
    // Online (GPU) vs two-pass (CPU) softmax and dot products of length head_dim ≤ 64 over O(1)
    // inputs: outputs are convex combinations of V rows and agree to ~1e-6; 2e-5 leaves margin.
    let grids: [([usize; 4], usize); 6] = [
        ([1, 1, 1, 4], 1),
        ([2, 6, 5, 16], 4),  // DualFormer-like: 5 slots
        ([3, 20, 5, 24], 3), // temporal length 20 > the small-kernel cut-off
        ([2, 70, 3, 32], 2), // temporal length 70: two query blocks, several key tiles
        ([1, 1, 37, 64], 2), // a text-encoder-like single row of 37 tokens, head_dim 32
        ([2, 9, 4, 128], 1), // head_dim 128 (the kernels' maximum)
    ];
    for (i, &(shape, heads)) in grids.iter().enumerate() {
        let seed = 2000 + i as u64 * 10;
        let q = rand_tensor(&shape, seed, 1.0);
        let k = rand_tensor(&shape, seed + 1, 1.0);
        let v = rand_tensor(&shape, seed + 2, 1.0);
        let mask = rand_mask(&shape[..3], seed + 3, 0.3);
        for axis in [AttentionAxis::Slot, AttentionAxis::Temporal, AttentionAxis::Full] {
            for masked in [false, true] {
                parity(
                    &format!("attention {shape:?} heads={heads} {axis:?} masked={masked}"),
                    &Attention { heads, axis, masked },
                    &[q.clone(), k.clone(), v.clone(), mask.clone()],
                    2e-5,
                    1e-5,
                );
            }
        }
    }
}

#[test]
fn attention_ignores_nan_in_masked_keys_and_zeroes_fully_masked_queries() {
    let Some(g) = gpu() else { return };
    let shape = [2, 4, 5, 8];
    let q = rand_tensor(&shape, 1, 1.0);
    let k = rand_tensor(&shape, 2, 1.0);
    let mut v = rand_tensor(&shape, 3, 1.0);
    // Slot 1 (an absent hand) is masked everywhere and holds NaN.
    let mut mask = HostTensor::full(&shape[..3], 1.0);
    for bn in 0..shape[0] * shape[1] {
        mask.data_mut()[bn * 5 + 1] = 0.0;
        for d in 0..8 {
            v.data_mut()[(bn * 5 + 1) * 8 + d] = f32::NAN;
        }
    }
    let mut k_nan = k.clone();
    for bn in 0..shape[0] * shape[1] {
        k_nan.data_mut()[(bn * 5 + 1) * 8] = f32::NAN;
    }
    for axis in [AttentionAxis::Slot, AttentionAxis::Full] {
        let case = Attention { heads: 2, axis, masked: true };
        let inputs = [q.clone(), k_nan.clone(), v.clone(), mask.clone()];
        let want = run_case(&CpuBackend::new(), &case, &inputs);
        let got = run_case(g, &case, &inputs);
        for out in [&want[0], &got[0]] {
            for bn in 0..shape[0] * shape[1] {
                for s in [0usize, 2, 3, 4] {
                    let row = &out.data()[(bn * 5 + s) * 8..(bn * 5 + s + 1) * 8];
                    assert!(row.iter().all(|x| x.is_finite()), "{axis:?}: NaN leaked from a masked key");
                }
            }
        }
        assert_close(&format!("masked NaN {axis:?}"), &got[0], &want[0], 2e-5, 1e-5);
    }
    // Temporal attention of the absent slot: every key masked, so its queries get zeros.
    let case = Attention { heads: 2, axis: AttentionAxis::Temporal, masked: true };
    let inputs = [q, k, v, mask];
    for out in [run_case(&CpuBackend::new(), &case, &inputs), run_case(g, &case, &inputs)] {
        for bn in 0..shape[0] * shape[1] {
            assert!(out[0].data()[(bn * 5 + 1) * 8..(bn * 5 + 2) * 8].iter().all(|&x| x == 0.0));
        }
    }
}

struct Unary(u8);

impl Case for Unary {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![match self.0 {
            0 => b.gelu(&x[0])?,
            1 => b.silu(&x[0])?,
            _ => b.softmax(&x[0])?,
        }])
    }
}

#[test]
fn softmax_gelu_silu_match_cpu_on_gpu() {
    // exp/erf polynomials evaluated in f32 on both sides; the CPU's polynomial exp and the device's
    // exp may each be an ulp or two off, so 1e-6 absolute plus 1e-5 relative.
    for (i, shape) in [vec![1], vec![7, 3], vec![5, 129], vec![3, 2, 1000], vec![70_001]].iter().enumerate() {
        let x = rand_tensor(shape, 3000 + i as u64, 6.0);
        for (k, name) in ["gelu", "silu", "softmax"].iter().enumerate() {
            parity(&format!("{name} {shape:?}"), &Unary(k as u8), &[x.clone()], 1e-6, 1e-5);
        }
    }
}

struct Binary(BinaryOp);

impl Case for Binary {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.binary(self.0, &x[0], &x[1])?])
    }
}

#[test]
fn broadcast_add_sub_mul_match_cpu_on_gpu() {
    // One rounding per element: exact agreement expected.
    let pairs: [(&[usize], &[usize]); 6] = [
        (&[4], &[4]),
        (&[2, 3, 5, 7], &[7]),
        (&[2, 3, 5, 7], &[3, 1, 7]),
        (&[2, 1, 5, 1], &[1, 6, 1, 4]),
        (&[64, 1, 128], &[5, 128]),
        (&[1], &[3, 300]),
    ];
    for (i, (a, b)) in pairs.iter().enumerate() {
        let x = rand_tensor(a, 4000 + i as u64, 2.0);
        let y = rand_tensor(b, 4100 + i as u64, 2.0);
        for op in [BinaryOp::Add, BinaryOp::Sub, BinaryOp::Mul] {
            parity(&format!("{op:?} {a:?} {b:?}"), &Binary(op), &[x.clone(), y.clone()], 0.0, 0.0);
        }
    }
}

struct ConcatSplit(Vec<usize>);

impl Case for ConcatSplit {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let refs: Vec<&B::Tensor> = x.iter().collect();
        let joined = b.concat(&refs)?;
        let mut outs = b.split(&joined, &self.0)?;
        outs.push(joined);
        Ok(outs)
    }
}

#[test]
fn concat_and_split_match_cpu_on_gpu() {
    // Pure copies: exact.
    for (i, (lead, widths)) in
        [(vec![3], vec![1, 2, 3]), (vec![2, 64, 5], vec![16, 16, 3, 3, 10]), (vec![1], vec![385])]
            .iter()
            .enumerate()
    {
        let parts: Vec<HostTensor> = widths
            .iter()
            .enumerate()
            .map(|(j, &w)| {
                let mut s = lead.clone();
                s.push(w);
                rand_tensor(&s, 5000 + (i * 10 + j) as u64, 1.0)
            })
            .collect();
        // Split into different widths than were joined, to cross part boundaries.
        let total: usize = widths.iter().sum();
        let resplit = vec![total / 3, total - total / 3];
        parity(&format!("concat/split {lead:?} {widths:?}"), &ConcatSplit(resplit), &parts, 0.0, 0.0);
    }
}

struct Sinusoidal(usize);

impl Case for Sinusoidal {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.sinusoidal(&x[0], self.0, 10_000.0)?])
    }
}

#[test]
fn sinusoidal_embedding_matches_cpu_on_gpu() {
    // Arguments reach ~1000 rad (timestep 999 at frequency 1); a one-ulp difference in the
    // device's exp moves such an argument by ~6e-5 rad, so the bound is 2e-4 absolute.
    let frames = HostTensor::new(&[64], (0..64).map(|i| i as f32).collect()).unwrap();
    let steps = HostTensor::new(&[5], vec![0.0, 1.0, 250.5, 999.0, 500.0]).unwrap();
    for dim in [2, 7, 128, 384] {
        parity(&format!("sinusoidal frames dim={dim}"), &Sinusoidal(dim), &[frames.clone()], 2e-4, 0.0);
        parity(&format!("sinusoidal steps dim={dim}"), &Sinusoidal(dim), &[steps.clone()], 2e-4, 0.0);
    }
}

struct Randn {
    shape: Vec<usize>,
    seed: u64,
    stream: u64,
}

impl Case for Randn {
    fn run<B: Backend>(&self, b: &B, _: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.randn(&self.shape, self.seed, self.stream)?])
    }
}

#[test]
fn randn_gives_the_same_numbers_on_gpu_and_cpu() {
    // Identical Philox integers; only the device's log/cos in Box–Muller differ by rounding, so
    // 1e-5 absolute and relative (a wrong integer would differ by O(1)).
    for (shape, seed, stream) in [(vec![1], 0, 0), (vec![3, 1000], 42, 7), (vec![70_000], u64::MAX, 1 << 40)]
    {
        parity(
            &format!("randn {shape:?} seed={seed} stream={stream}"),
            &Randn { shape, seed, stream },
            &[],
            1e-5,
            1e-5,
        );
    }
}

#[test]
fn nan_inputs_propagate_row_by_row() {
    // A NaN in one row of a row-wise op poisons that row only, on both backends.
    let Some(g) = gpu() else { return };
    let mut x = rand_tensor(&[4, 33], 9, 1.0);
    x.data_mut()[33 + 5] = f32::NAN;
    let w = rand_tensor(&[8, 33], 10, 0.2);
    for outs in [
        run_case(&CpuBackend::new(), &Linear { bias: false, act: Activation::None }, &[x.clone(), w.clone()]),
        run_case(g, &Linear { bias: false, act: Activation::None }, &[x.clone(), w.clone()]),
    ] {
        let y = &outs[0];
        assert!(y.data()[8..16].iter().all(|v| v.is_nan()));
        assert!(y.data()[..8].iter().chain(&y.data()[16..]).all(|v| v.is_finite()));
    }
    let ln = LayerNorm { affine: (false, false) };
    for outs in [run_case(&CpuBackend::new(), &ln, &[x.clone()]), run_case(g, &ln, &[x.clone()])] {
        let y = &outs[0];
        assert!(y.data()[33..66].iter().all(|v| v.is_nan()));
        assert!(y.data()[..33].iter().chain(&y.data()[66..]).all(|v| v.is_finite()));
    }
}

struct Ramp {
    shape: Vec<usize>,
    start: f32,
    step: f32,
}

impl Case for Ramp {
    fn run<B: Backend>(&self, b: &B, _: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let (n, shape) = (self.shape.iter().product(), &self.shape);
        Ok(vec![b.ramp(shape, self.start, self.step)?, b.full(shape, self.start)?, b.arange(n)?])
    }
}

#[test]
fn full_arange_and_ramps_are_made_on_the_device_as_on_the_cpu() {
    // Integers below 2^24 and constants are exact on both; a fractional ramp may round once.
    for (shape, start, step, atol) in [
        (vec![64], 0.0, 1.0, 0.0),
        (vec![3, 7, 11], -2.5, 0.0, 0.0),
        (vec![0], 1.0, 1.0, 0.0),
        (vec![70_000], 0.25, 0.5, 0.0),
        (vec![1000], 1.0, 0.1, 1e-4),
    ] {
        parity(&format!("ramp {shape:?} {start} {step}"), &Ramp { shape, start, step }, &[], atol, 0.0);
    }
    let cpu = CpuBackend::new();
    assert_eq!(cpu.to_host(&cpu.arange(5).unwrap()).unwrap().data(), &[0.0, 1.0, 2.0, 3.0, 4.0]);
    assert_eq!(cpu.to_host(&cpu.full(&[2, 2], 7.0).unwrap()).unwrap().data(), &[7.0; 4]);
    let err = cpu.ramp(&[3], f32::NAN, 1.0).unwrap_err().to_string();
    assert!(err.contains("finite"), "{err}");
    if let Some(gpu) = gpu() {
        assert!(gpu.ramp(&[3], 0.0, f32::INFINITY).is_err());
    }
}
