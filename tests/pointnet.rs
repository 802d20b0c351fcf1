//! PointNet++ point-cloud ops: known answers on the CPU, identical results on the GPU.

mod common;

use common::{gpu, rand_tensor};
use duethoi::pointnet::PointCloudOps;
use duethoi::{Backend, CpuBackend, GpuBackend, HostTensor};

fn host<B: Backend>(b: &B, t: &B::Tensor) -> Vec<f32> {
    b.to_host(t).unwrap().into_data()
}

#[test]
fn farthest_point_sampling_picks_the_extremes_of_a_line() {
    let c = CpuBackend::new();
    // Points on the x axis at 0, 1, ..., 9 (shuffled order); FPS from point 0 (x = 3) picks the
    // far end (x = 9), then the near end (x = 0), then the middle.
    let xs = [3.0f32, 9.0, 1.0, 0.0, 5.0, 7.0, 2.0, 8.0, 4.0, 6.0];
    let pts = HostTensor::new(&[1, 10, 3], xs.iter().flat_map(|&x| [x, 0.0, 0.0]).collect()).unwrap();
    let idx = host(&c, &c.farthest_point_sample(&c.upload(&pts).unwrap(), 4).unwrap());
    let picked: Vec<f32> = idx.iter().map(|&i| xs[i as usize]).collect();
    assert_eq!(&picked[..3], &[3.0, 9.0, 0.0]);
    assert!(picked[3] == 6.0, "{picked:?}");
}

#[test]
fn ball_query_takes_the_first_points_in_reach_and_pads() {
    let c = CpuBackend::new();
    let pts = HostTensor::new(
        &[1, 5, 3],
        vec![0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.0, 0.2],
    )
    .unwrap();
    let centres = HostTensor::new(&[1, 2, 3], vec![0.0, 0.0, 0.0, 5.0, 5.0, 5.0]).unwrap();
    let idx =
        host(&c, &c.ball_query(&c.upload(&pts).unwrap(), &c.upload(&centres).unwrap(), 0.1, 4).unwrap());
    assert_eq!(idx, vec![0.0, 1.0, 3.0, 0.0, -1.0, -1.0, -1.0, -1.0]);
    let rows = c
        .gather_rows(&c.upload(&pts).unwrap(), &c.upload(&HostTensor::new(&[1, 2, 4], idx).unwrap()).unwrap())
        .unwrap();
    let rows = c.to_host(&rows).unwrap();
    assert_eq!(rows.shape(), &[1, 2, 4, 3]);
    assert_eq!(&rows.data()[6..9], &[0.0, 0.09, 0.0]);
    assert!(rows.data()[12..].iter().all(|&v| v == 0.0), "a missing neighbour gathers zeros");
    let pooled = c.to_host(&c.max_pool(&c.upload(&rows).unwrap()).unwrap()).unwrap();
    assert_eq!(pooled.shape(), &[1, 2, 3]);
    assert_eq!(&pooled.data()[..3], &[0.05, 0.09, 0.0]);
}

#[test]
fn point_ops_match_cpu_on_gpu() {
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    point_ops_match(&c, g);
    // Where the adapter has subgroups, FPS's argmax uses them; the kernel without them must agree too.
    if g.uses_subgroups() {
        point_ops_match(&c, &g.without_subgroups());
    }
}

#[test]
fn farthest_point_sampling_breaks_exact_ties_by_the_lowest_index_on_every_backend() {
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    // A 6 × 6 × 6 lattice at 0.25 spacing, in a scrambled order: squared distances are exact in
    // f32, so every round has ties, which must go to the lowest index as on the CPU.
    let mut coords = Vec::new();
    for i in 0..216usize {
        let j = (i * 97) % 216;
        coords.extend([(j % 6) as f32 * 0.25, (j / 6 % 6) as f32 * 0.25, (j / 36) as f32 * 0.25]);
    }
    let pts = HostTensor::new(&[1, 216, 3], coords).unwrap();
    let want = host(&c, &c.farthest_point_sample(&c.upload(&pts).unwrap(), 64).unwrap());
    let mut backends = vec![g.clone()];
    if g.uses_subgroups() {
        backends.push(g.without_subgroups());
    }
    for b in &backends {
        let got = host(b, &b.farthest_point_sample(&b.upload(&pts).unwrap(), 64).unwrap());
        assert_eq!(got, want, "subgroups: {}", b.uses_subgroups());
    }
}

fn point_ops_match(c: &CpuBackend, g: &GpuBackend) {
    // Random clouds make exact distance ties vanishingly unlikely, so indices must agree exactly.
    for (b, n, m, k, radius) in [(2, 1024, 256, 32, 0.1f32), (3, 300, 77, 16, 0.2), (1, 17, 17, 5, 0.5)] {
        let pts = rand_tensor(&[b, n, 3], n as u64, 0.3);
        let (pc, pg) = (c.upload(&pts).unwrap(), g.upload(&pts).unwrap());
        let subgroups = g.uses_subgroups();
        let fc = c.farthest_point_sample(&pc, m).unwrap();
        let fg = g.farthest_point_sample(&pg, m).unwrap();
        assert_eq!(host(c, &fc), host(g, &fg), "FPS {b}x{n} -> {m}, subgroups: {subgroups}");
        let centres = c.gather_rows(&pc, &fc).unwrap();
        let centres_h = c.to_host(&centres).unwrap();
        let gc = g.upload(&centres_h).unwrap();
        assert_eq!(host(g, &g.gather_rows(&pg, &fg).unwrap()), centres_h.data(), "gather of centres");
        let qc = c.ball_query(&pc, &centres, radius, k).unwrap();
        let qg = g.ball_query(&pg, &gc, radius, k).unwrap();
        assert_eq!(host(c, &qc), host(g, &qg), "ball query r={radius} k={k}");
        let feats = rand_tensor(&[b, n, 35], 9, 1.0);
        let grouped_c = c.gather_rows(&c.upload(&feats).unwrap(), &qc).unwrap();
        let grouped_g = g.gather_rows(&g.upload(&feats).unwrap(), &qg).unwrap();
        assert_eq!(host(c, &grouped_c), host(g, &grouped_g));
        assert_eq!(host(c, &c.max_pool(&grouped_c).unwrap()), host(g, &g.max_pool(&grouped_g).unwrap()));
    }
}

#[test]
fn bad_point_op_arguments_are_refused() {
    let c = CpuBackend::new();
    let pts = c.upload(&HostTensor::zeros(&[1, 10, 3])).unwrap();
    assert!(c.farthest_point_sample(&pts, 0).is_err());
    assert!(c.farthest_point_sample(&pts, 11).is_err());
    assert!(c.farthest_point_sample(&c.upload(&HostTensor::zeros(&[10, 3])).unwrap(), 2).is_err());
    assert!(c.ball_query(&pts, &pts, 0.0, 4).is_err());
    assert!(c.ball_query(&pts, &pts, f32::NAN, 4).is_err());
    assert!(c.ball_query(&pts, &pts, 0.1, 0).is_err());
    assert!(c.max_pool(&c.upload(&HostTensor::zeros(&[3])).unwrap()).is_err());
    assert!(c.gather_rows(&pts, &c.upload(&HostTensor::zeros(&[2, 4])).unwrap()).is_err());
}

#[test]
fn pointnet2_matches_cpu_on_gpu() {
    use duethoi::models::{PointNet2, PointNet2Config, SetAbstraction};
    use duethoi::nn::RandomParams;
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    let config = PointNet2Config {
        sa: vec![
            SetAbstraction { centres: 64, radius: 0.08, k: 16, widths: vec![16, 32] },
            SetAbstraction { centres: 16, radius: 0.16, k: 8, widths: vec![32, 48] },
        ],
        global_mlp: vec![48, 64],
    };
    let pts = rand_tensor(&[2, 256, 3], 1, 0.2);
    let feats = rand_tensor(&[2, 256, 1], 2, 0.5).data().iter().map(|v| v + 0.5).collect::<Vec<_>>();
    let feats = HostTensor::new(&[2, 256, 1], feats).unwrap();
    let run = |b: &dyn Fn() -> HostTensor| b();
    let on_cpu = run(&|| {
        let m = PointNet2::load(&c, &mut RandomParams::new(3), "object_encoder", &config, 1).unwrap();
        c.to_host(&m.forward(&c, &c.upload(&pts).unwrap(), &c.upload(&feats).unwrap()).unwrap()).unwrap()
    });
    let on_gpu = run(&|| {
        let m = PointNet2::load(g, &mut RandomParams::new(3), "object_encoder", &config, 1).unwrap();
        g.to_host(&m.forward(g, &g.upload(&pts).unwrap(), &g.upload(&feats).unwrap()).unwrap()).unwrap()
    });
    assert_eq!(on_cpu.shape(), &[2, 64]);
    // Identical sampling and grouping (exact), then three small MLPs: linear-layer tolerance.
    common::assert_close("PointNet2", &on_gpu, &on_cpu, 2e-5, 1e-4);
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
