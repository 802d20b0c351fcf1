//! `duethoi`'s command line: the subcommands ([`Command`]), the options several share (the model
//! and backend, the sampler) and the dispatch. Each subcommand's module only parses its arguments
//! and calls the library, where the work is done and tested.

use std::io::{self, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use duethoi::batch::SamplerName;
use duethoi::diffusion::Sampler;
use duethoi::object::{library, summary_table, ObjectSummary};
use duethoi::pipeline::ModelFiles;
use duethoi::{hand, CpuBackend, Error, GpuBackend, Result, WeightFile};

mod assets;
mod batch;
mod eval;
mod generate;
mod motion;
mod progress;
mod synth;

use assets::{embed, export_hand, export_object, render_objects, SideChoice};
use batch::{batch, batch_jobs, BatchArgs};
use eval::{eval, eval_files, eval_retrieval, BaselineChoice, EvalArgs};
use generate::{generate, GenerateArgs, GenerateJob};
use motion::{export_sequence, preview, view, PreviewArgs, ViewArgs};
use synth::{synth, SynthArgs};

/// Bimanual hand–object motion from language (DuetHOI).
#[derive(Parser)]
#[command(name = "duethoi", version)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand)]
pub(crate) enum Command {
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

/// Where a model comes from and runs (`generate`, `eval`).
#[derive(clap::Args)]
pub(crate) struct ModelArgs {
    /// Where to run the models.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub(crate) backend: BackendChoice,
    /// The weights folder (default: $DUETHOI_WEIGHTS or the checkout's weights/).
    #[arg(long, value_name = "DIR")]
    pub(crate) weights: Option<PathBuf>,
    /// The whole-model weight file (default: duethoi-small.safetensors in the weights folder).
    #[arg(long, value_name = "FILE")]
    pub(crate) model: Option<PathBuf>,
}

impl ModelArgs {
    /// The model's files: the weights folder's, with `--model` in place of its default file.
    pub(crate) fn files(&self) -> ModelFiles {
        let dir = self.weights.clone().unwrap_or_else(duethoi::weights::default_dir);
        let mut files = ModelFiles::in_dir(&dir);
        if let Some(model) = &self.model {
            files.model = model.clone();
        }
        files
    }
}

/// `--sampler`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum SamplerChoice {
    Ddpm,
    Ddim,
}

/// Which backend runs the models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum BackendChoice {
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

/// Makes this (the main) thread worker 0 of rayon's global pool, which the CPU backend's ops run
/// on (`RAYON_NUM_THREADS` threads in all, this one included). An op called from a thread
/// outside the pool hands its work to the pool and sleeps on a latch until a worker has finished
/// it, a wake-up and a sleep per op; from a worker it splits its work in place. A denoising step
/// calls about a hundred ops.
fn join_the_thread_pool() {
    if let Err(e) = rayon::ThreadPoolBuilder::new().use_current_thread().build_global() {
        eprintln!("duethoi: warning: the thread pool was set up already ({e})");
    }
}

pub fn main() -> ExitCode {
    quiet_wayland_probe();
    let cli = Cli::parse();
    join_the_thread_pool();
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
pub(crate) fn quiet_wayland_probe() {
    if cfg!(target_os = "linux")
        && std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("WAYLAND_DISPLAY").is_none()
    {
        std::env::set_var("WAYLAND_DISPLAY", "/nonexistent/duethoi-headless");
    }
}

pub(crate) fn run(cli: Cli) -> Result<()> {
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
            let objects = library::builtins_or_specs(&objects)?;
            if let Some(folder) = write {
                // Checked for every object first, so that a bad value writes nothing.
                objects.iter().try_for_each(|o| o.check_articulation("--articulation", articulation))?;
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

/// The sampler `--sampler` and `--steps` ask for, and the step count DDPM was given (checked
/// against the model's schedule by [`check_ddpm_steps`] once it is loaded).
pub(crate) fn sampler_of(choice: SamplerChoice, steps: Option<usize>) -> (Sampler, Option<usize>) {
    let name = match choice {
        SamplerChoice::Ddpm => SamplerName::Ddpm,
        SamplerChoice::Ddim => SamplerName::Ddim,
    };
    duethoi::batch::sampler_of(name, steps)
}

/// DDPM runs every one of the model's `steps`; `--steps` with it must say that number.
pub(crate) fn check_ddpm_steps(asked: Option<usize>, steps: usize) -> Result<()> {
    duethoi::batch::check_ddpm_steps("--steps", asked, steps)
}

/// Writes to stdout without `print!`'s panic when the reader has gone (`duethoi info f | head`).
pub(crate) fn print_stdout(text: &str) -> Result<()> {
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
}
