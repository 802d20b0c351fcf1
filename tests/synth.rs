//! The synthetic data generator end to end: a small dataset is generated through the library API
//! (the same path as `duethoi synth`), read back from its shards and checked the way a trainer
//! and a person would check it; bad options and broken datasets get clear errors.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use common::TempDir;
use duethoi::hand::{HandModel, HandPose, Side, NUM_BETAS};
use duethoi::object::library::builtin;
use duethoi::object::{ObjectState, PartId};
use duethoi::pipeline::{DEFAULT_HAND_RIG, TEXT_ENCODER_DIR};
use duethoi::synth::{
    report, synthesize, DatasetIndex, Mode, Split, SynthOptions, SynthSummary, SYNTH_FORMAT,
};
use duethoi::text::{MiniLm, TextEncoder};
use duethoi::CpuBackend;
use safetensors::SafeTensors;

const OBJECTS: [&str; 5] = ["laptop", "box", "mug", "bottle", "oven"];
const SEQUENCES: usize = 40;

fn hands() -> &'static HandModel {
    static MODEL: OnceLock<HandModel> = OnceLock::new();
    MODEL.get_or_init(|| HandModel::load(duethoi::weights::default_dir().join(DEFAULT_HAND_RIG)).unwrap())
}

fn options(out: &Path, seed: u64) -> SynthOptions {
    SynthOptions {
        out: out.to_path_buf(),
        sequences: SEQUENCES,
        seed,
        objects: OBJECTS.map(String::from).to_vec(),
        modes: Vec::new(),
        frames: 64,
        fps: 20.0,
        points: 256,
        shard_size: 16,
        val_fraction: 0.15,
        test_fraction: 0.15,
        task: None,
    }
}

fn generate(options: &SynthOptions) -> duethoi::Result<DatasetIndex> {
    Ok(generate_with_summary(options)?.index.expect("a whole run writes the index"))
}

/// [`synthesize`] with the shipped text encoder, and what the run reports.
fn generate_with_summary(options: &SynthOptions) -> duethoi::Result<SynthSummary> {
    let cpu = CpuBackend::new();
    let encoder = MiniLm::load_dir(&cpu, &duethoi::weights::default_dir().join(TEXT_ENCODER_DIR))?;
    let embed = |texts: &[&str]| -> duethoi::Result<Vec<Vec<f32>>> {
        let e = encoder.embed(&cpu, texts)?;
        Ok(e.data().chunks_exact(e.shape()[1]).map(<[f32]>::to_vec).collect())
    };
    synthesize(options, hands(), "rig", &embed, &mut |_, _, _| {})
}

/// One dataset shared by the tests that only read it.
fn dataset() -> &'static (TempDir, DatasetIndex) {
    static DATA: OnceLock<(TempDir, DatasetIndex)> = OnceLock::new();
    DATA.get_or_init(|| {
        let dir = TempDir::new("synth", "shared");
        let out = dir.file("data");
        let index = generate(&options(&out, 11)).unwrap();
        (dir, index)
    })
}

fn data_dir() -> std::path::PathBuf {
    dataset().0.file("data")
}

fn f32s(st: &SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = st.tensor(name).unwrap();
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
    (
        t.shape().to_vec(),
        t.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect(),
    )
}

fn u8s(st: &SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<u8>) {
    let t = st.tensor(name).unwrap();
    assert_eq!(t.dtype(), safetensors::Dtype::U8, "{name}");
    (t.shape().to_vec(), t.data().to_vec())
}

#[test]
fn the_index_lists_every_sequence_with_its_split_text_and_shard() {
    let (_, index) = dataset();
    assert_eq!(index.format, SYNTH_FORMAT);
    assert_eq!(index.sequences.len(), SEQUENCES);
    assert_eq!(index.splits.values().sum::<usize>(), SEQUENCES);
    assert_eq!(index.shards.iter().map(|s| s.sequences).sum::<usize>(), SEQUENCES);
    for (i, e) in index.sequences.iter().enumerate() {
        assert_eq!(e.id, i);
        assert_eq!(index.shards[e.shard].first + e.row, i);
        assert!(
            !e.text.is_empty() && e.text.contains(&builtin(&e.object).unwrap().info().wording.noun),
            "{e:?}"
        );
        let bimanual = e.mode.starts_with("bimanual");
        assert_eq!(e.left.is_some() && e.right.is_some(), bimanual, "{e:?}");
        assert!(e.left.is_some() || e.right.is_some());
        assert!(e.contact_points > 0, "sequence {i} touches no label point: {e:?}");
    }
    // Every mode appears in 40 sequences over these objects.
    for mode in ["single_articulated", "single_rigid", "bimanual_articulated", "bimanual_rigid"] {
        assert!(index.sequences.iter().any(|e| e.mode == mode), "no {mode} sequence");
    }
}

#[test]
fn the_dataset_carries_every_objects_joint_and_meshes() {
    // A reader poses points and meshes from DATA/objects without the engine: the specs there load
    // back to the objects the run used, joint and meshes alike.
    let (_, index) = dataset();
    let folder = data_dir().join(duethoi::synth::OBJECTS_DIR);
    for name in &index.objects {
        let spec = folder.join(format!("{name}.json"));
        let read = duethoi::object::ArticulatedObject::load(&spec).unwrap_or_else(|e| panic!("{name}: {e}"));
        let original = builtin(name).unwrap();
        assert_eq!(read.joint(), original.joint(), "{name}");
        let meshes = |o: &duethoi::object::ArticulatedObject| {
            o.parts().map(|(id, p)| (id, p.mesh().positions.len(), p.mesh().faces.len())).collect::<Vec<_>>()
        };
        assert_eq!(meshes(&read), meshes(&original), "{name}");
        for ((_, a), (_, b)) in read.parts().zip(original.parts()) {
            let worst = a
                .mesh()
                .positions
                .iter()
                .zip(&b.mesh().positions)
                .map(|(p, q)| (*p - *q).length())
                .fold(0.0, f32::max);
            assert!(worst < 1e-6, "{name}: a vertex moved by {worst} m");
        }
    }
    let written = std::fs::read_dir(&folder)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "json"));
    assert_eq!(written.count(), index.objects.len());
}

#[test]
fn the_unseen_oven_and_held_out_phrasings_never_train() {
    let (_, index) = dataset();
    let held: Vec<&String> = index.held_out_templates.iter().collect();
    assert!(!held.is_empty());
    for e in &index.sequences {
        if e.split == Split::Train {
            assert_ne!(e.object, "oven", "{e:?}");
            assert!(!e.held_out_phrasing && !held.contains(&&e.template), "{e:?}");
        }
        assert_eq!(e.held_out_phrasing, held.contains(&&e.template));
    }
    assert!(index.sequences.iter().any(|e| e.split == Split::Train));
    assert!(index.sequences.iter().any(|e| e.split != Split::Train));
}

#[test]
fn shards_hold_consistent_labels() {
    let (_, index) = dataset();
    let dir = data_dir();
    for shard in &index.shards {
        let bytes = std::fs::read(dir.join(&shard.file)).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let s = shard.sequences;
        let (shape, states) = f32s(&st, "object_state");
        assert_eq!(shape, [s, 64, 10]);
        let (shape, wrist) = f32s(&st, "hand_wrist");
        assert_eq!(shape, [s, 64, 2, 3]);
        let (shape, pose) = f32s(&st, "hand_pose");
        assert_eq!(shape, [s, 64, 2, 96]);
        let (shape, joints) = f32s(&st, "hand_joints");
        assert_eq!(shape, [s, 64, 2, 21, 3]);
        let (shape, text) = f32s(&st, "text_embedding");
        assert_eq!(shape, [s, 384]);
        let (_, betas) = f32s(&st, "hand_betas");
        let (_, present) = u8s(&st, "hand_present");
        let (_, phase) = u8s(&st, "hand_phase");
        let (shape, contact) = u8s(&st, "contact");
        assert_eq!(shape, [s, 256]);
        let (_, parts) = u8s(&st, "point_parts");
        let (_, modes) = u8s(&st, "mode");
        for row in 0..s {
            let e = &index.sequences[shard.first + row];
            assert_eq!(present[row * 2] == 1, e.left.is_some());
            assert_eq!(present[row * 2 + 1] == 1, e.right.is_some());
            assert_eq!(
                ["single_articulated", "single_rigid", "bimanual_articulated", "bimanual_rigid"]
                    [modes[row] as usize],
                e.mode
            );
            let norm: f32 = text[row * 384..(row + 1) * 384].iter().map(|x| x * x).sum();
            assert!((norm - 1.0).abs() < 1e-4, "embeddings are unit length");
            assert_eq!(
                contact[row * 256..(row + 1) * 256].iter().filter(|&&c| c == 1).count(),
                e.contact_points
            );
            // The object starts canonical: x = z = 0, no yaw.
            let first = ObjectState::from_array(states[row * 640..row * 640 + 10].try_into().unwrap());
            assert!(first.translation.x.abs() < 1e-6 && first.translation.z.abs() < 1e-6);
            assert!((first.rotation() - glam::Mat3::IDENTITY).abs_diff_eq(glam::Mat3::ZERO, 1e-6));
            let object = builtin(&e.object).unwrap();
            let moving_points = parts[row * 256..(row + 1) * 256].iter().filter(|&&p| p == 1).count();
            assert_eq!(moving_points > 0, object.part(PartId::Moving).is_some());
            for k in 0..2 {
                if present[row * 2 + k] == 0 {
                    continue;
                }
                let phases: Vec<u8> = (0..64).map(|i| phase[(row * 64 + i) * 2 + k]).collect();
                // Away → reach → hold → release → away, each phase once, in order.
                let mut runs: Vec<u8> = phases.clone();
                runs.dedup();
                let order: Vec<u8> = runs.iter().copied().filter(|&p| p != 0).collect();
                assert_eq!(order, [1, 2, 3], "sequence {} hand {k}: phases {phases:?}", e.id);
                for i in 0..64 {
                    let slot = (row * 64 + i) * 2 + k;
                    let p = HandPose::from_rot6d(&pose[slot * 96..slot * 96 + 96]).unwrap();
                    let w = glam::Vec3::from_slice(&wrist[slot * 3..slot * 3 + 3]);
                    // Joint 0 of the stored joints sits on T, and they are what the rig gives
                    // for the hand's stored shape.
                    let side = if k == 0 { Side::Left } else { Side::Right };
                    let beta: [f32; NUM_BETAS] =
                        betas[(row * 2 + k) * NUM_BETAS..(row * 2 + k + 1) * NUM_BETAS].try_into().unwrap();
                    let posed = hands().rig(side).forward(&beta, &p, w).unwrap();
                    for j in 0..21 {
                        let stored =
                            glam::Vec3::from_slice(&joints[(slot * 21 + j) * 3..(slot * 21 + j) * 3 + 3]);
                        assert!(
                            stored.distance(posed.joints_m[j]) < 1e-5,
                            "sequence {} frame {i} joint {j}",
                            e.id
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn holding_hands_move_rigidly_with_their_part_and_trajectories_are_smooth() {
    let (_, index) = dataset();
    let dir = data_dir();
    for shard in &index.shards {
        let bytes = std::fs::read(dir.join(&shard.file)).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, states) = f32s(&st, "object_state");
        let (_, wrist) = f32s(&st, "hand_wrist");
        let (_, phase) = u8s(&st, "hand_phase");
        let (_, present) = u8s(&st, "hand_present");
        for row in 0..shard.sequences {
            let e = &index.sequences[shard.first + row];
            let object = builtin(&e.object).unwrap();
            for k in 0..2 {
                if present[row * 2 + k] == 0 {
                    continue;
                }
                let role = if k == 0 { &e.left } else { &e.right };
                let part = if role.as_deref() == Some("actuate") { PartId::Moving } else { PartId::Base };
                let mut local: Option<glam::Vec3> = None;
                let mut last: Option<glam::Vec3> = None;
                for i in 0..64 {
                    let slot = (row * 64 + i) * 2 + k;
                    let w = glam::Vec3::from_slice(&wrist[slot * 3..slot * 3 + 3]);
                    // No teleporting: at most 8 cm per frame (1.6 m/s at 20 fps, a fast human reach).
                    if let Some(prev) = last {
                        assert!(
                            w.distance(prev) < 0.08,
                            "sequence {} hand {k} jumps {} m at frame {i}",
                            e.id,
                            w.distance(prev)
                        );
                    }
                    last = Some(w);
                    if phase[slot] != 2 {
                        continue;
                    }
                    let state = ObjectState::from_array(
                        states[(row * 64 + i) * 10..(row * 64 + i) * 10 + 10].try_into().unwrap(),
                    );
                    let here = object.part_transform(part, &state).inverse().transform_point3(w);
                    match local {
                        None => local = Some(here),
                        Some(l) => {
                            assert!(l.distance(here) < 1e-4, "sequence {} hand {k} slides on its part", e.id)
                        }
                    }
                }
                assert!(local.is_some(), "sequence {} hand {k} never holds", e.id);
            }
        }
    }
}

#[test]
fn the_report_finds_shallow_contact_and_hands_in_contact_while_holding() {
    let report = report(&data_dir(), hands(), &mut |_, _| {}).unwrap();
    let all = &report.overall;
    assert_eq!(all.sequences, SEQUENCES);
    assert!(all.depth_max_mm <= 3.0 + 1e-3, "deepest penetration {} mm", all.depth_max_mm);
    // Holds are shallow contact, well under the 3 mm limit of reaches and releases.
    assert!(all.hold_depth_max_mm <= 2.0 + 1e-3, "deepest hold {} mm", all.hold_depth_max_mm);
    assert_eq!(all.away_touching, 0, "a hand at rest touches the object");
    // A thumb closing over a small object stops on the curled fingers instead of passing
    // through them (the generator before: thousands of such hand-frames in 512 sequences).
    assert_eq!(all.self_colliding, 0, "fingers pass into each other:\n{}", report.table());
    assert_eq!(all.unheld_moves, 0, "the object moves with no hand on it:\n{}", report.table());
    assert!(all.hold_frames > 0);
    assert_eq!(all.hold_in_contact, all.hold_frames, "every manipulation frame is in contact");
    assert!(all.contact_points_min > 0);
    let art: Vec<_> =
        report.rows.iter().filter(|r| r.mode.ends_with("articulated") && !r.mode.contains("rigid")).collect();
    assert!(art.iter().all(|r| r.travel_mean > 10.0), "articulations move: {art:?}");
    assert!(report.sheet.width > 0 && !report.sheet_sequences.is_empty());
    // The grasp-depth histogram counts the table's hold frames with the table's depths.
    let every = report.hold_depths.last().unwrap();
    assert_eq!(every.mode, "all");
    assert_eq!(every.total(), all.hold_frames);
    assert_eq!((every.p95_mm, every.max_mm), (all.hold_depth_p95_mm, all.hold_depth_max_mm));
    assert!(every.p50_mm <= every.p95_mm && every.p95_mm <= every.p99_mm && every.p99_mm <= every.max_mm);
    let per_mode: usize = report.hold_depths[..report.hold_depths.len() - 1].iter().map(|h| h.total()).sum();
    assert_eq!(per_mode, all.hold_frames);
    // One sheet per mode present, up to six sequences of it, each of its objects first.
    let index = &dataset().1;
    let present: Vec<&String> =
        index.modes.iter().filter(|m| index.sequences.iter().any(|e| &e.mode == *m)).collect();
    assert_eq!(report.mode_sheets.iter().map(|m| &m.mode).collect::<Vec<_>>(), present);
    for sheet in &report.mode_sheets {
        let of_mode: Vec<_> = index.sequences.iter().filter(|e| e.mode == sheet.mode).collect();
        let objects: std::collections::BTreeSet<&str> = of_mode.iter().map(|e| e.object.as_str()).collect();
        let shown: std::collections::BTreeSet<&str> =
            sheet.sequences.iter().map(|(id, _)| index.sequences[*id].object.as_str()).collect();
        assert_eq!(sheet.sequences.len(), of_mode.len().min(6), "{}", sheet.mode);
        assert_eq!(shown.len(), objects.len().min(6), "{}: every object, up to six", sheet.mode);
        assert!(sheet
            .sequences
            .iter()
            .all(|(id, text)| index.sequences[*id].mode == sheet.mode && &index.sequences[*id].text == text));
        assert_eq!(sheet.image.width, report.sheet.width, "four frames a row");
    }
    let table = report.table();
    assert!(table.contains(&dataset().1.sequences[0].object) && table.contains("all"));
    assert!(table.contains("grasp depth in holds") && table.contains("2.0-3.0"), "{table}");
}

#[test]
fn the_same_seed_gives_the_same_dataset_and_another_seed_another() {
    let dir = TempDir::new("synth", "determinism");
    let mut small = options(&dir.file("a"), 5);
    small.objects = vec!["mug".into(), "laptop".into()];
    small.sequences = 6;
    let a = generate(&small).unwrap();
    small.out = dir.file("b");
    let b = generate(&small).unwrap();
    assert_eq!(a.sequences, b.sequences);
    let read = |d: &str| std::fs::read(dir.file(d).join("shard-00000.safetensors")).unwrap();
    assert_eq!(read("a"), read("b"), "shards are byte for byte the same");
    small.out = dir.file("c");
    small.seed = 6;
    let c = generate(&small).unwrap();
    assert_ne!(read("a"), read("c"));
    assert_ne!(a.sequences, c.sequences);
}

#[test]
fn bad_options_are_refused_before_anything_is_written() {
    let dir = TempDir::new("synth", "bad_options");
    let out = dir.file("data");
    let check = |mutate: &dyn Fn(&mut SynthOptions), says: &str| {
        let mut o = options(&out, 1);
        mutate(&mut o);
        let err = generate(&o).unwrap_err().to_string();
        assert!(err.contains(says), "expected '{says}' in: {err}");
        assert!(!out.exists(), "nothing is written for: {err}");
    };
    check(&|o| o.sequences = 0, "--sequences");
    check(&|o| o.frames = 8, "--frames");
    check(&|o| o.fps = 0.0, "--fps");
    check(&|o| o.frames = 30, "at least 2 s");
    check(&|o| o.val_fraction = 0.9, "fractions");
    check(&|o| o.test_fraction = -0.1, "fractions");
    check(&|o| o.objects = vec!["teacup".into()], "teacup");
    check(&|o| o.objects = vec!["mug".into(), "mug".into()], "twice");
    check(&|o| o.objects = vec!["missing.json".into()], "missing.json");
    check(&|o| o.out = dir.file("no/such/parent/data"), "does not exist");
    // A folder with something in it is left alone.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    let err = generate(&options(&out, 1)).unwrap_err().to_string();
    assert!(err.contains("not empty"), "{err}");
    assert_eq!(std::fs::read_to_string(out.join("keep.txt")).unwrap(), "mine");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no staging folder is left behind");
}

#[test]
fn the_report_names_what_is_wrong_with_a_broken_dataset() {
    let dir = TempDir::new("synth", "broken");
    let src = data_dir();
    let copy = |name: &str| {
        let to = dir.file(name);
        std::fs::create_dir_all(&to).unwrap();
        // The index and the shards (the report does not read objects/).
        for f in std::fs::read_dir(&src).unwrap() {
            let f = f.unwrap();
            if f.file_type().unwrap().is_file() {
                std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
            }
        }
        to
    };
    let err =
        |d: &Path| report(d, hands(), &mut |_, _| {}).err().expect("a broken dataset fails").to_string();
    assert!(err(&dir.file("nothing")).contains("index.json"));
    let d = copy("truncated");
    let shard = d.join("shard-00000.safetensors");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let e = err(&d);
    assert!(e.contains("shard-00000.safetensors") && e.contains("safetensors"), "{e}");
    let d = copy("missing_shard");
    std::fs::remove_file(d.join("shard-00001.safetensors")).unwrap();
    assert!(err(&d).contains("shard-00001.safetensors"));
    let d = copy("bad_index");
    std::fs::write(d.join("index.json"), "{\"format\": \"duethoi.synth/1\"").unwrap();
    assert!(err(&d).contains("not a dataset index"));
    let d = copy("other_format");
    let text = std::fs::read_to_string(d.join("index.json")).unwrap().replace("duethoi.synth/1", "other/2");
    std::fs::write(d.join("index.json"), text).unwrap();
    assert!(err(&d).contains("other/2"));
}

#[test]
fn instructions_vary_with_paraphrases() {
    let (_, index) = dataset();
    let mut per_template: BTreeMap<&str, usize> = BTreeMap::new();
    for e in &index.sequences {
        *per_template.entry(e.template.as_str()).or_default() += 1;
    }
    assert!(per_template.len() >= 15, "only {} templates in {SEQUENCES} sequences", per_template.len());
}

#[test]
fn the_cli_generates_reports_and_refuses_bad_arguments() {
    let dir = TempDir::new("synth", "cli");
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().unwrap()
    };
    let out = dir.file("mugs");
    let out_s = out.to_str().unwrap();
    let made = run(&[
        "synth",
        "--out",
        out_s,
        "--sequences",
        "5",
        "--objects",
        "mug",
        "--points",
        "128",
        "--seed",
        "2",
    ]);
    let stdout = String::from_utf8_lossy(&made.stdout);
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    assert!(stdout.contains("wrote 5 sequences"), "{stdout}");
    let sheet = dir.file("sheet.png");
    let report = run(&["synth", "--report", out_s, "--sheet", sheet.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    assert!(text.contains("mug") && text.contains("hold in contact"), "{text}");
    assert!(text.contains("grasp depth in holds") && text.contains(">3.0") && text.contains("p99"), "{text}");
    let png = |path: &Path| std::fs::read(path).map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n")).unwrap_or(false);
    assert!(png(&sheet));
    // A sheet per mode of the dataset, beside --sheet, each listed with its rows.
    let index = DatasetIndex::read(&out).unwrap();
    let modes: std::collections::BTreeSet<&str> = index.sequences.iter().map(|e| e.mode.as_str()).collect();
    assert!(!modes.is_empty());
    for mode in modes {
        let path = dir.file(&format!("sheet_{mode}.png"));
        assert!(png(&path), "{} missing", path.display());
        assert!(text.contains(&format!("contact sheet of {mode}: {}", path.display())), "{text}");
    }
    // Without a terminal the progress is plain lines with the rate and the time left.
    let stderr = String::from_utf8_lossy(&made.stderr);
    assert!(stderr.contains("sequences 5/5 (100 %), ") && stderr.contains(" seq/s, ETA 0s"), "{stderr}");
    let bad = run(&["synth", "--out", dir.file("x").to_str().unwrap(), "--modes", "juggling"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown mode 'juggling'"));
    let again = run(&["synth", "--out", out_s, "--sequences", "2", "--objects", "mug"]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    let neither = run(&["synth"]);
    assert!(!neither.status.success());
}

/// The user object of issue 17: a closed cylinder (r 7 cm, h 18 cm) with a flat disc lid on a
/// revolute hinge, 0–100°, no knob (tests/fixtures/objects/plain_lid_jar).
fn plain_lid_jar() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/objects/plain_lid_jar/plain_lid_jar.json")
        .to_string_lossy()
        .into_owned()
}

#[test]
fn a_plain_lid_without_a_handle_opens_with_one_hand_and_with_two_in_an_all_modes_run() {
    let dir = TempDir::new("synth", "plain_lid");
    let mut o = options(&dir.file("data"), 99);
    o.objects = vec![plain_lid_jar()];
    o.sequences = 20;
    let index = generate(&o).unwrap();
    for mode in ["single_articulated", "bimanual_articulated"] {
        let opened: Vec<_> = index
            .sequences
            .iter()
            .filter(|e| e.mode == mode && e.articulation[1] > e.articulation[0] + 0.3)
            .collect();
        assert!(!opened.is_empty(), "no {mode} opening of the plain lid: {:?}", index.coverage);
    }
    // Every pair that makes sense is in the coverage, with sequences or with a reason.
    assert_eq!(index.coverage.len(), 4, "{:?}", index.coverage);
    for c in &index.coverage {
        let counted = index.sequences.iter().filter(|e| e.mode == c.mode).count();
        assert_eq!(c.sequences, counted, "{c:?}");
        assert_eq!(c.sequences == 0, c.left_out.is_some(), "{c:?}");
    }
}

#[test]
fn a_mode_that_cannot_script_is_reported_with_its_reason() {
    // The jar with no handling verbs: the rigid modes have nothing to show.
    let dir = TempDir::new("synth", "no_verbs");
    let spec_dir = Path::new(&plain_lid_jar()).parent().unwrap().to_path_buf();
    let spec = std::fs::read_to_string(plain_lid_jar())
        .unwrap()
        .replace(r#""handling": ["lift", "carry"]"#, r#""handling": []"#)
        .replace("jar.base.obj", spec_dir.join("jar.base.obj").to_str().unwrap())
        .replace("jar.lid.obj", spec_dir.join("jar.lid.obj").to_str().unwrap());
    let path = dir.file("mute_jar.json");
    std::fs::write(&path, spec).unwrap();
    let mut o = options(&dir.file("data"), 3);
    o.objects = vec![path.to_string_lossy().into_owned()];
    o.sequences = 4;
    o.modes = Vec::new();
    let index = generate(&o).unwrap();
    for mode in ["single_rigid", "bimanual_rigid"] {
        let c = index.coverage.iter().find(|c| c.mode == mode).expect("every mode is in the coverage");
        assert_eq!(c.sequences, 0);
        assert!(c.left_out.as_deref().is_some_and(|w| w.contains("no verb")), "{c:?}");
    }
}

#[test]
fn two_hands_open_the_laptop_one_steadying_the_base() {
    let dir = TempDir::new("synth", "laptop_two_hands");
    let mut o = options(&dir.file("data"), 7);
    o.objects = vec!["laptop".into()];
    o.modes = vec![duethoi::synth::Mode::BimanualArticulated];
    o.sequences = 12;
    let index = generate(&o).unwrap();
    for object in ["laptop"] {
        let of: Vec<_> = index.sequences.iter().filter(|e| e.object == object).collect();
        assert!(
            of.iter().any(|e| e.articulation[1] > e.articulation[0] + 0.3),
            "no two-hand opening of the {object}: {:?}",
            index.coverage
        );
        assert!(
            of.iter().any(|e| [&e.left, &e.right].iter().any(|r| r.as_deref() == Some("steady"))),
            "no steadying hand on the {object}"
        );
    }
}

/// The ketchup's 3.6 cm flip cap and scissors lying flat take no whole-hand grasp: before the
/// pinch, 6 of their 8 (object, mode) pairs were left out ("no grasp passed the search"). Now
/// every pair scripts, the cap and the blades open and close between thumb and index, one hand
/// or with the other steadying the base, and the scissors are picked up and passed.
#[test]
fn the_ketchup_cap_and_the_scissors_script_in_every_mode_by_pinching() {
    let dir = TempDir::new("synth", "pinch");
    let mut o = options(&dir.file("data"), 7);
    o.objects = vec!["ketchup".into(), "scissors".into()];
    o.sequences = 48;
    let index = generate(&o).unwrap();
    assert_eq!(index.coverage.len(), 8, "{:?}", index.coverage);
    for c in &index.coverage {
        assert!(c.sequences > 0 && c.left_out.is_none(), "{c:?}");
    }
    for object in ["ketchup", "scissors"] {
        let moved = index
            .sequences
            .iter()
            .filter(|e| e.object == object && (e.articulation[1] - e.articulation[0]).abs() > 0.3)
            .count();
        assert!(moved > 0, "the {object} never opens or closes");
    }
}

#[test]
fn hand_shapes_vary_per_hand_and_sequence_within_the_rigs_range() {
    let (_, index) = dataset();
    let dir = data_dir();
    let mut seen: Vec<[f32; NUM_BETAS]> = Vec::new();
    for shard in &index.shards {
        let bytes = std::fs::read(dir.join(&shard.file)).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (shape, betas) = f32s(&st, "hand_betas");
        assert_eq!(shape, [shard.sequences, 2, NUM_BETAS]);
        let (_, present) = u8s(&st, "hand_present");
        for (slot, b) in betas.chunks_exact(NUM_BETAS).enumerate() {
            let b: [f32; NUM_BETAS] = b.try_into().unwrap();
            if present[slot] == 0 {
                assert_eq!(b, [0.0; NUM_BETAS], "an absent hand has the mean shape");
                continue;
            }
            assert!(b.iter().all(|x| x.abs() <= 2.0), "{b:?} outside the rig's ±2");
            seen.push(b);
        }
    }
    let distinct = seen.iter().filter(|b| **b != [0.0; NUM_BETAS]).count();
    assert_eq!(distinct, seen.len(), "every present hand has its own shape");
    let mean_size = seen.iter().map(|b| b[0]).sum::<f32>() / seen.len() as f32;
    let std_size = (seen.iter().map(|b| (b[0] - mean_size).powi(2)).sum::<f32>() / seen.len() as f32).sqrt();
    assert!(
        mean_size.abs() < 0.3 && (0.5..1.1).contains(&std_size),
        "size β: mean {mean_size}, std {std_size}"
    );
}

/// Issue 17, defect 1: rigid objects put down away from their start once left a resting hand
/// on them (box, bowl; seed 31337). Every away (phase 0) hand-frame stays clear of the object.
#[test]
fn resting_hands_stay_off_an_object_put_down_elsewhere() {
    let dir = TempDir::new("synth", "rest_after_put_down");
    let mut o = options(&dir.file("data"), 31337);
    o.objects = vec!["box".into(), "bowl".into()];
    o.modes = vec![duethoi::synth::Mode::SingleRigid, duethoi::synth::Mode::BimanualRigid];
    o.sequences = 60;
    generate(&o).unwrap();
    let report = report(&dir.file("data"), hands(), &mut |_, _| {}).unwrap();
    assert_eq!(report.overall.away_touching, 0, "{}", report.table());
}

/// Issue 17, defect 2: the contact map once skipped frames by a bound from the closed object's
/// box, missing points on an opened part (mixer). The stored map equals a brute-force one: every
/// hand vertex of every frame against every label point, in the point's part frame.
#[test]
fn contact_maps_match_a_brute_force_labelling_on_opened_parts() {
    let dir = TempDir::new("synth", "contact_brute_force");
    let mut o = options(&dir.file("data"), 31337);
    o.objects = vec!["mixer".into(), "microwave".into()];
    o.modes = vec![duethoi::synth::Mode::SingleArticulated, duethoi::synth::Mode::BimanualArticulated];
    o.sequences = 16;
    let index = generate(&o).unwrap();
    let data = dir.file("data");
    for shard in &index.shards {
        let bytes = std::fs::read(data.join(&shard.file)).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, states) = f32s(&st, "object_state");
        let (_, wrist) = f32s(&st, "hand_wrist");
        let (_, pose) = f32s(&st, "hand_pose");
        let (_, betas) = f32s(&st, "hand_betas");
        let (_, points) = f32s(&st, "points");
        let (_, present) = u8s(&st, "hand_present");
        let (_, parts) = u8s(&st, "point_parts");
        let (_, contact) = u8s(&st, "contact");
        for row in 0..shard.sequences {
            let e = &index.sequences[shard.first + row];
            let object = builtin(&e.object).unwrap();
            let mut near = vec![f32::INFINITY; 256];
            for k in 0..2 {
                if present[row * 2 + k] == 0 {
                    continue;
                }
                let side = if k == 0 { Side::Left } else { Side::Right };
                let beta: [f32; NUM_BETAS] =
                    betas[(row * 2 + k) * NUM_BETAS..(row * 2 + k + 1) * NUM_BETAS].try_into().unwrap();
                for i in 0..64 {
                    let slot = (row * 64 + i) * 2 + k;
                    let p = HandPose::from_rot6d(&pose[slot * 96..slot * 96 + 96]).unwrap();
                    let w = glam::Vec3::from_slice(&wrist[slot * 3..slot * 3 + 3]);
                    let hand = hands().rig(side).forward(&beta, &p, w).unwrap();
                    let state = ObjectState::from_array(
                        states[(row * 64 + i) * 10..(row * 64 + i) * 10 + 10].try_into().unwrap(),
                    );
                    for (m, d) in near.iter_mut().enumerate() {
                        let part = if parts[row * 256 + m] == 1 { PartId::Moving } else { PartId::Base };
                        let q = glam::Vec3::from_slice(&points[(row * 256 + m) * 3..(row * 256 + m) * 3 + 3]);
                        let world = object.part_transform(part, &state).transform_point3(q);
                        for v in &hand.vertices_m {
                            *d = d.min(v.distance(world));
                        }
                    }
                }
            }
            for (m, d) in near.iter().enumerate() {
                let stored = contact[row * 256 + m] == 1;
                // Points within 1e-5 m of the 1 cm radius may fall either way (float rounding of
                // the two frames the distance is measured in).
                if (d - 0.01).abs() > 1e-5 {
                    assert_eq!(stored, *d <= 0.01, "sequence {} point {m}: nearest vertex {d} m", e.id);
                }
            }
        }
    }
}

/// Pushing, pulling, sliding, turning and rolling along the table: the object stays on the
/// table, upright unless it rolls, a rolled ball turns by its travel over its radius, and the
/// palm that rolls it moves with the ball's centre; verbs no motion shows are reported.
#[test]
fn objects_move_along_the_table_under_pressing_palms() {
    let dir = TempDir::new("synth", "along_table");
    let mut o = options(&dir.file("data"), 5);
    o.objects = vec!["microwave".into(), "sphere".into(), "phone".into()];
    o.modes = vec![Mode::SingleRigid];
    o.sequences = 24;
    let summary = generate_with_summary(&o).unwrap();
    let index = summary.index.as_ref().expect("a whole run writes the index");
    // The phone is called with, which no motion shows: reported, never used.
    let phone = summary.skipped_verbs.iter().find(|(o, _)| o == "phone").expect("the phone's skipped verbs");
    assert_eq!(phone.1, ["call with"]);
    assert!(index.sequences.iter().all(|e| e.verb != "call with"));
    // The microwave has no lifting verb: every one of its sequences moves it along the table.
    let on_table = ["push", "pull", "move", "rotate", "slide", "roll"];
    let microwave: Vec<_> = index.sequences.iter().filter(|e| e.object == "microwave").collect();
    assert!(!microwave.is_empty(), "{:?}", index.coverage);
    assert!(microwave.iter().all(|e| on_table.contains(&e.verb.as_str())), "{microwave:?}");
    let mut rolled = 0;
    for shard in &index.shards {
        let bytes = std::fs::read(dir.file("data").join(&shard.file)).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, states) = f32s(&st, "object_state");
        let (_, wrist) = f32s(&st, "hand_wrist");
        let (_, phase) = u8s(&st, "hand_phase");
        for row in 0..shard.sequences {
            let e = &index.sequences[shard.first + row];
            if !on_table.contains(&e.verb.as_str()) {
                continue;
            }
            let state = |i: usize| {
                ObjectState::from_array(
                    states[(row * 64 + i) * 10..(row * 64 + i) * 10 + 10].try_into().unwrap(),
                )
            };
            let (first, last) = (state(0), state(63));
            for i in 0..64 {
                // On the table all along: a rolled ball's centre stays at its radius.
                let height = if e.verb == "roll" {
                    (state(i).translation + state(i).rotation() * glam::Vec3::new(0.0, 0.035, 0.0)).y - 0.035
                } else {
                    state(i).translation.y
                };
                assert!(height.abs() < 1e-4, "sequence {} leaves the table at frame {i}", e.id);
                if e.verb != "roll" {
                    let up = state(i).rotation() * glam::Vec3::Y;
                    assert!(up.dot(glam::Vec3::Y) > 0.9999, "sequence {} tips over at frame {i}", e.id);
                }
            }
            let centre_of = |s: &ObjectState| s.translation + s.rotation() * glam::Vec3::new(0.0, 0.035, 0.0);
            let travel = centre_of(&last) - centre_of(&first);
            if e.verb == "roll" {
                rolled += 1;
                // The sphere (7 cm across) turns by its travel over its radius.
                let angle = glam::Quat::from_mat3(&last.rotation()).angle_between(glam::Quat::IDENTITY);
                let expected = travel.length() / 0.035;
                assert!(
                    (angle - expected.rem_euclid(std::f32::consts::TAU)).abs() < 0.05
                        || (angle - (std::f32::consts::TAU - expected.rem_euclid(std::f32::consts::TAU)))
                            .abs()
                            < 0.05,
                    "sequence {}: turned {angle} rad for {} m",
                    e.id,
                    travel.length()
                );
                // The holding palm moves with the centre, not with the turning surface.
                let k = usize::from(e.right.is_some());
                let held: Vec<usize> = (0..64).filter(|&i| phase[(row * 64 + i) * 2 + k] == 2).collect();
                let w = |i: usize| glam::Vec3::from_slice(&wrist[((row * 64 + i) * 2 + k) * 3..][..3]);
                let (a, b) = (held[0], *held.last().unwrap());
                let moved = w(b) - w(a);
                let centre =
                    |i: usize| state(i).translation + state(i).rotation() * glam::Vec3::new(0.0, 0.035, 0.0);
                let carried = centre(b) - centre(a);
                assert!(moved.distance(carried) < 1e-4, "sequence {}: the palm slides off the ball", e.id);
            }
        }
    }
    assert!(
        rolled > 0,
        "no sphere was rolled: {:?}",
        index.sequences.iter().map(|e| &e.verb).collect::<Vec<_>>()
    );
}

/// Every file of a dataset folder but the sharded run's `parts/`, by path relative to it.
fn dataset_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut std::collections::BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let path = e.unwrap().path();
            let name = path.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            if name == "parts" {
                continue;
            }
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A dataset written by three tasks, each its part of the shards into one folder (out of
/// order, one of them killed and run again), is the dataset one process writes, file for file;
/// only the task that finds every shard there writes the index, and another run's options are
/// refused.
#[test]
fn a_sharded_run_writes_the_single_runs_dataset() {
    let dir = TempDir::new("synth", "sharded");
    let mut o = options(&dir.file("single"), 4);
    o.objects = vec!["laptop".into(), "mug".into()];
    o.sequences = 40;
    o.shard_size = 8;
    let single = generate_with_summary(&o).unwrap();
    assert_eq!(single.index.as_ref().unwrap().shards.len(), 5);

    let out = dir.file("sharded");
    let part = |i: usize| SynthOptions {
        out: out.clone(),
        task: Some(duethoi::batch::Shard::new(i, 3).unwrap()),
        ..o.clone()
    };
    // Part 2 owns shard 2; part 0 owns shards 0 and 3; part 1 owns shards 1 and 4.
    let s2 = generate_with_summary(&part(2)).unwrap();
    assert!(s2.index.is_none() && s2.shards_written == 1 && s2.shards_missing == 4, "{s2:?}");
    let s0 = generate_with_summary(&part(0)).unwrap();
    assert!(s0.index.is_none() && s0.shards_written == 2 && s0.shards_missing == 2, "{s0:?}");
    assert!(!out.join("index.json").exists(), "an index before every shard was there");
    // Part 0 again: all done before, nothing written.
    let again = generate_with_summary(&part(0)).unwrap();
    assert!(again.shards_written == 0 && again.shards_done_before == 2, "{again:?}");
    // Part 1 killed after its first shard: the second shard's record is missing (and its file
    // half there), so the rerun writes that shard alone, then the index.
    let s1 = generate_with_summary(&part(1)).unwrap();
    assert!(s1.index.is_some() && s1.shards_written == 2, "{s1:?}");
    std::fs::remove_file(out.join("parts/shard-00004.json")).unwrap();
    std::fs::remove_file(out.join("index.json")).unwrap();
    std::fs::write(out.join("shard-00004.safetensors"), b"cut short").unwrap();
    let s1 = generate_with_summary(&part(1)).unwrap();
    assert!(s1.shards_written == 1 && s1.shards_done_before == 1, "{s1:?}");
    assert_eq!(s1.index, single.index, "the merged index differs from the single run's");
    assert_eq!(s1.unique_texts, single.unique_texts);
    assert_eq!(dataset_files(&out), dataset_files(&dir.file("single")), "the datasets' files differ");

    // Another seed in the same folder is another run.
    let mut other = part(0);
    other.seed = 5;
    let e = generate_with_summary(&other).unwrap_err().to_string();
    assert!(e.contains("belongs to another run"), "{e}");
    // A finished single run's folder holds no sharded run.
    let mut into_single = part(0);
    into_single.out = dir.file("single");
    let e = generate_with_summary(&into_single).unwrap_err().to_string();
    assert!(e.contains("holds no sharded run"), "{e}");
}

/// `duethoi synth --shard I/N`, and the part from a Slurm array's task id with `--shards N`:
/// the first part says what is missing, the last writes the index.
#[test]
fn the_command_line_runs_a_part_given_or_from_the_scheduler() {
    let dir = TempDir::new("synth", "cli_parts");
    let out = dir.file("data");
    let run = |extra: &[&str], env: &[(&str, &str)]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_duethoi"));
        c.args(["synth", "--out", out.to_str().unwrap(), "--objects", "mug", "--sequences", "12"])
            .args(["--shard-size", "4", "--points", "128"])
            .args(extra);
        for v in
            ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_COUNT"]
        {
            c.env_remove(v);
        }
        c.env_remove("JOB_COMPLETION_INDEX");
        c.envs(env.iter().copied());
        let o = c.output().unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
        stdout
    };
    let first = run(&["--shard", "0/2"], &[]);
    assert!(
        first.contains("part 0/2: wrote 2 shards (0 were written before)")
            && first.contains("1 shards of other parts are missing"),
        "{first}"
    );
    let last = run(&["--shards", "2"], &[("SLURM_ARRAY_TASK_ID", "1")]);
    assert!(
        last.contains("wrote 12 sequences")
            && last.contains("(part 1/2: 1 shards written, 0 written before)"),
        "{last}"
    );
    assert!(out.join("index.json").is_file());
}
