//! Looking at motions: `duethoi preview` (contact sheet, animation), `duethoi view` (the browser
//! viewer) and `duethoi export-sequence` (a dataset sequence as a file).

use std::path::PathBuf;

use duethoi::batch::MotionFormat;
use duethoi::object::{library, ArticulatedObject};
use duethoi::{hand, Error, Result};

use duethoi::weights::hand_rig_path;

use super::print_stdout;

/// `duethoi preview`'s options.
#[derive(clap::Args)]
pub(crate) struct PreviewArgs {
    /// The motion file: `duethoi.motion/1` JSON, or a glTF binary scene (`.glb`).
    pub(crate) motion: PathBuf,
    /// The contact sheet to write (`.png`).
    #[arg(short, long)]
    pub(crate) out: PathBuf,
    /// Frames on the sheet, evenly spaced from the first to the last.
    #[arg(long, default_value_t = 8)]
    pub(crate) frames: usize,
    /// Frames per row.
    #[arg(long, default_value_t = 4)]
    pub(crate) columns: usize,
    /// Size of one frame's picture, WIDTHxHEIGHT in pixels.
    #[arg(long, default_value = "320x240")]
    pub(crate) size: String,
    /// Also write every frame as an animated PNG (APNG, looping at the motion's frame rate).
    #[arg(long, value_name = "PNG")]
    pub(crate) animation: Option<PathBuf>,
    /// The object spec (`*.json`) of a motion of a user object (`object.source` = `user`).
    #[arg(long)]
    pub(crate) object_file: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    pub(crate) hand_rig: Option<PathBuf>,
    /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
    #[arg(long)]
    pub(crate) weights: Option<PathBuf>,
}

/// `duethoi view`'s options.
#[derive(clap::Args)]
pub(crate) struct ViewArgs {
    /// The motion: a `.glb` scene or a `duethoi.motion/1` JSON file.
    pub(crate) motion: PathBuf,
    /// The port on 127.0.0.1 (0: any free one).
    #[arg(long, default_value_t = 0)]
    pub(crate) port: u16,
    /// The viewer folder (default: $DUETHOI_VIEWER or the checkout's viewer/).
    #[arg(long)]
    pub(crate) viewer: Option<PathBuf>,
    /// The object spec (`*.json`) of a motion of a user object (`object.source` = `user`).
    #[arg(long)]
    pub(crate) object_file: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    pub(crate) hand_rig: Option<PathBuf>,
}

pub(crate) fn preview(args: &PreviewArgs) -> Result<()> {
    let invalid = |what: &'static str, message: String| Error::InvalidArgument { what, message };
    let png = |path: &std::path::Path| path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    for (what, path) in [("--out", Some(&args.out)), ("--animation", args.animation.as_ref())] {
        if let Some(path) = path.filter(|p| png(p).as_deref() != Some("png")) {
            return Err(invalid(what, format!("{}: the file must end in .png", path.display())));
        }
    }
    let (width, height) = match args.size.split_once('x').map(|(w, h)| (w.trim().parse(), h.trim().parse())) {
        Some((Ok(w), Ok(h))) => (w, h),
        _ => {
            return Err(invalid(
                "--size",
                format!("{:?}: give WIDTHxHEIGHT in pixels, e.g. 320x240", args.size),
            ))
        }
    };
    let options = duethoi::render::PreviewOptions {
        tiles: args.frames,
        columns: args.columns,
        tile_width: width,
        tile_height: height,
    };
    options.check()?;
    let write_animation = |source: &dyn duethoi::render::motion::FrameSource| -> Result<()> {
        if let Some(path) = &args.animation {
            let bytes = duethoi::render::animation_png(source, width, height)?;
            duethoi::files::write_atomically(path, &bytes)?;
            eprintln!("wrote {} ({} frames)", path.display(), source.frame_count());
        }
        Ok(())
    };
    if png(&args.motion).as_deref() == Some("glb") {
        if args.object_file.is_some() {
            return Err(invalid(
                "--object-file",
                "a .glb carries its own meshes; --object-file is for motion JSON".into(),
            ));
        }
        let scene = duethoi::render::GltfScene::read(&args.motion)?;
        let source = duethoi::render::SceneFrames::new(&scene);
        let title = args.motion.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        duethoi::render::sheet(&source, &title, &options)?.write_png(&args.out)?;
        eprintln!("wrote {}", args.out.display());
        return write_animation(&source);
    }
    let motion = duethoi::pipeline::Motion::read_json(&args.motion)?;
    let object = motion_object(&motion, &args.motion, args.object_file.as_deref())?;
    let model = hand::HandModel::load(hand_rig_path(args.hand_rig.as_deref(), args.weights.as_deref()))?;
    let source = duethoi::render::MotionFrames::new(&motion, &object, &model)?;
    let title = format!("{}  ({})", motion.text, motion.object.name);
    duethoi::render::sheet(&source, &title, &options)?.write_png(&args.out)?;
    eprintln!("wrote {}", args.out.display());
    write_animation(&source)
}

/// The object of `motion` (read from `path`): the built-in of its name, or the user spec
/// `object_file` (required for a user object).
pub(crate) fn motion_object(
    motion: &duethoi::pipeline::Motion,
    path: &std::path::Path,
    object_file: Option<&std::path::Path>,
) -> Result<ArticulatedObject> {
    match (motion.object.origin, object_file) {
        (_, Some(spec)) => ArticulatedObject::load(spec),
        (duethoi::pipeline::ObjectOrigin::Builtin, None) => library::builtin(&motion.object.name),
        (duethoi::pipeline::ObjectOrigin::User, None) => Err(Error::InvalidArgument {
            what: "--object-file",
            message: format!(
                "{} is a motion of the user object {:?}: pass its spec with --object-file SPEC.json",
                path.display(),
                motion.object.name
            ),
        }),
    }
}

pub(crate) fn export_sequence(
    data: &std::path::Path,
    id: usize,
    out: &std::path::Path,
    rig: Option<PathBuf>,
) -> Result<()> {
    let format = MotionFormat::of_path("--out", out)?;
    let mut reader = duethoi::synth::SequenceReader::open(data)?;
    let sequences = &reader.index().sequences;
    let entry = sequences.iter().find(|s| s.id == id).cloned().ok_or_else(|| Error::InvalidArgument {
        what: "ID",
        message: format!(
            "{} has no sequence {id} (its ids run {}..{})",
            data.display(),
            sequences.first().map_or(0, |s| s.id),
            sequences.last().map_or(0, |s| s.id + 1)
        ),
    })?;
    let object = reader.object(&entry)?;
    let mut motion = reader.motion(&entry)?;
    let hands = hand::HandModel::load(hand_rig_path(rig.as_deref(), None))?;
    let bytes = match format {
        MotionFormat::Glb => duethoi::export::motion_glb(&motion, &object, &hands)?,
        MotionFormat::Json => {
            motion.fill_joints(&hands)?;
            motion.to_json().into_bytes()
        }
    };
    duethoi::files::write_atomically(out, &bytes)?;
    eprintln!(
        "wrote {} ({} frames at {} fps: {:?}, {})",
        out.display(),
        motion.frames(),
        motion.fps,
        entry.text,
        entry.object
    );
    Ok(())
}

pub(crate) fn view(args: &ViewArgs) -> Result<()> {
    let (glb, json) = match MotionFormat::of_path("MOTION", &args.motion)? {
        MotionFormat::Glb => {
            if args.object_file.is_some() {
                return Err(Error::InvalidArgument {
                    what: "--object-file",
                    message: "a .glb carries its own meshes; --object-file is for motion JSON".into(),
                });
            }
            let bytes = std::fs::read(&args.motion)
                .map_err(|source| Error::Io { path: args.motion.clone(), source })?;
            (bytes, None)
        }
        MotionFormat::Json => {
            let mut motion = duethoi::pipeline::Motion::read_json(&args.motion)?;
            let object = motion_object(&motion, &args.motion, args.object_file.as_deref())?;
            let hands = hand::HandModel::load(hand_rig_path(args.hand_rig.as_deref(), None))?;
            let glb = duethoi::export::motion_glb(&motion, &object, &hands)?;
            // Joint positions let the page mark the joints that touch the object.
            if motion.left.iter().chain(&motion.right).any(|h| h.joints_m.is_none()) {
                motion.fill_joints(&hands)?;
            }
            (glb, Some(motion.to_json().into_bytes()))
        }
    };
    let dir = args.viewer.clone().unwrap_or_else(duethoi::view::default_dir);
    let server = duethoi::view::ViewerServer::bind(args.port, duethoi::view::ViewerFiles { dir, glb, json })?;
    print_stdout(&format!("{}\n", server.url()))?;
    eprintln!("duethoi: serving {} until interrupted (Ctrl-C)", args.motion.display());
    server.serve()
}
