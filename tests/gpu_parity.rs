//! GPU-vs-CPU behaviour the op table (`tests/op_table.rs`, which runs every op case on both
//! backends) does not express as a plain comparison: NaN in masked keys, fully masked queries,
//! NaN rows, and the ramp's argument checks. Runs on whatever adapter `GpuBackend::headless`
//! finds (Mesa's lavapipe in CI).

mod common;

use common::{assert_close, gpu, rand_tensor};
use duethoi::{Activation, AttentionAxis, Backend, CpuBackend, HostTensor, Result};

/// One op evaluated on a backend: uploads the inputs, runs, downloads every output.
trait Case {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>>;
}

fn run_case<B: Backend, C: Case>(b: &B, case: &C, inputs: &[HostTensor]) -> Vec<HostTensor> {
    let xs: Vec<B::Tensor> = inputs.iter().map(|t| b.upload(t).unwrap()).collect();
    let outs = case.run(b, &xs).unwrap();
    outs.iter().map(|t| b.to_host(t).unwrap()).collect()
}

struct Linear;

impl Case for Linear {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.linear(&x[0], &x[1], None, Activation::None)?])
    }
}

struct LayerNorm;

impl Case for LayerNorm {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.layer_norm(&x[0], None, None, 1e-5)?])
    }
}

struct Attention {
    heads: usize,
    axis: AttentionAxis,
}

impl Case for Attention {
    fn run<B: Backend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.attention(&x[0], &x[1], &x[2], self.heads, self.axis, Some(&x[3]))?])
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
        let case = Attention { heads: 2, axis };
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
    let case = Attention { heads: 2, axis: AttentionAxis::Temporal };
    let inputs = [q, k, v, mask];
    for out in [run_case(&CpuBackend::new(), &case, &inputs), run_case(g, &case, &inputs)] {
        for bn in 0..shape[0] * shape[1] {
            assert!(out[0].data()[(bn * 5 + 1) * 8..(bn * 5 + 2) * 8].iter().all(|&x| x == 0.0));
        }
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
        run_case(&CpuBackend::new(), &Linear, &[x.clone(), w.clone()]),
        run_case(g, &Linear, &[x.clone(), w.clone()]),
    ] {
        let y = &outs[0];
        assert!(y.data()[8..16].iter().all(|v| v.is_nan()));
        assert!(y.data()[..8].iter().chain(&y.data()[16..]).all(|v| v.is_finite()));
    }
    let ln = LayerNorm;
    for outs in [run_case(&CpuBackend::new(), &ln, &[x.clone()]), run_case(g, &ln, &[x.clone()])] {
        let y = &outs[0];
        assert!(y.data()[33..66].iter().all(|v| v.is_nan()));
        assert!(y.data()[..33].iter().chain(&y.data()[66..]).all(|v| v.is_finite()));
    }
}

#[test]
fn ramps_refuse_non_finite_arguments_and_full_and_arange_hold_their_values() {
    let cpu = CpuBackend::new();
    assert_eq!(cpu.to_host(&cpu.arange(5).unwrap()).unwrap().data(), &[0.0, 1.0, 2.0, 3.0, 4.0]);
    assert_eq!(cpu.to_host(&cpu.full(&[2, 2], 7.0).unwrap()).unwrap().data(), &[7.0; 4]);
    let err = cpu.ramp(&[3], f32::NAN, 1.0).unwrap_err().to_string();
    assert!(err.contains("finite"), "{err}");
    if let Some(gpu) = gpu() {
        assert!(gpu.ramp(&[3], 0.0, f32::INFINITY).is_err());
    }
}
