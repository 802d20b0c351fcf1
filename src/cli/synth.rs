//! `duethoi synth`: a synthetic dataset, or (`--report`) its measurements and contact sheets.

use std::path::PathBuf;

use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{hand, CpuBackend, Error, Result};

use super::print_stdout;
use super::progress::CountProgress;

/// `duethoi synth`'s options.
#[derive(clap::Args)]
pub(crate) struct SynthArgs {
    /// The dataset folder to create (new, or empty).
    #[arg(long, value_name = "DIR", required_unless_present = "report", conflicts_with = "report")]
    pub(crate) out: Option<PathBuf>,
    /// Measure the dataset in DIR instead: penetration, contact and articulation statistics per
    /// mode and object, the distribution of grasp depths in holds (per mode and over all: a
    /// histogram in mm with p50/p95/p99/max), and contact sheets of sampled frames: one over all
    /// modes (DIR/contact_sheet.png unless --sheet says otherwise) and one per mode beside it
    /// (DIR/contact_sheet_<mode>.png), with their rows' instructions listed on stdout.
    #[arg(long, value_name = "DIR")]
    pub(crate) report: Option<PathBuf>,
    /// Where the report writes its overall contact sheet (PNG); each mode's goes beside it, its
    /// name the stem with `_<mode>` added (`--sheet img/synth.png`: img/synth_single_rigid.png).
    #[arg(long, value_name = "PNG", requires = "report")]
    pub(crate) sheet: Option<PathBuf>,
    /// Sequences to generate.
    #[arg(long, default_value_t = 2000)]
    pub(crate) sequences: usize,
    /// The seed: the same seed and options give the same dataset.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Built-in object names and/or paths of object specs (JSON, any file name), comma-separated;
    /// all built-ins if none.
    #[arg(long, value_delimiter = ',')]
    pub(crate) objects: Vec<String>,
    /// Modes, comma-separated: single_articulated, single_rigid, bimanual_articulated,
    /// bimanual_rigid; all four if none.
    #[arg(long, value_delimiter = ',')]
    pub(crate) modes: Vec<String>,
    /// Frames per sequence (the default model's N).
    #[arg(long, default_value_t = 64)]
    pub(crate) frames: usize,
    /// Frames per second (the default model's).
    #[arg(long, default_value_t = 20.0)]
    pub(crate) fps: f32,
    /// Object surface points per sequence (M).
    #[arg(long, default_value_t = 1024)]
    pub(crate) points: usize,
    /// Sequences per shard file.
    #[arg(long, default_value_t = 256)]
    pub(crate) shard_size: usize,
    /// Fraction of sequences in the validation split.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) val: f32,
    /// Fraction of sequences in the test split.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) test: f32,
    /// The weights folder with the text encoder and the hand rig (default: $DUETHOI_WEIGHTS or
    /// the checkout's weights/).
    #[arg(long)]
    pub(crate) weights: Option<PathBuf>,
    /// The hand rig (default: the shipped procedural rig in the weights folder).
    #[arg(long)]
    pub(crate) rig: Option<PathBuf>,
    /// Write part I of N of the shard files (shard s, 0-based, is in part s mod N) into --out
    /// itself, resumably; the task that finds every shard there writes the index. Default:
    /// the scheduler's task index as for `duethoi batch` (SLURM_ARRAY_TASK_ID, Kubernetes'
    /// JOB_COMPLETION_INDEX); else one process writes the whole dataset.
    #[arg(long, value_name = "I/N", conflicts_with_all = ["shards", "report"])]
    pub(crate) shard: Option<duethoi::batch::Shard>,
    /// How many parts there are, with the part's index from the scheduler's environment.
    #[arg(long, value_name = "N", conflicts_with = "report")]
    pub(crate) shards: Option<usize>,
}

pub(crate) fn synth(args: &SynthArgs) -> Result<()> {
    let weights = args.weights.clone().unwrap_or_else(duethoi::weights::default_dir);
    let model = hand::HandModel::load(duethoi::weights::hand_rig_path(args.rig.as_deref(), Some(&weights)))?;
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
        task: match args.shard {
            Some(shard) => Some(shard),
            None => duethoi::batch::Shard::from_env(args.shards, |name| std::env::var(name).ok())?,
        },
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
    let Some(index) = &summary.index else {
        let task = options.task.expect("only a sharded run leaves shards missing");
        return print_stdout(&format!(
            "part {task}: wrote {} shards ({} were written before) to {} in {:.1} s; {} shards of other parts \
             are missing, and the task that finds them all there writes the index\n",
            summary.shards_written,
            summary.shards_done_before,
            options.out.display(),
            started.elapsed().as_secs_f32(),
            summary.shards_missing
        ));
    };
    let part = match options.task {
        Some(task) => format!(
            " (part {task}: {} shards written, {} written before)",
            summary.shards_written, summary.shards_done_before
        ),
        None => String::new(),
    };
    let mut text = format!(
        "wrote {} sequences ({} train, {} val, {} test) in {} shards to {} in {:.1} s{part}; {} distinct instructions\n",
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
