//! Per-kernel GPU times from timestamp queries ([`GpuBackend::time_kernels`]): each compute
//! pass recorded while timing is on writes a timestamp at its start and end into a query set;
//! the queries are resolved into a buffer before each submission and read back at the end.

use super::{lock, GpuBackend};
use crate::error::{Error, Result};

/// Passes one query set holds (two queries each; WebGPU allows 4096 queries a set).
const TIMED_PASSES: u32 = 2048;

/// One kernel's share of the timed work.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelTime {
    /// The WGSL entry point (`linear`, `attention_tiled`, `layer_norm_modulate`, …).
    pub entry: &'static str,
    /// How many dispatches of it ran.
    pub dispatches: usize,
    /// Their summed time on the device, from the passes' start and end timestamps.
    pub seconds: f64,
}

/// The kernels of one timed piece of work, the slowest first.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KernelTimes {
    pub kernels: Vec<KernelTime>,
}

impl KernelTimes {
    /// All kernels' device time.
    pub fn total_seconds(&self) -> f64 {
        self.kernels.iter().map(|k| k.seconds).sum()
    }

    /// All dispatches.
    pub fn dispatches(&self) -> usize {
        self.kernels.iter().map(|k| k.dispatches).sum()
    }
}

/// Timing state while [`GpuBackend::time_kernels`] runs.
pub(super) struct Timing {
    query_set: wgpu::QuerySet,
    /// The entries of the passes in the current encoder, in query order.
    labels: Vec<&'static str>,
    /// Earlier encoders' entries with the buffer their ticks were resolved into.
    resolved: Vec<(Vec<&'static str>, wgpu::Buffer)>,
}

impl Timing {
    fn new(device: &wgpu::Device) -> Self {
        let query_set = device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("duethoi.kernel-times"),
            ty: wgpu::QueryType::Timestamp,
            count: 2 * TIMED_PASSES,
        });
        Timing { query_set, labels: Vec::new(), resolved: Vec::new() }
    }

    /// Whether the query set has no room for another pass (the encoder must be submitted).
    pub(super) fn full(&self) -> bool {
        self.labels.len() as u32 >= TIMED_PASSES
    }

    /// The timestamp writes of the next pass, an `entry` dispatch.
    pub(super) fn next(&mut self, entry: &'static str) -> wgpu::ComputePassTimestampWrites<'_> {
        let begin = 2 * self.labels.len() as u32;
        self.labels.push(entry);
        wgpu::ComputePassTimestampWrites {
            query_set: &self.query_set,
            beginning_of_pass_write_index: Some(begin),
            end_of_pass_write_index: Some(begin + 1),
        }
    }

    /// Records, at the end of `encoder`, the resolve of its passes' queries.
    pub(super) fn resolve(&mut self, device: &wgpu::Device, encoder: &mut wgpu::CommandEncoder) {
        if self.labels.is_empty() {
            return;
        }
        let queries = 2 * self.labels.len() as u32;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("duethoi.kernel-ticks"),
            size: u64::from(queries) * 8,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        encoder.resolve_query_set(&self.query_set, 0..queries, &buffer, 0);
        self.resolved.push((std::mem::take(&mut self.labels), buffer));
    }
}

impl GpuBackend {
    /// Whether the device can time kernels ([`Self::time_kernels`]): it has
    /// `Features::TIMESTAMP_QUERY` ([`Self::headless`] asks for it where the adapter has it).
    pub fn can_time_kernels(&self) -> bool {
        self.ctx.device.features().contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Runs `work` with every kernel it records timed on the device, then waits for it and
    /// returns its result with the kernels' times. Fails with [`Error::GpuRequirements`] on a
    /// device without timestamp queries, and with [`Error::Gpu`] when timing is on already
    /// (another thread's `time_kernels` on the same device).
    pub fn time_kernels<T>(&self, work: impl FnOnce() -> Result<T>) -> Result<(T, KernelTimes)> {
        if !self.can_time_kernels() {
            return Err(Error::GpuRequirements(
                "timing kernels needs the TIMESTAMP_QUERY feature, which the device lacks".into(),
            ));
        }
        {
            let mut pending = lock(&self.ctx.pending);
            if pending.timing.is_some() {
                return Err(Error::Gpu("kernels are being timed already on this device".into()));
            }
            // Work recorded before stays untimed.
            self.ctx.submit(&mut pending);
            pending.timing = Some(Timing::new(&self.ctx.device));
        }
        let out = work();
        let timing = {
            let mut pending = lock(&self.ctx.pending);
            self.ctx.submit(&mut pending);
            pending.timing.take().expect("timing is on")
        };
        let out = out?;
        let period_s = f64::from(self.ctx.queue.get_timestamp_period()) * 1e-9;
        let mut kernels: Vec<KernelTime> = Vec::new();
        for (labels, buffer) in &timing.resolved {
            let bytes = self.read_bytes(buffer, 0, buffer.size())?;
            let ticks: Vec<u64> = bytemuck::pod_collect_to_vec(&bytes);
            for (entry, pair) in labels.iter().zip(ticks.chunks_exact(2)) {
                let seconds = pair[1].saturating_sub(pair[0]) as f64 * period_s;
                match kernels.iter_mut().find(|k| k.entry == *entry) {
                    Some(k) => {
                        k.dispatches += 1;
                        k.seconds += seconds;
                    }
                    None => kernels.push(KernelTime { entry, dispatches: 1, seconds }),
                }
            }
        }
        kernels.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
        Ok((out, KernelTimes { kernels }))
    }
}
