// The hand forward over frames × hands (MANO's model, src/hand/forward.rs is the CPU twin):
//   hand_fk:   one thread per hand instance. Decodes the 16 rot6d joint rotations (Gram–Schmidt),
//              mirrors them for a left hand (R → M R M, M = diag(x_sign, 1, 1)), runs forward
//              kinematics down MANO's tree, and writes the instance's skinning record and its 16
//              placed joints.
//   hand_skin: one thread per (instance, vertex), 64 vertices of one instance per workgroup,
//              which share the record through workgroup memory. Pose correctives, then linear
//              blend skinning with the blended matrix formed first, then placement and mirroring.
//   hand_tips: one thread per (instance, fingertip): joints 16..20 are the skinned tip vertices.
//   rot6d_orthonormalize: one thread per rotation: its rot6d written back with the columns of
//              the Gram–Schmidt decode (HandOps::orthonormalize_rot6d; a model's raw pose output
//              made the proper rotations the host would decode, without a read-back).
// The shape blend and joint regression depend on β only; the host does them once per hand and
// uploads the shaped vertices and a per-hand column (rest joints and x sign).
//
// Layouts (f32, row-major):
//   pose    [instances, 96]         rot6d per joint, joint 0 (global orient) first
//   wrist   [instances, 3]          world position of joint 0 (metres)
//   columns [hands, 52]             rest joints J(β) [16, 3] in the right rig's space, x sign
//                                   (+1 right, −1 left), 3 unused
//   record  [instances, 331]        A_j as 3×4 rows [16, 3, 4] (192), pose features (R_j − I)
//                                   row-major for joints 1..15 (135), offset T − J_0 (3), x sign
//   shaped  [hands, V, 3]           T̄ + S β
//   posedirs_t [135, V, 3]          MANO's posedirs [V, 3, 135] transposed, so that neighbouring
//                                   threads read neighbouring addresses
//   weights_t  [16, V]              skin weights, transposed for the same reason
//   vertices [instances, V, 3], joints [instances, 21, 3]   world space (metres)
// An instance is (frame, hand) frame-major: its hand is instance % hands.

const JOINTS: u32 = 16u;
const OUT_JOINTS: u32 = 21u;
const TIPS: u32 = 5u;
const FEATURES: u32 = 135u;
const RECORD: u32 = 331u;
const FEATURE_BASE: u32 = 192u;
const OFFSET_BASE: u32 = 327u;
const COLUMN: u32 = 52u;

const MANO_PARENTS = array<u32, 16>(0u, 0u, 1u, 2u, 0u, 4u, 5u, 0u, 7u, 8u, 0u, 10u, 11u, 0u, 13u, 14u);

// ---- forward kinematics ---------------------------------------------------------------------

struct FkParams {
    instances: u32,
    hands: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> fk_pose: array<f32>;
@group(0) @binding(1) var<storage, read> fk_wrist: array<f32>;
@group(0) @binding(2) var<storage, read> fk_columns: array<f32>;
@group(0) @binding(3) var<storage, read_write> fk_records: array<f32>;
@group(0) @binding(4) var<storage, read_write> fk_joints: array<f32>;
@group(0) @binding(5) var<uniform> fk_p: FkParams;

fn rot6d_to_matrix(base: u32) -> mat3x3<f32> {
    let a = vec3<f32>(fk_pose[base], fk_pose[base + 1u], fk_pose[base + 2u]);
    let b = vec3<f32>(fk_pose[base + 3u], fk_pose[base + 4u], fk_pose[base + 5u]);
    return gram_schmidt(a, b);
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn hand_fk(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= fk_p.instances) {
        return;
    }
    let column = (i % fk_p.hands) * COLUMN;
    let x_sign = fk_columns[column + 3u * JOINTS];
    let mirror = mat3x3<f32>(vec3<f32>(x_sign, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    var parents = MANO_PARENTS;
    var rest: array<vec3<f32>, 16>;
    var local_r: array<mat3x3<f32>, 16>;
    var global_r: array<mat3x3<f32>, 16>;
    var global_t: array<vec3<f32>, 16>;
    for (var j = 0u; j < JOINTS; j++) {
        let c = column + 3u * j;
        rest[j] = vec3<f32>(fk_columns[c], fk_columns[c + 1u], fk_columns[c + 2u]);
        local_r[j] = mirror * rot6d_to_matrix(i * 6u * JOINTS + 6u * j) * mirror;
    }
    global_r[0] = local_r[0];
    global_t[0] = rest[0];
    // MANO's order lists every parent before its children.
    for (var j = 1u; j < JOINTS; j++) {
        let p = parents[j];
        global_r[j] = global_r[p] * local_r[j];
        global_t[j] = global_r[p] * (rest[j] - rest[p]) + global_t[p];
    }
    let wrist = vec3<f32>(x_sign * fk_wrist[3u * i], fk_wrist[3u * i + 1u], fk_wrist[3u * i + 2u]);
    let offset = wrist - rest[0];
    let record = i * RECORD;
    for (var j = 0u; j < JOINTS; j++) {
        let r = global_r[j];
        let t = global_t[j] - r * rest[j];
        for (var row = 0u; row < 3u; row++) {
            let e = record + 12u * j + 4u * row;
            fk_records[e] = r[0][row];
            fk_records[e + 1u] = r[1][row];
            fk_records[e + 2u] = r[2][row];
            fk_records[e + 3u] = t[row];
        }
        let q = global_t[j] + offset;
        let o = 3u * (i * OUT_JOINTS + j);
        fk_joints[o] = q.x * x_sign;
        fk_joints[o + 1u] = q.y;
        fk_joints[o + 2u] = q.z;
    }
    for (var j = 1u; j < JOINTS; j++) {
        let r = local_r[j];
        for (var k = 0u; k < 9u; k++) {
            let row = k / 3u;
            let col = k % 3u;
            fk_records[record + FEATURE_BASE + 9u * (j - 1u) + k] = r[col][row] - select(0.0, 1.0, row == col);
        }
    }
    fk_records[record + OFFSET_BASE] = offset.x;
    fk_records[record + OFFSET_BASE + 1u] = offset.y;
    fk_records[record + OFFSET_BASE + 2u] = offset.z;
    fk_records[record + OFFSET_BASE + 3u] = x_sign;
}

// ---- pose correctives and linear blend skinning ---------------------------------------------

struct SkinParams {
    instances: u32,
    hands: u32,
    vertices: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> sk_shaped: array<f32>;
@group(0) @binding(1) var<storage, read> sk_posedirs: array<f32>;
@group(0) @binding(2) var<storage, read> sk_weights: array<f32>;
@group(0) @binding(3) var<storage, read> sk_records: array<f32>;
@group(0) @binding(4) var<storage, read_write> sk_vertices: array<f32>;
@group(0) @binding(5) var<uniform> sk_p: SkinParams;

var<workgroup> sk_record: array<f32, 331>;

// Grid: x covers the vertices in groups of 64; (y, z) fold the instances.
@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn hand_skin(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let instance = wg.z * nwg.y + wg.y;
    // Uniform across the workgroup, so returning before the barrier is allowed.
    if (instance >= sk_p.instances) {
        return;
    }
    for (var e = lid.x; e < RECORD; e += WORKGROUP_SIZE) {
        sk_record[e] = sk_records[instance * RECORD + e];
    }
    workgroupBarrier();
    let v = wg.x * WORKGROUP_SIZE + lid.x;
    let nv = sk_p.vertices;
    if (v >= nv) {
        return;
    }
    let s = 3u * ((instance % sk_p.hands) * nv + v);
    var posed = vec3<f32>(sk_shaped[s], sk_shaped[s + 1u], sk_shaped[s + 2u]);
    for (var k = 0u; k < FEATURES; k++) {
        let d = 3u * (k * nv + v);
        posed += sk_record[FEATURE_BASE + k] * vec3<f32>(sk_posedirs[d], sk_posedirs[d + 1u], sk_posedirs[d + 2u]);
    }
    var row0 = vec4<f32>(0.0);
    var row1 = vec4<f32>(0.0);
    var row2 = vec4<f32>(0.0);
    for (var j = 0u; j < JOINTS; j++) {
        let w = sk_weights[j * nv + v];
        let b = 12u * j;
        row0 += w * vec4<f32>(sk_record[b], sk_record[b + 1u], sk_record[b + 2u], sk_record[b + 3u]);
        row1 += w * vec4<f32>(sk_record[b + 4u], sk_record[b + 5u], sk_record[b + 6u], sk_record[b + 7u]);
        row2 += w * vec4<f32>(sk_record[b + 8u], sk_record[b + 9u], sk_record[b + 10u], sk_record[b + 11u]);
    }
    let h = vec4<f32>(posed, 1.0);
    let offset = vec3<f32>(sk_record[OFFSET_BASE], sk_record[OFFSET_BASE + 1u], sk_record[OFFSET_BASE + 2u]);
    let q = vec3<f32>(dot(row0, h), dot(row1, h), dot(row2, h)) + offset;
    let o = 3u * (instance * nv + v);
    sk_vertices[o] = q.x * sk_record[OFFSET_BASE + 3u];
    sk_vertices[o + 1u] = q.y;
    sk_vertices[o + 2u] = q.z;
}

// ---- fingertips -----------------------------------------------------------------------------

// Tip vertex ids in the order index, middle, pinky, ring (tips_0123) and thumb (tip_4).
struct TipParams {
    instances: u32,
    vertices: u32,
    tip_4: u32,
    _pad: u32,
    tips_0123: vec4<u32>,
}

@group(0) @binding(0) var<storage, read> tp_vertices: array<f32>;
@group(0) @binding(1) var<storage, read_write> tp_joints: array<f32>;
@group(0) @binding(2) var<uniform> tp_p: TipParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn hand_tips(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let t = flat_index(wg, nwg, lid);
    if (t >= tp_p.instances * TIPS) {
        return;
    }
    let instance = t / TIPS;
    let k = t % TIPS;
    var tip = tp_p.tip_4;
    if (k < 4u) {
        tip = tp_p.tips_0123[k];
    }
    let src = 3u * (instance * tp_p.vertices + tip);
    let dst = 3u * (instance * OUT_JOINTS + JOINTS + k);
    tp_joints[dst] = tp_vertices[src];
    tp_joints[dst + 1u] = tp_vertices[src + 1u];
    tp_joints[dst + 2u] = tp_vertices[src + 2u];
}

// ---- rot6d orthonormalisation ---------------------------------------------------------------

struct OrthoParams {
    rotations: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<storage, read> or_rot6d: array<f32>;
@group(0) @binding(1) var<storage, read_write> or_out: array<f32>;
@group(0) @binding(2) var<uniform> or_p: OrthoParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn rot6d_orthonormalize(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= or_p.rotations) {
        return;
    }
    let base = 6u * i;
    let r = gram_schmidt(
        vec3<f32>(or_rot6d[base], or_rot6d[base + 1u], or_rot6d[base + 2u]),
        vec3<f32>(or_rot6d[base + 3u], or_rot6d[base + 4u], or_rot6d[base + 5u]),
    );
    or_out[base] = r[0].x;
    or_out[base + 1u] = r[0].y;
    or_out[base + 2u] = r[0].z;
    or_out[base + 3u] = r[1].x;
    or_out[base + 4u] = r[1].y;
    or_out[base + 5u] = r[1].z;
}
