// The workgroup reductions of the row kernels (norm.wgsl) and of farthest point sampling
// (pointnet.wgsl) through workgroup memory: a tree of log2(threads) halvings with a barrier after
// each. reduce_subgroup.wgsl defines the same `Lanes`, `workgroup_reduce` and `workgroup_argmax`
// on subgroup operations; the engine compiles that one instead where the device has subgroups
// (src/backend/gpu/mod.rs, `Kernel::files`). `threads` is the workgroup's size: a power of two of
// at most REDUCE_THREADS_MAX, the same for every thread.

// A thread's place in its workgroup (an entry point's input).
struct Lanes {
    @builtin(local_invocation_index) index: u32,
}

const REDUCE_THREADS_MAX: u32 = 256u;
var<workgroup> reduce_value: array<f32, REDUCE_THREADS_MAX>;
var<workgroup> reduce_index: array<u32, REDUCE_THREADS_MAX>;

// Sum (or, with `take_max`, maximum) of `v` over the workgroup; every thread gets the result.
fn workgroup_reduce(lanes: Lanes, threads: u32, v: f32, take_max: bool) -> f32 {
    let lid = lanes.index;
    reduce_value[lid] = v;
    workgroupBarrier();
    for (var stride = threads / 2u; stride > 0u; stride /= 2u) {
        if (lid < stride) {
            let other = reduce_value[lid + stride];
            reduce_value[lid] = select(reduce_value[lid] + other, max(reduce_value[lid], other), take_max);
        }
        workgroupBarrier();
    }
    let total = reduce_value[0];
    workgroupBarrier();
    return total;
}

// The index `i` of the thread with the largest `v` (of those with the largest, the lowest
// index); every thread gets it. `v` is finite.
fn workgroup_argmax(lanes: Lanes, threads: u32, v: f32, i: u32) -> u32 {
    let lid = lanes.index;
    reduce_value[lid] = v;
    reduce_index[lid] = i;
    workgroupBarrier();
    for (var stride = threads / 2u; stride > 0u; stride /= 2u) {
        if (lid < stride) {
            let ov = reduce_value[lid + stride];
            let oi = reduce_index[lid + stride];
            if (ov > reduce_value[lid] || (ov == reduce_value[lid] && oi < reduce_index[lid])) {
                reduce_value[lid] = ov;
                reduce_index[lid] = oi;
            }
        }
        workgroupBarrier();
    }
    let best = reduce_index[0];
    workgroupBarrier();
    return best;
}
