// The workgroup reduction of the row-wise kernels (norm.wgsl) on subgroup operations, for devices
// with wgpu's SUBGROUP feature: each subgroup reduces in registers (subgroupAdd / subgroupMax),
// its first thread leaves the result in workgroup memory, and after one barrier every thread
// combines the subgroups' results (4 of them for a 128-thread workgroup at 32 lanes). Same
// interface as reduce_shared.wgsl, which the engine compiles instead elsewhere.

// A thread's place in its workgroup and its subgroup (an entry point's input).
struct Lanes {
    @builtin(local_invocation_index) index: u32,
    @builtin(subgroup_invocation_id) in_subgroup: u32,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(num_subgroups) subgroups: u32,
}

// Sum (or, with `take_max`, maximum) of `v` over the workgroup; every thread gets the result.
fn workgroup_reduce(lanes: Lanes, v: f32, take_max: bool) -> f32 {
    var mine: f32;
    if (take_max) {
        mine = subgroupMax(v);
    } else {
        mine = subgroupAdd(v);
    }
    if (lanes.in_subgroup == 0u) {
        partial[lanes.subgroup] = mine;
    }
    workgroupBarrier();
    var total = partial[0];
    for (var s = 1u; s < lanes.subgroups; s++) {
        total = select(total + partial[s], max(total, partial[s]), take_max);
    }
    workgroupBarrier();
    return total;
}
