//! The DuetHOI modules on both backends with seeded parameters. (Parity against the PyTorch
//! reference runs on the fixtures of `train/` once they are written.)

mod common;

use common::{assert_close, gpu, rand_tensor};
use duethoi::models::{DualFormer, DualFormerConfig, SlotPresence};
use duethoi::nn::RandomParams;
use duethoi::{Backend, CpuBackend, HostTensor};

fn dual_out<B: Backend>(b: &B, config: &DualFormerConfig, mask: &HostTensor) -> HostTensor {
    let m = DualFormer::load(b, &mut RandomParams::new(11), "dual", config, 16, 24, 20).unwrap();
    let text = b.upload(&rand_tensor(&[2, 24], 1, 1.0)).unwrap();
    let object = b.upload(&rand_tensor(&[2, 20], 2, 1.0)).unwrap();
    let art = rand_tensor(&[2, 12], 3, 1.0);
    let cond = m.condition(b, &text, &object, &art).unwrap();
    let x = b.upload(&rand_tensor(&[2, 12, 48], 4, 1.0)).unwrap();
    let t = b.upload(&HostTensor::new(&[2], vec![999.0, 17.0]).unwrap()).unwrap();
    let presence = SlotPresence::new(b, mask, 16).unwrap();
    b.to_host(&m.forward(b, &x, &t, &cond, Some(&presence)).unwrap()).unwrap()
}

#[test]
fn dualformer_matches_cpu_on_gpu_in_every_variant() {
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    // Sample 1 is single-handed (right): its left-hand slots are masked.
    let mut mask = HostTensor::full(&[2, 12, 5], 1.0);
    for n in 0..12 {
        mask.data_mut()[(12 + n) * 5] = 0.0;
        mask.data_mut()[(12 + n) * 5 + 2] = 0.0;
    }
    for (flattened, slot_restricted_heads) in [(false, false), (true, false), (false, true)] {
        let config =
            DualFormerConfig { dim: 32, blocks: 2, heads: 4, mlp_ratio: 4, flattened, slot_restricted_heads };
        let want = dual_out(&c, &config, &mask);
        let got = dual_out(g, &config, &mask);
        assert_eq!(want.shape(), &[2, 12, 48]);
        // The absent left hand's entries (z_l: 0..16, R_l: 32..35) of sample 1 are zero.
        assert!((0..12).all(|n| want.data()[(12 + n) * 48..(12 + n) * 48 + 16].iter().all(|&v| v == 0.0)));
        // Two blocks plus projections: op errors of ~1e-6 compound; 1e-4 as for the block test.
        assert_close(&format!("DualFormer {config:?}"), &got, &want, 1e-4, 1e-4);
    }
}
