//! The GPU backend: the op set of [`crate::Backend`] as hand-written WGSL compute kernels
//! (`shaders/`) dispatched through wgpu.
//!
//! A [`GpuBackend`] owns or borrows a `wgpu::Device` and `Queue` ([`GpuBackend::headless`],
//! [`GpuBackend::from_wgpu`]). Pipelines are compiled once per (kernel, entry point, override
//! constants) and cached; tensor storage comes from a pool of power-of-two buffers that tensors
//! return on drop; every op is recorded into one pending command encoder that is submitted only at
//! sync points (a read-back, an upload that could reuse a buffer, [`Backend::sync`], or every
//! [`MAX_PENDING_DISPATCHES`] dispatches to bound memory). Nothing is read back unless asked.

mod ops;
mod timing;

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use wgpu::util::DeviceExt;

use crate::error::{Error, Result};
use crate::tensor::HostTensor;

pub use crate::backend::ops::proximity::{GpuNearest, GpuProxiCue, GpuTriangles, SOUP_TRIANGLE_WIDTH};
pub use timing::{KernelTime, KernelTimes};

/// Dispatches recorded before the pending encoder is submitted on its own.
pub const MAX_PENDING_DISPATCHES: usize = 512;

/// Free pooled bytes kept for reuse; buffers returned beyond this are destroyed.
const POOL_KEEP_BYTES: u64 = 1 << 30;

/// Smallest buffer the pool hands out (also keeps zero-element tensors bindable).
const MIN_BUFFER_BYTES: u64 = 256;

/// Workgroups per dispatch axis allowed by every WebGPU device.
pub(crate) const MAX_GROUPS_PER_AXIS: u32 = 65_535;

/// The kernel families, one WGSL file each (plus shared snippets prepended to some).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Kernel {
    Linear,
    /// [`Kernel::Linear`] reading its weight in f16 (needs wgpu's `SHADER_F16`).
    LinearHalf,
    Norm,
    Attention,
    Elementwise,
    Embedding,
    Rng,
    Diffusion,
    PointNet,
    Skinning,
    Proximity,
}

/// Prepended to every module: the `WORKGROUP_SIZE` override of the 1-D kernels and `flat_index`.
const PRELUDE_WGSL: &str = include_str!("../../../shaders/prelude.wgsl");
const ACTIVATION_WGSL: &str = include_str!("../../../shaders/activation.wgsl");
const RNG_WGSL: &str = include_str!("../../../shaders/rng.wgsl");
/// The workgroup reductions of the row kernels and of farthest point sampling, in workgroup
/// memory or on subgroup operations.
const REDUCE_SHARED_WGSL: (&str, &str) =
    ("reduce_shared.wgsl", include_str!("../../../shaders/reduce_shared.wgsl"));
const REDUCE_SUBGROUP_WGSL: (&str, &str) =
    ("reduce_subgroup.wgsl", include_str!("../../../shaders/reduce_subgroup.wgsl"));
const NORM_WGSL: (&str, &str) = ("norm.wgsl", include_str!("../../../shaders/norm.wgsl"));
const POINTNET_WGSL: (&str, &str) = ("pointnet.wgsl", include_str!("../../../shaders/pointnet.wgsl"));
const ROTATION_WGSL: (&str, &str) = ("rotation.wgsl", include_str!("../../../shaders/rotation.wgsl"));
const LINEAR_WGSL: (&str, &str) = ("linear.wgsl", include_str!("../../../shaders/linear.wgsl"));

impl Kernel {
    const ALL: [Kernel; 11] = [
        Kernel::Linear,
        Kernel::LinearHalf,
        Kernel::Norm,
        Kernel::Attention,
        Kernel::Elementwise,
        Kernel::Embedding,
        Kernel::Rng,
        Kernel::Diffusion,
        Kernel::PointNet,
        Kernel::Skinning,
        Kernel::Proximity,
    ];

    /// The shader files this kernel's module is made of, in order, for a device with
    /// (`subgroups`) or without wgpu's `SUBGROUP` feature.
    fn files(self, subgroups: bool) -> &'static [(&'static str, &'static str)] {
        match self {
            Kernel::Linear => &[
                ("activation.wgsl", ACTIVATION_WGSL),
                ("linear_weights_f32.wgsl", include_str!("../../../shaders/linear_weights_f32.wgsl")),
                LINEAR_WGSL,
            ],
            Kernel::LinearHalf => &[
                ("activation.wgsl", ACTIVATION_WGSL),
                ("linear_weights_f16.wgsl", include_str!("../../../shaders/linear_weights_f16.wgsl")),
                LINEAR_WGSL,
            ],
            Kernel::Norm if subgroups => &[REDUCE_SUBGROUP_WGSL, NORM_WGSL],
            Kernel::Norm => &[REDUCE_SHARED_WGSL, NORM_WGSL],
            Kernel::Attention => &[("attention.wgsl", include_str!("../../../shaders/attention.wgsl"))],
            Kernel::Elementwise => &[
                ("activation.wgsl", ACTIVATION_WGSL),
                ("elementwise.wgsl", include_str!("../../../shaders/elementwise.wgsl")),
            ],
            Kernel::Embedding => &[("embedding.wgsl", include_str!("../../../shaders/embedding.wgsl"))],
            Kernel::Rng => &[("rng.wgsl", RNG_WGSL)],
            Kernel::PointNet if subgroups => &[REDUCE_SUBGROUP_WGSL, POINTNET_WGSL],
            Kernel::PointNet => &[REDUCE_SHARED_WGSL, POINTNET_WGSL],
            Kernel::Diffusion => {
                &[("rng.wgsl", RNG_WGSL), ("diffusion.wgsl", include_str!("../../../shaders/diffusion.wgsl"))]
            }
            Kernel::Skinning => {
                &[ROTATION_WGSL, ("skinning.wgsl", include_str!("../../../shaders/skinning.wgsl"))]
            }
            Kernel::Proximity => {
                &[ROTATION_WGSL, ("proximity.wgsl", include_str!("../../../shaders/proximity.wgsl"))]
            }
        }
    }

    /// Whether the module uses f16 (wgpu's `SHADER_F16`, WGSL's `enable f16;`).
    fn needs_f16(self) -> bool {
        self == Kernel::LinearHalf
    }

    /// The module's source: its `enable` directive if any (directives precede every
    /// declaration), [`PRELUDE_WGSL`], then [`Self::files`] in order.
    fn source(self, subgroups: bool) -> String {
        let enables = if self.needs_f16() { "enable f16;\n" } else { "" };
        std::iter::once(enables)
            .chain(std::iter::once(PRELUDE_WGSL))
            .chain(self.files(subgroups).iter().map(|(_, src)| *src))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// The module's files with the prelude, for messages and the validation test.
    fn file_names(self, subgroups: bool) -> Vec<&'static str> {
        std::iter::once("prelude.wgsl").chain(self.files(subgroups).iter().map(|(name, _)| *name)).collect()
    }
}

/// One WGSL module the engine compiles ([`shader_modules`]).
pub struct ShaderModule {
    /// The files it is made of, in order.
    pub files: Vec<&'static str>,
    /// The full source.
    pub source: String,
    /// It needs the device's subgroup operations (wgpu's `SUBGROUP`).
    pub subgroups: bool,
    /// It needs f16 (wgpu's `SHADER_F16`).
    pub f16: bool,
}

/// Every WGSL module the engine compiles: each kernel's module for a device without
/// subgroups, and the modules that differ where it has them. The naga validation test checks
/// each and that together they cover every file in `shaders/`.
pub fn shader_modules() -> Vec<ShaderModule> {
    let module = |k: &Kernel, subgroups: bool| ShaderModule {
        files: k.file_names(subgroups),
        source: k.source(subgroups),
        subgroups,
        f16: k.needs_f16(),
    };
    let plain = Kernel::ALL.iter().map(|k| module(k, false));
    let with_subgroups =
        Kernel::ALL.iter().filter(|k| k.files(true) != k.files(false)).map(|k| module(k, true));
    plain.chain(with_subgroups).collect()
}

/// The name of the override that sets a 1-D kernel's threads per workgroup
/// (`shaders/prelude.wgsl`).
const WORKGROUP_SIZE: &str = "WORKGROUP_SIZE";

/// Threads per workgroup of the 1-D kernels unless a family says otherwise.
pub(crate) const THREADS_PER_GROUP: u32 = 256;

/// How many workgroups a [`Launch`] runs.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Grid {
    /// `threads` threads of a 1-D kernel, `per_group` to a workgroup: the shader's
    /// `WORKGROUP_SIZE` is set to `per_group`, and the workgroups are folded onto two axes
    /// when one would exceed the per-axis limit ([`grid_1d`]; `flat_index` in the shader undoes
    /// it).
    Threads { threads: usize, per_group: u32 },
    /// Workgroup counts as given, for kernels whose grid has a shape of its own (a workgroup
    /// per row, 2-D tiles, vertices × instances); `per_group` sets `WORKGROUP_SIZE` for those
    /// that use it.
    Groups { groups: [u32; 3], per_group: Option<u32> },
}

/// One kernel launch, the only way work reaches the GPU: the pipeline variant (kernel, entry,
/// override constants), the tensors whose storage is bound at 0.., the uniform parameters bound
/// after them, and the grid. A view ([`GpuTensor::is_view`]) among the bindings is bound as a
/// dense copy ([`GpuBackend::contiguous`]) unless the launch goes through
/// [`GpuBackend::launch_reading_views`] with its index, for kernels that take its rows' place
/// from their parameters ([`GpuTensor::row_layout`]).
pub(crate) struct Launch<'a> {
    pub kernel: Kernel,
    pub entry: &'static str,
    pub constants: &'a [(&'static str, u32)],
    pub bindings: &'a [&'a GpuTensor],
    pub params: &'a [u8],
    pub grid: Grid,
}

/// A pipeline variant: kernel, entry point and pipeline-overridable constants.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) struct PipelineKey {
    pub kernel: Kernel,
    pub entry: &'static str,
    pub constants: Vec<(&'static str, u32)>,
}

struct CachedPipeline {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

/// Free buffers by size class (a power of two in bytes).
#[derive(Default)]
struct BufferPool {
    free: HashMap<u64, Vec<wgpu::Buffer>>,
    free_bytes: u64,
}

/// A pooled storage buffer; goes back to the pool when the last tensor using it is dropped.
pub(crate) struct PooledBuffer {
    buffer: Option<wgpu::Buffer>,
    class: u64,
    pool: Arc<Mutex<BufferPool>>,
    /// Made by a [`GpuBackend::with_guards`] backend: guard words follow the tensor.
    guarded: bool,
}

impl PooledBuffer {
    pub(crate) fn buffer(&self) -> &wgpu::Buffer {
        self.buffer.as_ref().expect("present until drop")
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        let Some(buffer) = self.buffer.take() else {
            return;
        };
        let mut pool = lock(&self.pool);
        if !self.guarded && pool.free_bytes + self.class <= POOL_KEEP_BYTES {
            pool.free_bytes += self.class;
            pool.free.entry(self.class).or_default().push(buffer);
        }
    }
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PooledBuffer({} bytes)", self.class)
    }
}

/// The shader modules and pipeline variants compiled so far.
#[derive(Default)]
struct KernelCache {
    modules: HashMap<Kernel, wgpu::ShaderModule>,
    pipelines: HashMap<PipelineKey, Arc<CachedPipeline>>,
}

#[derive(Default)]
struct Pending {
    encoder: Option<wgpu::CommandEncoder>,
    dispatches: usize,
    /// While [`GpuBackend::time_kernels`] runs: the passes' timestamp queries.
    timing: Option<timing::Timing>,
}

struct Context {
    device: wgpu::Device,
    queue: wgpu::Queue,
    description: String,
    /// The adapter is a software rasteriser (lavapipe, SwiftShader, WARP): correct, but slower
    /// than the CPU backend for this engine's work.
    software: bool,
    /// Compiled modules and pipelines, behind one lock.
    kernels: Mutex<KernelCache>,
    pool: Arc<Mutex<BufferPool>>,
    pending: Mutex<Pending>,
    /// Bound in place of an absent optional input (no bias, no mask).
    dummy: GpuTensor,
    /// Errors the device reported outside an error scope. In a browser page, where the engine
    /// cannot wait for a scope, its own device's handler collects them here and the next
    /// read-back fails with the first one.
    refused: Arc<Mutex<Vec<String>>>,
    /// Command buffers submitted so far.
    submissions: std::sync::atomic::AtomicUsize,
    /// Tensors read back to the host so far.
    read_backs: std::sync::atomic::AtomicUsize,
    /// The kernels use subgroup operations (the device has wgpu's `SUBGROUP` feature and they
    /// were not turned off: [`GpuBackend::without_subgroups`]).
    subgroups: bool,
    /// [`Backend::upload_weight`] stores weights in f16, read by [`Kernel::LinearHalf`] (the
    /// device has wgpu's `SHADER_F16` and it was not turned off: [`GpuBackend::without_f16`]).
    f16: bool,
}

/// A tensor in GPU memory: a pooled buffer plus a shape. Cloning shares the buffer.
///
/// A piece of [`Backend::split`] is a view, as on the CPU: its rows are columns of the split
/// tensor's rows, in the same buffer, so splitting records no copy. The kernels that read their
/// operands a row at a time where they lie (the linear layer's input, attention's q, k and v,
/// the adaLN modulations) take a view's row offset and stride as parameters; any other kernel
/// is given a dense copy, made on the device the first time one is needed and kept with the
/// view ([`GpuBackend::contiguous`]).
#[derive(Clone, Debug)]
pub struct GpuTensor {
    shape: Vec<usize>,
    buf: Arc<PooledBuffer>,
    /// The elements are f16, two to a 32-bit word: a weight from [`Backend::upload_weight`]
    /// on a backend that [`GpuBackend::uses_f16`], which only `linear` reads.
    half: bool,
    /// Where a view's rows lie in `buf`; `None` when `buf` holds the elements row-major from 0.
    view: Option<RowLayout>,
    /// A view's dense copy, made the first time a kernel that cannot read the view needs it.
    dense: Arc<OnceLock<Arc<PooledBuffer>>>,
}

/// Where a tensor's rows lie in its buffer, in elements: row `r` (its last axis) starts at
/// `offset + r · stride`. A dense tensor has offset 0 and its last axis as the stride.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowLayout {
    pub offset: usize,
    pub stride: usize,
}

impl GpuTensor {
    fn dense_tensor(shape: Vec<usize>, buf: Arc<PooledBuffer>, half: bool) -> Self {
        Self { shape, buf, half, view: None, dense: Arc::default() }
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The underlying storage buffer (its size may exceed the tensor), for hosts that read the
    /// engine's results in their own passes. Its elements are `f32`, or `f16` where
    /// [`Self::is_half`]; they start at 0, row-major, unless the tensor [`Self::is_view`]s
    /// another's storage, whose rows lie as [`Self::row_layout`] says
    /// ([`GpuBackend::contiguous`] gives a dense tensor).
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buf.buffer()
    }

    /// Whether the tensor is a view of another's storage (a piece of [`Backend::split`]).
    pub fn is_view(&self) -> bool {
        self.view.is_some()
    }

    /// Where the rows lie in [`Self::buffer`].
    pub fn row_layout(&self) -> RowLayout {
        let width = self.shape.last().copied().unwrap_or(1);
        self.view.unwrap_or(RowLayout { offset: 0, stride: width })
    }

    /// [`Self::row_layout`] as a kernel's parameters `[offset, stride]`.
    pub(crate) fn row_params(&self) -> Result<[u32; 2]> {
        let rows = self.row_layout();
        Ok([u32_of("view offset", rows.offset)?, u32_of("view stride", rows.stride)?])
    }

    /// Columns `start..start + width` of every row, as a view of the same storage.
    pub(crate) fn columns(&self, start: usize, width: usize) -> Self {
        let rows = self.row_layout();
        let mut shape = self.shape.clone();
        *shape.last_mut().expect("a split tensor has an axis") = width;
        Self {
            shape,
            buf: self.buf.clone(),
            half: self.half,
            view: Some(RowLayout { offset: rows.offset + start, stride: rows.stride }),
            dense: Arc::default(),
        }
    }

    /// Whether the elements are stored as f16 (a weight uploaded for `linear` on a device with
    /// `shader-f16`; [`GpuBackend::uses_f16`]).
    pub fn is_half(&self) -> bool {
        self.half
    }

    /// The bytes its elements take in the buffer (f16 elements padded to whole 32-bit words, the
    /// copy alignment).
    fn byte_len(&self) -> u64 {
        let n = crate::tensor::numel(&self.shape) as u64;
        if self.half {
            (n * 2).next_multiple_of(4)
        } else {
            n * 4
        }
    }

    /// Its elements from the bytes [`Self::byte_len`] read back.
    fn values(&self, bytes: &[u8]) -> Vec<f32> {
        let n = crate::tensor::numel(&self.shape);
        if self.half {
            bytes.chunks_exact(2).take(n).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect()
        } else {
            // A `Vec<u8>` need not be aligned for `f32`: copied, not cast in place.
            bytemuck::pod_collect_to_vec(&bytes[..n * 4])
        }
    }
}

/// The GPU backend. Cheap to clone (shares the device, caches and pool).
#[derive(Clone)]
pub struct GpuBackend {
    ctx: Arc<Context>,
    /// Every new tensor gets a fresh buffer with [`GUARD_BYTES`] of [`GUARD_WORD`] after its
    /// end ([`GpuBackend::with_guards`]).
    guards: bool,
}

/// Bytes after a guarded tensor's end that hold [`GUARD_WORD`].
const GUARD_BYTES: u64 = 256;

/// The guard pattern: a NaN no kernel produces (the quiet NaN of arithmetic is 0x7FC0_0000).
const GUARD_WORD: u32 = 0x7FBA_D0DD;

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuBackend({})", self.ctx.description)
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these locks leaves plain data behind; keep going.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl GpuBackend {
    /// Features a device must have for the engine (none beyond WebGPU's core).
    pub fn required_features() -> wgpu::Features {
        wgpu::Features::empty()
    }

    /// Limits a device must meet for the engine: WebGPU's defaults (the kernels use at most 12.5 KiB
    /// of workgroup memory, 256 invocations per workgroup and 6 bindings per pipeline). Larger
    /// tensors need a larger `max_storage_buffer_binding_size` and `max_buffer_size`; hosts that
    /// generate big batches should raise those two to what their adapter allows.
    pub fn required_limits() -> wgpu::Limits {
        wgpu::Limits::defaults()
    }

    /// The limits to request from `adapter` for a device the engine will use:
    /// [`Self::required_limits`] with the storage-size limits raised to the adapter's maxima
    /// (generation binds large tensors). [`Self::headless`] requests these, and a host that makes
    /// its own device for [`Self::from_wgpu`] should too. Fails with [`Error::GpuRequirements`]
    /// when the adapter does not meet the required limits.
    pub fn limits_for(adapter: &wgpu::Adapter) -> Result<wgpu::Limits> {
        let available = adapter.limits();
        let mut limits = Self::required_limits();
        if !limits.check_limits(&available) {
            return Err(Error::GpuRequirements(format!(
                "adapter {} does not meet {}",
                adapter.get_info().name,
                describe_limit_failures(&limits, &available)
            )));
        }
        limits.max_storage_buffer_binding_size = available.max_storage_buffer_binding_size;
        limits.max_buffer_size = available.max_buffer_size;
        Ok(limits)
    }

    /// Creates its own instance, adapter and device. `WGPU_BACKEND` (e.g. `vulkan`),
    /// `WGPU_POWER_PREF` and `WGPU_ADAPTER_NAME` (a substring of the adapter's name) choose
    /// among adapters. Storage-size limits are raised to the adapter's maxima. Subgroup
    /// operations are requested where the adapter has them, unless `DUETHOI_GPU_SUBGROUPS=0`,
    /// and so is `shader-f16` (for f16 weights, [`Self::uses_f16`]) unless `DUETHOI_GPU_F16=0`.
    pub fn headless() -> Result<Self> {
        crate::backend::block_on(Self::headless_async())
    }

    /// [`Self::headless`] as a future, for a browser page (WebGPU's adapter and device requests
    /// complete from the page's event loop).
    pub async fn headless_async() -> Result<Self> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = match std::env::var("WGPU_ADAPTER_NAME") {
            Ok(wanted) => {
                let wanted = wanted.to_lowercase();
                let adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                adapters
                    .into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&wanted))
                    .ok_or_else(|| {
                        Error::GpuUnavailable(format!(
                            "WGPU_ADAPTER_NAME={wanted:?} matches none of the adapters {names:?}"
                        ))
                    })?
            }
            Err(_) => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::from_env().unwrap_or(wgpu::PowerPreference::HighPerformance),
                    ..Default::default()
                })
                .await
                .map_err(|e| {
                    Error::GpuUnavailable(format!(
                        "no adapter found ({e}); on Linux without a GPU install Mesa's lavapipe (package mesa-vulkan-drivers)"
                    ))
                })?,
        };
        let limits = Self::limits_for(&adapter)?;
        let wanted_subgroups = wanted("DUETHOI_GPU_SUBGROUPS", wgpu::Features::SUBGROUP);
        let wanted_f16 = wanted("DUETHOI_GPU_F16", wgpu::Features::SHADER_F16);
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("duethoi"),
                // Timestamp queries where the adapter has them, for `time_kernels`; subgroup
                // operations for the row kernels' reductions and farthest point sampling's
                // argmax unless DUETHOI_GPU_SUBGROUPS=0; f16 for linear's weights unless
                // DUETHOI_GPU_F16=0.
                required_features: Self::required_features()
                    | (adapter.features()
                        & (wgpu::Features::TIMESTAMP_QUERY | wanted_subgroups | wanted_f16)),
                required_limits: limits,
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::GpuUnavailable(format!("could not create the device: {e}")))?;
        let info = adapter.get_info();
        let name = if info.name.is_empty() { "unnamed adapter" } else { info.name.as_str() };
        let driver = if info.driver.is_empty() { String::new() } else { format!(", {}", info.driver) };
        let description = format!("{name} ({:?}{driver})", info.backend);
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let gpu = Self::with_device(device, queue, description, software);
        #[cfg(target_arch = "wasm32")]
        {
            let refused = gpu.ctx.refused.clone();
            gpu.ctx.device.on_uncaptured_error(Arc::new(move |e| lock(&refused).push(e.to_string())));
        }
        Ok(gpu)
    }

    /// Borrows a host application's device and queue (the engine records and submits on that
    /// queue). Fails with [`Error::GpuRequirements`] if the device lacks
    /// [`Self::required_features`] or [`Self::required_limits`].
    pub fn from_wgpu(device: wgpu::Device, queue: wgpu::Queue) -> Result<Self> {
        let missing = Self::required_features() - device.features();
        if !missing.is_empty() {
            return Err(Error::GpuRequirements(format!("missing features {missing:?}")));
        }
        let required = Self::required_limits();
        let have = device.limits();
        if !required.check_limits(&have) {
            return Err(Error::GpuRequirements(describe_limit_failures(&required, &have)));
        }
        Ok(Self::with_device(device, queue, "host device".to_string(), false))
    }

    /// Whether the kernels use subgroup operations: the device has wgpu's `SUBGROUP` feature
    /// (requested by [`Self::headless`] where the adapter offers it; a host's device from
    /// [`Self::from_wgpu`] where the host enabled it), natively, and not
    /// [`Self::without_subgroups`].
    pub fn uses_subgroups(&self) -> bool {
        self.ctx.subgroups
    }

    /// The same device and queue with kernels that use no subgroup operations: for comparing the
    /// two, or working around a driver whose subgroups misbehave. It has its own pipelines,
    /// buffer pool and pending work; tensors move between the two only through the host.
    pub fn without_subgroups(&self) -> Self {
        self.variant(false, self.ctx.f16)
    }

    /// Whether [`Backend::upload_weight`] stores weights in f16 for `linear`: the device has
    /// wgpu's `SHADER_F16` (requested by [`Self::headless`] where the adapter offers it, unless
    /// `DUETHOI_GPU_F16=0`; a host's device from [`Self::from_wgpu`] where the host enabled
    /// it), natively, and not [`Self::without_f16`].
    pub fn uses_f16(&self) -> bool {
        self.ctx.f16
    }

    /// The same device and queue with every weight in f32, as on a device without
    /// `shader-f16`: for parity with the CPU reference to f32 rounding, or to compare the two.
    /// Like [`Self::without_subgroups`], a backend of its own.
    pub fn without_f16(&self) -> Self {
        self.variant(self.ctx.subgroups, false)
    }

    /// A backend of its own on the same device and queue, using subgroups and f16 weights only
    /// where both asked for and available.
    fn variant(&self, subgroups: bool, f16: bool) -> Self {
        let mut other = Self::with_device(
            self.ctx.device.clone(),
            self.ctx.queue.clone(),
            self.ctx.description.clone(),
            self.ctx.software,
        );
        let ctx = Arc::get_mut(&mut other.ctx).expect("just made");
        ctx.subgroups &= subgroups;
        ctx.f16 &= f16;
        other.guards = self.guards;
        other
    }

    fn with_device(device: wgpu::Device, queue: wgpu::Queue, description: String, software: bool) -> Self {
        let subgroups = has_native(&device, wgpu::Features::SUBGROUP);
        let f16 = has_native(&device, wgpu::Features::SHADER_F16);
        let pool = Arc::new(Mutex::new(BufferPool::default()));
        let dummy = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("duethoi.unused-binding"),
            size: MIN_BUFFER_BYTES,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        // Marked guarded so that it never joins the pool.
        let dummy =
            PooledBuffer { buffer: Some(dummy), class: MIN_BUFFER_BYTES, pool: pool.clone(), guarded: true };
        let dummy = GpuTensor::dense_tensor(vec![1], Arc::new(dummy), false);
        GpuBackend {
            ctx: Arc::new(Context {
                device,
                queue,
                description,
                software,
                kernels: Mutex::new(KernelCache::default()),
                pool,
                pending: Mutex::new(Pending::default()),
                dummy,
                refused: Arc::default(),
                submissions: Default::default(),
                read_backs: Default::default(),
                subgroups,
                f16,
            }),
            guards: false,
        }
    }

    /// The same device with guard words after every tensor it makes: each output gets a buffer
    /// of its own (never a pooled one), whose bytes past the tensor's end hold a pattern that
    /// [`Self::check_guard`] looks for, so a kernel that writes past its output is caught. For
    /// the op table's parity tests ([`crate::backend::cases`]); slower than the plain backend.
    pub fn with_guards(&self) -> Self {
        Self { ctx: self.ctx.clone(), guards: true }
    }

    /// Checks the guard words after `t` (made by a [`Self::with_guards`] backend; other tensors
    /// pass unchecked). Waits for pending work. An error says how many words were overwritten
    /// and where the first one is.
    pub fn check_guard(&self, t: &GpuTensor) -> Result<()> {
        // A view wrote nothing; its storage's guard is checked with that tensor.
        if !t.buf.guarded || t.is_view() {
            return Ok(());
        }
        let bytes = self.read_bytes(t.buffer(), t.byte_len(), GUARD_BYTES)?;
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&bytes);
        let hit: Vec<usize> = (0..words.len()).filter(|&i| words[i] != GUARD_WORD).collect();
        match hit.first() {
            None => Ok(()),
            Some(first) => Err(Error::Gpu(format!(
                "a kernel wrote past the end of a {:?} tensor: {} of the {} guard words after it changed, the first {first} words past its end",
                t.shape,
                hit.len(),
                words.len()
            ))),
        }
    }

    /// Whether [`GpuBackend::headless`] found only a software adapter (the adapter reports
    /// `DeviceType::Cpu`, as Mesa's lavapipe does); a borrowed host device counts as hardware.
    pub fn is_software(&self) -> bool {
        self.ctx.software
    }

    /// The device the engine runs on.
    pub fn device(&self) -> &wgpu::Device {
        &self.ctx.device
    }

    /// The queue the engine submits to.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.ctx.queue
    }

    /// Number of command buffers the engine has submitted on this device so far (a sampler
    /// submits one per denoising step; docs/engine.md "Submission").
    pub fn submissions(&self) -> usize {
        self.ctx.submissions.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Number of tensors the engine has read back to the host on this device so far
    /// ([`Backend::to_host`](crate::Backend::to_host) and its async form; docs/pipeline.md says
    /// which stages read back).
    pub fn read_backs(&self) -> usize {
        self.ctx.read_backs.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Number of distinct pipelines compiled so far (each variant once).
    pub fn cached_pipelines(&self) -> usize {
        lock(&self.ctx.kernels).pipelines.len()
    }

    /// Submits the pending encoder, if any, without waiting.
    fn flush(&self) {
        self.ctx.submit(&mut lock(&self.ctx.pending));
    }

    /// The pipeline of `key`, compiled on first use. A module or pipeline the device refuses
    /// (a validation error) is an [`Error::Gpu`] naming the shader files, the entry point and
    /// the constants, not a wgpu panic; nothing is cached for it.
    fn pipeline(&self, key: &PipelineKey) -> Result<Arc<CachedPipeline>> {
        let mut cache = lock(&self.ctx.kernels);
        if let Some(p) = cache.pipelines.get(key) {
            return Ok(p.clone());
        }
        let device = &self.ctx.device;
        // A browser page cannot wait for an error scope; there the device's uncaptured-error
        // handler reports a refused kernel instead.
        #[cfg(not(target_arch = "wasm32"))]
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = match cache.modules.get(&key.kernel) {
            Some(module) => module.clone(),
            None => device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(key.kernel.files(self.ctx.subgroups).last().expect("one file").0),
                source: wgpu::ShaderSource::Wgsl(key.kernel.source(self.ctx.subgroups).into()),
            }),
        };
        let constants: Vec<(&str, f64)> = key.constants.iter().map(|&(n, v)| (n, f64::from(v))).collect();
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(key.entry),
            layout: None,
            module: &module,
            entry_point: Some(key.entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        let layout = pipeline.get_bind_group_layout(0);
        #[cfg(not(target_arch = "wasm32"))]
        if let Some(error) = pollster::block_on(scope.pop()) {
            return Err(Error::Gpu(format!(
                "compiling {} entry '{}' with {:?}: {error}",
                key.kernel.file_names(self.ctx.subgroups).join(" + "),
                key.entry,
                key.constants
            )));
        }
        cache.modules.entry(key.kernel).or_insert(module);
        let cached = Arc::new(CachedPipeline { pipeline, layout });
        cache.pipelines.insert(key.clone(), cached.clone());
        Ok(cached)
    }

    /// A buffer of at least `bytes` from the pool.
    fn alloc(&self, bytes: u64) -> Result<Arc<PooledBuffer>> {
        let class = bytes.max(MIN_BUFFER_BYTES).next_power_of_two();
        let limits = self.ctx.device.limits();
        let max = limits.max_buffer_size.min(u64::from(limits.max_storage_buffer_binding_size));
        if bytes > max {
            return Err(Error::Gpu(format!(
                "a tensor of {bytes} bytes exceeds the device's storage buffer limit of {max} bytes"
            )));
        }
        // Round to the class but stay within the limit (the top class may not be a power of two).
        let size = class.min(max.max(MIN_BUFFER_BYTES));
        let reused = {
            let mut pool = lock(&self.ctx.pool);
            let found = pool.free.get_mut(&class).and_then(Vec::pop);
            if found.is_some() {
                pool.free_bytes -= class;
            }
            found
        };
        let buffer = reused.unwrap_or_else(|| {
            self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("duethoi.tensor"),
                size,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });
        Ok(Arc::new(PooledBuffer {
            buffer: Some(buffer),
            class,
            pool: self.ctx.pool.clone(),
            guarded: false,
        }))
    }

    /// A new buffer of `bytes` followed by [`GUARD_BYTES`] of [`GUARD_WORD`] (written before any
    /// work recorded from now on runs); it never goes back to the pool.
    fn alloc_guarded(&self, bytes: u64) -> Result<Arc<PooledBuffer>> {
        let size = (bytes + GUARD_BYTES).next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
        let buffer = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("duethoi.guarded-tensor"),
            size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let words = vec![GUARD_WORD; (GUARD_BYTES / 4) as usize];
        self.ctx.queue.write_buffer(&buffer, bytes, bytemuck::cast_slice(&words));
        Ok(Arc::new(PooledBuffer {
            buffer: Some(buffer),
            class: size,
            pool: self.ctx.pool.clone(),
            guarded: true,
        }))
    }

    /// An uninitialised output tensor of `shape`.
    pub(crate) fn empty(&self, shape: &[usize]) -> Result<GpuTensor> {
        let bytes = (crate::tensor::numel(shape) * 4) as u64;
        let buf = if self.guards { self.alloc_guarded(bytes)? } else { self.alloc(bytes)? };
        Ok(GpuTensor::dense_tensor(shape.to_vec(), buf, false))
    }

    /// Records `launch` into the pending encoder (nothing for an empty grid).
    pub(crate) fn launch(&self, launch: &Launch<'_>) -> Result<()> {
        self.launch_reading_views(launch, &[])
    }

    /// [`Self::launch`] for a kernel that reads the bindings at indices `strided` where their
    /// rows lie ([`GpuTensor::row_layout`], which the caller put in the parameters): a view
    /// there is bound as its storage, a view elsewhere as its dense copy.
    pub(crate) fn launch_reading_views(&self, launch: &Launch<'_>, strided: &[usize]) -> Result<()> {
        let mut dense = Vec::new();
        for (i, t) in launch.bindings.iter().enumerate() {
            if t.is_view() && !strided.contains(&i) {
                dense.push((i, self.contiguous(t)?));
            }
        }
        let buffers: Vec<&wgpu::Buffer> = launch
            .bindings
            .iter()
            .enumerate()
            .map(|(i, t)| dense.iter().find(|(j, _)| *j == i).map_or(t.buffer(), |(_, d)| d.buffer()))
            .collect();
        let mut constants = launch.constants.to_vec();
        let (groups, per_group) = match launch.grid {
            Grid::Threads { threads, per_group } => (grid_1d(threads, per_group)?, Some(per_group)),
            Grid::Groups { groups, per_group } => (groups, per_group),
        };
        if let Some(per_group) = per_group {
            constants.push((WORKGROUP_SIZE, per_group));
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let key = PipelineKey { kernel: launch.kernel, entry: launch.entry, constants };
        let cached = self.pipeline(&key)?;
        self.record(&key, &cached, &buffers, launch.params, groups);
        Ok(())
    }

    /// Records one dispatch of `cached` with `inputs` bound at 0.., `params` as a uniform after them.
    fn record(
        &self,
        key: &PipelineKey,
        cached: &CachedPipeline,
        inputs: &[&wgpu::Buffer],
        params: &[u8],
        groups: [u32; 3],
    ) {
        let uniform = self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("duethoi.params"),
            contents: params,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let mut entries: Vec<wgpu::BindGroupEntry> = inputs
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        entries.push(wgpu::BindGroupEntry {
            binding: inputs.len() as u32,
            resource: uniform.as_entire_binding(),
        });
        let bind_group = self.ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(key.entry),
            layout: &cached.layout,
            entries: &entries,
        });
        {
            let mut pending = lock(&self.ctx.pending);
            if pending.timing.as_ref().is_some_and(|t| t.full()) {
                self.ctx.submit(&mut pending);
            }
            let device = &self.ctx.device;
            let Pending { encoder, timing, .. } = &mut *pending;
            let encoder = encoder.get_or_insert_with(|| {
                device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("duethoi") })
            });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(key.entry),
                    timestamp_writes: timing.as_mut().map(|t| t.next(key.entry)),
                });
                pass.set_pipeline(&cached.pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
            }
            pending.dispatches += 1;
            if pending.dispatches >= MAX_PENDING_DISPATCHES {
                self.ctx.submit(&mut pending);
            }
        }
    }

    /// The tensor bound in place of an absent optional input.
    pub(crate) fn unused_binding(&self) -> &GpuTensor {
        &self.ctx.dummy
    }

    pub(crate) fn upload_host(&self, t: &HostTensor) -> Result<GpuTensor> {
        self.upload_bytes(t.shape(), bytemuck::cast_slice(t.data()), false)
    }

    /// [`Backend::upload_weight`]: in f16 where [`Self::uses_f16`] (each value rounded to the
    /// nearest f16; one outside its range fails rather than become infinite), else as
    /// [`Self::upload_host`].
    pub(crate) fn upload_weight_host(&self, t: &HostTensor) -> Result<GpuTensor> {
        if !self.ctx.f16 {
            return self.upload_host(t);
        }
        let mut bytes = crate::weights::f16_le_bytes(t.data()).map_err(|v| {
            Error::invalid(
                "upload_weight",
                format!("{v} is outside the f16 range (±65504); turn f16 weights off with DUETHOI_GPU_F16=0"),
            )
        })?;
        bytes.resize(bytes.len().next_multiple_of(4), 0);
        self.upload_bytes(t.shape(), &bytes, true)
    }

    /// A new tensor of `shape` holding `bytes` (f32 elements, or f16 pairs where `half`).
    fn upload_bytes(&self, shape: &[usize], bytes: &[u8], half: bool) -> Result<GpuTensor> {
        // A pooled buffer may still be read by recorded, unsubmitted work, and `write_buffer` lands
        // before the next submission. So, with the pending encoder locked (no other thread can
        // record in between), submit it first, then take the buffer and write.
        let mut pending = lock(&self.ctx.pending);
        self.ctx.submit(&mut pending);
        let len = bytes.len() as u64;
        let buf = if self.guards { self.alloc_guarded(len)? } else { self.alloc(len)? };
        let out = GpuTensor::dense_tensor(shape.to_vec(), buf, half);
        if !bytes.is_empty() {
            self.ctx.queue.write_buffer(out.buffer(), 0, bytes);
        }
        drop(pending);
        Ok(out)
    }

    pub(crate) fn download(&self, t: &GpuTensor) -> Result<HostTensor> {
        crate::backend::block_on(self.download_async(t))
    }

    /// The tensor's values once the device has copied them out ([`Backend::to_host_async`]).
    pub(crate) async fn download_async(&self, t: &GpuTensor) -> Result<HostTensor> {
        self.ctx.read_backs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if t.byte_len() == 0 {
            return HostTensor::new(&t.shape, Vec::new());
        }
        let t = &self.contiguous(t)?;
        let bytes = self.read_bytes_async(t.buffer(), 0, t.byte_len()).await?;
        HostTensor::new(&t.shape, t.values(&bytes))
    }

    /// The tensors' values, copied out together into one buffer after one wait
    /// ([`Backend::to_host_all_async`]); one read-back for all of them.
    pub(crate) async fn download_all_async(&self, ts: &[&GpuTensor]) -> Result<Vec<HostTensor>> {
        self.ctx.read_backs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let ts = ts.iter().map(|t| self.contiguous(t)).collect::<Result<Vec<_>>>()?;
        let regions: Vec<(&wgpu::Buffer, u64, u64)> =
            ts.iter().filter(|t| t.byte_len() > 0).map(|t| (t.buffer(), 0, t.byte_len())).collect();
        let bytes = if regions.is_empty() { Vec::new() } else { self.read_regions_async(&regions).await? };
        let mut start = 0;
        ts.iter()
            .map(|t| {
                let len = t.byte_len() as usize;
                let out = HostTensor::new(&t.shape, t.values(&bytes[start..start + len]));
                start += len;
                out
            })
            .collect()
    }

    /// `len` bytes of `buffer` from `offset`, after the work recorded so far.
    fn read_bytes(&self, buffer: &wgpu::Buffer, offset: u64, len: u64) -> Result<Vec<u8>> {
        crate::backend::block_on(self.read_bytes_async(buffer, offset, len))
    }

    /// [`Self::read_bytes`] as a future. Natively it polls the device until the copy is mapped
    /// before it returns; in a browser the map completes from the page's event loop, and the
    /// future resolves then.
    async fn read_bytes_async(&self, buffer: &wgpu::Buffer, offset: u64, len: u64) -> Result<Vec<u8>> {
        self.read_regions_async(&[(buffer, offset, len)]).await
    }

    /// The bytes of `regions` (buffer, offset, length; offsets and lengths multiples of 4),
    /// one after the other, copied into one staging buffer behind the work recorded so far and
    /// mapped after one wait.
    async fn read_regions_async(&self, regions: &[(&wgpu::Buffer, u64, u64)]) -> Result<Vec<u8>> {
        let total: u64 = regions.iter().map(|r| r.2).sum();
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("duethoi.readback"),
            size: total,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        {
            // Record the copy behind the pending work and submit while holding the lock, so
            // submissions keep the order in which work was recorded.
            let mut pending = lock(&self.ctx.pending);
            let device = &self.ctx.device;
            let encoder = pending.encoder.get_or_insert_with(|| {
                device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("duethoi") })
            });
            let mut at = 0;
            for &(buffer, offset, len) in regions {
                encoder.copy_buffer_to_buffer(buffer, offset, &staging, at, len);
                at += len;
            }
            self.ctx.submit(&mut pending);
        }
        let mapped = Mapped::default();
        let signal = mapped.clone();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| signal.complete(r));
        self.wait()?;
        mapped.await.map_err(|e| Error::Gpu(format!("mapping the read-back buffer failed: {e}")))?;
        if let Some(first) = lock(&self.ctx.refused).first() {
            return Err(Error::Gpu(format!("the device refused the engine's work: {first}")));
        }
        let data = {
            let view = staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| Error::Gpu(format!("reading the mapped read-back buffer failed: {e}")))?;
            view.to_vec()
        };
        staging.unmap();
        Ok(data)
    }

    fn wait(&self) -> Result<()> {
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(format!("waiting for the device failed: {e}")))
    }

    pub(crate) fn submit_and_wait(&self) -> Result<()> {
        self.flush();
        self.wait()
    }

    pub(crate) fn description(&self) -> &str {
        &self.ctx.description
    }

    /// `t` under `shape` (same element count): the same storage, a view staying one while its
    /// rows stay rows; a view under another last axis is its dense copy.
    pub(crate) fn view(&self, t: &GpuTensor, shape: &[usize]) -> Result<GpuTensor> {
        if t.view.is_some() && shape.last() != t.shape.last() {
            let dense = self.contiguous(t)?;
            return Ok(GpuTensor::dense_tensor(shape.to_vec(), dense.buf, dense.half));
        }
        Ok(GpuTensor { shape: shape.to_vec(), ..t.clone() })
    }

    /// `t` with its elements row-major from 0: itself, or a view's dense copy, recorded the
    /// first time it is asked for and shared by the view's clones.
    pub fn contiguous(&self, t: &GpuTensor) -> Result<GpuTensor> {
        if t.view.is_none() {
            return Ok(t.clone());
        }
        let buf = match t.dense.get() {
            Some(buf) => buf.clone(),
            None => {
                let out = crate::backend::ops::layout::dense_copy(self, t)?;
                t.dense.get_or_init(|| out.buf).clone()
            }
        };
        Ok(GpuTensor::dense_tensor(t.shape.clone(), buf, t.half))
    }
}

impl Context {
    /// Submits the pending encoder (after resolving its timestamp queries when kernels are
    /// timed). Callers hold the pending lock, which makes the queue's order the order in which
    /// work was recorded; pooled-buffer reuse relies on that.
    fn submit(&self, pending: &mut Pending) {
        pending.dispatches = 0;
        if let Some(mut encoder) = pending.encoder.take() {
            if let Some(timing) = pending.timing.as_mut() {
                timing.resolve(&self.device, &mut encoder);
            }
            self.queue.submit([encoder.finish()]);
            self.submissions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

/// The outcome of a `map_async`, as a future: the map callback completes it (natively inside
/// the device poll, in a browser from the event loop) and wakes whoever awaits it.
#[derive(Clone, Default)]
struct Mapped(Arc<Mutex<MapState>>);

#[derive(Default)]
struct MapState {
    result: Option<std::result::Result<(), wgpu::BufferAsyncError>>,
    waker: Option<std::task::Waker>,
}

impl Mapped {
    fn complete(&self, result: std::result::Result<(), wgpu::BufferAsyncError>) {
        let mut state = lock(&self.0);
        state.result = Some(result);
        if let Some(waker) = state.waker.take() {
            waker.wake();
        }
    }
}

impl std::future::Future for Mapped {
    type Output = std::result::Result<(), wgpu::BufferAsyncError>;

    fn poll(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Self::Output> {
        let mut state = lock(&self.0);
        match state.result.take() {
            Some(result) => std::task::Poll::Ready(result),
            None => {
                state.waker = Some(cx.waker().clone());
                std::task::Poll::Pending
            }
        }
    }
}

/// The optional `feature` (subgroups, `shader-f16`) where the engine uses it: natively only. In a
/// browser page WGSL would also need `enable subgroups;`, which naga does not yet accept, and the
/// f16 kernel is untested there.
fn native(feature: wgpu::Features) -> wgpu::Features {
    if cfg!(target_arch = "wasm32") {
        wgpu::Features::empty()
    } else {
        feature
    }
}

/// [`native`]`(feature)`, unless the environment variable `switch` is `0`.
fn wanted(switch: &str, feature: wgpu::Features) -> wgpu::Features {
    match std::env::var(switch).as_deref() {
        Ok("0") => wgpu::Features::empty(),
        _ => native(feature),
    }
}

/// Whether `device` has `feature` and the engine uses it there ([`native`]).
fn has_native(device: &wgpu::Device, feature: wgpu::Features) -> bool {
    let feature = native(feature);
    !feature.is_empty() && device.features().contains(feature)
}

fn describe_limit_failures(required: &wgpu::Limits, have: &wgpu::Limits) -> String {
    let mut failures = Vec::new();
    required.check_limits_with_fail_fn(have, false, |name, want, got| {
        failures.push(format!("{name}: needs {want}, device has {got}"));
    });
    failures.join("; ")
}

/// Sizes the kernels index with `u32`; larger tensors are refused rather than wrapped.
pub(crate) fn u32_of(what: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v)
        .map_err(|_| Error::invalid(what, format!("{v} exceeds the GPU kernels' 32-bit indexing")))
}

/// A 1-D grid of `threads` threads in workgroups of `per_group`, folded onto two axes when one
/// would exceed the per-axis limit (kernels recover the flat index from `num_workgroups`).
pub(crate) fn grid_1d(threads: usize, per_group: u32) -> Result<[u32; 3]> {
    let groups = threads.div_ceil(per_group as usize);
    let x = groups.min(MAX_GROUPS_PER_AXIS as usize);
    let y = if x == 0 { 0 } else { groups.div_ceil(x) };
    if y > MAX_GROUPS_PER_AXIS as usize {
        return Err(Error::invalid("GPU dispatch", format!("{threads} threads exceed the dispatch limit")));
    }
    Ok([x as u32, y as u32, 1])
}

#[cfg(test)]
mod tests {
    use super::{GpuBackend, Grid, Kernel, Launch};
    use crate::error::Error;

    fn gpu() -> Option<GpuBackend> {
        match GpuBackend::headless() {
            Ok(gpu) => Some(gpu),
            Err(e) if std::env::var_os("CI").is_some() => panic!("CI must run the GPU tests: {e}"),
            Err(e) => {
                eprintln!("\n*** SKIPPING a GPU test: {e} ***\n");
                None
            }
        }
    }

    #[test]
    fn a_pipeline_the_device_refuses_is_an_error_naming_its_shader_entry_and_constants() {
        let Some(gpu) = gpu() else { return };
        let out = gpu.empty(&[4]).unwrap();
        let params = [4u32, 0, 0, 0, 0, 0, 0, 0]; // RngParams: n, seed, stream, padding
        let launch = |entry: &'static str, constants: &'static [(&'static str, u32)]| {
            gpu.launch(&Launch {
                kernel: Kernel::Rng,
                entry,
                constants,
                bindings: &[&out],
                params: bytemuck::cast_slice(&params),
                grid: Grid::Threads { threads: 4, per_group: 64 },
            })
        };
        for (entry, constants, needle) in [
            ("no_such_entry", &[][..], "no_such_entry"),
            ("randn", &[("NO_SUCH_CONSTANT", 1)][..], "NO_SUCH_CONSTANT"),
        ] {
            match launch(entry, constants) {
                Err(Error::Gpu(message)) => {
                    assert!(message.contains("rng.wgsl") && message.contains(needle), "{message}");
                }
                other => panic!("{entry} {constants:?}: expected Error::Gpu, got {other:?}"),
            }
        }
        assert_eq!(gpu.cached_pipelines(), 0, "nothing cached for a refused pipeline");
        // The device is still usable: the real entry compiles and runs.
        launch("randn", &[]).unwrap();
        gpu.submit_and_wait().unwrap();
        assert_eq!(gpu.cached_pipelines(), 1);
    }

    #[test]
    fn a_kernel_writing_past_its_output_is_caught_by_the_guard_words() {
        let Some(gpu) = gpu() else { return };
        let guarded = gpu.with_guards();
        let out = guarded.empty(&[3]).unwrap();
        let ramp = |n: u32| {
            // RampParams: n, start, step, padding.
            let params = [n, 0f32.to_bits(), 1f32.to_bits(), 0];
            guarded.launch(&Launch {
                kernel: Kernel::Elementwise,
                entry: "ramp",
                constants: &[],
                bindings: &[&out],
                params: bytemuck::cast_slice(&params),
                grid: Grid::Threads { threads: n as usize, per_group: 64 },
            })
        };
        ramp(3).unwrap();
        guarded.check_guard(&out).unwrap();
        // Told the tensor has 5 elements, the kernel writes two words past its end.
        ramp(5).unwrap();
        let err = guarded.check_guard(&out).unwrap_err().to_string();
        assert!(err.contains("2 of the 64 guard words"), "{err}");
        // A plain backend's tensors carry no guard to check.
        gpu.check_guard(&gpu.empty(&[3]).unwrap()).unwrap();
    }
}
