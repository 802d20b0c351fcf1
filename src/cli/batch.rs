//! `duethoi batch`: the motions of a jobs file, sharded and resumable (`duethoi::batch`).

use std::path::PathBuf;

use duethoi::pipeline::{Model, ModelBackend};
use duethoi::{Error, Result};

use super::progress::CountProgress;
use super::ModelArgs;

/// `duethoi batch`'s options.
#[derive(clap::Args)]
pub(crate) struct BatchArgs {
    /// The jobs file: one JSON object per line (docs/formats.md, "Batch jobs"); object files in it
    /// are relative to its folder.
    pub(crate) jobs: PathBuf,
    /// The folder the outputs (`ID.glb` or `ID.json`) and manifests go to; created if missing.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// This run's part of the jobs, I/N (0 ≤ I < N): job k (0-based, in file order) is in part
    /// ⌊k / B⌋ mod N for --batch-size B. Default: SLURM_ARRAY_TASK_ID (of SLURM_ARRAY_TASK_COUNT for an array numbered 0 to
    /// N − 1, else of --shards), or Kubernetes' JOB_COMPLETION_INDEX of --shards; else all jobs.
    #[arg(long, value_name = "I/N", conflicts_with = "shards")]
    pub(crate) shard: Option<duethoi::batch::Shard>,
    /// How many parts there are, with the part's index from the scheduler's environment.
    #[arg(long, value_name = "N")]
    pub(crate) shards: Option<usize>,
    /// Sample up to B jobs together: the file is cut into groups of B consecutive jobs, and a
    /// group's jobs with the same sampler, steps, guidance and hands run their reverse diffusion
    /// as one batch (docs/batch.md). Outputs depend on B (rounding), so a folder is resumed
    /// with the B it was started with.
    #[arg(long, value_name = "B", default_value_t = 1)]
    pub(crate) batch_size: usize,
    #[command(flatten)]
    pub(crate) run: ModelArgs,
}

/// The jobs of `duethoi batch` and the shard to run, checked before a backend starts.
pub(crate) fn batch_jobs(args: &BatchArgs) -> Result<(Vec<duethoi::batch::Job>, duethoi::batch::Shard)> {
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

pub(crate) fn batch<B: ModelBackend>(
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
        args.batch_size,
        &mut |done, total| progress.get_or_insert_with(|| CountProgress::new("jobs")).update(done, total),
        &mut |w| eprintln!("duethoi: warning: {w}"),
    );
    if let Some(p) = &progress {
        p.finish();
    }
    let s = result?;
    let rate = if s.seconds > 0.0 { s.generated as f64 / s.seconds } else { 0.0 };
    eprintln!(
        "batch shard {shard}: {} of the file's {} jobs; {} already done, {} generated in {:.1} s ({rate:.2} sequences/s, {} sampling batches of up to {}); outputs and {} in {}",
        s.in_shard,
        s.jobs,
        s.already_done,
        s.generated,
        s.seconds,
        s.batches,
        args.batch_size,
        shard.manifest_name(),
        args.out.display()
    );
    Ok(())
}
