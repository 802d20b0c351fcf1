//! The articulated built-ins: ARCTIC-like objects with one revolute joint, the prismatic drawer,
//! and the unseen oven. Sizes are of real objects of the kind; each is built around its closed
//! pose and moved into the canonical frame by `assemble`.

use glam::{Mat3, Vec2, Vec3};

use super::{articulated_info, assemble, block, hinge, open_box, placed, rounded_block, OpenSide, TriMesh};
use crate::error::Result;
use crate::geometry::shapes::{capsule, cylinder, extrude, lathe, swept_tube, torus};
use crate::object::{ArticulatedObject, Joint, JointRange};

/// Pieces per turn of round parts.
const ROUND: u32 = 48;

/// A cylinder of `radius` and `length` (m) whose axis runs along +Z, centred at `centre`: dials,
/// knobs and handles sticking out of a front face.
fn z_cylinder(radius: f32, length: f32, centre: Vec3) -> Result<TriMesh> {
    Ok(placed(cylinder(radius, length, ROUND)?, Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2), centre))
}

/// A cardboard box, 24 × 10 × 18 cm, whose lid hinges at the top back edge and opens to 110°.
pub(super) fn box_with_lid() -> Result<ArticulatedObject> {
    let (w, h, d, t) = (0.24, 0.10, 0.18, 0.006);
    let base =
        open_box(Vec3::new(-w / 2.0, 0.0, -d / 2.0), Vec3::new(w / 2.0, h - t, d / 2.0), t, OpenSide::Top)?;
    let lid = vec![
        block(Vec3::new(w, t, d), Vec3::new(0.0, h - t / 2.0, 0.0))?,
        // A tab at the front to lift the lid by.
        block(Vec3::new(0.06, 0.015, 0.004), Vec3::new(0.0, h - 0.0075, d / 2.0 + 0.002))?,
    ];
    let info = articulated_info(
        "box",
        "A cardboard box, 24 × 10 × 18 cm, open at the top; its lid hinges about the top back edge \
         (axis −X) and opens from 0 (closed) to 110°.",
        ("lid", "open", "close"),
        &["lift", "carry", "pass", "shake"],
    );
    assemble(info, base, Some((lid, hinge(Vec3::NEG_X, Vec3::new(0.0, h - t, -d / 2.0), 110.0))))
}

/// A laptop, 34 × 2.5 × 23.5 cm closed, whose lid hinges at the back edge of the base and opens
/// to 135°.
pub(super) fn laptop() -> Result<ArticulatedObject> {
    let (w, d, base_h, lid_h) = (0.34, 0.235, 0.018, 0.007);
    let base = vec![rounded_block(Vec3::new(w, base_h, d), 0.005, Vec3::new(0.0, base_h / 2.0, 0.0))?];
    let lid = vec![rounded_block(Vec3::new(w, lid_h, d), 0.003, Vec3::new(0.0, base_h + lid_h / 2.0, 0.0))?];
    let info = articulated_info(
        "laptop",
        "A laptop, 34 × 2.5 × 23.5 cm closed; the lid (screen) hinges about the back edge of the \
         base (axis −X) and opens from 0 (closed) to 135°.",
        ("lid", "open", "close"),
        &["lift", "carry", "pass", "move", "rotate"],
    );
    assemble(info, base, Some((lid, hinge(Vec3::NEG_X, Vec3::new(0.0, base_h, -d / 2.0), 135.0))))
}

/// A microwave oven, 48 × 28 × 41.3 cm with the door handle, whose door hinges about its vertical left edge and
/// swings out to 110°.
pub(super) fn microwave() -> Result<ArticulatedObject> {
    let (w, h, d, wall, panel) = (0.48, 0.28, 0.36, 0.015, 0.115);
    let (left, right, front) = (-w / 2.0, w / 2.0, d / 2.0);
    let mut base =
        open_box(Vec3::new(left, 0.0, -front), Vec3::new(right - panel, h, front), wall, OpenSide::Front)?;
    base.push(block(Vec3::new(panel, h, d), Vec3::new(right - panel / 2.0, h / 2.0, 0.0))?);
    base.push(z_cylinder(0.02, 0.015, Vec3::new(right - panel / 2.0, 0.19, front + 0.0075))?);
    let door_w = w - panel;
    let door = vec![
        block(Vec3::new(door_w, h - 0.01, 0.025), Vec3::new(left + door_w / 2.0, h / 2.0, front + 0.0125))?,
        rounded_block(
            Vec3::new(0.02, 0.2, 0.03),
            0.006,
            Vec3::new(left + door_w - 0.03, h / 2.0, front + 0.038),
        )?,
    ];
    let info = articulated_info(
        "microwave",
        "A microwave oven, 48 × 28 × 41.3 cm with the door handle, with a control panel on the right; its door hinges \
         about the vertical front left edge (axis −Y) and swings out from 0 (closed) to 110°.",
        ("door", "open", "close"),
        &["push", "pull", "move", "rotate"],
    );
    assemble(info, base, Some((door, hinge(Vec3::NEG_Y, Vec3::new(left, 0.0, front), 110.0))))
}

/// A notebook, 15 × 1.2 × 21 cm, whose front cover hinges at the spine (left edge) and opens
/// flat to 180°.
pub(super) fn notebook() -> Result<ArticulatedObject> {
    let (w, d, cover, pages) = (0.15, 0.21, 0.0015, 0.009);
    let base = vec![
        block(Vec3::new(w, cover, d), Vec3::new(0.0, cover / 2.0, 0.0))?,
        block(Vec3::new(w - 0.004, pages, d - 0.006), Vec3::new(-0.002, cover + pages / 2.0, 0.0))?,
    ];
    let front = vec![block(Vec3::new(w, cover, d), Vec3::new(0.0, cover * 1.5 + pages, 0.0))?];
    let info = articulated_info(
        "notebook",
        "A paper notebook, 15 × 1.2 × 21 cm; the front cover hinges about the spine on the left \
         edge (axis +Z) and opens from 0 (closed) to 180° (flat to the left).",
        ("cover", "open", "close"),
        &["lift", "pass", "flip", "hold", "slide", "rotate"],
    );
    assemble(info, base, Some((front, hinge(Vec3::Z, Vec3::new(-w / 2.0, cover + pages, 0.0), 180.0))))
}

/// A flip phone, 5 × 1.8 × 9.5 cm closed, whose screen half hinges at the back edge and opens to
/// 160°.
pub(super) fn phone() -> Result<ArticulatedObject> {
    let (w, d, keys_h, screen_h) = (0.05, 0.095, 0.01, 0.008);
    let base = vec![rounded_block(Vec3::new(w, keys_h, d), 0.003, Vec3::new(0.0, keys_h / 2.0, 0.0))?];
    let screen =
        vec![rounded_block(Vec3::new(w, screen_h, d), 0.003, Vec3::new(0.0, keys_h + screen_h / 2.0, 0.0))?];
    let info = articulated_info(
        "phone",
        "A flip phone, 5 × 1.8 × 9.5 cm closed; the screen half hinges about the back edge of the \
         keypad half (axis −X) and flips open from 0 (closed) to 160°.",
        ("screen", "flip open", "flip closed"),
        &["pick up", "hold", "pass", "call with", "slide", "rotate"],
    );
    assemble(info, base, Some((screen, hinge(Vec3::NEG_X, Vec3::new(0.0, keys_h, -d / 2.0), 160.0))))
}

/// A squeeze bottle of ketchup, 6.6 × 19.5 × 4.3 cm (oval), whose flip cap hinges at its back
/// edge and opens to 170°.
pub(super) fn ketchup() -> Result<ArticulatedObject> {
    let profile = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.028, 0.0),
        Vec2::new(0.032, 0.006),
        Vec2::new(0.033, 0.02),
        Vec2::new(0.033, 0.12),
        Vec2::new(0.028, 0.145),
        Vec2::new(0.018, 0.16),
        Vec2::new(0.016, 0.165),
        Vec2::new(0.0, 0.165),
    ];
    let (cap_r, cap_top) = (0.018, 0.18);
    let base = vec![
        placed(lathe(&profile, ROUND)?, Mat3::from_diagonal(Vec3::new(1.0, 1.0, 0.65)), Vec3::ZERO),
        placed(cylinder(cap_r, 0.02, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, cap_top - 0.01, 0.0)),
    ];
    let lid = vec![
        placed(cylinder(cap_r, 0.01, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, cap_top + 0.005, 0.0)),
        placed(cylinder(0.004, 0.006, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, cap_top + 0.012, 0.0)),
    ];
    let info = articulated_info(
        "ketchup",
        "A squeeze bottle of ketchup, 6.6 × 19.5 × 4.3 cm (oval body); its flip cap hinges about \
         the back edge of the cap (axis −X) and opens from 0 (closed) to 170°.",
        ("cap", "flip open", "snap shut"),
        &["squeeze", "pour", "shake", "pass"],
    );
    assemble(info, base, Some((lid, hinge(Vec3::NEG_X, Vec3::new(0.0, cap_top, -cap_r), 170.0))))
}

/// An espresso machine, 20 × 31 × 33 cm, whose water-tank lid on top hinges at its back edge and
/// opens to 100°.
pub(super) fn espresso_machine() -> Result<ArticulatedObject> {
    let top = 0.30;
    let base = vec![
        rounded_block(Vec3::new(0.20, top, 0.14), 0.01, Vec3::new(0.0, top / 2.0, -0.06))?,
        rounded_block(Vec3::new(0.20, 0.08, 0.13), 0.01, Vec3::new(0.0, top - 0.04, 0.055))?,
        rounded_block(Vec3::new(0.18, 0.025, 0.12), 0.005, Vec3::new(0.0, 0.0125, 0.06))?,
        placed(cylinder(0.03, 0.02, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.21, 0.06)),
        placed(cylinder(0.035, 0.025, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.1875, 0.06)),
        swept_tube(&[Vec3::new(0.0, 0.1875, 0.08), Vec3::new(0.0, 0.18, 0.2)], 0.011, 24)?,
    ];
    let lid = vec![rounded_block(Vec3::new(0.18, 0.012, 0.12), 0.004, Vec3::new(0.0, top + 0.006, -0.06))?];
    let info = articulated_info(
        "espresso_machine",
        "A portafilter espresso machine, 20 × 31 × 33 cm; the water-tank lid on top hinges about \
         its back edge (axis −X) and opens from 0 (closed) to 100°.",
        ("lid", "open", "close"),
        &["move", "pull", "push"],
    );
    assemble(info, base, Some((lid, hinge(Vec3::NEG_X, Vec3::new(0.0, top, -0.12), 100.0))))
}

/// A tilt-head stand mixer, 20 × 36.5 × 36.5 cm, whose head hinges at the top of the column and
/// tilts up to 60°.
pub(super) fn mixer() -> Result<ArticulatedObject> {
    let bowl = [
        Vec2::new(0.0, 0.0),
        Vec2::new(0.055, 0.0),
        Vec2::new(0.085, 0.06),
        Vec2::new(0.095, 0.13),
        Vec2::new(0.09, 0.13),
        Vec2::new(0.08, 0.062),
        Vec2::new(0.05, 0.008),
        Vec2::new(0.0, 0.008),
    ];
    let base = vec![
        rounded_block(Vec3::new(0.20, 0.04, 0.34), 0.012, Vec3::new(0.0, 0.02, 0.0))?,
        rounded_block(Vec3::new(0.10, 0.205, 0.11), 0.02, Vec3::new(0.0, 0.1325, -0.11))?,
        placed(lathe(&bowl, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.04, 0.06)),
    ];
    let (head_r, head_y, head_z, head_len) = (0.065, 0.30, -0.02, 0.22);
    let head = vec![
        placed(
            capsule(head_r, head_len, ROUND)?,
            Mat3::from_rotation_x(std::f32::consts::FRAC_PI_2),
            Vec3::new(0.0, head_y, head_z),
        ),
        placed(cylinder(0.006, 0.1, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.21, 0.06)),
        rounded_block(Vec3::new(0.05, 0.06, 0.008), 0.003, Vec3::new(0.0, 0.14, 0.06))?,
    ];
    // The pivot is the centre of the head's rear hemisphere, so the head turns in place there.
    let pivot = Vec3::new(0.0, head_y, head_z - head_len / 2.0);
    let info = articulated_info(
        "mixer",
        "A tilt-head stand mixer, 20 × 36.5 × 36.5 cm, with a bowl and a paddle; the head hinges at \
         the top of the column (axis −X) and tilts up from 0 (down, paddle in the bowl) to 60°.",
        ("head", "tilt up", "lower"),
        &["move", "push", "pull"],
    );
    assemble(info, base, Some((head, hinge(Vec3::NEG_X, pivot, 60.0))))
}

/// A waffle iron, 26 × 11 × 34.5 cm, whose top plate hinges at the back edge and opens to 110°.
pub(super) fn waffle_iron() -> Result<ArticulatedObject> {
    let (w, d, base_h, top_h) = (0.26, 0.30, 0.06, 0.05);
    let handle =
        |y: f32| rounded_block(Vec3::new(0.10, 0.018, 0.05), 0.006, Vec3::new(0.0, y, d / 2.0 + 0.02));
    let base = vec![
        rounded_block(Vec3::new(w, base_h, d), 0.012, Vec3::new(0.0, base_h / 2.0, 0.0))?,
        handle(base_h / 2.0)?,
    ];
    let top = vec![
        rounded_block(Vec3::new(w, top_h, d), 0.012, Vec3::new(0.0, base_h + top_h / 2.0, 0.0))?,
        handle(base_h + top_h / 2.0)?,
    ];
    let info = articulated_info(
        "waffle_iron",
        "A waffle iron, 26 × 11 × 34.5 cm with its handles; the top plate hinges about the back \
         edge (axis −X) and opens from 0 (closed) to 110°.",
        ("top plate", "open", "close"),
        &["lift", "move", "carry", "push"],
    );
    assemble(info, base, Some((top, hinge(Vec3::NEG_X, Vec3::new(0.0, base_h, -d / 2.0), 110.0))))
}

/// Scissors, 7.8 × 0.7 × 17.5 cm, lying flat: two blades about a vertical pivot screw, opening
/// to 45°.
pub(super) fn scissors() -> Result<ArticulatedObject> {
    // One blade with its handle arm and finger ring, in (u, v) with v along the blade: world
    // x = u and z = −v, so the tips point to −Z and the rings towards +Z.
    let blade = [
        Vec2::new(-0.004, -0.004),
        Vec2::new(0.006, -0.006),
        Vec2::new(0.007, 0.02),
        Vec2::new(0.004, 0.06),
        Vec2::new(0.0, 0.092),
        Vec2::new(-0.003, 0.07),
        Vec2::new(-0.005, 0.03),
    ];
    let arm = [
        Vec2::new(-0.002, -0.004),
        Vec2::new(0.008, -0.006),
        Vec2::new(0.022, -0.05),
        Vec2::new(0.012, -0.052),
    ];
    let (layer, ring_y) = (0.0025, 0.003);
    let lay_flat = Mat3::from_rotation_x(-std::f32::consts::FRAC_PI_2);
    let half = |y: f32, mirror: f32| -> Result<Vec<TriMesh>> {
        let flip = Mat3::from_diagonal(Vec3::new(mirror, 1.0, 1.0));
        Ok(vec![
            placed(extrude(&blade, layer)?, flip * lay_flat, Vec3::new(0.0, y, 0.0)),
            placed(extrude(&arm, layer)?, flip * lay_flat, Vec3::new(0.0, y, 0.0)),
            placed(torus(0.014, 0.003, ROUND, 16)?, Mat3::IDENTITY, Vec3::new(0.022 * mirror, ring_y, 0.066)),
        ])
    };
    let mut base = half(0.0005 + layer / 2.0, 1.0)?;
    base.push(placed(cylinder(0.004, 0.0065, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.00325, 0.0)));
    let moving = half(0.0005 + layer * 1.5, -1.0)?;
    let info = articulated_info(
        "scissors",
        "Scissors, 7.8 × 0.7 × 17.5 cm, lying flat; the upper blade turns about the vertical pivot \
         screw (axis −Y) and opens from 0 (closed) to 45°.",
        ("blades", "open", "close"),
        &["pick up", "cut with", "pass", "hold", "slide", "rotate"],
    );
    assemble(info, base, Some((moving, hinge(Vec3::NEG_Y, Vec3::ZERO, 45.0))))
}

/// A capsule coffee machine, 12 × 26.5 × 35.5 cm, whose lever lid on top hinges at its back edge
/// and lifts to 95°.
pub(super) fn capsule_machine() -> Result<ArticulatedObject> {
    let top = 0.25;
    let base = vec![
        rounded_block(Vec3::new(0.12, top, 0.20), 0.015, Vec3::new(0.0, top / 2.0, -0.05))?,
        rounded_block(Vec3::new(0.12, 0.07, 0.11), 0.015, Vec3::new(0.0, top - 0.035, 0.095))?,
        rounded_block(Vec3::new(0.11, 0.025, 0.10), 0.006, Vec3::new(0.0, 0.0125, 0.095))?,
        placed(cylinder(0.008, 0.02, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.17, 0.1)),
        placed(cylinder(0.045, 0.2, ROUND)?, Mat3::IDENTITY, Vec3::new(0.0, 0.12, -0.16)),
    ];
    let lid = vec![rounded_block(Vec3::new(0.11, 0.015, 0.15), 0.005, Vec3::new(0.0, top + 0.0075, 0.07))?];
    let info = articulated_info(
        "capsule_machine",
        "A capsule coffee machine, 12 × 26.5 × 35.5 cm, with a water tank at the back; the lever \
         lid on top hinges about its back edge (axis −X) and lifts from 0 (closed) to 95°.",
        ("lid", "lift", "close"),
        &["move", "push", "pull"],
    );
    assemble(info, base, Some((lid, hinge(Vec3::NEG_X, Vec3::new(0.0, top, -0.005), 95.0))))
}

/// A drawer unit, 40 × 20 × 45 cm, whose drawer slides out along +Z by up to 30 cm.
pub(super) fn drawer() -> Result<ArticulatedObject> {
    let (w, h, d, wall) = (0.40, 0.20, 0.42, 0.015);
    let base =
        open_box(Vec3::new(-w / 2.0, 0.0, -d / 2.0), Vec3::new(w / 2.0, h, d / 2.0), wall, OpenSide::Front)?;
    let front = d / 2.0;
    let mut drawer =
        open_box(Vec3::new(-0.18, 0.018, -0.19), Vec3::new(0.18, 0.16, front - 0.02), 0.01, OpenSide::Top)?;
    drawer.push(block(
        Vec3::new(w - 2.0 * wall - 0.004, h - 2.0 * wall - 0.004, 0.02),
        Vec3::new(0.0, h / 2.0, front - 0.01),
    )?);
    drawer.push(z_cylinder(0.007, 0.02, Vec3::new(0.0, h / 2.0, front + 0.01))?);
    drawer.push(z_cylinder(0.016, 0.012, Vec3::new(0.0, h / 2.0, front + 0.024))?);
    let info = articulated_info(
        "drawer",
        "A drawer unit, 40 × 20 × 45 cm with its knob; the drawer slides along +Z from 0 (pushed \
         in) to 30 cm out.",
        ("drawer", "pull out", "push in"),
        &["push", "pull", "move", "rotate"],
    );
    let joint = Joint::Prismatic { axis: Vec3::Z, range: JointRange { min: 0.0, max: 0.30 } };
    assemble(info, base, Some((drawer, joint)))
}

/// A countertop oven, 46 × 31 × 40.6 cm on feet, whose door hinges at its bottom edge and folds
/// down to 90°: the unseen category, kept out of training.
pub(super) fn oven() -> Result<ArticulatedObject> {
    let (w, d, feet, top, wall, panel) = (0.46, 0.36, 0.03, 0.31, 0.012, 0.12);
    let (left, right, front) = (-w / 2.0, w / 2.0, d / 2.0);
    let mut base =
        open_box(Vec3::new(left, feet, -front), Vec3::new(right - panel, top, front), wall, OpenSide::Front)?;
    base.push(block(
        Vec3::new(panel, top - feet, d),
        Vec3::new(right - panel / 2.0, (top + feet) / 2.0, 0.0),
    )?);
    for y in [0.24, 0.14] {
        base.push(z_cylinder(0.018, 0.015, Vec3::new(right - panel / 2.0, y, front + 0.0075))?);
    }
    for (x, z) in [(-0.2, -0.15), (0.2, -0.15), (-0.2, 0.15), (0.2, 0.15)] {
        base.push(placed(cylinder(0.012, feet, ROUND)?, Mat3::IDENTITY, Vec3::new(x, feet / 2.0, z)));
    }
    let (door_w, door_bottom, door_top) = (w - panel - 0.004, 0.05, 0.30);
    let door_x = left + 0.002 + door_w / 2.0;
    let door = vec![
        block(
            Vec3::new(door_w, door_top - door_bottom, 0.02),
            Vec3::new(door_x, (door_top + door_bottom) / 2.0, front + 0.01),
        )?,
        rounded_block(Vec3::new(0.26, 0.018, 0.027), 0.006, Vec3::new(door_x, 0.27, front + 0.0325))?,
    ];
    let mut info = articulated_info(
        "oven",
        "A countertop oven, 46 × 31 × 40.6 cm on feet, with dials on the right; the door hinges \
         about its bottom edge (axis +X) and folds down from 0 (closed) to 90°. The unseen \
         category: kept out of training.",
        ("door", "open", "close"),
        &["push", "pull", "move", "rotate"],
    );
    info.unseen = true;
    assemble(info, base, Some((door, hinge(Vec3::X, Vec3::new(0.0, door_bottom, front), 90.0))))
}
