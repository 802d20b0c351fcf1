//! Every WGSL module the engine compiles passes naga's parser and validator, and together the
//! modules use every file in `shaders/` (so no kernel escapes validation).

use std::collections::BTreeSet;

#[test]
fn every_shader_module_parses_and_validates_with_naga() {
    let mut covered = BTreeSet::new();
    let (mut with_subgroups, mut with_f16) = (0, 0);
    for m in duethoi::backend::gpu::shader_modules() {
        let (files, source) = (m.files, m.source);
        let module = naga::front::wgsl::parse_str(&source)
            .unwrap_or_else(|e| panic!("{files:?} does not parse:\n{}", e.emit_to_string(&source)));
        // A module must validate with only the capabilities it says it needs.
        let mut capabilities = naga::valid::Capabilities::empty();
        if m.subgroups {
            with_subgroups += 1;
            capabilities |= naga::valid::Capabilities::SUBGROUP;
        }
        if m.f16 {
            with_f16 += 1;
            capabilities |= naga::valid::Capabilities::SHADER_FLOAT16;
        }
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), capabilities)
            .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
            .subgroup_operations(naga::valid::SubgroupOperationSet::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{files:?} does not validate:\n{}", e.emit_to_string(&source)));
        assert!(!module.entry_points.is_empty(), "{files:?} has no entry point");
        covered.extend(files);
    }
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let on_disk: BTreeSet<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    let covered: BTreeSet<String> = covered.into_iter().map(String::from).collect();
    assert_eq!(on_disk, covered, "shaders/ files and the engine's modules differ");
    assert!(with_subgroups > 0, "no module uses subgroups");
    assert!(with_f16 > 0, "no module uses f16");
}

#[test]
fn naga_rejects_a_broken_kernel() {
    // The check above must be able to fail: a module with a type error does not validate.
    let bad = "@group(0) @binding(0) var<storage, read_write> y: array<f32>;\n\
               @compute @workgroup_size(1) fn main() { y[0] = 1u; }";
    let parsed = naga::front::wgsl::parse_str(bad);
    let validated = parsed.map(|m| {
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
            .validate(&m)
            .is_ok()
    });
    assert!(!matches!(validated, Ok(true)));
}
