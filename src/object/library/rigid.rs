//! The rigid built-ins, GRAB-like everyday objects of real sizes.

use std::f32::consts::{FRAC_PI_2, PI};

use glam::{Mat3, Vec2, Vec3};

use super::{assemble, placed, rigid_info, rounded_block, TriMesh};
use crate::error::Result;
use crate::geometry::shapes::{self, arc, lathe, swept_tube};
use crate::object::ArticulatedObject;

/// Pieces per turn of round parts.
const ROUND: u32 = 48;

/// The polyline of `points` in the XY plane (z = 0), as a path for [`swept_tube`].
fn in_xy_plane(points: &[Vec2]) -> Vec<Vec3> {
    points.iter().map(|p| p.extend(0.0)).collect()
}

/// A rigid object from its shells.
fn rigid(info: crate::object::ObjectInfo, shells: Vec<TriMesh>) -> Result<ArticulatedObject> {
    assemble(info, shells, None)
}

/// A coffee mug, 8.2 cm across (11.1 cm with the handle) and 9.5 cm tall.
pub(super) fn mug() -> Result<ArticulatedObject> {
    let (r, h, wall, floor) = (0.041, 0.095, 0.0045, 0.008);
    let body = [
        Vec2::new(0.0, 0.0),
        Vec2::new(r - 0.003, 0.0),
        Vec2::new(r, 0.003),
        Vec2::new(r, h),
        Vec2::new(r - wall, h),
        Vec2::new(r - wall, floor),
        Vec2::new(0.0, floor),
    ];
    // The handle's ends sit inside the wall, between its inner and outer surfaces.
    let handle = arc(Vec2::new(r - 0.003, 0.05), 0.027, FRAC_PI_2, -FRAC_PI_2, 24);
    let info = rigid_info(
        "mug",
        "A ceramic coffee mug, 8.2 cm across (11.1 cm with the handle on +X) and 9.5 cm tall, open \
         at the top.",
        &["drink from", "pour from", "lift", "pass", "inspect"],
    );
    rigid(info, vec![lathe(&body, ROUND)?, swept_tube(&in_xy_plane(&handle), 0.0055, 16)?])
}

/// A water bottle with a screw cap, 7 cm across and 22.4 cm tall.
pub(super) fn bottle() -> Result<ArticulatedObject> {
    let profile = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.032, 0.0),
        Vec2::new(0.035, 0.004),
        Vec2::new(0.035, 0.15),
        Vec2::new(0.03, 0.172),
        Vec2::new(0.02, 0.186),
        Vec2::new(0.0145, 0.192),
        Vec2::new(0.0145, 0.2),
        Vec2::new(0.016, 0.2),
        Vec2::new(0.016, 0.224),
        Vec2::new(0.0, 0.224),
    ];
    let info = rigid_info(
        "bottle",
        "A water bottle with a screw cap, 7 cm across and 22.4 cm tall.",
        &["drink from", "pour from", "open", "lift", "pass", "shake"],
    );
    rigid(info, vec![lathe(&profile, ROUND)?])
}

/// A wooden cube with rounded edges, 6 cm.
pub(super) fn cube() -> Result<ArticulatedObject> {
    let info = rigid_info(
        "cube",
        "A wooden cube, 6 cm on each side, edges rounded by 4 mm.",
        &["lift", "pass", "inspect", "turn", "push", "slide"],
    );
    rigid(info, vec![rounded_block(Vec3::splat(0.06), 0.004, Vec3::ZERO)?])
}

/// A ball, 7 cm across.
pub(super) fn sphere() -> Result<ArticulatedObject> {
    let info = rigid_info("sphere", "A ball, 7 cm across.", &["lift", "pass", "inspect", "roll"]);
    rigid(info, vec![shapes::sphere(0.035, ROUND)?])
}

/// An upright cylinder, 6 cm across and 12 cm tall.
pub(super) fn cylinder() -> Result<ArticulatedObject> {
    let info = rigid_info(
        "cylinder",
        "An upright cylinder, 6 cm across and 12 cm tall.",
        &["lift", "pass", "inspect", "turn"],
    );
    rigid(info, vec![shapes::cylinder(0.03, 0.12, ROUND)?])
}

/// A cereal bowl, 16 cm across and 6.5 cm tall.
pub(super) fn bowl() -> Result<ArticulatedObject> {
    let profile = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.045, 0.0),
        Vec2::new(0.05, 0.006),
        Vec2::new(0.075, 0.04),
        Vec2::new(0.08, 0.065),
        Vec2::new(0.076, 0.065),
        Vec2::new(0.071, 0.042),
        Vec2::new(0.047, 0.01),
        Vec2::new(0.0, 0.01),
    ];
    let info = rigid_info(
        "bowl",
        "A cereal bowl, 16 cm across and 6.5 cm tall, open at the top.",
        &["lift", "pass", "pour from", "drink from"],
    );
    rigid(info, vec![lathe(&profile, ROUND)?])
}

/// A claw-less hammer lying on its side, 29.5 cm long with a 13.2 cm head.
pub(super) fn hammer() -> Result<ArticulatedObject> {
    let (handle_len, head_z) = (0.27, -0.145);
    let shells = vec![
        rounded_block(Vec3::new(0.03, 0.022, handle_len), 0.009, Vec3::ZERO)?,
        rounded_block(Vec3::new(0.11, 0.026, 0.03), 0.005, Vec3::new(0.012, 0.0, head_z))?,
        placed(
            shapes::cylinder(0.015, 0.025, ROUND)?,
            Mat3::from_rotation_z(FRAC_PI_2),
            Vec3::new(0.077, 0.0, head_z),
        ),
    ];
    let info = rigid_info(
        "hammer",
        "A hammer lying on its side: a 27 cm handle along Z and a 13.2 cm steel head across it at \
         the far end.",
        &["lift", "hammer with", "pass", "inspect"],
    );
    rigid(info, shells)
}

/// A wine glass, 8.1 cm across and 20 cm tall.
pub(super) fn wine_glass() -> Result<ArticulatedObject> {
    let profile = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.035, 0.0),
        Vec2::new(0.035, 0.004),
        Vec2::new(0.006, 0.009),
        Vec2::new(0.004, 0.02),
        Vec2::new(0.004, 0.085),
        Vec2::new(0.012, 0.095),
        Vec2::new(0.03, 0.11),
        Vec2::new(0.04, 0.14),
        Vec2::new(0.039, 0.175),
        Vec2::new(0.036, 0.2),
        Vec2::new(0.0345, 0.2),
        Vec2::new(0.0375, 0.175),
        Vec2::new(0.0385, 0.14),
        Vec2::new(0.0285, 0.112),
        Vec2::new(0.0115, 0.098),
        Vec2::new(0.0, 0.0965),
    ];
    let info = rigid_info(
        "wine_glass",
        "A stemmed wine glass, 8 cm across the bowl and 20 cm tall.",
        &["drink from", "toast with", "lift", "pass", "inspect"],
    );
    rigid(info, vec![lathe(&profile, ROUND)?])
}

/// A teapot with a spout on +X and a handle on −X, 26.9 cm long and 14.4 cm tall.
pub(super) fn teapot() -> Result<ArticulatedObject> {
    let body = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.05, 0.0),
        Vec2::new(0.058, 0.004),
        Vec2::new(0.072, 0.025),
        Vec2::new(0.08, 0.055),
        Vec2::new(0.076, 0.08),
        Vec2::new(0.062, 0.1),
        Vec2::new(0.045, 0.11),
        Vec2::new(0.045, 0.114),
        Vec2::new(0.032, 0.124),
        Vec2::new(0.0, 0.127),
    ];
    // The spout: a quadratic Bézier from inside the body up and out.
    let (p0, p1, p2) = (Vec2::new(0.05, 0.035), Vec2::new(0.115, 0.04), Vec2::new(0.135, 0.115));
    let spout: Vec<Vec2> = (0..=16)
        .map(|i| {
            let t = i as f32 / 16.0;
            p0 * (1.0 - t) * (1.0 - t) + p1 * 2.0 * t * (1.0 - t) + p2 * t * t
        })
        .collect();
    // The handle: from inside the body, round a half circle, back into the body.
    let mut handle = vec![Vec2::new(-0.045, 0.094)];
    handle.extend(arc(Vec2::new(-0.085, 0.062), 0.032, FRAC_PI_2, 1.5 * PI, 20));
    handle.push(Vec2::new(-0.06, 0.03));
    let shells = vec![
        lathe(&body, ROUND)?,
        placed(shapes::sphere(0.012, 24)?, Mat3::IDENTITY, Vec3::new(0.0, 0.132, 0.0)),
        swept_tube(&in_xy_plane(&spout), 0.009, 16)?,
        swept_tube(&in_xy_plane(&handle), 0.008, 16)?,
    ];
    let mut info = rigid_info(
        "teapot",
        "A teapot, 16 cm across the body, 26.9 cm from handle to spout and 14.4 cm tall, spout on +X and handle on −X. \
         An unseen category: kept out of training.",
        &["pour from", "lift", "pass", "inspect"],
    );
    info.unseen = true;
    rigid(info, shells)
}

/// A toy car, 7.4 × 6.4 × 16 cm, front towards +Z.
pub(super) fn toy_car() -> Result<ArticulatedObject> {
    // Side silhouette: x along the car (front at +x), y up.
    let side = [
        Vec2::new(-0.08, 0.012),
        Vec2::new(0.08, 0.012),
        Vec2::new(0.08, 0.034),
        Vec2::new(0.055, 0.04),
        Vec2::new(0.03, 0.064),
        Vec2::new(-0.03, 0.064),
        Vec2::new(-0.055, 0.042),
        Vec2::new(-0.08, 0.038),
    ];
    // Turning −90° about Y sends the silhouette's x to +Z and the extrusion across the car to X.
    let mut shells =
        vec![placed(shapes::extrude(&side, 0.066)?, Mat3::from_rotation_y(-FRAC_PI_2), Vec3::ZERO)];
    for (x, z) in [(-0.031, -0.05), (0.031, -0.05), (-0.031, 0.05), (0.031, 0.05)] {
        let wheel = shapes::cylinder(0.016, 0.012, ROUND)?;
        shells.push(placed(wheel, Mat3::from_rotation_z(FRAC_PI_2), Vec3::new(x, 0.016, z)));
    }
    let info = rigid_info(
        "toy_car",
        "A toy car, 16 cm long (front towards +Z), 7.4 cm wide over the wheels and 6.4 cm tall.",
        &["push", "roll", "lift", "pass", "inspect"],
    );
    rigid(info, shells)
}

/// A torus (ring) lying flat, 12 cm across and 3 cm thick.
pub(super) fn torus() -> Result<ArticulatedObject> {
    let mut info = rigid_info(
        "torus",
        "A ring lying flat, 12 cm across with a 3 cm thick tube. An unseen category: kept out of \
         training.",
        &["lift", "pass", "inspect", "turn"],
    );
    info.unseen = true;
    rigid(info, vec![shapes::torus(0.045, 0.015, ROUND, 24)?])
}

/// A flashlight lying on its side, 17 cm long, head towards +Z.
pub(super) fn flashlight() -> Result<ArticulatedObject> {
    let profile = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.014, 0.0),
        Vec2::new(0.015, 0.002),
        Vec2::new(0.015, 0.12),
        Vec2::new(0.021, 0.135),
        Vec2::new(0.022, 0.17),
        Vec2::new(0.0, 0.17),
    ];
    // Built standing along +Y, then laid down: +Y turns to +Z.
    let lay_down = Mat3::from_rotation_x(FRAC_PI_2);
    let shells = vec![
        placed(lathe(&profile, ROUND)?, lay_down, Vec3::ZERO),
        placed(
            rounded_block(Vec3::new(0.006, 0.016, 0.008), 0.002, Vec3::new(0.0155, 0.07, 0.0))?,
            lay_down,
            Vec3::ZERO,
        ),
    ];
    let info = rigid_info(
        "flashlight",
        "A flashlight lying on its side, 17 cm long and 4.4 cm across the head (towards +Z), with \
         a switch on +X.",
        &["switch on", "point", "lift", "pass", "inspect"],
    );
    rigid(info, shells)
}
