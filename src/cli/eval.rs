//! `duethoi eval`: the paper's metrics on a dataset split's prompts or on motions made elsewhere.

use std::path::PathBuf;

use clap::ValueEnum;
use duethoi::object::ArticulatedObject;
use duethoi::pipeline::{Model, ModelBackend};
use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{hand, limits, Error, Result};

use super::{check_ddpm_steps, print_stdout, sampler_of, ModelArgs, SamplerChoice};

/// `duethoi eval`'s options.
#[derive(clap::Args)]
pub(crate) struct EvalArgs {
    /// The dataset folder (`duethoi synth --out DIR`) whose prompts the model generates.
    #[arg(required_unless_present = "pred", conflicts_with_all = ["pred", "gt"])]
    pub(crate) data: Option<PathBuf>,
    /// Evaluate these motions instead of running a model: a folder of `duethoi.motion/1` files
    /// named `ID.json` or `ID_anything.json` (several per id are samples of one prompt), or a
    /// dataset (its --split sequences).
    #[arg(long, value_name = "DIR", requires = "gt")]
    pub(crate) pred: Option<PathBuf>,
    /// The ground truth of --pred: a dataset, or a folder of motion files named by id.
    #[arg(long, value_name = "DIR", requires = "pred")]
    pub(crate) gt: Option<PathBuf>,
    /// The dataset whose train split is NN-Rel's reference (default: the evaluated dataset,
    /// or --gt where it is a dataset).
    #[arg(long, value_name = "DIR")]
    pub(crate) train: Option<PathBuf>,
    /// The spec of the user object the motion files show (where --gt is not a dataset).
    #[arg(long, value_name = "SPEC")]
    pub(crate) object_file: Option<PathBuf>,
    /// The split whose prompts are generated (or read, where --pred is a dataset).
    #[arg(long, value_enum, default_value_t = SplitChoice::Test)]
    pub(crate) split: SplitChoice,
    /// At most this many prompts (the split's first, in index order).
    #[arg(long)]
    pub(crate) limit: Option<usize>,
    /// Reverse-diffusion sampler.
    #[arg(long, value_enum, default_value_t = SamplerChoice::Ddim)]
    pub(crate) sampler: SamplerChoice,
    /// DDIM steps (default 50).
    #[arg(long)]
    pub(crate) steps: Option<usize>,
    /// Classifier-free guidance scale (1 = conditional branch only).
    #[arg(long, default_value_t = duethoi::pipeline::DEFAULT_GUIDANCE)]
    pub(crate) guidance: f32,
    /// Sample k of the prompt of sequence `id` is generated with seed + id + k·2³² (the first
    /// sample with seed + id).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Samples generated per prompt (SD, the diversity within a prompt, needs two or more).
    #[arg(long, default_value_t = 1, conflicts_with = "pred")]
    pub(crate) samples: usize,
    /// Measure a baseline instead of the model: `retrieval` gives each prompt the training
    /// sequence of its object and hands whose instruction is nearest by text embedding.
    #[arg(long, value_enum, conflicts_with = "pred")]
    pub(crate) baseline: Option<BaselineChoice>,
    /// Measure the model's own output: skip the contact fit that follows ProxiRefine
    /// (docs/pipeline.md, step 11).
    #[arg(long)]
    pub(crate) no_contact_fit: bool,
    /// Prompts generated together in one batch.
    #[arg(long, default_value_t = 8)]
    pub(crate) batch: usize,
    /// Also write every prompt's measures and the checks as JSON here.
    #[arg(long, value_name = "FILE")]
    pub(crate) json: Option<PathBuf>,
    /// Also draw the first N generated motions as contact sheets into --sheets-dir.
    #[arg(long, default_value_t = 0, requires = "sheets_dir")]
    pub(crate) sheets: usize,
    /// The folder for --sheets (created if missing).
    #[arg(long, value_name = "DIR")]
    pub(crate) sheets_dir: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) run: ModelArgs,
}

/// `duethoi eval --baseline`.
#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum BaselineChoice {
    /// The nearest training sequence by text embedding, of the same object and hands.
    Retrieval,
}

/// `--split`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum SplitChoice {
    Train,
    Val,
    Test,
}

impl EvalArgs {
    pub(crate) fn split(&self) -> duethoi::synth::Split {
        match self.split {
            SplitChoice::Train => duethoi::synth::Split::Train,
            SplitChoice::Val => duethoi::synth::Split::Val,
            SplitChoice::Test => duethoi::synth::Split::Test,
        }
    }

    /// NN-Rel's reference: --train, else `default` where it is a dataset.
    pub(crate) fn train(
        &self,
        default: Option<&std::path::Path>,
    ) -> Result<Option<duethoi::synth::SequenceReader>> {
        let dir = self.train.as_deref().or(default.filter(|d| d.join("index.json").is_file()));
        dir.map(duethoi::synth::SequenceReader::open).transpose()
    }
}

/// Progress of an evaluation on stderr, with the time left.
pub(crate) fn eval_progress() -> impl FnMut(usize, usize) {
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
pub(crate) fn eval_report(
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
        duethoi::files::write_atomically(path, text.as_bytes())?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

pub(crate) fn eval<B: ModelBackend>(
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
pub(crate) fn eval_retrieval<B: ModelBackend>(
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
pub(crate) fn eval_files(args: &EvalArgs) -> Result<()> {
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
