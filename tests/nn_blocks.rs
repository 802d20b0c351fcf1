//! Building blocks composed from ops: a DualFormer block on both backends, its adaLN-Zero
//! identity property, and the key mask keeping absent slots from influencing present ones.

mod common;

use common::{assert_close, gpu, rand_tensor};
use duethoi::nn::{DualBlock, ParamSource, RandomParams};
use duethoi::{Backend, CpuBackend, HostTensor};

/// Zero for `ada_ln`, random elsewhere: an adaLN-Zero block at initialisation.
struct ZeroAdaLn(RandomParams);

impl ParamSource for ZeroAdaLn {
    fn param(&mut self, name: &str, shape: &[usize]) -> duethoi::Result<HostTensor> {
        let t = self.0.param(name, shape)?;
        if name.contains("ada_ln") {
            Ok(HostTensor::zeros(shape))
        } else {
            Ok(t)
        }
    }
}

fn block_out<B: Backend>(
    b: &B,
    flattened: bool,
    x: &HostTensor,
    c: &HostTensor,
    mask: Option<&HostTensor>,
) -> HostTensor {
    let block = DualBlock::load(b, &mut RandomParams::new(5), "blocks.0", 32, 4, 4, flattened).unwrap();
    let (x, c) = (b.upload(x).unwrap(), b.upload(c).unwrap());
    let mask = mask.map(|m| b.upload(m).unwrap());
    b.to_host(&block.forward(b, &x, &c, mask.as_ref()).unwrap()).unwrap()
}

#[test]
fn dual_block_matches_cpu_on_gpu() {
    let Some(g) = gpu() else { return };
    let x = rand_tensor(&[2, 20, 5, 32], 1, 1.0);
    let c = rand_tensor(&[2, 20, 32], 2, 1.0);
    let mut mask = HostTensor::full(&[2, 20, 5], 1.0);
    (0..20).for_each(|n| mask.data_mut()[(20 + n) * 5] = 0.0); // batch 1 lacks slot 0
    for flattened in [false, true] {
        for m in [None, Some(&mask)] {
            let want = block_out(&CpuBackend::new(), flattened, &x, &c, m);
            let got = block_out(g, flattened, &x, &c, m);
            // Eleven ops deep, O(1) activations: op-level errors (~1e-6) compound to ~1e-5.
            assert_close(
                &format!("DualBlock flattened={flattened} masked={}", m.is_some()),
                &got,
                &want,
                1e-4,
                1e-4,
            );
        }
    }
}

#[test]
fn zero_ada_ln_block_is_the_identity() {
    let c = CpuBackend::new();
    let x = rand_tensor(&[1, 6, 5, 16], 3, 1.0);
    let cond = rand_tensor(&[1, 6, 16], 4, 1.0);
    let block = DualBlock::load(&c, &mut ZeroAdaLn(RandomParams::new(1)), "b", 16, 2, 4, false).unwrap();
    let y = block.forward(&c, &c.upload(&x).unwrap(), &c.upload(&cond).unwrap(), None).unwrap();
    assert_eq!(c.to_host(&y).unwrap(), x);
}

#[test]
fn masked_slots_do_not_influence_present_ones() {
    let c = CpuBackend::new();
    let x = rand_tensor(&[1, 8, 5, 16], 6, 1.0);
    let cond = rand_tensor(&[1, 8, 16], 7, 1.0);
    let mut mask = HostTensor::full(&[1, 8, 5], 1.0);
    (0..8).for_each(|n| mask.data_mut()[n * 5 + 1] = 0.0);
    let block = DualBlock::load(&c, &mut RandomParams::new(2), "b", 16, 2, 4, false).unwrap();
    let run = |x: &HostTensor| {
        let y = block.forward(
            &c,
            &c.upload(x).unwrap(),
            &c.upload(&cond).unwrap(),
            Some(&c.upload(&mask).unwrap()),
        );
        c.to_host(&y.unwrap()).unwrap()
    };
    let mut garbage = x.clone();
    (0..8).for_each(|n| garbage.data_mut()[(n * 5 + 1) * 16..(n * 5 + 2) * 16].fill(1e3));
    let (a, b) = (run(&x), run(&garbage));
    for n in 0..8 {
        for s in [0, 2, 3, 4] {
            let r = (n * 5 + s) * 16..(n * 5 + s + 1) * 16;
            assert_eq!(a.data()[r.clone()], b.data()[r], "slot {s} of frame {n} changed");
        }
    }
}

#[test]
fn dual_block_rejects_mismatched_condition() {
    let c = CpuBackend::new();
    let block = DualBlock::load(&c, &mut RandomParams::new(2), "b", 16, 2, 4, false).unwrap();
    let x = c.upload(&HostTensor::zeros(&[1, 8, 5, 16])).unwrap();
    let cond = c.upload(&HostTensor::zeros(&[1, 7, 16])).unwrap();
    assert!(block.forward(&c, &x, &cond, None).is_err());
}

#[test]
fn dual_block_loads_from_a_weight_file_and_reports_what_is_missing() {
    use duethoi::nn::RecordingParams;
    use duethoi::{save_weights, StoreDtype, WeightFile, WeightLoader};
    let c = CpuBackend::new();
    let dir = std::env::temp_dir().join(format!("duethoi-nn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("block.safetensors");

    let mut random = RandomParams::new(3);
    let mut rec = RecordingParams::new(&mut random);
    let original = DualBlock::load(&c, &mut rec, "blocks.0", 16, 2, 4, false).unwrap();
    let mut tensors = rec.recorded;
    save_weights(&path, &tensors, &serde_json::json!({"dim": 16}), StoreDtype::F32).unwrap();

    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    let loaded = DualBlock::load(&c, &mut loader, "blocks.0", 16, 2, 4, false).unwrap();
    loader.finish().unwrap();
    let x = c.upload(&rand_tensor(&[1, 4, 5, 16], 1, 1.0)).unwrap();
    let cond = c.upload(&rand_tensor(&[1, 4, 16], 2, 1.0)).unwrap();
    let a = c.to_host(&original.forward(&c, &x, &cond, None).unwrap()).unwrap();
    let b = c.to_host(&loaded.forward(&c, &x, &cond, None).unwrap()).unwrap();
    assert_eq!(a, b);

    tensors.remove("blocks.0.mlp.fc2.bias");
    save_weights(&path, &tensors, &serde_json::json!({"dim": 16}), StoreDtype::F32).unwrap();
    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    DualBlock::load(&c, &mut loader, "blocks.0", 16, 2, 4, false).unwrap();
    let err = loader.finish().unwrap_err().to_string();
    assert!(err.contains("blocks.0.mlp.fc2.bias"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
