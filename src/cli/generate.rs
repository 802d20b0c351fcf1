//! `duethoi generate`: one request's motion (or `--samples K`), written as `.glb` or motion JSON.

use std::path::PathBuf;
use std::sync::Arc;

use clap::ValueEnum;
use duethoi::batch::{HandsName, MotionFormat, SamplerName};
use duethoi::object::ArticulatedObject;
use duethoi::pipeline::{Model, ModelBackend, ModelFiles, Request};
use duethoi::{limits, Error, Result};

use super::progress::{ProgressLine, StageTimes};
use super::{check_ddpm_steps, ModelArgs, SamplerChoice};

/// `duethoi generate`'s options.
#[derive(clap::Args)]
pub(crate) struct GenerateArgs {
    /// A built-in object (`duethoi objects` lists them).
    #[arg(long, conflicts_with = "object_file", required_unless_present = "object_file")]
    pub(crate) object: Option<String>,
    /// A user object: its JSON spec (`duethoi.object/1`, OBJ per part).
    #[arg(long, value_name = "SPEC")]
    pub(crate) object_file: Option<PathBuf>,
    /// The instruction, e.g. "open the laptop with both hands".
    #[arg(long)]
    pub(crate) text: String,
    /// Which hands take part. Without it, the hands the text names ("with the left hand", "with
    /// both hands"), or both when it names none; a --hands that disagrees with the text wins,
    /// with a warning.
    #[arg(long, value_enum)]
    pub(crate) hands: Option<HandsChoice>,
    /// Frames to generate; the model generates exactly its config's N (64 for duethoi-small).
    #[arg(long)]
    pub(crate) frames: Option<usize>,
    /// Seed of the first sample (0 to 2^64 − 1); sample i uses seed + i.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub(crate) seed: u64,
    /// Reverse-diffusion sampler: DDIM (fast) or DDPM over all T steps (the paper's setting).
    #[arg(long, value_enum, default_value_t = SamplerChoice::Ddim)]
    pub(crate) sampler: SamplerChoice,
    /// DDIM steps (default 50, at most the model's T). DDPM always runs all T steps of the
    /// model's schedule (1000 for duethoi-small); --steps T is accepted with it, any other number
    /// refused.
    #[arg(long)]
    pub(crate) steps: Option<usize>,
    /// Classifier-free guidance scale in [0, 100] (1 = conditional branch only).
    #[arg(long, default_value_t = duethoi::pipeline::DEFAULT_GUIDANCE, allow_negative_numbers = true)]
    pub(crate) guidance: f32,
    /// Initial articulation γ_1, inside the joint range: radians for a hinge and metres for a
    /// slide, whatever units the object's spec was written in.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub(crate) articulation: f32,
    /// Decode a sample of ArtPlanner's prior instead of its mean.
    #[arg(long)]
    pub(crate) stochastic_art: bool,
    /// Write the model's own output: skip the contact fit that follows ProxiRefine
    /// (docs/pipeline.md, step 11).
    #[arg(long)]
    pub(crate) no_contact_fit: bool,
    /// Where the canonical scene's origin goes in the world, metres: X,Y,Z.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', allow_negative_numbers = true)]
    pub(crate) place: Option<Vec<f32>>,
    /// Turn of the placed scene about +Y, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub(crate) yaw: f32,
    /// Samples to generate (1 to 10000); with more than one, outputs are numbered (`out_0.glb`,
    /// `out_1.glb`, …). All of them are written, or none: each goes to a hidden partial file as
    /// it is done, and all are renamed into place at the end.
    #[arg(long, default_value_t = 1)]
    pub(crate) samples: usize,
    #[command(flatten)]
    pub(crate) run: ModelArgs,
    /// The hand rig, `duethoi.hand/1` (default: hand/duethoi_right.safetensors in the weights folder).
    #[arg(long, value_name = "FILE")]
    pub(crate) hand_rig: Option<PathBuf>,
    /// Output: `.glb` (object and hands, animated) or `.json` (duethoi.motion/1).
    #[arg(short, long)]
    pub(crate) out: PathBuf,
    /// Print the wall time of each stage on stderr at the end: loading, conditioning, denoising
    /// (with the mean per step), refinement and writing, summed over the samples. On the GPU
    /// backend each stage then waits for its work to finish, so that it is timed, not queued.
    #[arg(long)]
    pub(crate) timings: bool,
}

/// `--hands`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum HandsChoice {
    Both,
    Left,
    Right,
}

/// A `generate` run, its arguments checked: the requests, the object, the files and outputs.
pub(crate) struct GenerateJob {
    pub(crate) format: MotionFormat,
    pub(crate) outputs: Vec<PathBuf>,
    /// `--steps` given with DDPM: checked against the model's T once it is loaded.
    pub(crate) ddpm_steps: Option<usize>,
    pub(crate) object: Arc<ArticulatedObject>,
    pub(crate) requests: Vec<Request>,
    pub(crate) files: ModelFiles,
    /// `--timings`.
    pub(crate) timings: bool,
}

impl GenerateJob {
    pub(crate) fn new(args: &GenerateArgs) -> Result<Self> {
        let invalid = |what: &'static str, message: String| Error::InvalidArgument { what, message };
        let format = MotionFormat::of_path("--out", &args.out)?;
        let folder =
            args.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
        if !folder.is_dir() {
            return Err(invalid("--out", format!("the folder {} does not exist", folder.display())));
        }
        if args.samples == 0 {
            return Err(invalid("--samples", "at least one sample".to_string()));
        }
        limits::check("--samples", args.samples, limits::MAX_SAMPLES, "MAX_SAMPLES")?;
        let mut files = args.run.files();
        match &args.hand_rig {
            Some(rig) => files.hand_rig = rig.clone(),
            None if !files.hand_rig.exists() => {
                return Err(invalid(
                    "--hand-rig",
                    format!(
                        "the shipped hand rig {} is not in this checkout; pass --hand-rig FILE (a \
                         duethoi.hand/1 rig, such as tests/fixtures/mano_synthetic_right.safetensors or a \
                         MANO rig converted with tools/mano_to_duethoi.py)",
                        files.hand_rig.display()
                    ),
                ))
            }
            None => {}
        }
        let place = match args.place.as_deref() {
            None => None,
            Some(&[x, y, z]) => Some([x, y, z]),
            Some(other) => {
                return Err(invalid("--place", format!("{} numbers; give X,Y,Z in metres", other.len())))
            }
        };
        let outputs = output_paths(&args.out, args.samples);
        if let Some(folder) = outputs.iter().find(|p| p.is_dir()) {
            return Err(invalid("--out", format!("{} is a folder; it cannot be written", folder.display())));
        }
        // The options as a batch job, resolved by the same code as `duethoi batch`'s.
        let spec = duethoi::batch::JobSpec {
            id: None,
            object: args.object.clone(),
            object_file: args.object_file.clone(),
            text: args.text.clone(),
            hands: args.hands.map(|h| match h {
                HandsChoice::Both => HandsName::Both,
                HandsChoice::Left => HandsName::Left,
                HandsChoice::Right => HandsName::Right,
            }),
            frames: args.frames,
            seed: args.seed,
            sampler: match args.sampler {
                SamplerChoice::Ddpm => SamplerName::Ddpm,
                SamplerChoice::Ddim => SamplerName::Ddim,
            },
            steps: args.steps,
            guidance: args.guidance,
            articulation: args.articulation,
            stochastic_art: args.stochastic_art,
            no_contact_fit: args.no_contact_fit,
            place,
            yaw: args.yaw,
            format,
        };
        let resolved = spec.resolve(std::path::Path::new(""), &mut Default::default(), "--hands")?;
        if let Some(w) = &resolved.warning {
            eprintln!("duethoi: warning: {w}");
        }
        let requests = (0..args.samples as u64)
            .map(|i| {
                let mut r = resolved.request.clone();
                r.seed = args.seed.wrapping_add(i);
                r
            })
            .collect();
        let (object, ddpm_steps) = (resolved.object, resolved.ddpm_steps);
        Ok(Self { format, outputs, ddpm_steps, object, requests, files, timings: args.timings })
    }
}

pub(crate) fn generate<B: ModelBackend>(b: &B, job: &GenerateJob) -> Result<()> {
    let (files, object, requests) = (&job.files, &job.object, &job.requests);
    eprintln!("duethoi: loading {} on {}", files.model.display(), b.name());
    let mut times = StageTimes::default();
    let started = std::time::Instant::now();
    let model = Model::load(b, files)?;
    times.loading = started.elapsed().as_secs_f64();
    eprintln!(
        "duethoi: model '{}' ({} frames at {} fps), {} sample(s) of '{}'",
        model.config().name,
        model.config().frames,
        model.config().fps,
        requests.len(),
        object.name()
    );
    check_ddpm_steps(job.ddpm_steps, model.config().diffusion.steps)?;
    let mut progress = ProgressLine::default();
    let mut outputs = duethoi::files::PartialOutputs::new(&job.outputs)?;
    let mut on_progress = |p: duethoi::pipeline::Progress| {
        if job.timings {
            // The stage's queued GPU work finishes inside its own time (a no-op on the CPU).
            if let Err(e) = b.sync() {
                eprintln!("duethoi: warning: timings: {e}");
            }
            times.report(p.stage);
        }
        progress.report(p);
    };
    let mut writing = 0.0;
    let written = model.generate_each(b, requests, &mut on_progress, &mut |i, motion| {
        let started = std::time::Instant::now();
        let result = outputs.write(i, &job.format.encode(&motion, object, &model)?);
        writing += started.elapsed().as_secs_f64();
        result
    });
    // All samples or none: the partial files are renamed into place only once every one is done.
    let started = std::time::Instant::now();
    written.and_then(|()| outputs.commit())?;
    for path in &job.outputs {
        eprintln!("wrote {}", path.display());
    }
    if job.timings {
        times.writing = writing + started.elapsed().as_secs_f64();
        eprintln!("duethoi: {}", times.line(&b.name(), requests.len()));
    }
    Ok(())
}

/// `out` itself for one sample; `stem_0.ext`, `stem_1.ext`, … for several.
pub(crate) fn output_paths(out: &std::path::Path, samples: usize) -> Vec<PathBuf> {
    if samples == 1 {
        return vec![out.to_path_buf()];
    }
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = out.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default();
    (0..samples).map(|i| out.with_file_name(format!("{stem}_{i}.{ext}"))).collect()
}
