// The workgroup reductions of the row kernels (norm.wgsl) and of farthest point sampling
// (pointnet.wgsl) on subgroup operations, for devices with wgpu's SUBGROUP feature: each subgroup
// reduces in registers (subgroupAdd, subgroupMax, subgroupMin), its first thread leaves the result
// in workgroup memory, and after one barrier each subgroup reduces those results again (4 of them
// for a 128-thread workgroup at 32 lanes). Same interface as reduce_shared.wgsl, which the
// engine compiles instead elsewhere; `threads` is unused here.

// A thread's place in its workgroup and its subgroup (an entry point's input).
struct Lanes {
    @builtin(local_invocation_index) index: u32,
    @builtin(subgroup_invocation_id) in_subgroup: u32,
    @builtin(subgroup_size) size: u32,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(num_subgroups) subgroups: u32,
}

const REDUCE_THREADS_MAX: u32 = 256u;
var<workgroup> reduce_value: array<f32, REDUCE_THREADS_MAX>;
var<workgroup> reduce_index: array<u32, REDUCE_THREADS_MAX>;

// −∞, the identity of the maximum.
const NEG_INF_BITS: u32 = 0xff800000u;

// Sum (or, with `take_max`, maximum) of `v` over the workgroup; every thread gets the result.
// Each subgroup reduces its own values, then every subgroup reduces the subgroups' results
// (each lane a strided share of them), so no thread walks the whole list.
fn workgroup_reduce(lanes: Lanes, threads: u32, v: f32, take_max: bool) -> f32 {
    var mine: f32;
    if (take_max) {
        mine = subgroupMax(v);
    } else {
        mine = subgroupAdd(v);
    }
    if (lanes.in_subgroup == 0u) {
        reduce_value[lanes.subgroup] = mine;
    }
    workgroupBarrier();
    var share = select(0.0, bitcast<f32>(NEG_INF_BITS), take_max);
    for (var s = lanes.in_subgroup; s < lanes.subgroups; s += lanes.size) {
        share = select(share + reduce_value[s], max(share, reduce_value[s]), take_max);
    }
    var total: f32;
    if (take_max) {
        total = subgroupMax(share);
    } else {
        total = subgroupAdd(share);
    }
    workgroupBarrier();
    return total;
}

// The larger of two (value, index) candidates; of equal values, the lower index.
fn better(v: f32, i: u32, than_v: f32, than_i: u32) -> bool {
    return v > than_v || (v == than_v && i < than_i);
}

// The index `i` of the thread whose `v` is largest (of those, the lowest index) among the
// `v == top` candidates of a subgroup: the lowest index where the subgroup's maximum is.
fn subgroup_argmax(v: f32, i: u32) -> vec2<u32> {
    let top = subgroupMax(v);
    return vec2<u32>(bitcast<u32>(top), subgroupMin(select(0xffffffffu, i, v == top)));
}

// The index `i` of the thread with the largest `v` (of those with the largest, the lowest
// index); every thread gets it. `v` is finite. Two levels, as in `workgroup_reduce`.
fn workgroup_argmax(lanes: Lanes, threads: u32, v: f32, i: u32) -> u32 {
    let mine = subgroup_argmax(v, i);
    if (lanes.in_subgroup == 0u) {
        reduce_value[lanes.subgroup] = bitcast<f32>(mine.x);
        reduce_index[lanes.subgroup] = mine.y;
    }
    workgroupBarrier();
    var share_v = bitcast<f32>(NEG_INF_BITS);
    var share_i = 0xffffffffu;
    for (var s = lanes.in_subgroup; s < lanes.subgroups; s += lanes.size) {
        if (better(reduce_value[s], reduce_index[s], share_v, share_i)) {
            share_v = reduce_value[s];
            share_i = reduce_index[s];
        }
    }
    let best = subgroup_argmax(share_v, share_i).y;
    workgroupBarrier();
    return best;
}
