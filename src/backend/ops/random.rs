//! Standard normal samples from the counter-based RNG of [`crate::rng`]
//! ([`Backend::randn`](crate::Backend::randn)): the same numbers on every backend. Kernel:
//! `randn` in `shaders/rng.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{OpCall, OpCase, TableBackend};
use crate::backend::cpu::{from_index, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::Result;
use crate::tensor::numel;

pub(crate) fn randn_cpu(shape: &[usize], seed: u64, stream: u64) -> Result<CpuTensor> {
    Ok(from_index(shape, |i| crate::rng::normal(seed, stream, i as u64)))
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RngParams {
    n: u32,
    seed_lo: u32,
    seed_hi: u32,
    stream_lo: u32,
    stream_hi: u32,
    _pad: [u32; 3],
}

pub(crate) fn randn_gpu(b: &GpuBackend, shape: &[usize], seed: u64, stream: u64) -> Result<GpuTensor> {
    let n = numel(shape);
    let out = b.empty(shape)?;
    let params = RngParams {
        n: u32_of("tensor size", n)?,
        seed_lo: seed as u32,
        seed_hi: (seed >> 32) as u32,
        stream_lo: stream as u32,
        stream_hi: (stream >> 32) as u32,
        _pad: [0; 3],
    };
    b.launch(&Launch {
        kernel: Kernel::Rng,
        entry: "randn",
        constants: &[],
        bindings: &[&out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

struct RandnCall {
    shape: Vec<usize>,
    seed: u64,
    stream: u64,
}

impl OpCall for RandnCall {
    fn call<B: TableBackend>(&self, b: &B, _: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.randn(&self.shape, self.seed, self.stream)?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    // Identical Philox integers; only the device's log/cos in Box–Muller differ by rounding, so
    // 1e-5 absolute and relative (a wrong integer would differ by O(1)). Over a million samples
    // the radius reaches 5 where cos is near a zero, and lavapipe's cos differed by 1.3e-5 there
    // (Vulkan allows 2⁻¹¹ absolute): 1e-4 for the large case.
    [(vec![1], 0, 0), (vec![3, 1000], 42, 7), (vec![70_000], u64::MAX, 1 << 40), (vec![32, 64, 5, 128], 1, 2)]
        .into_iter()
        .map(|(shape, seed, stream)| {
            let n = numel(&shape);
            let atol = if n > 1 << 20 { 1e-4 } else { 1e-5 };
            let case = OpCase::new(
                "random",
                format!("randn {shape:?} seed={seed} stream={stream}"),
                vec![],
                RandnCall { shape, seed, stream },
            )
            .tolerance(atol, 1e-5)
            .memory_bound(n);
            if n > 1 << 20 {
                case.bench()
            } else {
                case
            }
        })
        .collect()
}
