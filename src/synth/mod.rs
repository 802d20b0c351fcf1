//! The synthetic data generator (`duethoi synth`, docs/synth.md): scripted, contact-consistent
//! hand–object sequences with language on the engine's own objects and hand rig.

pub mod dataset;
pub mod grasp;
pub(crate) mod kinematics;
pub(crate) mod labels;
pub mod language;
pub(crate) mod picture;
pub mod report;
pub(crate) mod scene;
pub mod script;
pub(crate) mod timing;

pub use dataset::{
    synthesize, DatasetIndex, SequenceEntry, Split, SynthOptions, SynthSummary, INDEX_FILE, SYNTH_FORMAT,
};
pub use report::{report, Report, ReportRow};
pub use script::Mode;

#[cfg(test)]
mod preview {
    //! `cargo test --release --lib synth::preview -- --ignored --nocapture` draws grasp banks to
    //! `/tmp/duethoi-grasps.png` to look at while working on the search.
    use super::grasp::{search, Role};
    use super::kinematics::HandKinematics;
    use super::picture::{render_frame, DrawnHand};
    use super::scene::SynthObject;
    use crate::hand::{HandModel, Side};
    use crate::object::library::builtin;

    #[test]
    #[ignore]
    fn grasp_preview() {
        let model =
            HandModel::load(crate::weights::default_dir().join("hand/duethoi_right.safetensors")).unwrap();
        let names = std::env::var("OBJECTS").unwrap_or("laptop,box,mug,bottle,drawer,microwave".into());
        let mut tiles = Vec::new();
        for name in names.split(',') {
            let object = SynthObject::new(builtin(name).unwrap(), name.into(), 1024).unwrap();
            let roles: &[Role] =
                if object.articulated() { &[Role::Actuate, Role::Steady] } else { &[Role::Hold] };
            for &role in roles {
                for side in [Side::Right, Side::Left] {
                    let kin = HandKinematics::new(model.rig(side)).unwrap();
                    let t = std::time::Instant::now();
                    let (bank, stats) = search(&object, &kin, role, 1, 12, 200);
                    println!("{stats:?}");
                    println!(
                        "{name} {} {}: {} grasps in {:.2?}, depth max {:.2} mm, segments {:?}",
                        role.name(),
                        side.name(),
                        bank.len(),
                        t.elapsed(),
                        bank.iter().map(|g| g.depth_m * 1e3).fold(0.0, f32::max),
                        bank.iter().map(|g| g.touching_segments).collect::<Vec<_>>()
                    );
                    let state = object.object.canonical_state(0.0);
                    for g in bank.iter().take(3) {
                        let (wrist, rotation) = g.placed(&object.object.part_transform(g.part, &state));
                        println!(
                            "  wrist {wrist:.3} fingers {:.2} palm {:.2} point {:.3} normal {:.2}",
                            rotation * kin.finger_dir,
                            rotation * kin.palm_normal,
                            g.point,
                            g.normal
                        );
                    }
                    for g in bank.iter().take(2) {
                        let (wrist, rotation) = g.placed(&object.object.part_transform(g.part, &state));
                        let hand = DrawnHand { side, pose: kin.pose(rotation, &g.flex), wrist };
                        let img = render_frame(&object.object, &state, &[hand], &model, 600, 480).unwrap();
                        tiles.push((img, format!("{name} {} {}", role.name(), side.name())));
                    }
                }
            }
        }
        crate::render::contact_sheet(&tiles, 4)
            .unwrap()
            .write_png(std::path::Path::new("/tmp/duethoi-grasps.png"))
            .unwrap();
    }
}
