//! The motion measures on hand-built motions whose answers are known: an object that moves with
//! no hand near it, hands pushed into it, a still object, and the provisional checks over them;
//! then the paper's metrics: a hand exactly on a surface and 1 cm inside it, sliding and held
//! contact, identical and shifted sequences, identical and shifted samples, and nearest
//! neighbours in the object's frame.

use duethoi::geometry::shapes::cuboid;
use duethoi::hand::{HandModel, HandPose, NUM_BETAS};
use duethoi::metrics::paper::{
    compare, mean_pairwise_distance_m, nearest_neighbour_m, paper_metrics, Articulation, PromptMeasures,
};
use duethoi::metrics::{
    checks, measure_motion, Evaluated, Measured, Measurer, MotionTrack, CONTACT_M, MDEV_WINDOW_FRAMES,
    PENETRATION_M, SLIDE_M,
};
use duethoi::object::{library, ArticulatedObject, Joint, ObjectState};
use duethoi::pipeline::{HandMotion, Motion, MotionObject, ObjectOrigin, Placement};
use glam::{Mat3, Vec3};

const FRAMES: usize = 12;

fn hands() -> HandModel {
    HandModel::load(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/hand/duethoi_right.safetensors")).unwrap()
}

/// `object` over [`FRAMES`] frames with articulation `gamma(i)`, translation `alpha(i)`, and a right
/// hand whose wrist is at `wrist` (world) with the rig's rest pose.
fn motion(
    object: &str,
    gamma: impl Fn(usize) -> f32,
    alpha: impl Fn(usize) -> Vec3,
    wrist: Option<Vec3>,
) -> Motion {
    motion_of(FRAMES, object, gamma, alpha, wrist)
}

/// [`motion`] over `frames` frames.
fn motion_of(
    frames: usize,
    object: &str,
    gamma: impl Fn(usize) -> f32,
    alpha: impl Fn(usize) -> Vec3,
    wrist: Option<Vec3>,
) -> Motion {
    let n = frames;
    Motion {
        fps: 20.0,
        text: "test".into(),
        model: "test".into(),
        seed: 0,
        object: MotionObject {
            name: object.into(),
            origin: ObjectOrigin::Builtin,
            placement: Placement::on_table(Vec3::ZERO, 0.0),
        },
        object_states: (0..n).map(|i| ObjectState::new(alpha(i), Mat3::IDENTITY, gamma(i))).collect(),
        left: None,
        right: wrist.map(|w| HandMotion {
            betas: [0.0; NUM_BETAS],
            wrist_m: vec![w; n],
            poses: vec![HandPose::identity(); n],
            joints_m: None,
        }),
    }
}

#[test]
fn an_opening_lid_with_no_hand_near_is_unsupported_and_out_of_contact() {
    let laptop = library::builtin("laptop").unwrap();
    let opening = |i: usize| 1.2 * i as f32 / (FRAMES - 1) as f32;
    let m = measure_motion(
        &motion("laptop", opening, |_| Vec3::ZERO, Some(Vec3::new(0.6, 0.3, 0.6))),
        &laptop,
        &hands(),
    )
    .unwrap();
    assert_eq!(m.moving_frames, FRAMES - 1, "every step opens the lid by 6°");
    assert_eq!((m.moving_in_contact, m.moving_unsupported), (0, FRAMES - 1));
    assert!(m.contact_depths_m.is_empty() && m.max_depth_m == 0.0, "{m:?}");
    assert!((m.travel - 1.2).abs() < 1e-6);
    assert_eq!(m.hands, [false, true]);
}

#[test]
fn a_hand_pushed_into_a_still_object_is_in_contact_and_deep() {
    let cube = library::builtin("cube").unwrap();
    let m = measure_motion(
        &motion("cube", |_| 0.0, |_| Vec3::new(0.0, 0.03, 0.0), Some(Vec3::new(0.0, 0.03, 0.0))),
        &cube,
        &hands(),
    )
    .unwrap();
    assert_eq!(m.moving_frames, 0, "the cube stands still");
    assert_eq!(m.contact_depths_m.len(), FRAMES, "the hand touches it in every frame");
    assert!(m.max_depth_m > CONTACT_M && m.contact_depths_m.iter().all(|&d| d > 0.0), "{m:?}");
}

#[test]
fn a_carried_object_with_the_hand_on_it_is_supported() {
    let cube = library::builtin("cube").unwrap();
    let lift = |i: usize| Vec3::new(0.0, 0.03 + 0.01 * i as f32, 0.0);
    let mut carried = motion("cube", |_| 0.0, lift, Some(Vec3::ZERO));
    let hand = carried.right.as_mut().unwrap();
    hand.wrist_m = (0..FRAMES).map(lift).collect();
    let m = measure_motion(&carried, &cube, &hands()).unwrap();
    assert_eq!((m.moving_frames, m.moving_in_contact, m.moving_unsupported), (FRAMES - 1, FRAMES - 1, 0));

    // The checks over it and the unsupported laptop: contact 11 of 22 moving frames, travel missed.
    let laptop = library::builtin("laptop").unwrap();
    let opening = |i: usize| 1.2 * i as f32 / (FRAMES - 1) as f32;
    let away = measure_motion(
        &motion("laptop", opening, |_| Vec3::ZERO, Some(Vec3::new(0.6, 0.3, 0.6))),
        &laptop,
        &hands(),
    )
    .unwrap();
    let still = measure_motion(
        &motion("laptop", |_| 0.0, |_| Vec3::ZERO, Some(Vec3::new(0.6, 0.3, 0.6))),
        &laptop,
        &hands(),
    )
    .unwrap();
    let prompts = [
        Evaluated { generated: m.clone(), truth: m, prismatic: false },
        Evaluated { generated: still, truth: away.clone(), prismatic: false },
        Evaluated { generated: away.clone(), truth: away, prismatic: false },
    ];
    let c = checks(&prompts);
    let by = |name: &str| c.iter().find(|c| c.name.starts_with(name)).unwrap().clone();
    assert!((by("contact").value - 11.0 / 22.0).abs() < 1e-9 && !by("contact").pass);
    assert!((by("articulation").value - 0.5).abs() < 1e-9 && !by("articulation").pass, "one of two opens");
    assert_eq!(by("moving frames with no hand").value, 11.0);
    assert!(by("prompts with other hands").pass);
    assert!(
        (by("object moves").value - 2.0 / 3.0).abs() < 1e-9 && !by("object moves").pass,
        "the still laptop"
    );
}

// --- The paper's metrics on hand-built cases -------------------------------------------------

/// A 40 × 10 × 40 cm slab standing on the table (its top at y = 10 cm): wide enough that a
/// flat hand over its middle is far from every side face.
fn slab() -> ArticulatedObject {
    let info = library::builtin("cube").unwrap().info().clone();
    ArticulatedObject::new(info, &cuboid(Vec3::new(0.4, 0.1, 0.4)).unwrap(), None, Joint::Rigid).unwrap()
}
const SLAB_AT: Vec3 = Vec3::new(0.0, 0.05, 0.0);
const SLAB_TOP_Y: f32 = 0.1;

/// The wrist position that puts the rest-pose right hand's lowest vertex at height `y`, the
/// hand's footprint centred over the slab.
fn wrist_with_lowest_vertex_at(y: f32) -> Vec3 {
    let rest = hands().right().forward(&[0.0; NUM_BETAS], &HandPose::identity(), Vec3::ZERO).unwrap();
    let (lo, hi) = rest
        .vertices_m
        .iter()
        .fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let centre = 0.5 * (lo + hi);
    Vec3::new(-centre.x, y - lo.y, -centre.z)
}

/// The slab, still, with the right hand's wrist at `wrist(i)`.
fn on_slab(wrist: impl Fn(usize) -> Vec3) -> Motion {
    let mut m = motion("slab", |_| 0.0, |_| SLAB_AT, Some(Vec3::ZERO));
    m.object.origin = ObjectOrigin::User;
    m.right.as_mut().unwrap().wrist_m = (0..FRAMES).map(wrist).collect();
    m
}

fn measured(m: &Motion, object: &ArticulatedObject) -> Measured {
    Measurer::new(object).unwrap().measure_track(m, &hands()).unwrap()
}

fn prompt(samples: Vec<Measured>, truth: Measured, articulation: Articulation) -> PromptMeasures {
    PromptMeasures::new(samples, truth, articulation, None).unwrap()
}

#[test]
fn a_hand_exactly_on_the_surface_touches_without_penetrating() {
    let object = slab();
    let m = measured(&on_slab(|_| wrist_with_lowest_vertex_at(SLAB_TOP_Y)), &object);
    let p = paper_metrics(&[&prompt(vec![m.clone()], m.clone(), Articulation::Rigid)]);
    assert_eq!(m.measure.contact_depths_m.len(), FRAMES, "in contact in every frame");
    assert!(m.measure.max_depth_m < 1e-4, "depth {} m", m.measure.max_depth_m);
    assert_eq!(m.measure.mean_volume_m3, 0.0, "no voxel is inside both");
    assert!(m.measure.vertex_contact_ratio > 0.0);
    assert_eq!(p.phy, Some(1.0));
    assert_eq!(p.penetrating_frames, Some(0.0));
    assert!(m.track.point_contacts.iter().all(|f| f.iter().any(|&c| c)), "surface points under the hand");
}

#[test]
fn a_hand_one_centimetre_inside_reads_one_centimetre_deep() {
    let object = slab();
    let m = measured(&on_slab(|_| wrist_with_lowest_vertex_at(SLAB_TOP_Y - 0.01)), &object);
    let p = paper_metrics(&[&prompt(vec![m.clone()], m.clone(), Articulation::Rigid)]);
    // The lowest vertex sits 1 cm below the top, over its middle: nearer to the top than to any
    // side face. f32 transforms of points 10 cm from the origin: well within 0.05 mm.
    let vertex_mm = p.penetration_vertex_depth_mm.unwrap();
    assert!((vertex_mm - 10.0).abs() < 0.05, "deepest vertex {vertex_mm} mm");
    // The hand as a solid is at least as deep as its deepest vertex, and at most that plus
    // the hand's thickness (a vertex pair slanting across the hand counts its whole length).
    let solid_mm = p.penetration_depth_mm.unwrap();
    assert!(solid_mm >= vertex_mm - 1e-3 && solid_mm < vertex_mm + 30.0, "solid {solid_mm} mm");
    // Some of the hand lies in the slab: more than one voxel, less than the hand's footprint
    // (20 × 10 cm) one centimetre deep.
    let volume = p.penetration_volume_cm3.unwrap();
    assert!(volume > 0.1 && volume < 200.0, "volume {volume} cm³");

    // Deeper than the penetration threshold, every frame is implausible.
    let deep = measured(&on_slab(|_| wrist_with_lowest_vertex_at(SLAB_TOP_Y - 2.0 * PENETRATION_M)), &object);
    let p = paper_metrics(&[&prompt(vec![deep.clone()], deep, Articulation::Rigid)]);
    assert_eq!((p.phy, p.penetrating_frames), (Some(0.0), Some(1.0)));
}

#[test]
fn a_sliding_contact_is_unstable_and_a_held_one_stable() {
    let object = slab();
    let touching = wrist_with_lowest_vertex_at(SLAB_TOP_Y - 0.002);
    let still = measured(&on_slab(|_| touching), &object).measure;
    assert_eq!((still.contact_pairs, still.stable_pairs), (FRAMES - 1, FRAMES - 1));
    // Sliding 1 cm a frame along the surface: more than SLIDE_M between every pair of frames.
    let step = 0.01;
    assert!(step > SLIDE_M);
    let sliding = measured(&on_slab(|i| touching + Vec3::X * step * i as f32), &object).measure;
    assert_eq!((sliding.contact_pairs, sliding.stable_pairs), (FRAMES - 1, 0));
    // Carried: the slab and the hand lift together, so the contact holds in the slab's frame.
    let lift = |i: usize| Vec3::Y * 0.01 * i as f32;
    let mut carried = on_slab(|i| touching + lift(i));
    carried.object_states =
        (0..FRAMES).map(|i| ObjectState::new(SLAB_AT + lift(i), Mat3::IDENTITY, 0.0)).collect();
    let carried = measured(&carried, &object);
    assert_eq!((carried.measure.contact_pairs, carried.measure.stable_pairs), (FRAMES - 1, FRAMES - 1));
    let p = paper_metrics(&[&prompt(vec![carried.clone()], carried, Articulation::Rigid)]);
    assert_eq!((p.c_stab, p.c_rate), (Some(1.0), Some(1.0)), "moving, in contact, held");
}

#[test]
fn identical_sequences_compare_to_zero_and_shifted_ones_to_the_shift() {
    let laptop = library::builtin("laptop").unwrap();
    let opening = |i: usize| 1.2 * i as f32 / (FRAMES - 1) as f32;
    let truth = motion("laptop", opening, |_| Vec3::ZERO, Some(Vec3::new(0.0, 0.1, 0.2)));
    let measurer = Measurer::new(&laptop).unwrap();
    let t = measurer.measure_track(&truth, &hands()).unwrap();
    let same = compare(&t.track, &t.track, Articulation::Revolute).unwrap();
    assert_eq!((same.mpjpe_a_m, same.mpjpe_ra_m), (Some(0.0), Some(0.0)));
    assert_eq!((same.ote_m, same.articulation_error), (0.0, Some(0.0)));
    assert!(same.ore_rad < 1e-3, "acos near 1 in f32: {}", same.ore_rad);

    // The hand 1 cm along x, the object 2 cm along z, turned 10° about y, opened 0.1 rad more.
    let mut shifted = truth.clone();
    for w in &mut shifted.right.as_mut().unwrap().wrist_m {
        *w += Vec3::X * 0.01;
    }
    let turn = Mat3::from_rotation_y(10f32.to_radians());
    shifted.object_states =
        (0..FRAMES).map(|i| ObjectState::new(Vec3::Z * 0.02, turn, opening(i) + 0.1)).collect();
    let s = measurer.measure_track(&shifted, &hands()).unwrap();
    let c = compare(&s.track, &t.track, Articulation::Revolute).unwrap();
    // f32 joints near 0.2 m: errors of 1e-7 m; the angle from acos of a trace: 1e-3 rad.
    assert!((c.mpjpe_a_m.unwrap() - 0.01).abs() < 1e-6, "{c:?}");
    assert!(c.mpjpe_ra_m.unwrap() < 1e-6, "the hand's own pose is unchanged: {c:?}");
    assert!((c.ote_m - 0.02).abs() < 1e-6, "{c:?}");
    assert!((c.ore_rad.to_degrees() - 10.0).abs() < 0.05, "{c:?}");
    assert!((c.articulation_error.unwrap() - 0.1).abs() < 1e-6, "{c:?}");
    let p = paper_metrics(&[&prompt(vec![s.clone()], t.clone(), Articulation::Revolute)]);
    assert!((p.mpjpe_a_mm.unwrap() - 10.0).abs() < 1e-3 && (p.ote_cm.unwrap() - 2.0).abs() < 1e-4, "{p:?}");
    assert!((p.articulation_error_deg.unwrap() - 0.1f64.to_degrees()).abs() < 1e-3, "{p:?}");
    assert_eq!(p.articulation_error_cm, None, "a hinge has no error in cm");

    // A slide's error is in centimetres.
    let drawer = library::builtin("drawer").unwrap();
    let pull = |extra: f32| motion("drawer", move |i| 0.01 * i as f32 / 2.0 + extra, |_| Vec3::ZERO, None);
    let dm = Measurer::new(&drawer).unwrap();
    let (a, b) =
        (dm.measure_track(&pull(0.0), &hands()).unwrap(), dm.measure_track(&pull(0.02), &hands()).unwrap());
    let p = paper_metrics(&[&prompt(vec![b], a, Articulation::Prismatic)]);
    assert!((p.articulation_error_cm.unwrap() - 2.0).abs() < 1e-4, "{p:?}");
    assert_eq!(p.mpjpe_a_mm, None, "no hand to compare");
}

#[test]
fn contact_f1_is_one_for_the_same_contacts_and_zero_for_none_of_them() {
    let object = slab();
    let touching = measured(&on_slab(|_| wrist_with_lowest_vertex_at(SLAB_TOP_Y - 0.002)), &object);
    let away = measured(&on_slab(|_| wrist_with_lowest_vertex_at(SLAB_TOP_Y + 0.05)), &object);
    let p = paper_metrics(&[&prompt(vec![touching.clone()], touching.clone(), Articulation::Rigid)]);
    assert_eq!((p.c_f1, p.c_f1_map), (Some(1.0), Some(1.0)));
    let c = compare(&away.track, &touching.track, Articulation::Rigid).unwrap();
    assert!(c.contact.tp == 0 && c.contact.fn_ > 0 && c.contact.fp == 0, "{c:?}");
    assert_eq!(c.contact.f1(), Some(0.0));
}

#[test]
fn identical_samples_have_no_diversity_and_shifted_ones_the_shift() {
    let object = slab();
    let at = wrist_with_lowest_vertex_at(SLAB_TOP_Y + 0.05);
    let a = measured(&on_slab(|_| at), &object);
    let b = measured(&on_slab(|_| at + Vec3::X * 0.03), &object);
    let same = prompt(vec![a.clone(), a.clone(), a.clone()], a.clone(), Articulation::Rigid);
    assert_eq!(paper_metrics(&[&same]).sd_cm, Some(0.0));
    let apart = prompt(vec![a.clone(), b.clone()], a.clone(), Articulation::Rigid);
    let p = paper_metrics(&[&apart]);
    // f32 joints 3 cm apart: 1e-5 cm.
    assert!((p.sd_cm.unwrap() - 3.0).abs() < 1e-4, "{p:?}");
    assert_eq!(p.od_cm, None, "one prompt has no pair of prompts");
    // Across prompts: their first samples, 3 cm apart.
    let other = prompt(vec![b.clone()], b.clone(), Articulation::Rigid);
    let p = paper_metrics(&[&same, &other]);
    assert!((p.od_cm.unwrap() - 3.0).abs() < 1e-4 && p.sd_cm == Some(0.0), "{p:?}");
    assert_eq!(mean_pairwise_distance_m(&[&a.track]), None);
}

#[test]
fn the_nearest_neighbour_is_measured_in_the_object_frame() {
    let object = slab();
    let at = wrist_with_lowest_vertex_at(SLAB_TOP_Y + 0.05);
    let a = measured(&on_slab(|_| at), &object).track;
    // The same interaction 30 cm to the side (object and hand moved together): 0 away.
    let mut moved = on_slab(|_| at + Vec3::X * 0.3);
    moved.object_states = vec![ObjectState::new(SLAB_AT + Vec3::X * 0.3, Mat3::IDENTITY, 0.0); FRAMES];
    let moved = MotionTrack::joints_of(&moved, &hands()).unwrap();
    // The hand 2 cm higher over the same slab: 2 cm away.
    let higher = MotionTrack::joints_of(&on_slab(|_| at + Vec3::Y * 0.02), &hands()).unwrap();
    let near = nearest_neighbour_m(&a, &[&higher, &moved]).unwrap();
    assert!(near < 1e-6, "{near}");
    let near = nearest_neighbour_m(&a, &[&higher]).unwrap();
    assert!((near - 0.02).abs() < 1e-6, "{near}");
    // A left-hand reference shares no hand with it.
    let mut left = on_slab(|_| at);
    left.left = left.right.take();
    let left = MotionTrack::joints_of(&left, &hands()).unwrap();
    assert_eq!(nearest_neighbour_m(&a, &[&left]), None);
    let p = PromptMeasures::new(
        vec![measured(&on_slab(|_| at), &object)],
        measured(&on_slab(|_| at), &object),
        Articulation::Rigid,
        Some(&[&higher]),
    )
    .unwrap();
    assert!((paper_metrics(&[&p]).nn_rel_m.unwrap() - 0.02).abs() < 1e-6);
}

/// Frames of the MDev cases: longer than MDev's shortest window.
const LONG: usize = MDEV_WINDOW_FRAMES + 5;

/// The slab over [`LONG`] frames lifted `lift(i)`, the right hand's wrist at `wrist(i)`.
fn slab_motion(lift: impl Fn(usize) -> Vec3, wrist: impl Fn(usize) -> Vec3) -> Motion {
    let mut m = motion_of(LONG, "slab", |_| 0.0, |i| SLAB_AT + lift(i), Some(Vec3::ZERO));
    m.object.origin = ObjectOrigin::User;
    m.right.as_mut().unwrap().wrist_m = (0..LONG).map(wrist).collect();
    m
}

#[test]
fn motion_deviation_is_zero_for_the_truth_and_the_step_the_hand_fails_to_follow() {
    let object = slab();
    let touching = wrist_with_lowest_vertex_at(SLAB_TOP_Y - 0.001);
    let lift = |i: usize| Vec3::Y * 0.01 * i as f32;
    // The truth carries the slab up 1 cm a frame with the hand on it: stable windows.
    let truth = measured(&slab_motion(lift, |i| touching + lift(i)), &object);
    assert!(!truth.track.windows.is_empty());
    assert!(truth.track.windows.iter().all(|w| w.last - w.first + 1 == LONG && w.hand == 1));
    let same = compare(
        &measured(&slab_motion(lift, |i| touching + lift(i)), &object).track,
        &truth.track,
        Articulation::Rigid,
    )
    .unwrap();
    assert_eq!(same.mdev.windows, truth.track.windows.len());
    assert!(same.mdev.sum_m / (same.mdev.windows as f64) < 1e-6, "{:?}", same.mdev);
    // Hand and slab shifted together by 5 cm: their relative motion is the truth's.
    let offset = Vec3::new(0.05, 0.0, 0.02);
    let shifted = measured(&slab_motion(|i| lift(i) + offset, |i| touching + lift(i) + offset), &object);
    let c = compare(&shifted.track, &truth.track, Articulation::Rigid).unwrap();
    assert!(c.mdev.sum_m / (c.mdev.windows as f64) < 1e-6, "{:?}", c.mdev);
    // The slab lifts, the hand stays: every step deviates by the lift's 1 cm.
    let left_behind = measured(&slab_motion(lift, |_| touching), &object);
    let p = paper_metrics(&[&prompt(vec![left_behind], truth.clone(), Articulation::Rigid)]);
    assert!((p.mdev_mm.unwrap() - 10.0).abs() < 1e-3, "{p:?}");
    assert_eq!(p.mdev_windows, truth.track.windows.len());
    // The truth against itself (the sanity row) deviates by nothing.
    let itself =
        prompt(vec![truth.clone()], truth.clone(), Articulation::Rigid).truth_as_sample(None).unwrap();
    assert!(paper_metrics(&[&itself]).mdev_mm.unwrap() < 1e-3);
}

#[test]
fn sliding_and_short_contacts_open_no_motion_deviation_window() {
    let object = slab();
    let touching = wrist_with_lowest_vertex_at(SLAB_TOP_Y - 0.001);
    // Sliding 1 cm a frame over the still slab: no vertex holds one point.
    let sliding = measured(&slab_motion(|_| Vec3::ZERO, |i| touching + Vec3::X * 0.01 * i as f32), &object);
    assert!(sliding.track.windows.is_empty());
    // Lifted off the slab after MDEV_WINDOW_FRAMES − 1 frames of contact: too short.
    let off = |i: usize| if i + 1 < MDEV_WINDOW_FRAMES { touching } else { touching + Vec3::Y * 0.05 };
    let short = measured(&slab_motion(|_| Vec3::ZERO, off), &object);
    assert!(short.track.windows.is_empty());
    // Held for the whole motion: one window per vertex within 3 mm.
    let held = measured(&slab_motion(|_| Vec3::ZERO, |_| touching), &object);
    assert!(!held.track.windows.is_empty());
    let p = paper_metrics(&[&prompt(vec![sliding.clone()], sliding, Articulation::Rigid)]);
    assert_eq!((p.mdev_mm, p.mdev_windows), (None, 0), "no window, no value");
}
