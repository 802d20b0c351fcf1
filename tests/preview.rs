//! `duethoi preview`: a motion file drawn as a contact sheet and an animated PNG, read back and
//! checked; bad input refused with what is wrong, and nothing written.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::TempDir;
use duethoi::object::library;
use duethoi::pipeline::{Motion, ObjectOrigin};

const FRAMES: usize = 20;

/// The laptop opening over [`FRAMES`] frames with the hands `hands` gives (left, right).
fn laptop_motion(hands: (bool, bool)) -> Motion {
    common::laptop_motion(FRAMES, hands)
}

fn duethoi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().expect("the duethoi binary runs")
}

fn write(dir: &TempDir, name: &str, motion: &Motion) -> PathBuf {
    let path = dir.file(name);
    motion.write_json(&path).unwrap();
    path
}

fn decode(path: &Path) -> (png::OutputInfo, Vec<u8>, Option<u32>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let frames = reader.info().animation_control.map(|a| a.num_frames);
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info, buf, frames)
}

fn differing_pixels(a: &[u8], b: &[u8]) -> usize {
    a.chunks(3).zip(b.chunks(3)).filter(|(x, y)| x != y).count()
}

#[test]
fn a_motion_becomes_a_sheet_of_its_frames_and_an_animation() {
    let dir = TempDir::new("preview", "sheet");
    let both = write(&dir, "both.json", &laptop_motion((true, true)));
    let none = write(&dir, "none.json", &laptop_motion((false, false)));
    let (sheet, anim) = (dir.file("both.png"), dir.file("both_anim.png"));
    let layout = ["--frames", "6", "--columns", "3", "--size", "160x120"];
    let preview = |input: &Path, out: &Path, more: &[&str]| {
        let mut args = vec!["preview", input.to_str().unwrap(), "-o", out.to_str().unwrap()];
        args.extend(layout);
        args.extend(more);
        duethoi(&args)
    };
    let out = preview(&both, &sheet, &["--animation", anim.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (info, rgb, frames) = decode(&sheet);
    assert_eq!(frames, None, "the sheet is a still picture");
    // 3 × 2 tiles of 160 × 120, each with a label strip, under a title strip.
    assert_eq!(info.width, 480);
    let (label, title) = (7 * 2 + 8, 7 * 2 + 12);
    assert_eq!(info.height, title + 2 * (120 + label));

    // The hands are drawn: the same motion without them differs over many pixels.
    let bare = dir.file("none.png");
    let out = preview(&none, &bare, &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (_, bare_rgb, _) = decode(&bare);
    assert!(
        differing_pixels(&rgb, &bare_rgb) > 1000,
        "the hands change {} pixels",
        differing_pixels(&rgb, &bare_rgb)
    );

    // One camera for every tile, and the lid opens: the first and last tiles differ, and the
    // table's far corner stays where it is.
    let tile = |img: &[u8], col: u32, row: u32| -> Vec<u8> {
        let mut t = Vec::new();
        for y in 0..120 {
            let start = (((title + row * (120 + label) + y) * 480 + col * 160) * 3) as usize;
            t.extend_from_slice(&img[start..start + 160 * 3]);
        }
        t
    };
    let (first, last) = (tile(&bare_rgb, 0, 0), tile(&bare_rgb, 2, 1));
    assert!(differing_pixels(&first, &last) > 500, "the lid moves between the first and last frame");

    let (anim_info, anim_rgb, anim_frames) = decode(&anim);
    assert_eq!(anim_frames, Some(FRAMES as u32), "one animation frame per motion frame");
    assert_eq!((anim_info.width, anim_info.height), (160, 120));
    assert_eq!(anim_rgb.len(), 160 * 120 * 3);
}

#[test]
fn bad_input_is_refused_with_the_reason_and_writes_nothing() {
    let dir = TempDir::new("preview", "bad");
    let laptop = write(&dir, "laptop.json", &laptop_motion((true, false)));
    let mut user = laptop_motion((false, true));
    user.object.origin = ObjectOrigin::User;
    let user = write(&dir, "user.json", &user);
    let mug_spec = library::builtin("mug").unwrap().save(dir.path(), 0.0).unwrap();
    std::fs::write(dir.file("broken.json"), "{\"format\": \"duethoi.motion/1\"").unwrap();
    std::fs::write(dir.file("scene.glb"), b"glTF").unwrap();
    let out_png = dir.file("out.png");
    let o = out_png.to_str().unwrap();
    let path = |name: &str| dir.file(name).to_str().unwrap().to_string();
    let laptop = laptop.to_str().unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![laptop.into(), "-o".into(), path("out.jpg")], "must end in .png"),
        (vec![laptop.into(), "-o".into(), o.into(), "--size".into(), "320".into()], "WIDTHxHEIGHT"),
        (vec![laptop.into(), "-o".into(), o.into(), "--size".into(), "8x8".into()], "outside 16 to"),
        (vec![laptop.into(), "-o".into(), o.into(), "--frames".into(), "0".into()], "--frames"),
        (vec![laptop.into(), "-o".into(), o.into(), "--animation".into(), path("a.gif")], "--animation"),
        (vec![path("scene.glb"), "-o".into(), o.into()], "scene.glb: the file ends at byte 4"),
        (
            vec![path("scene.glb"), "-o".into(), o.into(), "--object-file".into(), "x.json".into()],
            "carries its own meshes",
        ),
        (vec![path("broken.json"), "-o".into(), o.into()], "broken.json"),
        (vec![path("missing.json"), "-o".into(), o.into()], "missing.json"),
        (vec![user.to_str().unwrap().into(), "-o".into(), o.into()], "--object-file"),
        (
            vec![
                laptop.into(),
                "-o".into(),
                o.into(),
                "--object-file".into(),
                mug_spec.to_str().unwrap().into(),
            ],
            "the motion is of \"laptop\"",
        ),
        (
            vec![laptop.into(), "-o".into(), o.into(), "--hand-rig".into(), path("no_rig.safetensors")],
            "no_rig",
        ),
    ];
    for (args, says) in cases {
        let mut all = vec!["preview".to_string()];
        all.extend(args.iter().cloned());
        let out = duethoi(&all.iter().map(String::as_str).collect::<Vec<_>>());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!out_png.exists() && !dir.file("a.gif").exists(), "{args:?} wrote a file");
    }
}

#[test]
fn a_glb_scene_previews_like_its_motion() {
    let dir = TempDir::new("preview", "glb");
    let motion = laptop_motion((true, true));
    let model = duethoi::hand::HandModel::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/hand/duethoi_right.safetensors"
    ))
    .unwrap();
    let laptop = library::builtin("laptop").unwrap();
    let glb = dir.file("laptop.glb");
    std::fs::write(&glb, duethoi::export::motion_glb(&motion, &laptop, &model).unwrap()).unwrap();
    let json = write(&dir, "laptop.json", &motion);
    let (from_glb, from_json, anim) = (dir.file("glb.png"), dir.file("json.png"), dir.file("anim.png"));
    let common = ["--frames", "4", "--size", "200x150"];
    for (input, out) in [(&glb, &from_glb), (&json, &from_json)] {
        let mut args = vec!["preview", input.to_str().unwrap(), "-o", out.to_str().unwrap()];
        args.extend(common);
        if input == &glb {
            args.extend(["--animation", anim.to_str().unwrap()]);
        }
        let run = duethoi(&args);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    }
    let ((gi, g, _), (ji, j, _)) = (decode(&from_glb), decode(&from_json));
    assert_eq!((gi.width, gi.height), (ji.width, ji.height));
    // The same frames at the same times under the same camera, drawn in the exporter's colours:
    // compare what is covered. The two commonest colours of the JSON sheet are the empty ones
    // (background and table, flat-shaded); everything else is object or hand. The silhouettes
    // differ only where glTF's skinning leaves out the rig's pose correctives.
    let title = (7 * 2 + 12) * gi.width as usize * 3;
    let (g, j) = (&g[title..], &j[title..]);
    let mut counts = std::collections::HashMap::new();
    for px in j.chunks(3) {
        *counts.entry(px).or_insert(0usize) += 1;
    }
    let mut common: Vec<_> = counts.into_iter().collect();
    common.sort_by_key(|(_, n)| std::cmp::Reverse(*n));
    let empty: Vec<&[u8]> = common.iter().take(2).map(|(c, _)| *c).collect();
    let covered = |img: &[u8]| -> Vec<bool> { img.chunks(3).map(|px| !empty.contains(&px)).collect() };
    let (cg, cj) = (covered(g), covered(j));
    let differ = cg.iter().zip(&cj).filter(|(a, b)| a != b).count();
    let drawn = cj.iter().filter(|&&c| c).count();
    assert!(drawn > 5000, "the JSON sheet covers {drawn} pixels");
    assert!(differ * 50 < drawn, "{differ} pixels are covered in one sheet and not the other, of {drawn}");
    let (_, _, frames) = decode(&anim);
    assert_eq!(frames, Some(FRAMES as u32));
}
