//! Recycled storage for CPU tensors.
//!
//! glibc serves every allocation above its mmap threshold (128 KiB to 32 MiB, adapting) with a
//! fresh mapping, so each new large tensor costs a page fault and a zeroed page per 4 KiB on first
//! touch, and freeing it unmaps it again. A DualFormer block allocates some 150 MB of activations
//! per call; without reuse it spent a quarter of its time in the kernel doing exactly that. Here a
//! dropped tensor's buffer goes back to a pool, and a later tensor of the same size class takes it,
//! already mapped and still holding old values that its op overwrites.
//!
//! The pool keeps at most [`MAX_POOLED_BYTES`]; buffers beyond that, and small ones that the
//! allocator recycles well on its own, are freed as usual.

use std::collections::BTreeMap;
use std::ops::Deref;
use std::sync::Mutex;

/// Buffers below this many elements (128 KiB) come from and go back to the allocator directly.
const MIN_POOLED_LEN: usize = 32 * 1024;

/// The most memory the pool keeps for reuse (as the GPU backend's buffer pool).
const MAX_POOLED_BYTES: usize = 1 << 30;

/// Free buffers by size class, and the bytes they hold.
struct Pool {
    free: BTreeMap<usize, Vec<Vec<f32>>>,
    bytes: usize,
}

static POOL: Mutex<Pool> = Mutex::new(Pool { free: BTreeMap::new(), bytes: 0 });

/// The capacity a buffer of `len` elements gets: `len` rounded up to a step of a quarter of the
/// power of two below it, so that a buffer serves nearby sizes and wastes under a quarter of `len`.
fn size_class(len: usize) -> usize {
    let step = (len.next_power_of_two() / 8).max(1);
    len.next_multiple_of(step)
}

/// A tensor's storage: `len` initialised elements, given back to the pool when dropped.
#[derive(Debug)]
pub(crate) struct Buffer(Vec<f32>);

impl Buffer {
    /// A buffer of `len` elements with unspecified (but initialised) values, for an op that
    /// overwrites every element.
    pub(crate) fn uninitialised(len: usize) -> Self {
        if len < MIN_POOLED_LEN {
            return Buffer(vec![0.0; len]);
        }
        let class = size_class(len);
        let recycled = {
            let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
            let buf = pool.free.get_mut(&class).and_then(Vec::pop);
            if let Some(b) = &buf {
                pool.bytes -= b.capacity() * size_of::<f32>();
            }
            buf
        };
        let mut data = recycled.unwrap_or_else(|| Vec::with_capacity(class));
        // Only the part that was never written before needs values.
        data.resize(len, 0.0);
        Buffer(data)
    }

    /// A buffer holding a copy of `src`.
    pub(crate) fn copied(src: &[f32]) -> Self {
        let mut b = Self::uninitialised(src.len());
        b.0.copy_from_slice(src);
        b
    }

    /// The elements, to be written by the op that creates the tensor.
    pub(crate) fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

impl Deref for Buffer {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        let data = std::mem::take(&mut self.0);
        let bytes = data.capacity() * size_of::<f32>();
        if data.capacity() < MIN_POOLED_LEN || data.capacity() != size_class(data.capacity()) {
            return;
        }
        let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
        if pool.bytes + bytes <= MAX_POOLED_BYTES {
            pool.bytes += bytes;
            pool.free.entry(data.capacity()).or_default().push(data);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_classes_round_up_by_at_most_a_quarter() {
        for len in [1usize, 3, 1000, 32 * 1024, 100_000, 1_310_720, 5_242_880, 123_456_789] {
            let c = size_class(len);
            assert!(c >= len && (c - len) * 4 <= len, "{len} -> {c}");
            assert_eq!(size_class(c), c, "a class is its own class");
        }
    }

    #[test]
    fn a_dropped_buffer_is_reused_for_a_size_of_its_class() {
        let len = 3 * MIN_POOLED_LEN + 5;
        let mut a = Buffer::uninitialised(len);
        a.as_mut_slice().fill(7.0);
        let ptr = a.as_ptr();
        drop(a);
        // Other tests may take it first; the buffer is then simply a new one.
        let b = Buffer::uninitialised(len - 3);
        assert_eq!(b.len(), len - 3);
        if b.as_ptr() == ptr {
            assert!(b.iter().all(|&v| v == 7.0), "a recycled buffer keeps its values");
        }
    }
}
