//! Motions as files: `duethoi.motion/1` JSON checked against the JSON Schema in docs/formats.md,
//! read back unchanged, bad files refused; and `.glb` scenes that pass the Khronos validator.

mod common;

use std::path::Path;

use common::tiny_model::tiny_model;
use common::{gltf_validation_errors, TempDir};
use duethoi::diffusion::Sampler;
use duethoi::export::motion_glb;
use duethoi::object::library;
use duethoi::pipeline::{Hands, Model, Motion, Placement, Request};
use duethoi::{CpuBackend, Error};
use glam::Vec3;
use serde_json::Value;

/// Two motions of the tiny random model: the laptop with both hands, placed on a table, and the
/// mug with the right hand alone and no joints.
fn motions() -> (Model<CpuBackend>, Vec<Motion>) {
    let b = CpuBackend::new();
    let model = tiny_model(&b, serde_json::json!({}));
    let mut laptop = Request::builtin("laptop", "open the laptop");
    laptop.sampler = Sampler::Ddim { steps: 2 };
    laptop.initial_articulation = 0.4;
    laptop.placement = Placement::on_table(Vec3::new(0.3, 0.72, -0.1), 1.2);
    let mut mug = Request::builtin("mug", "lift the mug");
    mug.sampler = Sampler::Ddim { steps: 1 };
    mug.hands = Hands::Right;
    mug.joints = false;
    let motions = model.generate(&b, &[laptop, mug]).unwrap();
    (model, motions)
}

/// The JSON Schema of the motion file, as docs/formats.md gives it (the code block after the
/// "The schema" line).
fn schema() -> Value {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/formats.md")).unwrap();
    let after = &doc[doc.find("The schema (JSON Schema 2020-12)").expect("schema section")..];
    let start = after.find("```json\n").unwrap() + "```json\n".len();
    let end = start + after[start..].find("```").unwrap();
    serde_json::from_str(&after[start..end]).expect("the schema is JSON")
}

/// Validates `value` against `schema` for the keywords the motion schema uses ($ref into $defs,
/// type, const, enum, required, properties, additionalProperties, items, minItems, maxItems,
/// minLength, minimum, exclusiveMinimum, anyOf); an unknown keyword fails, so the check cannot
/// silently ignore part of the schema. Returns the first violation with its JSON pointer.
fn validate(root: &Value, schema: &Value, value: &Value, at: &str) -> Result<(), String> {
    let fail = |why: String| Err(format!("{at}: {why}"));
    let obj = schema.as_object().expect("a schema is an object");
    for (key, rule) in obj {
        match key.as_str() {
            "$schema" | "$id" | "title" | "$defs" => {}
            "$ref" => {
                let name = rule.as_str().unwrap().strip_prefix("#/$defs/").expect("local $defs refs");
                validate(root, &root["$defs"][name], value, at)?;
            }
            "type" => {
                let ok = match rule.as_str().unwrap() {
                    "object" => value.is_object(),
                    "array" => value.is_array(),
                    "string" => value.is_string(),
                    "number" => value.is_number(),
                    "integer" => value.is_u64() || value.is_i64(),
                    "null" => value.is_null(),
                    other => panic!("type {other} is not used by the motion schema"),
                };
                if !ok {
                    return fail(format!("{value} is not of type {rule}"));
                }
            }
            "const" if value != rule => return fail(format!("{value} is not {rule}")),
            "enum" if !rule.as_array().unwrap().contains(value) => {
                return fail(format!("{value} not in {rule}"))
            }
            "const" | "enum" => {}
            "required" => {
                for name in rule.as_array().unwrap() {
                    if value.get(name.as_str().unwrap()).is_none() {
                        return fail(format!("missing {name}"));
                    }
                }
            }
            "properties" => {
                for (name, sub) in rule.as_object().unwrap() {
                    if let Some(v) = value.get(name) {
                        validate(root, sub, v, &format!("{at}/{name}"))?;
                    }
                }
            }
            "additionalProperties" => {
                assert_eq!(rule, &Value::Bool(false), "only additionalProperties: false is used");
                let known = obj["properties"].as_object().unwrap();
                if let Some(extra) =
                    value.as_object().and_then(|o| o.keys().find(|k| !known.contains_key(*k)))
                {
                    return fail(format!("unexpected property {extra}"));
                }
            }
            "items" => {
                for (i, v) in value.as_array().into_iter().flatten().enumerate() {
                    validate(root, rule, v, &format!("{at}/{i}"))?;
                }
            }
            "minItems" | "maxItems" => {
                let (len, n) = (value.as_array().map_or(0, Vec::len) as u64, rule.as_u64().unwrap());
                if (key == "minItems" && len < n) || (key == "maxItems" && len > n) {
                    return fail(format!("{len} items violates {key} {n}"));
                }
            }
            "minLength"
                if value.as_str().is_some_and(|s| (s.chars().count() as u64) < rule.as_u64().unwrap()) =>
            {
                return fail(format!("{value} is shorter than {rule}"))
            }
            "minimum" if value.as_f64().is_some_and(|v| v < rule.as_f64().unwrap()) => {
                return fail(format!("{value} < {rule}"))
            }
            "exclusiveMinimum" if value.as_f64().is_some_and(|v| v <= rule.as_f64().unwrap()) => {
                return fail(format!("{value} <= {rule}"))
            }
            "minLength" | "minimum" | "exclusiveMinimum" => {}
            "anyOf" => {
                if !rule.as_array().unwrap().iter().any(|s| validate(root, s, value, at).is_ok()) {
                    return fail(format!("{value} matches none of anyOf"));
                }
            }
            other => panic!("schema keyword {other} is not supported by this check"),
        }
    }
    Ok(())
}

fn close(a: &Motion, b: &Motion) -> bool {
    let v = |m: &Motion| -> Vec<f32> {
        let mut out: Vec<f32> = m.object_states.iter().flat_map(|s| s.to_array()).collect();
        for h in [&m.left, &m.right].into_iter().flatten() {
            out.extend(h.betas);
            out.extend(h.wrist_m.iter().flat_map(|w| w.to_array()));
            out.extend(h.poses.iter().flat_map(|p| p.to_rot6d()));
            out.extend(h.joints_m.iter().flatten().flatten().flat_map(|j| j.to_array()));
        }
        out
    };
    let (va, vb) = (v(a), v(b));
    // Numbers round-trip exactly; rotations are re-orthonormalised on reading, which moves a unit
    // column by several ulps (1.1e-6 measured), so 4e-6.
    va.len() == vb.len() && va.iter().zip(&vb).all(|(x, y)| (x - y).abs() <= 4e-6)
}

#[test]
fn motion_json_follows_the_schema_and_reads_back() {
    let (_, motions) = motions();
    let schema = schema();
    let dir = TempDir::new("motion_file", "json");
    for (i, motion) in motions.iter().enumerate() {
        let text = motion.to_json();
        let value: Value = serde_json::from_str(&text).unwrap();
        validate(&schema, &schema, &value, "").unwrap_or_else(|e| panic!("motion {i}: {e}"));
        assert_eq!(value["frames"], 8);
        assert_eq!(value["hands"]["left"].is_null(), motion.left.is_none());
        let path = dir.file(&format!("m{i}.json"));
        motion.write_json(&path).unwrap();
        let back = Motion::read_json(&path).unwrap();
        assert_eq!(
            (&back.text, &back.model, back.seed, back.fps),
            (&motion.text, &motion.model, motion.seed, motion.fps)
        );
        assert_eq!(back.object.name, motion.object.name);
        assert_eq!(back.object.origin, motion.object.origin);
        assert!(back.object.placement.translation_m.abs_diff_eq(motion.object.placement.translation_m, 0.0));
        assert!(close(&back, motion), "motion {i} changed through JSON");
    }
    // The schema check is not vacuous: it catches a wrong field.
    let mut value: Value = serde_json::from_str(&motions[0].to_json()).unwrap();
    value["object_track"]["rot6d"][0] = serde_json::json!([1, 0, 0]);
    assert!(validate(&schema, &schema, &value, "").unwrap_err().contains("/object_track/rot6d/0"));
}

#[test]
fn bad_motion_files_are_refused_with_the_reason() {
    let (_, motions) = motions();
    let good: Value = serde_json::from_str(&motions[0].to_json()).unwrap();
    let edit = |f: &dyn Fn(&mut Value)| {
        let mut v = good.clone();
        f(&mut v);
        v.to_string()
    };
    let cases: Vec<(String, &str)> = vec![
        ("{".to_string(), "EOF"),
        (edit(&|v| v["format"] = "duethoi.motion/2".into()), "duethoi.motion/1"),
        (edit(&|v| v["frames"] = 9.into()), "has 8 entries; frames is 9"),
        (edit(&|v| v["extra"] = 1.into()), "unknown field `extra`"),
        (edit(&|v| v["object"]["source"] = "web".into()), "object.source"),
        (edit(&|v| v["fps"] = 0.into()), "fps is 0"),
        (
            edit(&|v| v["hands"]["left"]["wrist_m"][3][1] = serde_json::json!(1e39)),
            "hands.left.wrist_m[3][1] is not finite",
        ),
        (
            edit(&|v| v["hands"]["right"]["pose_rot6d"][2] = serde_json::json!([1, 0, 0])),
            "hands.right.pose_rot6d[2]",
        ),
        (edit(&|v| v["hands"]["left"]["joints_m"][0] = serde_json::json!([[0, 0, 0]])), "1 joints"),
        (
            edit(&|v| v["object"]["placement"]["rotation_xyzw"] = serde_json::json!([0, 0, 0, 3])),
            "unit quaternion",
        ),
    ];
    for (text, needle) in cases {
        match Motion::from_json(&text, Path::new("bad.json")) {
            Err(e @ Error::MotionFormat { .. }) => {
                let message = e.to_string();
                assert!(
                    message.starts_with("bad.json: ") && message.contains(needle),
                    "{message:?} lacks {needle:?}"
                );
            }
            other => panic!("{needle}: expected a format error, got {:?}", other.map(|m| m.frames())),
        }
    }
}

#[test]
fn motion_glb_passes_the_khronos_validator() {
    let (model, motions) = motions();
    let dir = TempDir::new("motion_file", "glb");
    for (i, motion) in motions.iter().enumerate() {
        let object = library::builtin(&motion.object.name).unwrap();
        let bytes = motion_glb(motion, &object, model.hand_model()).unwrap();
        assert_eq!(&bytes[..4], b"glTF");
        let path = dir.file(&format!("m{i}.glb"));
        std::fs::write(&path, &bytes).unwrap();
        if let Some(errors) = gltf_validation_errors(&path) {
            assert!(errors.is_empty(), "motion {i}: {errors:#?}");
        }
    }
    let wrong = library::builtin("bottle").unwrap();
    let err = motion_glb(&motions[0], &wrong, model.hand_model()).unwrap_err().to_string();
    assert!(err.contains("'laptop'") && err.contains("'bottle'"), "{err}");
}
