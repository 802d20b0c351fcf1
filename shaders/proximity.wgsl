// Proximity between query points and a posed object's triangle soup (DESIGN.md §4, §5).
//   nearest_triangle: one thread per query point, WORKGROUP_SIZE (= TILE) per workgroup. The workgroup walks the soup
//     in tiles of TILE triangles staged in workgroup memory (each thread loads one triangle),
//     and each thread keeps the closest point found so far: closest point on a triangle by its
//     Voronoi regions (Ericson, Real-Time Collision Detection, §5.1.5). Ties keep the lowest
//     triangle index. Workgroups (x, y) cover the points of one batch element, z is the batch
//     element; each element reads its own soup, or all read one (soup_stride = 0).
//   proxi_cue: one thread per joint, the ProxiRefine cue [joint − nearest (3), d, exp(−η d)] and
//     the mask d < threshold.
// A triangle is three vec4: (a, part id), (b, face id), (c, unused); ids are exact f32 integers.

// Triangles staged per tile. The engine launches these kernels with WORKGROUP_SIZE equal to it
// (`POINTS_PER_GROUP`): thread `lid` stages triangle `lid` of every tile.
const TILE: u32 = 64u;

// ---- nearest_triangle ------------------------------------------------------------------------

struct NearestParams {
    points: u32,      // query points per batch element
    triangles: u32,   // triangles per soup
    soup_stride: u32, // vec4s from one batch element's soup to the next (0: one shared soup)
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> n_points: array<f32>;
@group(0) @binding(1) var<storage, read> n_soup: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> n_nearest: array<f32>;
@group(0) @binding(3) var<storage, read_write> n_distance: array<f32>;
@group(0) @binding(4) var<storage, read_write> n_part_face: array<f32>;
@group(0) @binding(5) var<uniform> n_p: NearestParams;

var<workgroup> tile: array<vec4<f32>, 192>; // TILE · 3

// Closest point to p on segment ab (a for a zero-length segment).
fn closest_on_segment(p: vec3<f32>, a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    let ab = b - a;
    let len2 = dot(ab, ab);
    let t = select(0.0, clamp(dot(p - a, ab) / len2, 0.0, 1.0), len2 > 0.0);
    return a + t * ab;
}

// Closest point to p on triangle abc (Ericson §5.1.5): vertex regions, then edge regions, then
// the face. A triangle without area (collinear corners) has no face region; its points are those
// of its longest edge.
fn closest_on_triangle(p: vec3<f32>, a: vec3<f32>, b: vec3<f32>, c: vec3<f32>) -> vec3<f32> {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if (d1 <= 0.0 && d2 <= 0.0) {
        return a;
    }
    let bp = p - b;
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if (d3 >= 0.0 && d4 <= d3) {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
        return a + (d1 / (d1 - d3)) * ab;
    }
    let cp = p - c;
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if (d6 >= 0.0 && d5 <= d6) {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
        return a + (d2 / (d2 - d6)) * ac;
    }
    let va = d3 * d6 - d5 * d4;
    if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
        return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
    }
    let area2 = va + vb + vc;
    if (area2 > 0.0) {
        return a + (vb / area2) * ab + (vc / area2) * ac;
    }
    let bc = c - b;
    let lab = dot(ab, ab);
    let lac = dot(ac, ac);
    let lbc = dot(bc, bc);
    if (lab >= lac && lab >= lbc) {
        return closest_on_segment(p, a, b);
    }
    if (lac >= lbc) {
        return closest_on_segment(p, a, c);
    }
    return closest_on_segment(p, b, c);
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn nearest_triangle(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid3: vec3<u32>,
) {
    let lid = lid3.x;
    let i = flat_index(wg, nwg, lid3);
    let valid = i < n_p.points;
    // Threads past the last point still stage triangles and meet every barrier.
    let row = wg.z * n_p.points + min(i, n_p.points - 1u);
    let q = vec3<f32>(n_points[3u * row], n_points[3u * row + 1u], n_points[3u * row + 2u]);
    let soup = wg.z * n_p.soup_stride;

    var best_d2 = -1.0;
    var best_q = q;
    var best_t = 0u;
    for (var start = 0u; start < n_p.triangles; start += TILE) {
        let t = start + lid;
        if (t < n_p.triangles) {
            tile[3u * lid] = n_soup[soup + 3u * t];
            tile[3u * lid + 1u] = n_soup[soup + 3u * t + 1u];
            tile[3u * lid + 2u] = n_soup[soup + 3u * t + 2u];
        }
        workgroupBarrier();
        let count = min(TILE, n_p.triangles - start);
        for (var k = 0u; k < count; k++) {
            let c = closest_on_triangle(q, tile[3u * k].xyz, tile[3u * k + 1u].xyz, tile[3u * k + 2u].xyz);
            let d = c - q;
            let d2 = dot(d, d);
            if (d2 < best_d2 || best_d2 < 0.0) {
                best_d2 = d2;
                best_q = c;
                best_t = start + k;
            }
        }
        workgroupBarrier();
    }
    if (valid) {
        n_nearest[3u * row] = best_q.x;
        n_nearest[3u * row + 1u] = best_q.y;
        n_nearest[3u * row + 2u] = best_q.z;
        n_distance[row] = sqrt(best_d2);
        n_part_face[2u * row] = n_soup[soup + 3u * best_t].w;
        n_part_face[2u * row + 1u] = n_soup[soup + 3u * best_t + 1u].w;
    }
}

// ---- proxi_cue -------------------------------------------------------------------------------

struct CueParams {
    n: u32,
    eta: f32,       // per metre
    threshold: f32, // metres
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> c_joints: array<f32>;
@group(0) @binding(1) var<storage, read> c_nearest: array<f32>;
@group(0) @binding(2) var<storage, read> c_distance: array<f32>;
@group(0) @binding(3) var<storage, read_write> c_cue: array<f32>;
@group(0) @binding(4) var<storage, read_write> c_mask: array<f32>;
@group(0) @binding(5) var<uniform> c_p: CueParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn proxi_cue(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= c_p.n) {
        return;
    }
    let d = c_distance[i];
    for (var k = 0u; k < 3u; k++) {
        c_cue[5u * i + k] = c_joints[3u * i + k] - c_nearest[3u * i + k];
    }
    c_cue[5u * i + 3u] = d;
    c_cue[5u * i + 4u] = exp(-c_p.eta * d);
    c_mask[i] = select(0.0, 1.0, d < c_p.threshold);
}

// ---- posing an object's points ----------------------------------------------------------------
//   pose_points: one thread per (frame, point); pose_soup: one per (frame, triangle); and
//   object_states: one per frame. The frame's DualFormer object slot [α, β, γ] is read as the
//   pipeline reads it (β by Gram–Schmidt, γ clamped to the joint range: state_from_slot), and a
//   point of a part posed as ArticulatedObject::part_transform poses it: a moving-part point
//   through the joint first, then R_obj, then α where `translate` is set.

struct PoseParams {
    frames: u32,
    // Points (pose_points) or triangles (pose_soup) per frame.
    n: u32,
    translate: u32,
    // 0 rigid, 1 revolute, 2 prismatic.
    kind: u32,
    axis: vec4<f32>,
    pivot: vec4<f32>,
    // x: the joint range's min, y: its max.
    range: vec4<f32>,
}

@group(0) @binding(0) var<storage, read> pp_slots: array<f32>;
@group(0) @binding(1) var<storage, read> pp_points: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> pp_out: array<f32>;
@group(0) @binding(3) var<uniform> pp_p: PoseParams;

// The object pose of the slot at `base` (in `pp_slots`): the rotation and the clamped γ.
struct SlotPose {
    r_obj: mat3x3<f32>,
    gamma: f32,
}

fn slot_pose(base: u32) -> SlotPose {
    let r_obj = gram_schmidt(
        vec3<f32>(pp_slots[base + 3u], pp_slots[base + 4u], pp_slots[base + 5u]),
        vec3<f32>(pp_slots[base + 6u], pp_slots[base + 7u], pp_slots[base + 8u]),
    );
    let gamma = min(max(pp_slots[base + 9u], pp_p.range.x), pp_p.range.y);
    return SlotPose(r_obj, gamma);
}

// Point `p` of part `part` (0 base, 1 moving) posed by the slot at `base`.
fn posed_point(base: u32, pose: SlotPose, p_rest: vec3<f32>, part: f32) -> vec3<f32> {
    var p = p_rest;
    if (part == 1.0) {
        if (pp_p.kind == 1u) {
            let pivot = pp_p.pivot.xyz;
            p = axis_angle_matrix(pp_p.axis.xyz, pose.gamma) * (p - pivot) + pivot;
        } else if (pp_p.kind == 2u) {
            p = p + pp_p.axis.xyz * pose.gamma;
        }
    }
    var w = pose.r_obj * p;
    if (pp_p.translate != 0u) {
        w = w + vec3<f32>(pp_slots[base], pp_slots[base + 1u], pp_slots[base + 2u]);
    }
    return w;
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn pose_points(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= pp_p.frames * pp_p.n) {
        return;
    }
    let base = 10u * (i / pp_p.n);
    let q = pp_points[i % pp_p.n];
    let w = posed_point(base, slot_pose(base), q.xyz, q.w);
    pp_out[3u * i] = w.x;
    pp_out[3u * i + 1u] = w.y;
    pp_out[3u * i + 2u] = w.z;
}

// The rest soup (one soup, `n` triangles laid out as nearest_triangle reads them: (a, part id),
// (b, face id), (c, 0)) posed per frame: `frames` soups of the same layout, ids kept.
@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn pose_soup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= pp_p.frames * pp_p.n) {
        return;
    }
    let base = 10u * (i / pp_p.n);
    let pose = slot_pose(base);
    let t = 3u * (i % pp_p.n);
    let part = pp_points[t].w;
    for (var k = 0u; k < 3u; k = k + 1u) {
        let q = pp_points[t + k];
        let w = posed_point(base, pose, q.xyz, part);
        let o = 12u * i + 4u * k;
        pp_out[o] = w.x;
        pp_out[o + 1u] = w.y;
        pp_out[o + 2u] = w.z;
        pp_out[o + 3u] = q.w;
    }
}

@group(0) @binding(0) var<storage, read> os_slots: array<f32>;
@group(0) @binding(1) var<storage, read_write> os_out: array<f32>;
@group(0) @binding(2) var<uniform> os_p: PoseParams;

// Each frame's slot [α, β, γ] as the state it stands for: [α, the Gram–Schmidt columns c0, c1,
// γ clamped] (ArticulatedObject::state_from_slot, then ObjectState::to_array).
@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn object_states(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= os_p.frames) {
        return;
    }
    let base = 10u * i;
    let r = gram_schmidt(
        vec3<f32>(os_slots[base + 3u], os_slots[base + 4u], os_slots[base + 5u]),
        vec3<f32>(os_slots[base + 6u], os_slots[base + 7u], os_slots[base + 8u]),
    );
    os_out[base] = os_slots[base];
    os_out[base + 1u] = os_slots[base + 1u];
    os_out[base + 2u] = os_slots[base + 2u];
    os_out[base + 3u] = r[0].x;
    os_out[base + 4u] = r[0].y;
    os_out[base + 5u] = r[0].z;
    os_out[base + 6u] = r[1].x;
    os_out[base + 7u] = r[1].y;
    os_out[base + 8u] = r[1].z;
    os_out[base + 9u] = min(max(os_slots[base + 9u], os_p.range.x), os_p.range.y);
}
