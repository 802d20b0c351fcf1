//! Kernel and block benchmarks on both backends: `cargo bench --bench ops`.
//!
//! Prints, per case and backend, the median wall time of one call (GPU: recorded, submitted and
//! waited for, no read-back), and the GB/s and GFLOP/s it implies. The op rows are the op
//! table's benchmark cases (`duethoi::backend::cases`, the same table the parity tests run):
//! model-sized shapes of every op family, e.g. linear at the DualFormer token count (32
//! sequences · 64 frames · 5 slots = 10240 tokens, d = 128 → 384 for a fused qkv) and at the
//! paper config's width (64 × 512 → 512), slot and temporal attention on the same grid. After
//! them come composites: one DualFormer block (slot attention + temporal attention + MLP with
//! adaLN, d = 128, 4 heads, 64 frames, 5 slots, batch 32), a DualFormer denoising step of the
//! shipped model, and the proximity query of ProxiRefine: the 21 joints of 2 hands over 64 frames
//! against a posed object of ~2k triangles (CPU: BVH queries on a prebuilt scene; GPU: brute
//! force over an uploaded soup), reported in points per second.
//!
//! Where PyTorch is importable, `benches/torch_ops.py` times the same cases on the CPU in the same
//! run and the ratio torch-time / engine-time is printed (above 1: the engine is faster).
//! Options (environment): `DUETHOI_BENCH_SECONDS` (time budget per case, default 2),
//! `DUETHOI_BENCH_TORCH=0` skips the PyTorch run, `DUETHOI_BENCH_GPU=0` the GPU backend.

use std::collections::HashMap;
use std::process::Command;
use std::time::{Duration, Instant};

use duethoi::backend::cases::{self, OpCase};
use duethoi::geometry::proximity::ProximityScene;
use duethoi::geometry::TriMesh;
use duethoi::models::{DualFormer, ModelConfig};
use duethoi::nn::{DualBlock, RandomParams};
use duethoi::{Backend, CpuBackend, GpuBackend, HostTensor, WeightFile};
use glam::Vec3;

/// One benchmark case: a name, the work one call does, and how to run it.
struct Case {
    name: &'static str,
    work: Work,
    kind: Kind,
}

/// What a case's throughput counts.
enum Work {
    Flops(f64),
    Points(f64),
}

enum Kind {
    Block {
        batch: usize,
        frames: usize,
        slots: usize,
        dim: usize,
        heads: usize,
    },
    Proximity {
        points: usize,
        segments: usize,
    },
    /// One DualFormer denoising step (time embedding + network) of the shipped model's config.
    DualStep {
        batch: usize,
    },
    /// Farthest point sampling of `m` of `n` points in each of `batch` clouds.
    Fps {
        batch: usize,
        n: usize,
        m: usize,
    },
}

/// The composite cases, after the op table's.
fn composites() -> Vec<Case> {
    let (b, n, s, d, h) = (32, 64, 5, 128, 4);
    vec![
        Case {
            name: "dualformer block d128 n64 s5 b32",
            work: Work::Flops(block_flops(b, n, s, d)),
            kind: Kind::Block { batch: b, frames: n, slots: s, dim: d, heads: h },
        },
        dual_step("dualformer step b1 (duethoi-small)", 1),
        dual_step("dualformer step b32 (duethoi-small)", 32),
        Case {
            name: "proximity 21x2x64 joints vs 2k triangles",
            work: Work::Points((21 * 2 * 64) as f64),
            kind: Kind::Proximity { points: 21 * 2 * 64, segments: 32 },
        },
        // The size of PointNet++'s first set abstraction on a batch of object clouds; throughput
        // counts point-distance updates (n per round).
        Case {
            name: "farthest point sample 8x2048 -> 512",
            work: Work::Points((8 * 2048 * 511) as f64),
            kind: Kind::Fps { batch: 8, n: 2048, m: 512 },
        },
    ]
}

/// The config of the shipped default model (`weights/duethoi-small.safetensors`).
fn small_config() -> ModelConfig {
    WeightFile::open(duethoi::weights::default_dir().join("duethoi-small.safetensors"))
        .and_then(|f| f.config_as())
        .expect("the shipped model file carries its config")
}

/// A DualFormer step case: its FLOPs are those of the blocks (the projections and heads are
/// small beside them).
fn dual_step(name: &'static str, batch: usize) -> Case {
    let c = small_config();
    let flops = c.dual.blocks as f64 * block_flops(batch, c.frames, 5, c.dual.dim);
    Case { name, work: Work::Flops(flops), kind: Kind::DualStep { batch } }
}

/// FLOPs of one DualBlock: adaLN projection, two attentions (qkv, products, output projection)
/// and the ×4 MLP. Elementwise work is not counted.
fn block_flops(b: usize, n: usize, s: usize, d: usize) -> f64 {
    let tokens = (b * n * s) as f64;
    let d = d as f64;
    let ada = 2.0 * (b * n) as f64 * d * 9.0 * d;
    let proj = 2.0 * (2.0 * tokens * d * 3.0 * d + 2.0 * tokens * d * d);
    let products = 4.0 * tokens * d * (s as f64) + 4.0 * tokens * d * (n as f64);
    let mlp = 2.0 * 2.0 * tokens * d * 4.0 * d;
    ada + proj + products + mlp
}

fn budget() -> Duration {
    let secs: f64 = std::env::var("DUETHOI_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(2.0);
    Duration::from_secs_f64(secs)
}

/// Median seconds of `f` over as many runs as fit the budget (at least 3, after one warm-up).
fn time(mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    let mut samples = Vec::new();
    while samples.len() < 3 || (start.elapsed() < budget() && samples.len() < 200) {
        let t = Instant::now();
        f();
        samples.push(t.elapsed().as_secs_f64());
    }
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

fn rand(shape: &[usize], seed: u64) -> HostTensor {
    let n: usize = shape.iter().product();
    HostTensor::new(shape, (0..n as u64).map(|i| duethoi::rng::uniform(seed, 0, i) - 0.5).collect()).unwrap()
}

/// A UV sphere of radius 5 cm with `segments` meridians and parallels: 2·s·(s−1) triangles.
fn uv_sphere(segments: usize) -> TriMesh {
    let s = segments as u32;
    let r = 0.05;
    let mut positions = vec![Vec3::Y * r, -Vec3::Y * r];
    for ring in 1..s {
        let (sin_t, cos_t) = (std::f32::consts::PI * ring as f32 / s as f32).sin_cos();
        for k in 0..s {
            let (sin_p, cos_p) = (std::f32::consts::TAU * k as f32 / s as f32).sin_cos();
            positions.push(r * Vec3::new(sin_t * cos_p, cos_t, sin_t * sin_p));
        }
    }
    let at = |ring: u32, k: u32| 2 + (ring - 1) * s + k % s;
    let mut faces = Vec::new();
    for k in 0..s {
        faces.push([0, at(1, k + 1), at(1, k)]);
        faces.push([1, at(s - 1, k), at(s - 1, k + 1)]);
        for ring in 1..s - 1 {
            faces.push([at(ring, k), at(ring, k + 1), at(ring + 1, k + 1)]);
            faces.push([at(ring, k), at(ring + 1, k + 1), at(ring + 1, k)]);
        }
    }
    TriMesh::new("uv sphere", positions, faces).unwrap()
}

/// Joints scattered within 10 cm of the sphere's centre.
fn joints(n: usize) -> Vec<Vec3> {
    let u = |i: usize, k: u64| duethoi::rng::uniform(10, k, i as u64) * 0.2 - 0.1;
    (0..n).map(|i| Vec3::new(u(i, 0), u(i, 1), u(i, 2))).collect()
}

/// The proximity query on each backend's own path.
trait NearestBench {
    fn time_nearest(&self, parts: &[TriMesh], points: &[Vec3]) -> f64;
}

impl NearestBench for CpuBackend {
    fn time_nearest(&self, parts: &[TriMesh], points: &[Vec3]) -> f64 {
        let scene = ProximityScene::new(parts).unwrap();
        time(|| {
            scene.nearest(points).unwrap();
        })
    }
}

impl NearestBench for GpuBackend {
    fn time_nearest(&self, parts: &[TriMesh], points: &[Vec3]) -> f64 {
        let triangles = self.upload_triangles(&[parts]).unwrap();
        let data = points.iter().flat_map(|p| p.to_array()).collect();
        let points = self.upload(&HostTensor::new(&[points.len(), 3], data).unwrap()).unwrap();
        time(|| {
            self.nearest_surface(&triangles, &points).unwrap();
            self.sync().unwrap();
        })
    }
}

/// An op table case on a backend: inputs uploaded once, then the call and a sync per run.
trait OpBench: Backend {
    fn time_op(&self, case: &OpCase) -> f64;
}

impl OpBench for CpuBackend {
    fn time_op(&self, case: &OpCase) -> f64 {
        let inputs = case.upload(self).unwrap();
        time(|| {
            case.call_cpu(self, &inputs).unwrap();
        })
    }
}

impl OpBench for GpuBackend {
    fn time_op(&self, case: &OpCase) -> f64 {
        let inputs = case.upload(self).unwrap();
        time(|| {
            case.call_gpu(self, &inputs).unwrap();
            self.sync().unwrap();
        })
    }
}

fn run_case<B: duethoi::pointnet::PointCloudOps + NearestBench>(b: &B, case: &Case) -> f64 {
    match case.kind {
        Kind::Proximity { points, segments } => b.time_nearest(&[uv_sphere(segments)], &joints(points)),
        _ => time(model_case(b, case).expect("a model case")),
    }
}

/// One call of a model-sized composite case (block, step), set up on `b`, that waits for the
/// device; `None` for the proximity case.
fn model_case<'b, B: duethoi::pointnet::PointCloudOps>(
    b: &'b B,
    case: &Case,
) -> Option<Box<dyn FnMut() + 'b>> {
    match case.kind {
        Kind::Block { batch, frames, slots, dim, heads } => {
            let block = DualBlock::load(b, &mut RandomParams::new(7), "block", dim, heads, 4, false).unwrap();
            let x = b.upload(&rand(&[batch, frames, slots, dim], 8)).unwrap();
            let c = b.upload(&rand(&[batch, frames, dim], 9)).unwrap();
            Some(Box::new(move || {
                block.forward(b, &x, &c, None).unwrap();
                b.sync().unwrap();
            }))
        }
        Kind::Proximity { .. } => None,
        Kind::Fps { batch, n, m } => {
            let points = b.upload(&rand(&[batch, n, 3], 14)).unwrap();
            Some(Box::new(move || {
                b.farthest_point_sample(&points, m).unwrap();
                b.sync().unwrap();
            }))
        }
        Kind::DualStep { batch } => {
            let config = small_config();
            let dual = DualFormer::load(b, &mut RandomParams::new(3), "dual", &config).unwrap();
            let frames = config.frames;
            let text = b.upload(&rand(&[batch, config.text_dim], 10)).unwrap();
            let object = b.upload(&rand(&[batch, config.pointnet.out_dim()], 11)).unwrap();
            let cond =
                dual.condition(b, &text, &object, &b.upload(&rand(&[batch, frames], 12)).unwrap()).unwrap();
            let x = b.upload(&rand(&[batch, frames, dual.width()], 13)).unwrap();
            Some(Box::new(move || {
                let t = b.upload(&HostTensor::full(&[batch], 500.0)).unwrap();
                dual.denoise(b, &x, &t, &cond, None).unwrap();
                b.sync().unwrap();
            }))
        }
    }
}

/// Under a GPU row: one more call with its kernels timed on the device (timestamp queries),
/// their summed time, the FLOP rate it implies, and the slowest kernels.
fn kernel_row(gpu: &GpuBackend, flops: f64, mut call: impl FnMut()) {
    let times = match gpu.time_kernels(|| {
        call();
        Ok(())
    }) {
        Ok((_, times)) => times,
        Err(e) => return println!("  kernels: {e}"),
    };
    let total = times.total_seconds();
    let rate = if flops > 0.0 { format!(", {:.2} GFLOP/s", flops / total / 1e9) } else { String::new() };
    let slowest: Vec<String> = times
        .kernels
        .iter()
        .take(5)
        .map(|k| format!("{} ×{} {:.1} µs", k.entry, k.dispatches, k.seconds * 1e6))
        .collect();
    println!(
        "  kernels on the device: {:.1} µs in {} dispatches{rate}: {}",
        total * 1e6,
        times.dispatches(),
        slowest.join(", ")
    );
}

/// Seconds per case from the PyTorch twin of this bench, if torch is importable.
fn torch_times() -> HashMap<String, f64> {
    if std::env::var("DUETHOI_BENCH_TORCH").as_deref() == Ok("0") {
        return HashMap::new();
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/torch_ops.py");
    let out =
        Command::new("python3").arg(script).arg("--seconds").arg(budget().as_secs_f64().to_string()).output();
    match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| {
                let (name, secs) = l.rsplit_once('\t')?;
                Some((name.to_string(), secs.parse().ok()?))
            })
            .collect(),
        Ok(o) => {
            eprintln!(
                "PyTorch comparison skipped: {}",
                String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
            );
            HashMap::new()
        }
        Err(e) => {
            eprintln!("PyTorch comparison skipped: {e}");
            HashMap::new()
        }
    }
}

/// One row: name, backend, median time, throughput and the PyTorch ratio where there is one.
fn row(name: &str, backend: &str, secs: f64, throughput: &str, torch: Option<f64>) {
    let ratio =
        torch.map(|t| format!("  torch-cpu {:>9.3} ms  x{:.2}", t * 1e3, t / secs)).unwrap_or_default();
    println!("{name:<48} {backend:<28} {:>10.1} µs {throughput}{ratio}", secs * 1e6);
}

/// One op row; `half_weights` where the backend holds the case's weights in f16 (its bytes
/// counted so).
fn report_op(backend: &str, case: &OpCase, half_weights: bool, secs: f64, torch: Option<f64>) {
    let gflops = if case.flops > 0.0 {
        format!("{:>8.2} GFLOP/s{}", case.flops / secs / 1e9, of_peak(backend, case.flops / secs))
    } else {
        format!("{:>16}", "")
    };
    let bytes = if half_weights { case.bytes_with_half_weights() } else { case.bytes };
    let throughput = format!("{:>8.2} GB/s {gflops}", bytes / secs / 1e9);
    row(&case.name, backend, secs, &throughput, torch);
}

fn report(backend: &str, case: &Case, secs: f64, torch: Option<f64>) {
    let throughput = match case.work {
        Work::Flops(flops) => {
            format!("{:>13} {:>8.2} GFLOP/s{}", "", flops / secs / 1e9, of_peak(backend, flops / secs))
        }
        Work::Points(points) => format!("{:>13} {:>8.2} Mpoint/s", "", points / secs / 1e6),
    };
    // A whole generation of the fast sampler is 50 such steps (twice that with guidance).
    let sequences = match case.kind {
        Kind::DualStep { batch } => format!("  {:.1} seq/s at DDIM-50", batch as f64 / (50.0 * secs)),
        _ => String::new(),
    };
    row(case.name, backend, secs, &format!("{throughput}{sequences}"), torch);
}

fn main() {
    // The main thread joins rayon's pool, as the command line does (docs/engine.md, "CPU
    // backend"), and as PyTorch's calling thread works in its own intra-op pool.
    if let Err(e) = rayon::ThreadPoolBuilder::new().use_current_thread().build_global() {
        eprintln!("the thread pool was set up already: {e}");
    }
    // `cargo bench` passes `--bench`; a filter argument selects cases by substring.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let wanted = |name: &str| filter.as_deref().is_none_or(|f| name.contains(f));
    let ops: Vec<OpCase> = cases::all().into_iter().filter(|c| c.bench && wanted(&c.name)).collect();
    let cases: Vec<Case> = composites().into_iter().filter(|c| wanted(c.name)).collect();
    let torch = torch_times();
    let cpu = CpuBackend::new();
    let cpu_name = cpu.name();
    println!("CPU: {}", cpu_model());
    if let Some((peak, isa)) = fma_peak() {
        CPU_PEAK.get_or_init(|| peak);
        println!(
            "f32 FMA peak of {} threads: {:.1} GFLOP/s ({isa}, measured)",
            rayon::current_num_threads(),
            peak / 1e9
        );
    }
    println!("{:<48} {:<28} {:>13} {:>13} {:>16}", "case", "backend", "median", "memory", "compute");
    for case in &ops {
        report_op(&cpu_name, case, false, cpu.time_op(case), torch.get(&case.name).copied());
    }
    for case in &cases {
        report(&cpu_name, case, run_case(&cpu, case), torch.get(case.name).copied());
    }
    if std::env::var("DUETHOI_BENCH_GPU").as_deref() == Ok("0") {
        return;
    }
    match GpuBackend::headless() {
        Ok(gpu) => {
            let name = gpu.name();
            let short: String = name.chars().take(28).collect();
            println!("GPU: {name}");
            let timed = gpu.can_time_kernels();
            for case in &ops {
                report_op(&short, case, gpu.uses_f16(), gpu.time_op(case), torch.get(&case.name).copied());
                if timed {
                    let inputs = case.upload(&gpu).unwrap();
                    kernel_row(&gpu, case.flops, || {
                        case.call_gpu(&gpu, &inputs).unwrap();
                    });
                }
            }
            for case in &cases {
                report(&short, case, run_case(&gpu, case), torch.get(case.name).copied());
                if let (true, Some(call)) = (timed, model_case(&gpu, case)) {
                    let flops = match case.work {
                        Work::Flops(flops) => flops,
                        Work::Points(_) => 0.0,
                    };
                    kernel_row(&gpu, flops, call);
                }
            }
        }
        Err(e) => println!("GPU backend unavailable: {e}"),
    }
}

/// [`fma_peak`] of this run, for the CPU rows' share of it.
static CPU_PEAK: std::sync::OnceLock<f64> = std::sync::OnceLock::new();

/// ` (N % of the FMA peak)` for a CPU row computing at `flops_per_s`.
fn of_peak(backend: &str, flops_per_s: f64) -> String {
    match CPU_PEAK.get() {
        Some(peak) if backend.starts_with("cpu") => format!(" ({:.0} % of peak)", 100.0 * flops_per_s / peak),
        _ => String::new(),
    }
}

/// The cores' f32 FMA peak (FLOP/s), measured: every thread of rayon's pool runs chains of
/// independent fused multiply-adds at the widest vector width the CPU has (AVX-512, else AVX2
/// with FMA; 12 accumulators, enough to keep two FMA pipes of 4-cycle latency busy), and the
/// peak is all the threads' FLOPs over the slowest thread's time, best of three. `None` where
/// neither exists (other architectures).
fn fma_peak() -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        let (width, kernel): (usize, unsafe fn(u64) -> f32) = if has!("avx512f") {
            (16, fma_chains_avx512)
        } else if has!("avx2") && has!("fma") {
            (8, fma_chains_avx2)
        } else {
            return None;
        };
        const ROUNDS: u64 = 20_000_000;
        let threads = rayon::current_num_threads();
        let best = (0..3)
            .map(|_| {
                let times = rayon::broadcast(|_| {
                    let start = Instant::now();
                    // SAFETY: the CPU has the instructions the kernel was compiled for.
                    std::hint::black_box(unsafe { kernel(ROUNDS) });
                    start.elapsed().as_secs_f64()
                });
                times.into_iter().fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        let flops = (threads as u64 * ROUNDS * 12 * width as u64 * 2) as f64;
        return Some((flops / best, if width == 16 { "AVX-512" } else { "AVX2" }));
    }
    #[allow(unreachable_code)]
    None
}

/// `rounds` × 12 independent FMAs of 16 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_chains_avx512(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    let (m, a) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
    let mut acc = [_mm512_set1_ps(1.0); 12];
    for _ in 0..rounds {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, m, a);
        }
    }
    acc.iter().map(|&v| _mm512_reduce_add_ps(v)).sum()
}

/// `rounds` × 12 independent FMAs of 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_chains_avx2(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    let (m, a) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..rounds {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, m, a);
        }
    }
    let mut lanes = [0.0f32; 8];
    acc.iter().fold(0.0, |sum, &v| {
        _mm256_storeu_ps(lanes.as_mut_ptr(), v);
        sum + lanes.iter().sum::<f32>()
    })
}

/// The CPU's model name as `lscpu` reports it (`/proc/cpuinfo` on Linux).
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}
