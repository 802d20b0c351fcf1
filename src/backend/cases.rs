//! The op table: one list of cases, each an op call on given inputs, that drives both the
//! parity tests on every backend (`tests/op_table.rs`: each case on the GPU against the CPU
//! reference, with guard words after every GPU output) and the kernel benchmarks
//! (`benches/ops.rs`: µs, GB/s and GFLOP/s of the cases marked [`OpCase::bench`]).
//!
//! Each op family registers its cases in its own module (`cases()` beside its CPU and GPU code,
//! in `backend/ops/`, `pointnet/ops.rs`, `diffusion/ops.rs`); [`all`] gathers them. A case is
//! a struct implementing [`OpCall`], written once for every backend, as ggml's
//! `test-backend-ops` does.

use crate::backend::cpu::{CpuBackend, CpuTensor};
use crate::backend::gpu::{GpuBackend, GpuTensor};
use crate::backend::ops::proximity::ProximityOps;
use crate::backend::Backend;
use crate::diffusion::DiffusionOps;
use crate::error::Result;
use crate::hand::HandOps;
use crate::pointnet::PointCloudOps;
use crate::tensor::HostTensor;

/// Every op trait the table exercises: a backend that has them all.
pub trait TableBackend: Backend + PointCloudOps + DiffusionOps + HandOps + ProximityOps {}

impl<T: Backend + PointCloudOps + DiffusionOps + HandOps + ProximityOps> TableBackend for T {}

/// One op call (or a short chain of calls) on a case's inputs, for any backend.
pub trait OpCall: Send + Sync {
    /// Runs the call on `b` with the case's inputs uploaded, in order; returns every output.
    fn call<B: TableBackend>(&self, b: &B, inputs: &[B::Tensor]) -> Result<Vec<B::Tensor>>;
}

/// [`OpCall`] for the two concrete backends, so that cases of different types share one list.
trait AnyCall: Send + Sync {
    fn on_cpu(&self, b: &CpuBackend, inputs: &[CpuTensor]) -> Result<Vec<CpuTensor>>;
    fn on_gpu(&self, b: &GpuBackend, inputs: &[GpuTensor]) -> Result<Vec<GpuTensor>>;
}

impl<T: OpCall> AnyCall for T {
    fn on_cpu(&self, b: &CpuBackend, inputs: &[CpuTensor]) -> Result<Vec<CpuTensor>> {
        self.call(b, inputs)
    }

    fn on_gpu(&self, b: &GpuBackend, inputs: &[GpuTensor]) -> Result<Vec<GpuTensor>> {
        self.call(b, inputs)
    }
}

/// How close a backend's outputs must be to the CPU reference's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// Bit for bit (indices, copies, exact integer arithmetic).
    Exact,
    /// `|got − want| ≤ atol + rtol·|want|` elementwise; NaN only where the reference has NaN.
    Close { atol: f32, rtol: f32 },
}

/// One entry of the op table.
pub struct OpCase {
    /// The op family (its module), e.g. `linear`.
    pub family: &'static str,
    /// What the case runs, unique in the table, e.g. `linear 65x128->65 bias=true Gelu`.
    pub name: String,
    /// The inputs, uploaded in this order.
    pub inputs: Vec<HostTensor>,
    /// The inputs that are weights, uploaded with [`Backend::upload_weight`] (in f16 on a GPU
    /// backend that [`GpuBackend::uses_f16`]); the others with [`Backend::upload`].
    pub weights: Vec<usize>,
    /// How close outputs must be to the CPU reference (the reason sits beside each case).
    pub tolerance: Tolerance,
    /// Floating-point operations of one call (multiply and add counted apart); 0 where none
    /// count.
    pub flops: f64,
    /// Bytes one call reads and writes, at least once each.
    pub bytes: f64,
    /// A model-sized case that the benchmarks time.
    pub bench: bool,
    call: Box<dyn AnyCall>,
}

impl std::fmt::Debug for OpCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "OpCase({})", self.name)
    }
}

impl OpCase {
    /// A case of `family` that runs `call` on `inputs`, exact, with no work counted.
    pub fn new(
        family: &'static str,
        name: impl Into<String>,
        inputs: Vec<HostTensor>,
        call: impl OpCall + 'static,
    ) -> Self {
        Self {
            family,
            name: name.into(),
            inputs,
            weights: Vec::new(),
            tolerance: Tolerance::Exact,
            flops: 0.0,
            bytes: 0.0,
            bench: false,
            call: Box::new(call),
        }
    }

    /// With outputs compared within `atol + rtol·|want|`.
    pub fn tolerance(mut self, atol: f32, rtol: f32) -> Self {
        self.tolerance = Tolerance::Close { atol, rtol };
        self
    }

    /// With the work of one call: `flops` and `bytes` moved.
    pub fn work(mut self, flops: f64, bytes: f64) -> Self {
        self.flops = flops;
        self.bytes = bytes;
        self
    }

    /// With bytes moved counted as the inputs' plus `outputs` elements written, no FLOPs.
    pub fn memory_bound(self, outputs: usize) -> Self {
        let read: usize = self.inputs.iter().map(HostTensor::numel).sum();
        let bytes = 4.0 * (read + outputs) as f64;
        self.work(0.0, bytes)
    }

    /// With input `i` a weight ([`Self::weights`]).
    pub fn weight_input(mut self, i: usize) -> Self {
        self.weights.push(i);
        self
    }

    /// [`Self::bytes`] where the weights are held in f16 (2 bytes each rather than the 4 the
    /// count assumes), as on a GPU backend that [`GpuBackend::uses_f16`].
    pub fn bytes_with_half_weights(&self) -> f64 {
        let weights: usize = self.weights.iter().map(|&i| self.inputs[i].numel()).sum();
        self.bytes - 2.0 * weights as f64
    }

    /// Marked as a benchmark case.
    pub fn bench(mut self) -> Self {
        self.bench = true;
        self
    }

    /// The inputs uploaded to `b`.
    pub fn upload<B: Backend>(&self, b: &B) -> Result<Vec<B::Tensor>> {
        self.inputs
            .iter()
            .enumerate()
            .map(|(i, t)| if self.weights.contains(&i) { b.upload_weight(t) } else { b.upload(t) })
            .collect()
    }

    /// Runs the call on the CPU backend with inputs already uploaded.
    pub fn call_cpu(&self, b: &CpuBackend, inputs: &[CpuTensor]) -> Result<Vec<CpuTensor>> {
        self.call.on_cpu(b, inputs)
    }

    /// Runs the call on the GPU backend with inputs already uploaded (recorded, not waited for).
    pub fn call_gpu(&self, b: &GpuBackend, inputs: &[GpuTensor]) -> Result<Vec<GpuTensor>> {
        self.call.on_gpu(b, inputs)
    }

    /// Uploads, runs and downloads every output on the CPU.
    pub fn run_cpu(&self, b: &CpuBackend) -> Result<Vec<HostTensor>> {
        let outs = self.call_cpu(b, &self.upload(b)?)?;
        outs.iter().map(|t| b.to_host(t)).collect()
    }

    /// Uploads, runs and downloads every output on the GPU, and checks each output's guard
    /// words when `b` was made by [`GpuBackend::with_guards`]: an output whose kernel wrote
    /// past its end is an error naming the output.
    pub fn run_gpu(&self, b: &GpuBackend) -> Result<Vec<HostTensor>> {
        let outs = self.call_gpu(b, &self.upload(b)?)?;
        for (i, t) in outs.iter().enumerate() {
            b.check_guard(t).map_err(|e| crate::Error::Gpu(format!("{} output {i}: {e}", self.name)))?;
        }
        outs.iter().map(|t| b.to_host(t)).collect()
    }

    /// Compares `got` with the reference `want` under the case's tolerance; the error says which
    /// output and element differ and by how much.
    pub fn compare(&self, got: &[HostTensor], want: &[HostTensor]) -> std::result::Result<(), String> {
        if got.len() != want.len() {
            return Err(format!("{}: {} outputs, the reference has {}", self.name, got.len(), want.len()));
        }
        for (o, (g, w)) in got.iter().zip(want).enumerate() {
            if g.shape() != w.shape() {
                return Err(format!("{} output {o}: shape {:?}, want {:?}", self.name, g.shape(), w.shape()));
            }
            let (atol, rtol) = match self.tolerance {
                Tolerance::Exact => (0.0, 0.0),
                Tolerance::Close { atol, rtol } => (atol, rtol),
            };
            for (i, (&gv, &wv)) in g.data().iter().zip(w.data()).enumerate() {
                let ok = if gv.is_nan() || wv.is_nan() {
                    gv.is_nan() && wv.is_nan()
                } else if self.tolerance == Tolerance::Exact {
                    gv.to_bits() == wv.to_bits() || gv == wv
                } else {
                    (gv - wv).abs() <= atol + rtol * wv.abs()
                };
                if !ok {
                    return Err(format!(
                        "{} output {o} element {i} of {:?}: got {gv}, want {wv} ({:?})",
                        self.name,
                        w.shape(),
                        self.tolerance
                    ));
                }
            }
        }
        Ok(())
    }
}

/// The whole table: every family's cases.
pub fn all() -> Vec<OpCase> {
    use crate::backend::ops;
    [
        ops::linear::cases(),
        ops::norm::cases(),
        ops::pooling::cases(),
        ops::modulation::cases(),
        ops::attention::cases(),
        ops::unary::cases(),
        ops::binary::cases(),
        ops::layout::cases(),
        ops::embedding::cases(),
        ops::random::cases(),
        ops::proximity::cases(),
        crate::hand::ops::cases(),
        crate::pointnet::ops::cases(),
        crate::diffusion::ops::cases(),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// Uniform values in `[-scale, scale)` from the engine's counter-based RNG (stream 0).
pub fn random(shape: &[usize], seed: u64, scale: f32) -> HostTensor {
    let n: usize = shape.iter().product();
    let data = (0..n as u64).map(|i| (crate::rng::uniform(seed, 0, i) * 2.0 - 1.0) * scale).collect();
    HostTensor::new(shape, data).expect("shape and data agree")
}

/// A 0/1 mask of `shape` where each element is 0 with probability `p_masked` (stream 1).
pub fn random_mask(shape: &[usize], seed: u64, p_masked: f32) -> HostTensor {
    let n: usize = shape.iter().product();
    let data =
        (0..n as u64).map(|i| if crate::rng::uniform(seed, 1, i) < p_masked { 0.0 } else { 1.0 }).collect();
    HostTensor::new(shape, data).expect("shape and data agree")
}

/// A size in `[lo, hi]` drawn from `seed` (stream 2).
pub fn random_size(seed: u64, lo: usize, hi: usize) -> usize {
    lo + (crate::rng::uniform(seed, 2, 0) * (hi - lo + 1) as f32) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_names_are_unique_and_every_family_has_cases() {
        let cases = all();
        let mut names: Vec<&str> = cases.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        let before = names.len();
        names.dedup();
        assert_eq!(names.len(), before, "duplicate case names");
        for family in [
            "linear",
            "norm",
            "modulation",
            "attention",
            "unary",
            "binary",
            "layout",
            "embedding",
            "random",
            "proximity",
            "hand",
            "point cloud",
            "diffusion",
        ] {
            assert!(cases.iter().any(|c| c.family == family), "no cases for {family}");
        }
        assert!(cases.iter().any(|c| c.bench), "no benchmark cases");
    }

    #[test]
    fn every_case_runs_on_the_cpu_and_gives_the_same_bits_twice() {
        let cpu = CpuBackend::new();
        let exact = OpCase::new("test", "rerun", vec![], NoCall);
        for case in all().iter().filter(|c| !c.bench) {
            let first = case.run_cpu(&cpu).unwrap_or_else(|e| panic!("{}: {e}", case.name));
            assert!(!first.is_empty(), "{} has no outputs", case.name);
            let again = case.run_cpu(&cpu).unwrap();
            exact.compare(&again, &first).unwrap_or_else(|e| panic!("{}: {e}", case.name));
        }
    }

    #[test]
    fn compare_reports_the_output_and_element_that_differ() {
        let case = OpCase::new("test", "t", vec![], NoCall).tolerance(1e-3, 0.0);
        let want = HostTensor::new(&[3], vec![1.0, 2.0, 3.0]).unwrap();
        let near = HostTensor::new(&[3], vec![1.0, 2.0005, 3.0]).unwrap();
        let far = HostTensor::new(&[3], vec![1.0, 2.0, 3.1]).unwrap();
        assert!(case.compare(&[near.clone()], &[want.clone()]).is_ok());
        let message = case.compare(&[far], &[want.clone()]).unwrap_err();
        assert!(message.contains("output 0 element 2"), "{message}");
        let exact = OpCase::new("test", "t", vec![], NoCall);
        assert!(exact.compare(&[near], &[want]).is_err());
    }

    struct NoCall;

    impl OpCall for NoCall {
        fn call<B: TableBackend>(&self, _: &B, _: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
            Ok(Vec::new())
        }
    }
}
