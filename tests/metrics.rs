//! The motion measures on hand-built motions whose answers are known: an object that moves with
//! no hand near it, hands pushed into it, a still object, and the provisional checks over them.

use duethoi::hand::{HandModel, HandPose, NUM_BETAS};
use duethoi::metrics::{checks, measure_motion, Evaluated, CONTACT_M};
use duethoi::object::{library, ObjectState};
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
        object_states: (0..FRAMES).map(|i| ObjectState::new(alpha(i), Mat3::IDENTITY, gamma(i))).collect(),
        left: None,
        right: wrist.map(|w| HandMotion {
            betas: [0.0; NUM_BETAS],
            wrist_m: vec![w; FRAMES],
            poses: vec![HandPose::identity(); FRAMES],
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
