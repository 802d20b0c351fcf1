//! The built-in object library (DESIGN.md §6), built procedurally from the mesh builders of
//! [`crate::geometry::shapes`]: articulated objects in the spirit of ARCTIC, a drawer, rigid
//! objects in the spirit of GRAB, and the `oven`, the unseen category kept out of training.
//!
//! Every object is given in its canonical frame (metres, +Y up, standing on `y = 0`, footprint
//! centred at `x = z = 0`, front towards +Z) with articulation 0 the closed pose; its range runs
//! from 0 (closed, pushed in) to fully open.

mod articulated;
mod rigid;

use glam::{Affine3A, Mat3, Vec3};

use super::{ArticulatedObject, ArticulationWords, Joint, JointRange, ObjectInfo, Wording};
use crate::error::{Error, Result};
use crate::geometry::shapes::{cuboid, rounded_cuboid};
use crate::geometry::TriMesh;

type Builder = fn() -> Result<ArticulatedObject>;

/// Every built-in object by name, in listing order.
const BUILTINS: &[(&str, Builder)] = &[
    ("box", articulated::box_with_lid),
    ("laptop", articulated::laptop),
    ("microwave", articulated::microwave),
    ("notebook", articulated::notebook),
    ("phone", articulated::phone),
    ("ketchup", articulated::ketchup),
    ("espresso_machine", articulated::espresso_machine),
    ("mixer", articulated::mixer),
    ("waffle_iron", articulated::waffle_iron),
    ("scissors", articulated::scissors),
    ("capsule_machine", articulated::capsule_machine),
    ("drawer", articulated::drawer),
    ("oven", articulated::oven),
    ("mug", rigid::mug),
    ("bottle", rigid::bottle),
    ("cube", rigid::cube),
    ("sphere", rigid::sphere),
    ("cylinder", rigid::cylinder),
    ("bowl", rigid::bowl),
    ("hammer", rigid::hammer),
    ("wine_glass", rigid::wine_glass),
    ("teapot", rigid::teapot),
    ("toy_car", rigid::toy_car),
    ("torus", rigid::torus),
    ("flashlight", rigid::flashlight),
];

/// The names of the built-in objects, in listing order.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTINS.iter().map(|(name, _)| *name).collect()
}

/// The built-in object `name` (see [`builtin_names`]); an unknown name is an
/// [`Error::InvalidArgument`] that lists the known ones.
pub fn builtin(name: &str) -> Result<ArticulatedObject> {
    match BUILTINS.iter().find(|(n, _)| *n == name) {
        Some((_, build)) => build(),
        None => Err(Error::invalid(
            "object",
            format!("no built-in object is called '{name}'; the library has: {}", builtin_names().join(", ")),
        )),
    }
}

/// A built-in object or a user object's spec, as a user names it on the command line: a
/// built-in's name is the built-in; any other name that is an existing file, ends in `.json` or
/// holds a path separator is a spec's path (whatever its extension). Returns the object and its
/// source: `None` for a built-in, the spec's path for a user object.
pub fn builtin_or_spec(name: &str) -> Result<(ArticulatedObject, Option<std::path::PathBuf>)> {
    if BUILTINS.iter().any(|(n, _)| *n == name) {
        return Ok((builtin(name)?, None));
    }
    let path = std::path::Path::new(name);
    if path.is_file() || name.ends_with(".json") || name.contains(['/', std::path::MAIN_SEPARATOR]) {
        return Ok((ArticulatedObject::load(path)?, Some(path.to_path_buf())));
    }
    Err(Error::invalid(
        "object",
        format!(
            "'{name}' is neither a built-in object nor an object spec file; the library has: {}",
            builtin_names().join(", ")
        ),
    ))
}

/// The objects `names` name ([`builtin_or_spec`]: built-in names or spec paths), or the whole
/// library when there are none.
pub fn builtins_or_specs(names: &[String]) -> Result<Vec<ArticulatedObject>> {
    if names.is_empty() {
        return library();
    }
    names.iter().map(|name| builtin_or_spec(name).map(|(object, _)| object)).collect()
}

/// All built-in objects, in listing order.
pub fn library() -> Result<Vec<ArticulatedObject>> {
    BUILTINS.iter().map(|(_, build)| build()).collect()
}

/// Degrees to radians, for joint ranges written the way people measure them.
fn deg(degrees: f32) -> f32 {
    degrees.to_radians()
}

/// A plain box of `size` (m) centred at `centre` (m).
fn block(size: Vec3, centre: Vec3) -> Result<TriMesh> {
    Ok(cuboid(size)?.transformed(&Affine3A::from_translation(centre)))
}

/// A box of `size` (m) with edges rounded by `radius` (m), centred at `centre` (m).
fn rounded_block(size: Vec3, radius: f32, centre: Vec3) -> Result<TriMesh> {
    Ok(rounded_cuboid(size, radius, 4)?.transformed(&Affine3A::from_translation(centre)))
}

/// `mesh` rotated by `rotation` about the origin, then moved by `translation` (m).
fn placed(mesh: TriMesh, rotation: Mat3, translation: Vec3) -> TriMesh {
    mesh.transformed(&Affine3A::from_mat3_translation(rotation, translation))
}

/// Which side of a box-shaped container is open.
#[derive(Clone, Copy)]
enum OpenSide {
    Top,
    Front,
}

/// The five walls (m) of a box-shaped container with outer bounds `lo..hi` and wall thickness
/// `wall`, open at `side`: overlapping slabs, one shell each.
fn open_box(lo: Vec3, hi: Vec3, wall: f32, side: OpenSide) -> Result<Vec<TriMesh>> {
    let slab = |a: Vec3, b: Vec3| block(b - a, (a + b) * 0.5);
    let (w, open_top, open_front) = (wall, matches!(side, OpenSide::Top), matches!(side, OpenSide::Front));
    let mut walls = vec![
        slab(lo, Vec3::new(hi.x, lo.y + w, hi.z))?,
        slab(lo, Vec3::new(lo.x + w, hi.y, hi.z))?,
        slab(Vec3::new(hi.x - w, lo.y, lo.z), hi)?,
        slab(lo, Vec3::new(hi.x, hi.y, lo.z + w))?,
    ];
    if open_top {
        walls.push(slab(Vec3::new(lo.x, lo.y, hi.z - w), hi)?);
    }
    if open_front {
        walls.push(slab(Vec3::new(lo.x, hi.y - w, lo.z), hi)?);
    }
    Ok(walls)
}

/// Metadata of an articulated built-in: its moving part's noun and the verbs for opening and
/// closing it.
fn articulated_info(
    name: &str,
    description: &str,
    (part, increase, decrease): (&str, &str, &str),
    handling: &[&str],
) -> ObjectInfo {
    let words = ArticulationWords { part: part.into(), increase: increase.into(), decrease: decrease.into() };
    object_info(name, description, Some(words), handling)
}

/// Metadata of a rigid built-in.
fn rigid_info(name: &str, description: &str, handling: &[&str]) -> ObjectInfo {
    object_info(name, description, None, handling)
}

/// Metadata of a built-in: category and noun from the name, seen in training.
fn object_info(
    name: &str,
    description: &str,
    articulation: Option<ArticulationWords>,
    handling: &[&str],
) -> ObjectInfo {
    ObjectInfo {
        name: name.into(),
        category: name.replace('_', " "),
        description: description.into(),
        wording: Wording {
            noun: name.replace('_', " "),
            articulation,
            handling: handling.iter().map(|v| v.to_string()).collect(),
        },
        unseen: false,
    }
}

/// The object from its shells and joint, moved into the canonical frame: lowest point at
/// `y = 0` and bounding box centred at `x = z = 0` at articulation 0.
fn assemble(
    info: ObjectInfo,
    base: Vec<TriMesh>,
    moving: Option<(Vec<TriMesh>, Joint)>,
) -> Result<ArticulatedObject> {
    let all: Vec<&TriMesh> = base.iter().chain(moving.iter().flat_map(|(m, _)| m)).collect();
    let (lo, hi) = all
        .iter()
        .map(|m| m.bounds())
        .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), (a, b)| {
            (lo.min(a), hi.max(b))
        });
    let offset = Vec3::new(-(lo.x + hi.x) * 0.5, -lo.y, -(lo.z + hi.z) * 0.5);
    let shift = Affine3A::from_translation(offset);
    let merge = |shells: &[TriMesh]| {
        shells[1..].iter().fold(shells[0].transformed(&shift), |all, s| all.merged(&s.transformed(&shift)))
    };
    let base = merge(&base);
    match moving {
        Some((shells, joint)) => {
            let moving = merge(&shells);
            ArticulatedObject::new(info, &base, Some(&moving), joint.translated(offset))
        }
        None => ArticulatedObject::new(info, &base, None, Joint::Rigid),
    }
}

/// A revolute joint with range `0..max_deg` degrees.
fn hinge(axis: Vec3, pivot: Vec3, max_deg: f32) -> Joint {
    Joint::Revolute { axis, pivot, range: JointRange { min: 0.0, max: deg(max_deg) } }
}
