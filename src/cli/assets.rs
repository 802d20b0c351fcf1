//! The engine's assets as files: `export-hand`, `export-object`, `render-objects` and `embed`.

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use duethoi::object::library;
use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{Backend, Error, Result};

use duethoi::export::MeshFormat;
use duethoi::hand::procedural::RigPose;
use duethoi::hand::{HandModel, HandPose, Side, NUM_BETAS};

use super::print_stdout;

/// Which hand.
/// `--side` of `export-hand`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum SideChoice {
    Left,
    Right,
}

/// `duethoi export-hand`: the hand on `side` of the rig (`--rig`, else the shipped one), with
/// shape `betas`, in the named `pose` or the pose of `pose_file`, to `out` (`.glb` or `.obj`).
pub(crate) fn export_hand(
    side: SideChoice,
    pose: &str,
    pose_file: Option<&Path>,
    betas: &[f32],
    rig: Option<PathBuf>,
    out: &Path,
) -> Result<()> {
    let format = MeshFormat::of_path("--out", out)?;
    if betas.len() > NUM_BETAS || betas.iter().any(|b| !b.is_finite()) {
        return Err(Error::InvalidArgument {
            what: "--betas",
            message: format!("at most {NUM_BETAS} finite numbers, got {betas:?}"),
        });
    }
    let mut shape = [0.0f32; NUM_BETAS];
    shape[..betas.len()].copy_from_slice(betas);
    let hand_pose = match pose_file {
        Some(path) => HandPose::read_axis_angle_json("--pose-file", path)?,
        None => RigPose::from_name("--pose", pose)?.hand_pose(),
    };
    let model = HandModel::load(duethoi::weights::hand_rig_path(rig.as_deref(), None))?;
    let side = if side == SideChoice::Left { Side::Left } else { Side::Right };
    duethoi::export::write_hand(out, format, model.rig(side), &shape, &hand_pose, pose)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// `duethoi export-object`: the built-in or user object `name` at `articulation` to `out`.
pub(crate) fn export_object(name: &str, articulation: f32, out: &Path) -> Result<()> {
    let format = MeshFormat::of_path("--out", out)?;
    let object = library::builtins_or_specs(&[name.to_string()])?.remove(0);
    duethoi::export::write_object(out, format, &object, "--articulation", articulation)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// `duethoi render-objects`: the library's contact sheet, each object opened to `open`.
pub(crate) fn render_objects(open: f32, out: &Path) -> Result<()> {
    duethoi::render::object_sheet(&library::library()?, "--open", open)?.write_png(out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// `duethoi embed`: the token ids and embedding of `text` as one JSON line.
pub(crate) fn embed<B: Backend>(b: &B, dir: &std::path::Path, text: &str) -> Result<()> {
    let encoder = MiniLm::load_dir(b, dir)?;
    let ids = encoder.token_ids(text)?;
    let embedding = encoder.embed(b, &[text])?;
    let json = serde_json::json!({"ids": ids, "embedding": embedding.data()});
    print_stdout(&format!("{json}\n"))
}
