// Elementwise kernels, one thread per output element, WORKGROUP_SIZE per workgroup, on a 2-D grid
// of workgroups when one axis would exceed the dispatch limit (prelude.wgsl). Composed after activation.wgsl.
//   unary:          y = act(x)                                   (ACT: 1 GELU, 2 SiLU)
//   binary:         y = a op b with NumPy broadcasting          (OP: 0 add, 1 sub, 2 mul)
//   modulate:       y = x · (1 + scale) + shift                 (adaLN, grouped rows)
//   gated_residual: y = x + gate · r                            (adaLN-Zero, grouped rows)
//   copy_columns:   a column block of one row-major matrix into another (concat and split)
//   ramp:           y = start + step · i                        (full, arange)

// ---- unary ----------------------------------------------------------------------------------

struct CountParams {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

override ACT: u32 = 1u;

@group(0) @binding(0) var<storage, read> u_x: array<f32>;
@group(0) @binding(1) var<storage, read_write> u_y: array<f32>;
@group(0) @binding(2) var<uniform> u_p: CountParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn unary(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i < u_p.n) {
        u_y[i] = activate(u_x[i], ACT);
    }
}

// ---- binary with broadcasting ---------------------------------------------------------------

// Shapes of rank up to 8, packed four to a vec4 (uniform arrays need 16-byte elements). Strides
// are in elements, 0 on broadcast axes.
struct BinaryParams {
    n: u32,
    rank: u32,
    _pad0: u32,
    _pad1: u32,
    shape: array<vec4<u32>, 2>,
    a_strides: array<vec4<u32>, 2>,
    b_strides: array<vec4<u32>, 2>,
}

override OP: u32 = 0u;

@group(0) @binding(0) var<storage, read> b_a: array<f32>;
@group(0) @binding(1) var<storage, read> b_b: array<f32>;
@group(0) @binding(2) var<storage, read_write> b_y: array<f32>;
@group(0) @binding(3) var<uniform> b_p: BinaryParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn binary(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i >= b_p.n) {
        return;
    }
    var rem = i;
    var ia = 0u;
    var ib = 0u;
    for (var k = 0u; k < b_p.rank; k++) {
        let ax = b_p.rank - 1u - k;
        let extent = b_p.shape[ax / 4u][ax % 4u];
        let idx = rem % extent;
        rem = rem / extent;
        ia += idx * b_p.a_strides[ax / 4u][ax % 4u];
        ib += idx * b_p.b_strides[ax / 4u][ax % 4u];
    }
    let a = b_a[ia];
    let b = b_b[ib];
    var v = a + b;
    if (OP == 1u) {
        v = a - b;
    } else if (OP == 2u) {
        v = a * b;
    }
    b_y[i] = v;
}

// ---- adaLN modulate and gated residual ------------------------------------------------------

// Row r of x (length dim) uses modulation row g = r / rows_per_group, which starts at
// a_offset + g · a_stride of its operand (views of another tensor's columns are read in place).
struct GroupParams {
    n: u32,
    dim: u32,
    rows_per_group: u32,
    _pad: u32,
    a0_offset: u32,
    a0_stride: u32,
    a1_offset: u32,
    a1_stride: u32,
}

@group(0) @binding(0) var<storage, read> m_x: array<f32>;
@group(0) @binding(1) var<storage, read> m_shift: array<f32>;
@group(0) @binding(2) var<storage, read> m_scale: array<f32>;
@group(0) @binding(3) var<storage, read_write> m_y: array<f32>;
@group(0) @binding(4) var<uniform> m_p: GroupParams;

fn modulation_index(i: u32, dim: u32, rows_per_group: u32, offset: u32, stride: u32) -> u32 {
    let row = i / dim;
    return offset + (row / max(rows_per_group, 1u)) * stride + i % dim;
}

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn modulate(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i < m_p.n) {
        let shift = m_shift[modulation_index(i, m_p.dim, m_p.rows_per_group, m_p.a0_offset, m_p.a0_stride)];
        let scale = m_scale[modulation_index(i, m_p.dim, m_p.rows_per_group, m_p.a1_offset, m_p.a1_stride)];
        m_y[i] = m_x[i] * (1.0 + scale) + shift;
    }
}

@group(0) @binding(0) var<storage, read> g_x: array<f32>;
@group(0) @binding(1) var<storage, read> g_gate: array<f32>;
@group(0) @binding(2) var<storage, read> g_r: array<f32>;
@group(0) @binding(3) var<storage, read_write> g_y: array<f32>;
@group(0) @binding(4) var<uniform> g_p: GroupParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn gated_residual(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i < g_p.n) {
        let g = modulation_index(i, g_p.dim, g_p.rows_per_group, g_p.a0_offset, g_p.a0_stride);
        g_y[i] = g_x[i] + g_gate[g] * g_r[i];
    }
}

// ---- column copy (concat / split along the last axis) ---------------------------------------

// dst[r, dst_offset + c] = src[r, src_offset + c] for r < rows, c < width.
struct CopyParams {
    rows: u32,
    width: u32,
    src_width: u32,
    src_offset: u32,
    dst_width: u32,
    dst_offset: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> c_src: array<f32>;
@group(0) @binding(1) var<storage, read_write> c_dst: array<f32>;
@group(0) @binding(2) var<uniform> c_p: CopyParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn copy_columns(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i < c_p.rows * c_p.width) {
        let r = i / c_p.width;
        let c = i % c_p.width;
        c_dst[r * c_p.dst_width + c_p.dst_offset + c] = c_src[r * c_p.src_width + c_p.src_offset + c];
    }
}

// ---- ramp -----------------------------------------------------------------------------------

struct RampParams {
    n: u32,
    start: f32,
    step: f32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read_write> r_y: array<f32>;
@group(0) @binding(1) var<uniform> r_p: RampParams;

@compute @workgroup_size(WORKGROUP_SIZE, 1, 1)
fn ramp(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let i = flat_index(wg, nwg, lid);
    if (i < r_p.n) {
        r_y[i] = r_p.start + r_p.step * f32(i);
    }
}
