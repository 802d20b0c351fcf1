// The workgroup reduction of the row-wise kernels (norm.wgsl) through workgroup memory: a tree of
// log2(WG) halvings with a barrier after each. reduce_subgroup.wgsl defines the same `Lanes` and
// `workgroup_reduce` on subgroup operations; the engine compiles that one instead where the device
// has subgroups (src/backend/gpu/mod.rs, `Kernel::files`).

// A thread's place in its workgroup (an entry point's input).
struct Lanes {
    @builtin(local_invocation_index) index: u32,
}

// Sum (or, with `take_max`, maximum) of `v` over the workgroup; every thread gets the result.
fn workgroup_reduce(lanes: Lanes, v: f32, take_max: bool) -> f32 {
    let lid = lanes.index;
    partial[lid] = v;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride /= 2u) {
        if (lid < stride) {
            let other = partial[lid + stride];
            partial[lid] = select(partial[lid] + other, max(partial[lid], other), take_max);
        }
        workgroupBarrier();
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}
