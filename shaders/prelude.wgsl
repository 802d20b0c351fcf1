// Prepended to every module the engine compiles (src/backend/gpu/mod.rs, `Kernel::source`).

// Threads per workgroup of a 1-D kernel (`@workgroup_size(WORKGROUP_SIZE, 1, 1)`). The engine sets
// it at pipeline creation from the same number it sizes the grid with (`Grid::Threads`), so the
// shader and the dispatch cannot disagree; kernels with a fixed workgroup shape (tiles, a row per
// workgroup, workgroup arrays) keep their own constants.
override WORKGROUP_SIZE: u32 = 256u;

// The flat thread index of a 1-D grid that the host folded onto two axes when one axis would
// exceed the dispatch limit (`grid_1d`).
fn flat_index(wg: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wg.y * nwg.x + wg.x) * WORKGROUP_SIZE + lid.x;
}

// The largest finite f32, exactly (a decimal such as 3.4028235e38 lies just past it, which naga
// rounds but browsers' WGSL compilers refuse).
const F32_MAX: f32 = 0x1.fffffep+127f;
