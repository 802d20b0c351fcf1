//! `duethoi`: the command line of the engine. Each subcommand is a variant of [`Command`]; the
//! work itself lives in the library so that it can be tested there.

use std::io::{self, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand, ValueEnum};
use duethoi::batch::{HandsName, MotionFormat, SamplerName};
use duethoi::diffusion::Sampler;
use duethoi::object::{library, summary_table, ArticulatedObject, ObjectSummary};
use duethoi::pipeline::{Model, ModelBackend, ModelFiles, Progress, Request, Stage};
use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{hand, limits, Backend, CpuBackend, Error, GpuBackend, Result, WeightFile};

/// Bimanual hand–object motion from language (DuetHOI).
#[derive(Parser)]
#[command(name = "duethoi", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate bimanual hand–object motion for an object and an instruction, written as a `.glb`
    /// scene or a `duethoi.motion/1` JSON file. Uses the trained weights/duethoi-small.safetensors
    /// unless --model says otherwise.
    Generate(Box<GenerateArgs>),
    /// Generate the motions of a jobs file (JSON Lines, one object per line with generate's options
    /// as fields; docs/batch.md), one output per job in --out, written atomically, with a manifest of
    /// what is done: a rerun after a kill generates only what is missing. --shard I/N (by default
    /// from a Slurm array task or a Kubernetes Indexed Job) runs the I-th of N disjoint parts.
    Batch(Box<BatchArgs>),
    /// Generate a synthetic dataset of scripted hand–object sequences with instructions (progress
    /// with the rate and time left on stderr), or (`--report DIR`) measure one and draw contact
    /// sheets. See docs/synth.md.
    Synth(Box<SynthArgs>),
    /// Draw a motion (`duethoi.motion/1` JSON or a `.glb` scene, as `generate` writes either) as a
    /// contact sheet PNG: evenly spaced frames under one camera, with frame numbers and the
    /// instruction (a .glb: its file name); and optionally every frame as an animated PNG.
    Preview(Box<PreviewArgs>),
    /// Evaluate a model on a dataset split's prompts (`duethoi synth` data), or motions generated
    /// elsewhere (`--pred DIR --gt DIR`, matched by sequence id): the paper's metrics (Phy, C-F1,
    /// MPJPE_A, OTE, ORE, SD, OD, C-Rate, C-Stab, NN-Rel, articulation error, penetration) and the
    /// provisional checks per mode, next to the ground truth's (docs/metrics.md).
    Eval(Box<EvalArgs>),
    /// Write one sequence of a synthetic dataset (`duethoi synth` data) as a `.glb` scene or a
    /// `duethoi.motion/1` JSON file (with its joint positions), in the dataset's canonical frame
    /// at its fps.
    ExportSequence {
        /// The dataset folder (its index.json).
        data: PathBuf,
        /// The sequence's id (index.json's `sequences[].id`).
        id: usize,
        /// Output file: `.glb` or `.json`.
        #[arg(short, long)]
        out: PathBuf,
        /// The hand rig (default: the shipped procedural rig in the weights folder).
        #[arg(long)]
        hand_rig: Option<PathBuf>,
    },
    /// Serve the browser viewer (viewer/index.html) with a motion (`.glb`, or motion JSON, whose
    /// scene is built here) on 127.0.0.1 and print its URL; runs until interrupted.
    View(Box<ViewArgs>),
    /// Inspect a weight file: its config (JSON) and its tensors' names, dtypes, shapes and
    /// parameter counts.
    Info {
        /// The safetensors weight file.
        file: PathBuf,
    },
    /// Print the token ids and the text embedding of TEXT as JSON: `{"ids": [...], "embedding": [...]}`.
    Embed {
        /// The instruction to encode.
        text: String,
        /// Where to run the encoder.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
        #[arg(long)]
        weights: Option<PathBuf>,
    },
    /// List objects: the built-in library, or the named built-ins and user objects (JSON specs,
    /// any file name), with joint, range, size and mesh counts. Loading a spec checks it.
    Objects {
        /// Built-in object names and/or paths of object specs (JSON, any file name); all built-ins if none.
        objects: Vec<String>,
        /// Print JSON (one array of objects, engine units) instead of a table.
        #[arg(long)]
        json: bool,
        /// Also write each listed object into this folder as OBJ files + a JSON spec.
        #[arg(long, value_name = "DIR")]
        write: Option<PathBuf>,
        /// The articulation to write the objects at (radians or metres, inside each joint range).
        #[arg(long, default_value_t = 0.0, requires = "write", allow_negative_numbers = true)]
        articulation: f32,
    },
    /// Write a built-in or user object, posed at an articulation, to `.glb` or `.obj`.
    ExportObject {
        /// A built-in object name or the path of an object spec (JSON, any file name).
        object: String,
        /// Articulation γ (radians for a hinge, metres for a slide), inside the joint range.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        articulation: f32,
        /// Output file: `.glb` (parts as nodes, moving part a child of the base) or `.obj`.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Render a contact sheet (PNG) of the built-in objects, each opened to a fraction of its range.
    RenderObjects {
        /// Fraction of each joint range to open the moving part to (0 closed, 1 fully open).
        #[arg(long, default_value_t = 0.6)]
        open: f32,
        /// Output `.png`.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Build the project's procedural right-hand rig (the shipped
    /// `weights/hand/duethoi_right.safetensors`, byte for byte) and optionally a picture of it.
    HandRig {
        /// Where to write the rig (hand format `duethoi.hand/1`).
        #[arg(long)]
        out: PathBuf,
        /// Also write a PNG contact sheet of the rig (rest, fist, point, spread, left hand).
        #[arg(long)]
        picture: Option<PathBuf>,
    },
    /// Write a hand of the rig, posed, to `.glb` (skinned, 16-joint skeleton) or `.obj`.
    ExportHand {
        /// Which hand.
        #[arg(long, value_enum, default_value_t = SideChoice::Right)]
        side: SideChoice,
        /// A named pose: rest, fist, point or spread.
        #[arg(long, default_value = "rest", conflicts_with = "pose_file")]
        pose: String,
        /// A JSON file with the 16 joint rotations as axis-angle triples (radians), MANO order.
        #[arg(long)]
        pose_file: Option<PathBuf>,
        /// Shape coefficients β, up to 10, comma-separated (the rest are 0).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        betas: Vec<f32>,
        /// The hand rig (default: the shipped procedural rig in the weights folder).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Output file: `.glb` or `.obj`.
        #[arg(short, long)]
        out: PathBuf,
    },
}

/// `duethoi eval`'s options.
#[derive(clap::Args)]
struct EvalArgs {
    /// The dataset folder (`duethoi synth --out DIR`) whose prompts the model generates.
    #[arg(required_unless_present = "pred", conflicts_with_all = ["pred", "gt"])]
    data: Option<PathBuf>,
    /// Evaluate these motions instead of running a model: a folder of `duethoi.motion/1` files
    /// named `ID.json` or `ID_anything.json` (several per id are samples of one prompt), or a
    /// dataset (its --split sequences).
    #[arg(long, value_name = "DIR", requires = "gt")]
    pred: Option<PathBuf>,
    /// The ground truth of --pred: a dataset, or a folder of motion files named by id.
    #[arg(long, value_name = "DIR", requires = "pred")]
    gt: Option<PathBuf>,
    /// The dataset whose train split is NN-Rel's reference (default: the evaluated dataset,
    /// or --gt where it is a dataset).
    #[arg(long, value_name = "DIR")]
    train: Option<PathBuf>,
    /// The spec of the user object the motion files show (where --gt is not a dataset).
    #[arg(long, value_name = "SPEC")]
    object_file: Option<PathBuf>,
    /// The split whose prompts are generated (or read, where --pred is a dataset).
    #[arg(long, value_enum, default_value_t = SplitChoice::Test)]
    split: SplitChoice,
    /// At most this many prompts (the split's first, in index order).
    #[arg(long)]
    limit: Option<usize>,
    /// Reverse-diffusion sampler.
    #[arg(long, value_enum, default_value_t = SamplerChoice::Ddim)]
    sampler: SamplerChoice,
    /// DDIM steps (default 50).
    #[arg(long)]
    steps: Option<usize>,
    /// Classifier-free guidance scale (1 = conditional branch only).
    #[arg(long, default_value_t = duethoi::pipeline::DEFAULT_GUIDANCE)]
    guidance: f32,
    /// Sample k of the prompt of sequence `id` is generated with seed + id + k·2³² (the first
    /// sample with seed + id).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Samples generated per prompt (SD, the diversity within a prompt, needs two or more).
    #[arg(long, default_value_t = 1, conflicts_with = "pred")]
    samples: usize,
    /// Measure a baseline instead of the model: `retrieval` gives each prompt the training
    /// sequence of its object and hands whose instruction is nearest by text embedding.
    #[arg(long, value_enum, conflicts_with = "pred")]
    baseline: Option<BaselineChoice>,
    /// Measure the model's own output: skip the contact fit that follows ProxiRefine
    /// (docs/pipeline.md, step 11).
    #[arg(long)]
    no_contact_fit: bool,
    /// Prompts generated together in one batch.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Also write every prompt's measures and the checks as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Also draw the first N generated motions as contact sheets into --sheets-dir.
    #[arg(long, default_value_t = 0, requires = "sheets_dir")]
    sheets: usize,
    /// The folder for --sheets (created if missing).
    #[arg(long, value_name = "DIR")]
    sheets_dir: Option<PathBuf>,
    #[command(flatten)]
    run: ModelArgs,
}

/// `duethoi eval --baseline`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum BaselineChoice {
    /// The nearest training sequence by text embedding, of the same object and hands.
    Retrieval,
}

/// Where a model comes from and runs (`generate`, `eval`).
#[derive(clap::Args)]
struct ModelArgs {
    /// Where to run the models.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
    #[arg(long, value_name = "DIR")]
    weights: Option<PathBuf>,
    /// The whole-model weight file (default: duethoi-small.safetensors in the weights folder).
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
}

impl ModelArgs {
    /// The model's files: the weights folder's, with `--model` in place of its default file.
    fn files(&self) -> ModelFiles {
        let dir = self.weights.clone().unwrap_or_else(duethoi::weights::default_dir);
        let mut files = ModelFiles::in_dir(&dir);
        if let Some(model) = &self.model {
            files.model = model.clone();
        }
        files
    }
}

/// `--split`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SplitChoice {
    Train,
    Val,
    Test,
}

/// `duethoi preview`'s options.
#[derive(clap::Args)]
struct PreviewArgs {
    /// The motion file: `duethoi.motion/1` JSON, or a glTF binary scene (`.glb`).
    motion: PathBuf,
    /// The contact sheet to write (`.png`).
    #[arg(short, long)]
    out: PathBuf,
    /// Frames on the sheet, evenly spaced from the first to the last.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Frames per row.
    #[arg(long, default_value_t = 4)]
    columns: usize,
    /// Size of one frame's picture, WIDTHxHEIGHT in pixels.
    #[arg(long, default_value = "320x240")]
    size: String,
    /// Also write every frame as an animated PNG (APNG, looping at the motion's frame rate).
    #[arg(long, value_name = "PNG")]
    animation: Option<PathBuf>,
    /// The object spec (`*.json`) of a motion of a user object (`object.source` = `user`).
    #[arg(long)]
    object_file: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    hand_rig: Option<PathBuf>,
    /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
    #[arg(long)]
    weights: Option<PathBuf>,
}

/// `duethoi view`'s options.
#[derive(clap::Args)]
struct ViewArgs {
    /// The motion: a `.glb` scene or a `duethoi.motion/1` JSON file.
    motion: PathBuf,
    /// The port on 127.0.0.1 (0: any free one).
    #[arg(long, default_value_t = 0)]
    port: u16,
    /// The viewer folder (default: $DUETHOI_VIEWER or the checkout's viewer/).
    #[arg(long)]
    viewer: Option<PathBuf>,
    /// The object spec (`*.json`) of a motion of a user object (`object.source` = `user`).
    #[arg(long)]
    object_file: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    hand_rig: Option<PathBuf>,
}

/// `duethoi synth`'s options.
#[derive(clap::Args)]
struct SynthArgs {
    /// The dataset folder to create (new, or empty).
    #[arg(long, value_name = "DIR", required_unless_present = "report", conflicts_with = "report")]
    out: Option<PathBuf>,
    /// Measure the dataset in DIR instead: penetration, contact and articulation statistics per
    /// mode and object, the distribution of grasp depths in holds (per mode and over all: a
    /// histogram in mm with p50/p95/p99/max), and contact sheets of sampled frames: one over all
    /// modes (DIR/contact_sheet.png unless --sheet says otherwise) and one per mode beside it
    /// (DIR/contact_sheet_<mode>.png), with their rows' instructions listed on stdout.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Where the report writes its overall contact sheet (PNG); each mode's goes beside it, its
    /// name the stem with `_<mode>` added (`--sheet img/synth.png`: img/synth_single_rigid.png).
    #[arg(long, value_name = "PNG", requires = "report")]
    sheet: Option<PathBuf>,
    /// Sequences to generate.
    #[arg(long, default_value_t = 2000)]
    sequences: usize,
    /// The seed: the same seed and options give the same dataset.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Built-in object names and/or paths of object specs (JSON, any file name), comma-separated;
    /// all built-ins if none.
    #[arg(long, value_delimiter = ',')]
    objects: Vec<String>,
    /// Modes, comma-separated: single_articulated, single_rigid, bimanual_articulated,
    /// bimanual_rigid; all four if none.
    #[arg(long, value_delimiter = ',')]
    modes: Vec<String>,
    /// Frames per sequence (the default model's N).
    #[arg(long, default_value_t = 64)]
    frames: usize,
    /// Frames per second (the default model's).
    #[arg(long, default_value_t = 20.0)]
    fps: f32,
    /// Object surface points per sequence (M).
    #[arg(long, default_value_t = 1024)]
    points: usize,
    /// Sequences per shard file.
    #[arg(long, default_value_t = 256)]
    shard_size: usize,
    /// Fraction of sequences in the validation split.
    #[arg(long, default_value_t = 0.1)]
    val: f32,
    /// Fraction of sequences in the test split.
    #[arg(long, default_value_t = 0.1)]
    test: f32,
    /// The weights folder with the text encoder and the hand rig (default: $DUETHOI_WEIGHTS or
    /// the checkout's weights/).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    rig: Option<PathBuf>,
}

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SideChoice {
    Left,
    Right,
}

/// `duethoi generate`'s options.
#[derive(clap::Args)]
struct GenerateArgs {
    /// A built-in object (`duethoi objects` lists them).
    #[arg(long, conflicts_with = "object_file", required_unless_present = "object_file")]
    object: Option<String>,
    /// A user object: its JSON spec (`duethoi.object/1`, OBJ per part).
    #[arg(long, value_name = "SPEC")]
    object_file: Option<PathBuf>,
    /// The instruction, e.g. "open the laptop with both hands".
    #[arg(long)]
    text: String,
    /// Which hands take part. Without it, the hands the text names ("with the left hand", "with
    /// both hands"), or both when it names none; a --hands that disagrees with the text wins,
    /// with a warning.
    #[arg(long, value_enum)]
    hands: Option<HandsChoice>,
    /// Frames to generate; the model generates exactly its config's N (64 for duethoi-small).
    #[arg(long)]
    frames: Option<usize>,
    /// Seed of the first sample (0 to 2^64 − 1); sample i uses seed + i.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Reverse-diffusion sampler: DDIM (fast) or DDPM over all T steps (the paper's setting).
    #[arg(long, value_enum, default_value_t = SamplerChoice::Ddim)]
    sampler: SamplerChoice,
    /// DDIM steps (default 50, at most the model's T). DDPM always runs all T steps of the
    /// model's schedule (1000 for duethoi-small); --steps T is accepted with it, any other number
    /// refused.
    #[arg(long)]
    steps: Option<usize>,
    /// Classifier-free guidance scale in [0, 100] (1 = conditional branch only).
    #[arg(long, default_value_t = duethoi::pipeline::DEFAULT_GUIDANCE, allow_negative_numbers = true)]
    guidance: f32,
    /// Initial articulation γ_1, inside the joint range: radians for a hinge and metres for a
    /// slide, whatever units the object's spec was written in.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    articulation: f32,
    /// Decode a sample of ArtPlanner's prior instead of its mean.
    #[arg(long)]
    stochastic_art: bool,
    /// Write the model's own output: skip the contact fit that follows ProxiRefine
    /// (docs/pipeline.md, step 11).
    #[arg(long)]
    no_contact_fit: bool,
    /// Where the canonical scene's origin goes in the world, metres: X,Y,Z.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', allow_negative_numbers = true)]
    place: Option<Vec<f32>>,
    /// Turn of the placed scene about +Y, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    yaw: f32,
    /// Samples to generate (1 to 10000); with more than one, outputs are numbered (`out_0.glb`,
    /// `out_1.glb`, …). All of them are written, or none: each goes to a hidden partial file as
    /// it is done, and all are renamed into place at the end.
    #[arg(long, default_value_t = 1)]
    samples: usize,
    #[command(flatten)]
    run: ModelArgs,
    /// The hand rig, `duethoi.hand/1` (default: hand/duethoi_right.safetensors in the weights folder).
    #[arg(long, value_name = "FILE")]
    hand_rig: Option<PathBuf>,
    /// Output: `.glb` (object and hands, animated) or `.json` (duethoi.motion/1).
    #[arg(short, long)]
    out: PathBuf,
}

/// `duethoi batch`'s options.
#[derive(clap::Args)]
struct BatchArgs {
    /// The jobs file: one JSON object per line (docs/formats.md, "Batch jobs"); object files in it
    /// are relative to its folder.
    jobs: PathBuf,
    /// The folder the outputs (`ID.glb` or `ID.json`) and manifests go to; created if missing.
    #[arg(long)]
    out: PathBuf,
    /// This run's part of the jobs, I/N (0 ≤ I < N): job k (0-based, in file order) is in part
    /// k mod N. Default: SLURM_ARRAY_TASK_ID (of SLURM_ARRAY_TASK_COUNT for an array numbered 0 to
    /// N − 1, else of --shards), or Kubernetes' JOB_COMPLETION_INDEX of --shards; else all jobs.
    #[arg(long, value_name = "I/N", conflicts_with = "shards")]
    shard: Option<duethoi::batch::Shard>,
    /// How many parts there are, with the part's index from the scheduler's environment.
    #[arg(long, value_name = "N")]
    shards: Option<usize>,
    #[command(flatten)]
    run: ModelArgs,
}

/// `--hands`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum HandsChoice {
    Both,
    Left,
    Right,
}

/// `--sampler`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SamplerChoice {
    Ddpm,
    Ddim,
}

/// Which backend runs the models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum BackendChoice {
    /// A hardware GPU if one is found, otherwise the CPU (a software adapter such as lavapipe is
    /// slower than the CPU backend).
    Auto,
    Gpu,
    Cpu,
}

/// Runs `$body` with `$b` bound to the chosen backend (the models are generic over it).
macro_rules! with_backend {
    ($choice:expr, |$b:ident| $body:expr) => {
        match $choice {
            BackendChoice::Cpu => {
                let $b = &CpuBackend::new();
                $body
            }
            BackendChoice::Gpu => {
                let $b = &GpuBackend::headless()?;
                $body
            }
            BackendChoice::Auto => match GpuBackend::headless() {
                Ok(gpu) if !gpu.is_software() => {
                    let $b = &gpu;
                    $body
                }
                _ => {
                    let $b = &CpuBackend::new();
                    $body
                }
            },
        }
    };
}

fn main() -> ExitCode {
    quiet_wayland_probe();
    let cli = Cli::parse();
    if let Err(err) = duethoi::interrupt::install_handler() {
        eprintln!("duethoi: warning: {err}; an interrupted run may leave partial output");
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err @ Error::Interrupted(_)) => {
            eprintln!("duethoi: {err}");
            ExitCode::from(duethoi::interrupt::EXIT_INTERRUPTED)
        }
        Err(err) => {
            eprintln!("duethoi: {err}");
            ExitCode::FAILURE
        }
    }
}

/// Mesa's Vulkan drivers look for a Wayland display while wgpu lists adapters. Without
/// `XDG_RUNTIME_DIR` (a headless machine, CI) libwayland then prints "error: XDG_RUNTIME_DIR is
/// invalid or not set in the environment." on every look, though nothing is wrong. A display name
/// that is an absolute path makes libwayland try that path alone and fail quietly. Only where
/// neither variable is set, so a Wayland session is untouched; called before any thread starts.
fn quiet_wayland_probe() {
    if cfg!(target_os = "linux")
        && std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("WAYLAND_DISPLAY").is_none()
    {
        std::env::set_var("WAYLAND_DISPLAY", "/nonexistent/duethoi-headless");
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Generate(args) => {
            // Everything the arguments alone decide is checked before a backend starts.
            let job = GenerateJob::new(&args)?;
            with_backend!(args.run.backend, |b| generate(b, &job))
        }
        Command::Batch(args) => {
            let (jobs, shard) = batch_jobs(&args)?;
            with_backend!(args.run.backend, |b| batch(b, &args, &jobs, shard))
        }
        Command::Synth(args) => synth(&args),
        Command::Preview(args) => preview(&args),
        Command::Eval(args) => match &args.data {
            Some(data) => {
                let mut reader = duethoi::synth::SequenceReader::open(data)?;
                match args.baseline {
                    Some(BaselineChoice::Retrieval) => {
                        with_backend!(args.run.backend, |b| eval_retrieval(b, &args, data, &mut reader))
                    }
                    None => with_backend!(args.run.backend, |b| eval(b, &args, data, &mut reader)),
                }
            }
            None => eval_files(&args),
        },
        Command::ExportSequence { data, id, out, hand_rig } => export_sequence(&data, id, &out, hand_rig),
        Command::View(args) => view(&args),
        Command::Info { file } => print_stdout(&WeightFile::open(&file)?.describe()),
        Command::Embed { text, backend, weights } => {
            let dir = weights.unwrap_or_else(duethoi::weights::default_dir).join("text");
            with_backend!(backend, |b| embed(b, &dir, &text))
        }
        Command::RenderObjects { open, out } => render_objects(open, &out),
        Command::ExportHand { side, pose, pose_file, betas, rig, out } => {
            export_hand(side, &pose, pose_file.as_deref(), &betas, rig, &out)
        }
        Command::ExportObject { object, articulation, out } => export_object(&object, articulation, &out),
        Command::Objects { objects, json, write, articulation } => {
            let objects = resolve_objects(&objects)?;
            if let Some(folder) = write {
                // Checked for every object first, so that a bad value writes nothing.
                objects.iter().try_for_each(|o| check_articulation(o, articulation))?;
                std::fs::create_dir_all(&folder)
                    .map_err(|source| Error::Io { path: folder.clone(), source })?;
                for object in &objects {
                    let spec = object.save(&folder, articulation)?;
                    eprintln!("wrote {}", spec.display());
                }
            }
            let rows: Vec<ObjectSummary> = objects.iter().map(ObjectSummary::of).collect();
            if json {
                let mut text = serde_json::to_string_pretty(&rows)
                    .map_err(|e| Error::Io { path: PathBuf::from("<stdout>"), source: e.into() })?;
                text.push('\n');
                print_stdout(&text)
            } else {
                print_stdout(&summary_table(&rows))
            }
        }
        Command::HandRig { out, picture } => {
            let rig = hand::procedural::procedural_right_rig()?;
            rig.save(&out)?;
            if let Some(picture) = picture {
                hand::procedural::rig_contact_sheet(&hand::HandModel::new(rig))?.write_png(&picture)?;
            }
            Ok(())
        }
    }
}

fn synth(args: &SynthArgs) -> Result<()> {
    let weights = args.weights.clone().unwrap_or_else(duethoi::weights::default_dir);
    let rig_path = args.rig.clone().unwrap_or_else(|| weights.join(duethoi::pipeline::DEFAULT_HAND_RIG));
    let model = hand::HandModel::load(&rig_path)?;
    let started = std::time::Instant::now();
    if let Some(dir) = &args.report {
        let mut progress = CountProgress::new("measuring");
        let report = duethoi::synth::report(dir, &model, &mut |done, total| progress.update(done, total));
        progress.finish();
        let report = report?;
        let sheet = args.sheet.clone().unwrap_or_else(|| dir.join("contact_sheet.png"));
        report.sheet.write_png(&sheet)?;
        let mut text = report.table();
        let mut list = |what: String, path: &std::path::Path, rows: &[(usize, String)]| {
            text.push_str(&format!("\n{what}: {} (rows, top to bottom):\n", path.display()));
            for (id, instruction) in rows {
                text.push_str(&format!("  #{id}: {instruction}\n"));
            }
        };
        list("contact sheet".to_owned(), &sheet, &report.sheet_sequences);
        for m in &report.mode_sheets {
            let path = duethoi::synth::report::mode_sheet_path(&sheet, &m.mode);
            m.image.write_png(&path)?;
            list(format!("contact sheet of {}", m.mode), &path, &m.sequences);
        }
        text.push_str(&format!("measured in {:.1} s\n", started.elapsed().as_secs_f32()));
        return print_stdout(&text);
    }
    let out = args.out.clone().expect("clap requires --out without --report");
    let modes = args
        .modes
        .iter()
        .map(|m| {
            duethoi::synth::Mode::from_name(m).ok_or_else(|| Error::InvalidArgument {
                what: "--modes",
                message: format!(
                    "unknown mode '{m}'; the modes are {}",
                    duethoi::synth::Mode::ALL.map(|m| m.name()).join(", ")
                ),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let options = duethoi::synth::SynthOptions {
        out,
        sequences: args.sequences,
        seed: args.seed,
        objects: args.objects.clone(),
        modes,
        frames: args.frames,
        fps: args.fps,
        points: args.points,
        shard_size: args.shard_size,
        val_fraction: args.val,
        test_fraction: args.test,
    };
    let cpu = CpuBackend::new();
    let encoder = MiniLm::load_dir(&cpu, &weights.join(duethoi::pipeline::TEXT_ENCODER_DIR))?;
    let embed = |texts: &[&str]| -> Result<Vec<Vec<f32>>> {
        let e = encoder.embed(&cpu, texts)?;
        let dim = e.shape()[1];
        Ok(e.data().chunks_exact(dim).map(<[f32]>::to_vec).collect())
    };
    let rig_name = model.right().parts().name.clone();
    let mut progress: Option<CountProgress> = None;
    let summary = duethoi::synth::synthesize(
        &options,
        &model,
        &rig_name,
        &embed,
        &mut |stage, done, total| match stage {
            "sequences" => {
                progress.get_or_insert_with(|| CountProgress::new("sequences")).update(done, total)
            }
            other => eprintln!("{other}..."),
        },
    );
    if let Some(p) = &progress {
        p.finish();
    }
    let summary = summary?;
    let index = &summary.index;
    let mut text = format!(
        "wrote {} sequences ({} train, {} val, {} test) in {} shards to {} in {:.1} s; {} distinct instructions\n",
        index.sequences.len(),
        index.splits["train"],
        index.splits["val"],
        index.splits["test"],
        index.shards.len(),
        options.out.display(),
        started.elapsed().as_secs_f32(),
        summary.unique_texts
    );
    for (object, mode, why) in &summary.unsupported {
        text.push_str(&format!("note: {} on '{object}' has no sequence: {why}\n", mode.name()));
    }
    for (object, verbs) in &summary.skipped_verbs {
        let verbs: Vec<String> = verbs.iter().map(|v| format!("'{v}'")).collect();
        text.push_str(&format!(
            "note: '{object}': skipped the verbs {} (no motion the generator can show)\n",
            verbs.join(", ")
        ));
    }
    print_stdout(&text)
}

impl EvalArgs {
    fn split(&self) -> duethoi::synth::Split {
        match self.split {
            SplitChoice::Train => duethoi::synth::Split::Train,
            SplitChoice::Val => duethoi::synth::Split::Val,
            SplitChoice::Test => duethoi::synth::Split::Test,
        }
    }

    /// NN-Rel's reference: --train, else `default` where it is a dataset.
    fn train(&self, default: Option<&std::path::Path>) -> Result<Option<duethoi::synth::SequenceReader>> {
        let dir = self.train.as_deref().or(default.filter(|d| d.join("index.json").is_file()));
        dir.map(duethoi::synth::SequenceReader::open).transpose()
    }
}

/// Progress of an evaluation on stderr, with the time left.
fn eval_progress() -> impl FnMut(usize, usize) {
    let started = std::time::Instant::now();
    move |done, total| {
        let secs = started.elapsed().as_secs_f32();
        eprintln!(
            "duethoi: prompt {done}/{total} ({secs:.0} s, ETA {:.0} s)",
            secs / done as f32 * (total - done) as f32
        );
    }
}

/// Prints an evaluation's rows (the paper's metrics of the generated motion and of the ground
/// truth, then the checks per row) under `heading`, and writes them with every prompt to --json.
fn eval_report(
    args: &EvalArgs,
    heading: String,
    setup: serde_json::Value,
    results: &[duethoi::metrics::eval::PromptResult],
) -> Result<()> {
    use duethoi::metrics::{checks_table, paper::paper_table};
    let rows = duethoi::metrics::eval::report_rows(results)?;
    let table = |truth: bool| {
        let named: Vec<_> = rows
            .iter()
            .map(|r| (r.name.clone(), if truth { r.truth_metrics.clone() } else { r.metrics.clone() }))
            .collect();
        paper_table(&named)
    };
    let mut text = format!(
        "{heading}

generated
{}
ground truth
{}",
        table(false),
        table(true)
    );
    for r in &rows {
        text += &format!(
            "
{} ({} prompts)
{}",
            r.name,
            r.prompts,
            checks_table(&r.checks, &r.truth_checks)
        );
    }
    print_stdout(&text)?;
    if let Some(path) = &args.json {
        let json_error = |e: serde_json::Error| Error::Io { path: path.clone(), source: e.into() };
        let mut report = setup;
        report["rows"] = serde_json::to_value(&rows).map_err(json_error)?;
        report["prompts"] = serde_json::to_value(results).map_err(json_error)?;
        let text = serde_json::to_string_pretty(&report).map_err(json_error)?;
        duethoi::export::write_atomically(path, text.as_bytes())?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn eval<B: ModelBackend>(
    b: &B,
    args: &EvalArgs,
    data: &std::path::Path,
    reader: &mut duethoi::synth::SequenceReader,
) -> Result<()> {
    use duethoi::metrics::eval::{evaluate, EvalOptions};
    let files = args.run.files();
    eprintln!("duethoi: loading {} on {}", files.model.display(), b.name());
    let model = Model::load(b, &files)?;
    let (sampler, ddpm_steps) = sampler_of(args.sampler, args.steps);
    check_ddpm_steps(ddpm_steps, model.config().diffusion.steps)?;
    limits::check("--samples", args.samples, limits::MAX_SAMPLES, "MAX_SAMPLES")?;
    let split = args.split();
    let options = EvalOptions {
        split,
        limit: args.limit,
        sampler,
        guidance: args.guidance,
        seed: args.seed,
        samples: args.samples,
        batch: args.batch,
        contact_fit: !args.no_contact_fit,
    };
    let train = args.train(Some(data))?;
    let results = evaluate(b, &model, reader, train, &options, &mut eval_progress())?;
    let heading = format!(
        "{} prompts of the {} split of {}, {:?}, guidance {}, seed {}, {} sample(s) per prompt{}",
        results.len(),
        split.name(),
        data.display(),
        sampler,
        args.guidance,
        args.seed,
        args.samples,
        if args.no_contact_fit { ", without the contact fit" } else { "" }
    );
    let setup = serde_json::json!({
        "data": data, "split": split.name(), "sampler": format!("{sampler:?}"),
        "guidance": args.guidance, "seed": args.seed, "samples": args.samples,
        "contact_fit": !args.no_contact_fit, "model": files.model,
    });
    eval_report(args, heading, setup, &results)?;
    if let Some(folder) = &args.sheets_dir {
        std::fs::create_dir_all(folder).map_err(|source| Error::Io { path: folder.clone(), source })?;
        for r in results.iter().take(args.sheets) {
            let motion = r.motion.as_ref().expect("evaluate keeps the motions");
            let entry = reader
                .index()
                .sequences
                .iter()
                .find(|s| s.id == r.info.id)
                .expect("evaluated from the index")
                .clone();
            let object = reader.object(&entry)?;
            let sheet =
                duethoi::render::motion_sheet(motion, &object, model.hand_model(), &Default::default())?;
            let path = folder.join(format!("{:05}_{}_{}.png", r.info.id, r.info.object, r.info.mode));
            sheet.write_png(&path)?;
        }
        eprintln!("wrote {} sheets into {}", results.len().min(args.sheets), folder.display());
    }
    Ok(())
}

/// `duethoi eval DATA --baseline retrieval`: the nearest training sequence by text embedding
/// for every prompt, measured like generated motion.
fn eval_retrieval<B: ModelBackend>(
    b: &B,
    args: &EvalArgs,
    data: &std::path::Path,
    reader: &mut duethoi::synth::SequenceReader,
) -> Result<()> {
    use duethoi::metrics::eval::evaluate_retrieval;
    let files = args.run.files();
    let text = MiniLm::load_dir(b, &files.text_dir)?;
    let hands = hand::HandModel::load(&files.hand_rig)?;
    let train_dir = args.train.as_deref().unwrap_or(data);
    let train = duethoi::synth::SequenceReader::open(train_dir)?;
    let split = args.split();
    let mut embed = |texts: &[&str]| -> Result<Vec<Vec<f32>>> {
        let e = text.embed(b, texts)?;
        let dim = e.shape()[1];
        Ok(e.data().chunks(dim).map(<[f32]>::to_vec).collect())
    };
    let (results, retrieved, skipped) =
        evaluate_retrieval(&hands, reader, train, &mut embed, split, args.limit, &mut eval_progress())?;
    for (id, why) in &skipped {
        eprintln!("duethoi: prompt {id} has no retrieval: {why}");
    }
    if results.is_empty() {
        return Err(Error::InvalidArgument {
            what: "eval",
            message: "no prompt has a training sequence of its object and hands to retrieve".into(),
        });
    }
    let heading = format!(
        "retrieval baseline: {} prompts of the {} split of {} ({} without a training sequence of their object and hands), from the train split of {}",
        results.len(),
        split.name(),
        data.display(),
        skipped.len(),
        train_dir.display()
    );
    let setup = serde_json::json!({
        "data": data, "split": split.name(), "baseline": "retrieval", "train": train_dir,
        "retrieved": retrieved,
        "skipped": skipped.iter().map(|(id, why)| serde_json::json!({"id": id, "why": why})).collect::<Vec<_>>(),
    });
    eval_report(args, heading, setup, &results)
}

/// `duethoi eval --pred DIR --gt DIR`: motions made elsewhere against their ground truth.
fn eval_files(args: &EvalArgs) -> Result<()> {
    use duethoi::metrics::eval::{evaluate_files, MotionFolder};
    let (Some(pred), Some(gt)) = (&args.pred, &args.gt) else {
        return Err(Error::InvalidArgument {
            what: "eval",
            message: "give a dataset, or --pred DIR with --gt DIR".into(),
        });
    };
    if args.sheets_dir.is_some() {
        return Err(Error::InvalidArgument {
            what: "--sheets",
            message: "draws the motion a model generates; with --pred, use duethoi preview".into(),
        });
    }
    let hands = hand::HandModel::load(&args.run.files().hand_rig)?;
    let object = args.object_file.as_deref().map(ArticulatedObject::load).transpose()?;
    let split = args.split();
    let mut predicted = MotionFolder::open(pred, split)?;
    let mut truth = MotionFolder::open(gt, split)?;
    let train = args.train(Some(gt))?;
    eprintln!("duethoi: measuring {} against {}", pred.display(), gt.display());
    let results = evaluate_files(
        &mut predicted,
        &mut truth,
        train,
        &hands,
        object.as_ref(),
        args.limit,
        &mut eval_progress(),
    )?;
    let heading = format!("{} prompts of {} against {}", results.len(), pred.display(), gt.display());
    let setup = serde_json::json!({ "pred": pred, "gt": gt, "split": split.name(), "train": args.train });
    eval_report(args, heading, setup, &results)
}

fn preview(args: &PreviewArgs) -> Result<()> {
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
            duethoi::export::write_atomically(path, &bytes)?;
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
    let model = hand_model(args.hand_rig.clone(), args.weights.clone())?;
    let source = duethoi::render::MotionFrames::new(&motion, &object, &model)?;
    let title = format!("{}  ({})", motion.text, motion.object.name);
    duethoi::render::sheet(&source, &title, &options)?.write_png(&args.out)?;
    eprintln!("wrote {}", args.out.display());
    write_animation(&source)
}

/// The object of `motion` (read from `path`): the built-in of its name, or the user spec
/// `object_file` (required for a user object).
fn motion_object(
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

/// The hand model of `--hand-rig`, or the shipped rig in the weights folder (`weights`, else the
/// default one).
fn hand_model(rig: Option<PathBuf>, weights: Option<PathBuf>) -> Result<hand::HandModel> {
    let weights = weights.unwrap_or_else(duethoi::weights::default_dir);
    hand::HandModel::load(rig.unwrap_or_else(|| weights.join(duethoi::pipeline::DEFAULT_HAND_RIG)))
}

fn export_sequence(
    data: &std::path::Path,
    id: usize,
    out: &std::path::Path,
    rig: Option<PathBuf>,
) -> Result<()> {
    let format = motion_format("--out", out)?;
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
    let hands = hand_model(rig, None)?;
    let bytes = match format {
        MotionFormat::Glb => duethoi::export::motion_glb(&motion, &object, &hands)?,
        MotionFormat::Json => {
            motion.fill_joints(&hands)?;
            motion.to_json().into_bytes()
        }
    };
    duethoi::export::write_atomically(out, &bytes)?;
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

fn view(args: &ViewArgs) -> Result<()> {
    let (glb, json) = match motion_format("MOTION", &args.motion)? {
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
            let hands = hand_model(args.hand_rig.clone(), None)?;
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

fn embed<B: Backend>(b: &B, dir: &std::path::Path, text: &str) -> Result<()> {
    let encoder = MiniLm::load_dir(b, dir)?;
    let ids = encoder.token_ids(text)?;
    let embedding = encoder.embed(b, &[text])?;
    let json = serde_json::json!({"ids": ids, "embedding": embedding.data()});
    print_stdout(&format!("{json}\n"))
}

/// A `generate` run, its arguments checked: the requests, the object, the files and outputs.
struct GenerateJob {
    format: MotionFormat,
    outputs: Vec<PathBuf>,
    /// `--steps` given with DDPM: checked against the model's T once it is loaded.
    ddpm_steps: Option<usize>,
    object: Arc<ArticulatedObject>,
    requests: Vec<Request>,
    files: ModelFiles,
}

/// The motion format a path names by its extension: `.glb` or `.json`; `what` names the argument.
fn motion_format(what: &'static str, path: &std::path::Path) -> Result<MotionFormat> {
    MotionFormat::of_path(what, path)
}

impl GenerateJob {
    fn new(args: &GenerateArgs) -> Result<Self> {
        let invalid = |what: &'static str, message: String| Error::InvalidArgument { what, message };
        let format = motion_format("--out", &args.out)?;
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
        Ok(Self { format, outputs, ddpm_steps, object, requests, files })
    }
}

fn generate<B: ModelBackend>(b: &B, job: &GenerateJob) -> Result<()> {
    let (files, object, requests) = (&job.files, &job.object, &job.requests);
    eprintln!("duethoi: loading {} on {}", files.model.display(), b.name());
    let model = Model::load(b, files)?;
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
    let mut outputs = duethoi::export::PartialOutputs::new(&job.outputs)?;
    let written = model.generate_each(b, requests, &mut |p| progress.report(p), &mut |i, motion| {
        outputs.write(i, &job.format.encode(&motion, object, &model)?)
    });
    // All samples or none: the partial files are renamed into place only once every one is done.
    written.and_then(|()| outputs.commit())?;
    for path in &job.outputs {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The sampler `--sampler` and `--steps` ask for, and the step count DDPM was given (checked
/// against the model's schedule by [`check_ddpm_steps`] once it is loaded).
fn sampler_of(choice: SamplerChoice, steps: Option<usize>) -> (Sampler, Option<usize>) {
    let name = match choice {
        SamplerChoice::Ddpm => SamplerName::Ddpm,
        SamplerChoice::Ddim => SamplerName::Ddim,
    };
    duethoi::batch::sampler_of(name, steps)
}

/// The jobs of `duethoi batch` and the shard to run, checked before a backend starts.
fn batch_jobs(args: &BatchArgs) -> Result<(Vec<duethoi::batch::Job>, duethoi::batch::Shard)> {
    use duethoi::batch::{parse_jobs, Shard};
    let text = std::fs::read_to_string(&args.jobs)
        .map_err(|source| Error::Io { path: args.jobs.clone(), source })?;
    let jobs = parse_jobs(&args.jobs.display().to_string(), &text)?;
    let shard = match args.shard {
        Some(shard) => shard,
        None => Shard::from_env(args.shards, |name| std::env::var(name).ok())?.unwrap_or_default(),
    };
    Ok((jobs, shard))
}

fn batch<B: ModelBackend>(
    b: &B,
    args: &BatchArgs,
    jobs: &[duethoi::batch::Job],
    shard: duethoi::batch::Shard,
) -> Result<()> {
    let files = args.run.files();
    eprintln!("duethoi: loading {} on {}", files.model.display(), b.name());
    let model = Model::load(b, &files)?;
    let base = args.jobs.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let mut progress: Option<CountProgress> = None;
    let result = duethoi::batch::run(
        &model,
        b,
        jobs,
        base,
        &args.out,
        shard,
        &mut |done, total| progress.get_or_insert_with(|| CountProgress::new("jobs")).update(done, total),
        &mut |w| eprintln!("duethoi: warning: {w}"),
    );
    if let Some(p) = &progress {
        p.finish();
    }
    let s = result?;
    let rate = if s.seconds > 0.0 { s.generated as f64 / s.seconds } else { 0.0 };
    eprintln!(
        "batch shard {shard}: {} of the file's {} jobs; {} already done, {} generated in {:.1} s ({rate:.2} sequences/s); outputs and {} in {}",
        s.in_shard,
        s.jobs,
        s.already_done,
        s.generated,
        s.seconds,
        shard.manifest_name(),
        args.out.display()
    );
    Ok(())
}

/// DDPM runs every one of the model's `steps`; `--steps` with it must say that number.
fn check_ddpm_steps(asked: Option<usize>, steps: usize) -> Result<()> {
    duethoi::batch::check_ddpm_steps("--steps", asked, steps)
}

/// `out` itself for one sample; `stem_0.ext`, `stem_1.ext`, … for several.
fn output_paths(out: &std::path::Path, samples: usize) -> Vec<PathBuf> {
    if samples == 1 {
        return vec![out.to_path_buf()];
    }
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = out.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default();
    (0..samples).map(|i| out.with_file_name(format!("{stem}_{i}.{ext}"))).collect()
}

/// Progress on stderr: one line per stage, and the denoising steps in tenths.
#[derive(Default)]
struct ProgressLine {
    last: Option<(usize, Stage)>,
}

impl ProgressLine {
    fn report(&mut self, p: Progress) {
        let what = match p.stage {
            Stage::Conditioning => "conditioning (text, contact map, articulation plan)".to_string(),
            Stage::Denoising { step, steps } => {
                let tenth = |s: usize| s * 10 / steps;
                let previous = match self.last {
                    Some((r, Stage::Denoising { step: s, .. })) if r == p.request => Some(tenth(s)),
                    _ => None,
                };
                if previous == Some(tenth(step)) && step != steps {
                    return;
                }
                format!("denoising step {step}/{steps}")
            }
            Stage::Refining => "decoding hands, proximity cues, refinement, contact fit".to_string(),
            Stage::Done => "done".to_string(),
        };
        self.last = Some((p.request, p.stage));
        eprintln!("duethoi: sample {}/{}: {what}", p.request + 1, p.requests);
    }
}

/// Progress of a count of sequences on stderr, with the rate and the time left: a bar when
/// stderr is a terminal; otherwise (CI, a log) a plain line ([`count_line`]) every 5 % of the
/// total or 10 s, and at the end. The rate counts from when the progress is made.
struct CountProgress {
    what: &'static str,
    started: std::time::Instant,
    bar: Option<indicatif::ProgressBar>,
    schedule: LineSchedule,
}

impl CountProgress {
    /// `what` names the count: `sequences 1200/20000 (6 %), …`.
    fn new(what: &'static str) -> Self {
        use std::io::IsTerminal;
        let bar = io::stderr().is_terminal().then(|| {
            let style = indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:32}] {pos}/{len} ({percent} %), {rate}, ETA {left}",
            )
            .expect("a valid template")
            .progress_chars("=> ")
            .with_key("rate", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.1} seq/s", s.per_sec());
            })
            .with_key("left", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let left = if s.pos() == 0 { "-".to_owned() } else { short_duration(s.eta().as_secs_f64()) };
                let _ = w.write_str(&left);
            });
            let bar = indicatif::ProgressBar::new(0).with_style(style).with_prefix(what);
            bar.enable_steady_tick(std::time::Duration::from_millis(500));
            bar
        });
        Self { what, started: std::time::Instant::now(), bar, schedule: LineSchedule::default() }
    }

    fn update(&mut self, done: usize, total: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        } else if self.schedule.due(done, total, std::time::Instant::now()) {
            eprintln!("{}", count_line(self.what, done, total, self.started.elapsed()));
        }
    }

    /// Leaves the bar drawn as it stands (in full once all is done, short of it after an
    /// error), its line ended.
    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.abandon();
        }
    }
}

/// When a plain progress line is due: at the first count past 0, at each further 5 % of the total,
/// after 10 s without a line, and at the total; never twice for one count.
#[derive(Default)]
struct LineSchedule {
    last: Option<(usize, std::time::Instant)>,
}

impl LineSchedule {
    fn due(&mut self, done: usize, total: usize, now: std::time::Instant) -> bool {
        let step = |n: usize| n * 20 / total.max(1);
        let due = match self.last {
            _ if done == 0 => false,
            None => true,
            Some((last, _)) if last == done => false,
            Some((last, at)) => {
                done >= total || step(done) > step(last) || now.duration_since(at).as_secs_f32() >= 10.0
            }
        };
        if due {
            self.last = Some((done, now));
        }
        due
    }
}

/// `sequences 1200/20000 (6 %), 14.2 seq/s, ETA 19m 42s`: `done` of `total` after `elapsed`.
fn count_line(what: &str, done: usize, total: usize, elapsed: std::time::Duration) -> String {
    let rate = done as f64 / elapsed.as_secs_f64();
    let eta = if done >= total {
        short_duration(0.0)
    } else if rate.is_finite() && rate > 0.0 {
        short_duration((total - done) as f64 / rate)
    } else {
        "-".to_owned()
    };
    let rate = if rate.is_finite() { rate } else { 0.0 };
    let percent = done * 100 / total.max(1);
    format!("{what} {done}/{total} ({percent} %), {rate:.1} seq/s, ETA {eta}")
}

/// `42s`, `19m 42s`, `2h 05m`: a duration in seconds, to the second under an hour.
fn short_duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m {:02}s", s / 60, s % 60),
        _ => format!("{}h {:02}m", s / 3600, s % 3600 / 60),
    }
}

/// The output format an export path asks for, by extension.
#[derive(Clone, Copy, PartialEq, Eq)]
enum MeshFormat {
    Glb,
    Obj,
}

fn mesh_format(path: &std::path::Path) -> Result<MeshFormat> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("glb") => Ok(MeshFormat::Glb),
        Some("obj") => Ok(MeshFormat::Obj),
        _ => Err(Error::InvalidArgument {
            what: "--out",
            message: format!("{}: the file must end in .glb or .obj", path.display()),
        }),
    }
}

fn export_hand(
    side: SideChoice,
    pose: &str,
    pose_file: Option<&std::path::Path>,
    betas: &[f32],
    rig: Option<PathBuf>,
    out: &std::path::Path,
) -> Result<()> {
    use duethoi::hand::procedural::RigPose;
    use duethoi::hand::{HandModel, HandPose, Side, NUM_BETAS};
    let format = mesh_format(out)?;
    if betas.len() > NUM_BETAS || betas.iter().any(|b| !b.is_finite()) {
        return Err(Error::InvalidArgument {
            what: "--betas",
            message: format!("at most {NUM_BETAS} finite numbers, got {betas:?}"),
        });
    }
    let mut shape = [0.0f32; NUM_BETAS];
    shape[..betas.len()].copy_from_slice(betas);
    let hand_pose = match pose_file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
            let triples: Vec<[f32; 3]> = serde_json::from_str(&text).map_err(|e| Error::InvalidArgument {
                what: "--pose-file",
                message: format!(
                    "{}: expected a JSON array of 16 [x, y, z] axis-angle triples: {e}",
                    path.display()
                ),
            })?;
            let triples: [[f32; 3]; 16] =
                triples.try_into().map_err(|t: Vec<[f32; 3]>| Error::InvalidArgument {
                    what: "--pose-file",
                    message: format!("{}: {} rotations, the hand has 16 joints", path.display(), t.len()),
                })?;
            HandPose::from_axis_angle(&triples.map(glam::Vec3::from))?
        }
        None => RigPose::ALL
            .iter()
            .find(|p| p.name() == pose)
            .ok_or_else(|| Error::InvalidArgument {
                what: "--pose",
                message: format!("unknown pose {pose:?}; one of {:?}", RigPose::ALL.map(|p| p.name())),
            })?
            .hand_pose(),
    };
    let rig_path =
        rig.unwrap_or_else(|| duethoi::weights::default_dir().join("hand/duethoi_right.safetensors"));
    let model = HandModel::load(&rig_path)?;
    let side = if side == SideChoice::Left { Side::Left } else { Side::Right };
    let hand_rig = model.rig(side);
    match format {
        MeshFormat::Glb => {
            let mut scene = duethoi::export::GlbScene::default();
            let hand = duethoi::export::HandExport {
                name: if side == Side::Left { "left_hand" } else { "right_hand" },
                rig: hand_rig,
                betas: shape,
                poses: &[hand_pose],
                wrists_m: &[glam::Vec3::ZERO],
                color: [0.9, 0.72, 0.62, 1.0],
            };
            duethoi::export::add_hand(&mut scene, &hand, 20.0)?;
            duethoi::export::write_atomically(out, &scene.to_glb()?)?;
        }
        MeshFormat::Obj => {
            let posed = hand_rig.forward(&shape, &hand_pose, glam::Vec3::ZERO)?;
            let mesh =
                duethoi::geometry::TriMesh { positions: posed.vertices_m, faces: hand_rig.faces().to_vec() };
            duethoi::geometry::obj::write_obj(
                out,
                &mesh,
                &format!("duethoi {} hand, pose {pose}", side.name()),
            )?;
        }
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// `--articulation` must lie inside the object's joint range.
fn check_articulation(object: &ArticulatedObject, articulation: f32) -> Result<()> {
    let range = object.joint_range();
    if range.contains(articulation) {
        return Ok(());
    }
    Err(Error::InvalidArgument {
        what: "--articulation",
        message: format!(
            "{articulation} lies outside the joint range [{}, {}] of '{}'",
            range.min,
            range.max,
            object.name()
        ),
    })
}

fn export_object(name: &str, articulation: f32, out: &std::path::Path) -> Result<()> {
    let format = mesh_format(out)?;
    let object = resolve_objects(&[name.to_string()])?.remove(0);
    check_articulation(&object, articulation)?;
    let state = object.canonical_state(articulation);
    match format {
        MeshFormat::Glb => {
            let mut scene = duethoi::export::GlbScene::default();
            duethoi::export::add_object(&mut scene, &object, &[state], 20.0)?;
            duethoi::export::write_atomically(out, &scene.to_glb()?)?;
        }
        MeshFormat::Obj => {
            let posed = object.posed_meshes(&state);
            let mesh = posed.iter().skip(1).fold(posed[0].1.clone(), |m, (_, p)| m.merged(p));
            let comment = format!("duethoi object '{}' at articulation {articulation}", object.name());
            duethoi::geometry::obj::write_obj(out, &mesh, &comment)?;
        }
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn render_objects(open: f32, out: &std::path::Path) -> Result<()> {
    use duethoi::render::{contact_sheet, render, Camera, RenderMesh};
    if !(0.0..=1.0).contains(&open) {
        return Err(Error::InvalidArgument {
            what: "--open",
            message: format!("{open} is not a fraction in [0, 1]"),
        });
    }
    let tiles = library::library()?
        .iter()
        .map(|object| {
            let range = object.joint_range();
            let state = object.canonical_state(range.min + range.span() * open);
            let posed = object.posed_meshes(&state);
            let colors = [duethoi::export::BASE_COLOR, duethoi::export::MOVING_COLOR];
            let meshes: Vec<RenderMesh> = posed
                .iter()
                .zip(colors)
                .map(|((_, mesh), c)| RenderMesh { mesh, color: [c[0], c[1], c[2]] })
                .collect();
            let (lo, hi) = posed.iter().map(|(_, m)| m.bounds()).fold(
                (glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), (a, b)| (lo.min(a), hi.max(b)),
            );
            let camera = Camera::framing(lo, hi, 35f32.to_radians(), 25f32.to_radians());
            (render(&meshes, &camera, 240, 200), object.name().replace('_', " "))
        })
        .collect::<Vec<_>>();
    contact_sheet(&tiles, 5)?.write_png(out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// The objects named on the command line (built-in names, or spec paths: `library::builtin_or_spec`),
/// or the whole library when none are.
fn resolve_objects(names: &[String]) -> Result<Vec<ArticulatedObject>> {
    if names.is_empty() {
        return library::library();
    }
    names.iter().map(|name| library::builtin_or_spec(name).map(|(object, _)| object)).collect()
}

/// Writes to stdout without `print!`'s panic when the reader has gone (`duethoi info f | head`).
fn print_stdout(text: &str) -> Result<()> {
    io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .map_err(|source| Error::Io { path: PathBuf::from("<stdout>"), source })
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        super::Cli::command().debug_assert();
    }

    /// `duethoi generate` with `extra` after a minimal valid command line.
    fn generate_args(extra: &[&str]) -> std::result::Result<super::Cli, clap::Error> {
        let base = ["duethoi", "generate", "--object", "laptop", "--text", "open it", "-o", "m.json"];
        clap::Parser::try_parse_from(base.iter().chain(extra))
    }

    #[test]
    fn a_negative_guidance_reaches_the_value_check() {
        let super::Command::Generate(args) = generate_args(&["--guidance", "-1"]).unwrap().command else {
            panic!("generate")
        };
        assert_eq!(args.guidance, -1.0, "refused later, by the request's guidance check");
    }

    #[test]
    fn ddpm_takes_steps_equal_to_the_schedule() {
        let super::Command::Generate(args) =
            generate_args(&["--sampler", "ddpm", "--steps", "1000"]).unwrap().command
        else {
            panic!("generate")
        };
        let job = super::GenerateJob::new(&args).unwrap();
        assert_eq!(job.ddpm_steps, Some(1000));
        assert!(super::check_ddpm_steps(job.ddpm_steps, 1000).is_ok());
        let err = super::check_ddpm_steps(Some(50), 1000).unwrap_err().to_string();
        assert!(err.contains("DDPM runs all 1000 steps"), "{err}");
    }

    #[test]
    fn a_plain_progress_line_gives_the_count_rate_and_time_left() {
        use std::time::Duration;
        let line =
            |done, total, secs| super::count_line("sequences", done, total, Duration::from_secs_f64(secs));
        // 1200 in 84.5 s: 14.2 a second, 18 800 to go in 1324 s.
        assert_eq!(line(1200, 20000, 84.5), "sequences 1200/20000 (6 %), 14.2 seq/s, ETA 22m 04s");
        assert_eq!(line(10, 20, 5.0), "sequences 10/20 (50 %), 2.0 seq/s, ETA 5s");
        assert_eq!(line(1, 20000, 1.0), "sequences 1/20000 (0 %), 1.0 seq/s, ETA 5h 33m");
        assert_eq!(line(20, 20, 4.0), "sequences 20/20 (100 %), 5.0 seq/s, ETA 0s");
        assert_eq!(line(0, 20, 0.0), "sequences 0/20 (0 %), 0.0 seq/s, ETA -");
    }

    #[test]
    fn plain_progress_lines_come_every_five_percent_or_ten_seconds() {
        use std::time::{Duration, Instant};
        let mut schedule = super::LineSchedule::default();
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        assert!(!schedule.due(0, 1000, at(0)), "nothing done yet");
        assert!(schedule.due(1, 1000, at(1)), "the first sequence");
        assert!(!schedule.due(1, 1000, at(1)), "never twice for one count");
        assert!(!schedule.due(49, 1000, at(2)));
        assert!(schedule.due(50, 1000, at(3)), "5 %");
        assert!(!schedule.due(99, 1000, at(12)));
        assert!(schedule.due(100, 1000, at(13)), "10 %");
        assert!(schedule.due(101, 1000, at(23)), "10 s since the last line");
        assert!(!schedule.due(102, 1000, at(24)));
        assert!(schedule.due(1000, 1000, at(25)), "the end");
        assert!(!schedule.due(1000, 1000, at(40)));
    }
}
