//! Headless batch generation (`duethoi batch`, docs/batch.md): a jobs file in JSON Lines, one
//! request per line with `duethoi generate`'s options as fields ([`JobSpec`]), split into shards
//! deterministically ([`Shard`]), one output per job written atomically into one folder, and a
//! manifest of the jobs done. A rerun after a kill finds what is done and generates only the
//! rest; no output is ever half-written (see [`run`]).

use std::collections::{BTreeMap, HashMap};
use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::diffusion::Sampler;
use crate::error::{Error, Result};
use crate::files::write_atomically;
use crate::object::{library, ArticulatedObject};
use crate::pipeline::{
    Hands, Model, ModelBackend, ObjectSource, Placement, Request, DEFAULT_DDIM_STEPS, DEFAULT_GUIDANCE,
};

/// The longest job id (bytes).
pub const MAX_ID_LEN: usize = 128;

/// What an output is written as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionFormat {
    /// glTF 2.0 binary: the object and both hands, animated.
    #[default]
    Glb,
    /// `duethoi.motion/1` JSON.
    Json,
}

impl MotionFormat {
    /// The format a path names by its extension (`.glb`, `.json`); `what` names the argument.
    pub fn of_path(what: &'static str, path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("glb") => Ok(MotionFormat::Glb),
            Some("json") => Ok(MotionFormat::Json),
            _ => Err(Error::InvalidArgument {
                what,
                message: format!("{}: the file must end in .glb or .json", path.display()),
            }),
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            MotionFormat::Glb => "glb",
            MotionFormat::Json => "json",
        }
    }

    /// `motion` encoded in this format (a `.glb` needs the object and the hand model).
    pub fn encode<B: ModelBackend>(
        self,
        motion: &crate::pipeline::Motion,
        object: &ArticulatedObject,
        model: &Model<B>,
    ) -> Result<Vec<u8>> {
        match self {
            MotionFormat::Json => Ok(motion.to_json().into_bytes()),
            MotionFormat::Glb => crate::export::motion_glb(motion, object, model.hand_model()),
        }
    }
}

/// Which hands a job names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandsName {
    Both,
    Left,
    Right,
}

impl From<HandsName> for Hands {
    fn from(h: HandsName) -> Hands {
        match h {
            HandsName::Both => Hands::Both,
            HandsName::Left => Hands::Left,
            HandsName::Right => Hands::Right,
        }
    }
}

/// The reverse-diffusion sampler a job names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerName {
    Ddpm,
    #[default]
    Ddim,
}

/// `explicit` if given (with a warning when the text names other hands; `what` names the
/// option), else the hands the text names, else both.
pub fn resolve_hands(what: &str, explicit: Option<Hands>, text: &str) -> (Hands, Option<String>) {
    let named = Hands::named_in(text);
    let Some(chosen) = explicit else { return (named.unwrap_or_default(), None) };
    let warning = named.filter(|&n| n != chosen).map(|named| {
        let chosen = chosen.name();
        format!(
            "the text names {} hand(s) but {what} is {chosen}; generating with {what} {chosen}",
            named.name()
        )
    });
    (chosen, warning)
}

/// The sampler `sampler` and `steps` ask for, and the step count given with DDPM (which must be
/// the model's T: [`check_ddpm_steps`] once the model is loaded).
pub fn sampler_of(sampler: SamplerName, steps: Option<usize>) -> (Sampler, Option<usize>) {
    match sampler {
        SamplerName::Ddpm => (Sampler::Ddpm, steps),
        SamplerName::Ddim => (Sampler::Ddim { steps: steps.unwrap_or(DEFAULT_DDIM_STEPS) }, None),
    }
}

/// DDPM runs all of the model's `steps`; a step count given with it (the option `what`) must
/// say that number.
pub fn check_ddpm_steps(what: &'static str, asked: Option<usize>, steps: usize) -> Result<()> {
    match asked {
        Some(k) if k != steps => Err(Error::InvalidArgument {
            what,
            message: format!(
                "DDPM runs all {steps} steps of this model's schedule, not {k}; give {what} {steps} \
                 or leave it out, or use the DDIM sampler with {what} {k}"
            ),
        }),
        _ => Ok(()),
    }
}

/// One line of a jobs file: `duethoi generate`'s options as fields (docs/formats.md, "Batch
/// jobs"). Unknown fields are refused, so a misspelt option is an error, not a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Names the output (`ID.glb`); the line number (from 1) when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// A built-in object; exactly one of `object` and `object_file`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    /// A user object's JSON spec, relative to the jobs file's folder unless absolute.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_file: Option<PathBuf>,
    pub text: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hands: Option<HandsName>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub sampler: SamplerName,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    #[serde(default = "default_guidance")]
    pub guidance: f32,
    /// Initial articulation γ_1 (radians for a hinge, metres for a slide).
    #[serde(default)]
    pub articulation: f32,
    #[serde(default)]
    pub stochastic_art: bool,
    #[serde(default)]
    pub no_contact_fit: bool,
    /// Where the canonical scene's origin goes, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place: Option<[f32; 3]>,
    /// Turn of the placed scene about +Y, degrees.
    #[serde(default)]
    pub yaw: f32,
    #[serde(default)]
    pub format: MotionFormat,
}

fn default_guidance() -> f32 {
    DEFAULT_GUIDANCE
}

/// Objects built or loaded once: built-ins by name, user objects by spec file.
#[derive(Default)]
pub struct ObjectCache {
    builtins: HashMap<String, Arc<ArticulatedObject>>,
    files: HashMap<PathBuf, Arc<ArticulatedObject>>,
}

/// A job resolved: its request, the object (for a `.glb`), and the DDPM step count it gave.
pub struct Resolved {
    pub request: Request,
    pub object: Arc<ArticulatedObject>,
    pub ddpm_steps: Option<usize>,
    /// A warning for the user (the text names other hands than `hands`).
    pub warning: Option<String>,
}

impl JobSpec {
    /// The request this spec asks for, object files relative to `base`; `hands_option` names the
    /// `hands` option in the warning when the text names other hands.
    pub fn resolve(&self, base: &Path, objects: &mut ObjectCache, hands_option: &str) -> Result<Resolved> {
        let (source, object) = match (&self.object, &self.object_file) {
            (Some(name), None) => {
                let object = match objects.builtins.get(name) {
                    Some(o) => o.clone(),
                    None => {
                        let o = Arc::new(library::builtin(name)?);
                        objects.builtins.insert(name.clone(), o.clone());
                        o
                    }
                };
                (ObjectSource::Builtin(name.clone()), object)
            }
            (None, Some(spec)) => {
                let path = if spec.is_absolute() { spec.clone() } else { base.join(spec) };
                let object = match objects.files.get(&path) {
                    Some(o) => o.clone(),
                    None => {
                        let o = Arc::new(ArticulatedObject::load(&path)?);
                        objects.files.insert(path, o.clone());
                        o
                    }
                };
                (ObjectSource::Object(object.clone()), object)
            }
            _ => return Err(Error::invalid("object", "give exactly one of object and object_file")),
        };
        let (hands, warning) = resolve_hands(hands_option, self.hands.map(Hands::from), &self.text);
        let (sampler, ddpm_steps) = sampler_of(self.sampler, self.steps);
        let mut request = Request::new(source, self.text.clone());
        request.hands = hands;
        request.frames = self.frames;
        request.seed = self.seed;
        request.sampler = sampler;
        request.guidance = self.guidance;
        request.initial_articulation = self.articulation;
        request.stochastic_art = self.stochastic_art;
        request.contact_fit = !self.no_contact_fit;
        let [x, y, z] = self.place.unwrap_or([0.0; 3]);
        request.placement = Placement::on_table(glam::Vec3::new(x, y, z), self.yaw.to_radians());
        Ok(Resolved { request, object, ddpm_steps, warning })
    }
}

/// A job of a jobs file: its line (from 1), id and spec.
#[derive(Clone, Debug)]
pub struct Job {
    pub line: usize,
    pub id: String,
    pub spec: JobSpec,
}

impl Job {
    /// The output's file name in the batch folder: `ID.glb` or `ID.json`.
    pub fn output_name(&self) -> String {
        format!("{}.{}", self.id, self.spec.format.extension())
    }
}

/// Whether `id` can name an output file on every platform: 1 to [`MAX_ID_LEN`] letters, digits,
/// `-`, `_` and `.`, not starting with `.` (hidden files are the engine's partial outputs).
fn check_id(id: &str) -> std::result::Result<(), String> {
    if id.is_empty() || id.len() > MAX_ID_LEN {
        return Err(format!("an id has 1 to {MAX_ID_LEN} characters"));
    }
    if id.starts_with('.') {
        return Err("an id must not start with '.'".to_owned());
    }
    if let Some(c) = id.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))) {
        return Err(format!("{c:?} is not allowed in an id (letters, digits, '-', '_' and '.' are)"));
    }
    Ok(())
}

/// The jobs of a JSON Lines text (`source` names it in errors): one JSON object per non-blank
/// line. Every line is checked: a line that does not parse, an unknown field, an id that cannot
/// name a file, or two jobs with one id is an error naming the line.
pub fn parse_jobs(source: &str, text: &str) -> Result<Vec<Job>> {
    let bad =
        |line: usize, message: String| Error::invalid("jobs", format!("{source}, line {line}: {message}"));
    let mut jobs = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let spec: JobSpec = serde_json::from_str(raw).map_err(|e| bad(line, e.to_string()))?;
        let id = spec.id.clone().unwrap_or_else(|| line.to_string());
        check_id(&id).map_err(|m| bad(line, format!("id {id:?}: {m}")))?;
        if let Some(first) = seen.insert(id.clone(), line) {
            return Err(bad(
                line,
                format!("id {id:?} is also the id of line {first}; ids name outputs and must differ"),
            ));
        }
        jobs.push(Job { line, id, spec });
    }
    if jobs.is_empty() {
        return Err(Error::invalid("jobs", format!("{source} holds no job (one JSON object per line)")));
    }
    Ok(jobs)
}

/// A deterministic part of a jobs file: job `k` (0-based, in file order) belongs to shard
/// `k mod count`, so shards never overlap and together cover every job.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `I/N`, `0 ≤ I < N`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("{s:?}: give I/N, e.g. 0/4"))?;
        let index: usize = i.trim().parse().map_err(|_| format!("{s:?}: {i:?} is not a shard index"))?;
        let count: usize = n.trim().parse().map_err(|_| format!("{s:?}: {n:?} is not a shard count"))?;
        Shard::new(index, count)
    }
}

impl Shard {
    pub fn new(index: usize, count: usize) -> std::result::Result<Self, String> {
        if count == 0 || index >= count {
            return Err(format!(
                "shard {index}/{count}: the index must be below the count (0/{} to {}/{})",
                count.max(1),
                count.max(1) - 1,
                count.max(1)
            ));
        }
        Ok(Shard { index, count })
    }

    /// The shard a scheduler's environment names (`var` looks a variable up), `count` given or
    /// not: a Slurm array task (`SLURM_ARRAY_TASK_ID`), else a Kubernetes Indexed Job's
    /// `JOB_COMPLETION_INDEX`. The count is `count`, else for a Slurm array numbered 0 to N − 1
    /// its `SLURM_ARRAY_TASK_COUNT`; an array numbered otherwise (a task submitted again on its
    /// own, `--array=2`) and Kubernetes (which does not export it) need it given. `None` where
    /// neither scheduler is seen and no count is given (one shard of everything).
    pub fn from_env(count: Option<usize>, var: impl Fn(&str) -> Option<String>) -> Result<Option<Shard>> {
        let number = |name: &str| -> Result<Option<usize>> {
            var(name)
                .map(|v| {
                    v.trim().parse::<usize>().map_err(|_| {
                        Error::invalid("--shard", format!("{name}={v:?} is not a non-negative integer"))
                    })
                })
                .transpose()
        };
        let (index, env_count) = if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let (min, max, n) = (
                number("SLURM_ARRAY_TASK_MIN")?,
                number("SLURM_ARRAY_TASK_MAX")?,
                number("SLURM_ARRAY_TASK_COUNT")?,
            );
            let whole = matches!((min, max, n), (Some(0), Some(max), Some(n)) if max + 1 == n);
            (Some(id), n.filter(|_| whole))
        } else {
            (number("JOB_COMPLETION_INDEX")?, None)
        };
        let count = count.or(env_count);
        match (index, count) {
            (None, None) => Ok(None),
            (None, Some(n)) => Err(Error::invalid(
                "--shards",
                format!(
                    "{n} shards, but no shard index: give --shard I/{n}, or run as a Slurm array task or \
                     a Kubernetes Indexed Job"
                ),
            )),
            (Some(i), None) => Err(Error::invalid(
                "--shards",
                format!(
                    "the scheduler names shard {i} but not how many there are (a Slurm array not numbered \
                     0 to N-1, or a Kubernetes Indexed Job): give --shards N"
                ),
            )),
            (Some(i), Some(n)) => Shard::new(i, n).map(Some).map_err(|m| Error::invalid("--shard", m)),
        }
    }

    pub fn owns(&self, k: usize) -> bool {
        k % self.count == self.index
    }

    /// The manifest file of this shard in the batch folder.
    pub fn manifest_name(&self) -> String {
        format!("manifest-{}-of-{}.jsonl", self.index, self.count)
    }
}

/// One line of a manifest: a job whose output is complete.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManifestEntry {
    pub id: String,
    pub line: usize,
    pub output: String,
    /// The job as it was run: a rerun with a different job under the same id is refused.
    pub job: JobSpec,
    /// Wall-clock seconds of its generation.
    pub seconds: f64,
    /// The run's `--batch-size` (absent: 1): a job's bytes depend on the batch it was sampled
    /// in, so a rerun must use the same.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub batch: usize,
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

/// Every manifest entry in the batch folder `out` (all shards' manifests, so that a batch can
/// be resumed with another shard count), by id. A manifest's last line cut short by a kill is
/// left out.
pub fn read_manifests(out: &Path) -> Result<BTreeMap<String, ManifestEntry>> {
    let mut entries = BTreeMap::new();
    let Ok(dir) = fs::read_dir(out) else { return Ok(entries) };
    let mut names: Vec<PathBuf> = dir
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("manifest-") && n.ends_with(".jsonl"))
        })
        .collect();
    names.sort();
    for path in names {
        let text = fs::read_to_string(&path).map_err(|source| Error::Io { path: path.clone(), source })?;
        let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        for (k, line) in lines.iter().enumerate() {
            match serde_json::from_str::<ManifestEntry>(line) {
                Ok(entry) => {
                    entries.insert(entry.id.clone(), entry);
                }
                // Only the last line can be cut short (a kill while appending).
                Err(_) if k + 1 == lines.len() && !text.ends_with('\n') => {}
                Err(e) => {
                    return Err(Error::invalid(
                        "batch",
                        format!("{}, line {}: not a manifest entry ({e})", path.display(), k + 1),
                    ))
                }
            }
        }
    }
    Ok(entries)
}

/// What [`run`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BatchSummary {
    /// Jobs in the file, and in this shard.
    pub jobs: usize,
    pub in_shard: usize,
    /// Jobs of the shard already done by an earlier run (skipped), and generated now.
    pub already_done: usize,
    pub generated: usize,
    /// Sampling batches run (each one evaluation of the network per step for its jobs).
    pub batches: usize,
    /// Wall-clock seconds of the generation.
    pub seconds: f64,
}

/// Runs the jobs of `shard` into the folder `out` (created if missing) with `model` on `b`;
/// `base` is where relative object files are found. The jobs file is cut into groups of
/// `batch_size` consecutive jobs (group `g` holds jobs `g·B ..< (g+1)·B`); shards own whole
/// groups (group `g` is in part `g mod N`), and a group's jobs that share sampler, guidance and
/// hands are sampled as one batch ([`Model::generate_batched`]). Groups fixed by the file, not
/// by the shard, keep every output's bytes the same however the file is sharded. Every job of
/// the shard is checked before any is generated. A job whose output exists and whose manifest entry records the same job is
/// done and skipped; a different job recorded under its id is an error (the folder belongs to
/// another jobs file). Each output is written atomically (a partial hidden file renamed into
/// place), then its entry appended to the shard's manifest and flushed to disk; an output
/// without an entry (a kill between the two) is generated again, the same bytes as generation
/// is deterministic. A group cut by a kill (some outputs written) is sampled again whole, to
/// keep its batches, and only its missing outputs are written; a rerun with another
/// `batch_size` than the folder's manifests record is refused. `on_progress(done, total)` counts the shard's jobs, skipped ones included;
/// `on_warning` gets warnings naming their job.
#[allow(clippy::too_many_arguments)]
pub fn run<B: ModelBackend>(
    model: &Model<B>,
    b: &B,
    jobs: &[Job],
    base: &Path,
    out: &Path,
    shard: Shard,
    batch_size: usize,
    on_progress: &mut dyn FnMut(usize, usize),
    on_warning: &mut dyn FnMut(String),
) -> Result<BatchSummary> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    crate::limits::check("--batch-size", batch_size, crate::limits::MAX_BATCH, "MAX_BATCH")?;
    if batch_size == 0 {
        return Err(Error::invalid("--batch-size", "a batch holds at least one job"));
    }
    // The shard's jobs, and each one's group (its index in the file over the batch size).
    let (group_of, mine): (Vec<usize>, Vec<&Job>) = jobs
        .iter()
        .enumerate()
        .filter(|(k, _)| shard.owns(k / batch_size))
        .map(|(k, j)| (k / batch_size, j))
        .unzip();
    let mut objects = ObjectCache::default();
    let mut resolved = Vec::with_capacity(mine.len());
    let about = |job: &Job| format!("job {:?} (line {})", job.id, job.line);
    for job in &mine {
        let r = job
            .spec
            .resolve(base, &mut objects, "hands")
            .map_err(|e| Error::invalid("jobs", format!("{}: {e}", about(job))))?;
        check_ddpm_steps("steps", r.ddpm_steps, model.config().diffusion.steps)
            .map_err(|e| Error::invalid("jobs", format!("{}: {e}", about(job))))?;
        if let Some(w) = &r.warning {
            on_warning(format!("{}: {w}", about(job)));
        }
        resolved.push(r);
    }
    if out.exists() && !out.is_dir() {
        return Err(Error::invalid("--out", format!("{} is not a folder", out.display())));
    }
    let outputs: Vec<PathBuf> = mine.iter().map(|j| out.join(j.output_name())).collect();
    if out.is_dir() {
        crate::files::remove_stale_partials(&outputs)?;
    }
    let done = read_manifests(out)?;
    // Per job of the shard, whether it is still to do.
    let mut pending = vec![false; mine.len()];
    if let Some(entry) = done.values().find(|e| e.batch != batch_size) {
        return Err(Error::invalid(
            "--batch-size",
            format!(
                "{} was generated with --batch-size {} (job {:?}), and outputs depend on their batch; \
                 rerun with --batch-size {} or give a new --out folder",
                out.display(),
                entry.batch,
                entry.id,
                entry.batch
            ),
        ));
    }
    for (k, job) in mine.iter().enumerate() {
        match done.get(&job.id) {
            Some(entry) if entry.job != job.spec || entry.output != job.output_name() => {
                return Err(Error::invalid(
                    "batch",
                    format!(
                        "{}: {} already holds a different job under this id (from another jobs file?); \
                         give a new --out folder",
                        about(job),
                        out.display()
                    ),
                ))
            }
            Some(_) if outputs[k].is_file() => {}
            _ => pending[k] = true,
        }
    }
    let mut summary = BatchSummary {
        jobs: jobs.len(),
        in_shard: mine.len(),
        already_done: pending.iter().filter(|&&p| !p).count(),
        ..Default::default()
    };
    on_progress(summary.already_done, mine.len());
    let manifest = out.join(shard.manifest_name());
    // The shard's jobs by group, each group whole (its jobs in `mine`), for the groups with a
    // job to do.
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (k, &g) in group_of.iter().enumerate() {
        match groups.last_mut() {
            Some(group) if group_of[group[0]] == g => group.push(k),
            _ => groups.push(vec![k]),
        }
    }
    groups.retain(|group| group.iter().any(|&k| pending[k]));
    let started = Instant::now();
    let mut last = Instant::now();
    // The folder and the manifest are made with the first output, so that a batch whose
    // requests the model refuses writes nothing.
    let mut appended: Option<fs::File> = None;
    let mut result = Ok(());
    for group in &groups {
        let requests: Vec<Request> = group.iter().map(|&k| resolved[k].request.clone()).collect();
        summary.batches += model.sampling_batches(&requests, batch_size)?.len();
        result = model.generate_batched_each(b, &requests, batch_size, &mut |_| {}, &mut |i, motion| {
            let k = group[i];
            if !pending[k] {
                // Written by the run a kill cut short; sampled again only to keep the batch.
                return Ok(());
            }
            let job = mine[k];
            let bytes = job.spec.format.encode(&motion, &resolved[k].object, model)?;
            fs::create_dir_all(out).map_err(io(out))?;
            write_atomically(&outputs[k], &bytes)?;
            let entry = ManifestEntry {
                id: job.id.clone(),
                line: job.line,
                output: job.output_name(),
                job: job.spec.clone(),
                seconds: last.elapsed().as_secs_f64(),
                batch: batch_size,
            };
            last = Instant::now();
            let mut line =
                serde_json::to_string(&entry).map_err(|e| Error::invalid("batch", e.to_string()))?;
            line.push('\n');
            let file = match &mut appended {
                Some(file) => file,
                None => appended.insert(open_manifest(&manifest)?),
            };
            file.write_all(line.as_bytes()).and_then(|()| file.sync_data()).map_err(io(&manifest))?;
            summary.generated += 1;
            on_progress(summary.already_done + summary.generated, mine.len());
            Ok(())
        });
        if let Err(Error::InvalidRequest { index, field, message }) = result {
            result =
                Err(Error::invalid("jobs", format!("{}: {field}: {message}", about(mine[group[index]]))));
        }
        if result.is_err() {
            break;
        }
    }
    summary.seconds = started.elapsed().as_secs_f64();
    result?;
    Ok(summary)
}

/// The manifest at `path` opened for appending; one cut short by a kill is first rewritten
/// without its partial last line.
fn open_manifest(path: &Path) -> Result<fs::File> {
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    if let Ok(text) = fs::read_to_string(path) {
        if !text.is_empty() && !text.ends_with('\n') {
            let whole = text.rfind('\n').map_or("", |i| &text[..=i]);
            write_atomically(path, whole.as_bytes())?;
        }
    }
    OpenOptions::new().create(true).append(true).open(path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_parse_with_defaults_ids_and_line_numbers() {
        let text = "{\"object\":\"laptop\",\"text\":\"open the laptop\"}\n\n\
                    {\"id\":\"b-1\",\"object\":\"mug\",\"text\":\"lift the mug\",\"seed\":7,\"format\":\"json\",\"hands\":\"right\"}\n";
        let jobs = parse_jobs("jobs.jsonl", text).unwrap();
        assert_eq!(jobs.len(), 2);
        assert_eq!((jobs[0].line, jobs[0].id.as_str(), jobs[0].output_name().as_str()), (1, "1", "1.glb"));
        assert_eq!(jobs[0].spec.guidance, DEFAULT_GUIDANCE);
        assert_eq!(jobs[0].spec.sampler, SamplerName::Ddim);
        assert_eq!(
            (jobs[1].line, jobs[1].id.as_str(), jobs[1].output_name().as_str()),
            (3, "b-1", "b-1.json")
        );
        assert_eq!((jobs[1].spec.seed, jobs[1].spec.hands), (7, Some(HandsName::Right)));
    }

    #[test]
    fn bad_jobs_name_their_line() {
        let err = |text: &str| parse_jobs("j", text).unwrap_err().to_string();
        assert!(err("{\"object\":\"mug\",\"text\":\"x\",\"sed\":1}").contains("line 1: unknown field `sed`"));
        assert!(err("{\"object\":\"mug\",\"text\":\"x\"}\n{\"object\":\"mug\"").contains("line 2:"));
        assert!(err("{\"object\":\"mug\"}").contains("missing field `text`"));
        assert!(err("{\"id\":\"a/../x\",\"object\":\"mug\",\"text\":\"x\"}").contains("'/' is not allowed"));
        assert!(err("{\"id\":\".h\",\"object\":\"mug\",\"text\":\"x\"}").contains("must not start with '.'"));
        let dup = "{\"id\":\"2\",\"object\":\"mug\",\"text\":\"x\"}\n{\"object\":\"mug\",\"text\":\"y\"}";
        assert!(err(dup).contains("line 2: id \"2\" is also the id of line 1"));
        assert!(err("\n  \n").contains("holds no job"));
        assert!(
            err("{\"object\":\"mug\",\"text\":\"x\",\"format\":\"obj\"}").contains("unknown variant `obj`")
        );
    }

    #[test]
    fn shards_split_every_job_once() {
        for count in 1..6 {
            let owners: Vec<usize> = (0..23)
                .map(|k| (0..count).filter(|&i| Shard::new(i, count).unwrap().owns(k)).count())
                .collect();
            assert!(owners.iter().all(|&n| n == 1));
        }
        assert_eq!("2/4".parse::<Shard>(), Ok(Shard { index: 2, count: 4 }));
        assert!("4/4".parse::<Shard>().is_err());
        assert!("0/0".parse::<Shard>().is_err());
        assert!("x".parse::<Shard>().is_err());
    }

    #[test]
    fn shards_come_from_slurm_and_kubernetes() {
        let env = |vars: &'static [(&'static str, &'static str)]| {
            move |name: &str| vars.iter().find(|(k, _)| *k == name).map(|(_, v)| v.to_string())
        };
        assert_eq!(Shard::from_env(None, env(&[])).unwrap(), None);
        let array = |id: &'static str, min: &'static str, max: &'static str, n: &'static str| {
            let vars: &'static [(&'static str, &'static str)] = Box::leak(Box::new([
                ("SLURM_ARRAY_TASK_ID", id),
                ("SLURM_ARRAY_TASK_MIN", min),
                ("SLURM_ARRAY_TASK_MAX", max),
                ("SLURM_ARRAY_TASK_COUNT", n),
            ]));
            env(vars)
        };
        // `--array=0-3`, and task 2 submitted again on its own (`--array=2`) with the count given.
        assert_eq!(
            Shard::from_env(None, array("2", "0", "3", "4")).unwrap(),
            Some(Shard { index: 2, count: 4 })
        );
        assert_eq!(
            Shard::from_env(Some(4), array("2", "2", "2", "1")).unwrap(),
            Some(Shard { index: 2, count: 4 })
        );
        assert!(Shard::from_env(None, array("2", "2", "2", "1"))
            .unwrap_err()
            .to_string()
            .contains("--shards N"));
        assert!(Shard::from_env(None, array("5", "4", "6", "3")).is_err());
        let k8s = env(&[("JOB_COMPLETION_INDEX", "1")]);
        assert_eq!(Shard::from_env(Some(3), k8s).unwrap(), Some(Shard { index: 1, count: 3 }));
        assert!(Shard::from_env(None, env(&[("JOB_COMPLETION_INDEX", "1")]))
            .unwrap_err()
            .to_string()
            .contains("--shards N"));
        assert!(Shard::from_env(Some(2), env(&[("JOB_COMPLETION_INDEX", "2")])).is_err());
        assert!(Shard::from_env(Some(2), env(&[])).unwrap_err().to_string().contains("--shard I/2"));
        assert!(Shard::from_env(None, env(&[("SLURM_ARRAY_TASK_ID", "x")])).is_err());
    }

    #[test]
    fn a_manifest_cut_short_keeps_its_whole_lines() {
        let dir = std::env::temp_dir().join(format!("duethoi-manifest-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let spec: JobSpec = serde_json::from_str("{\"object\":\"mug\",\"text\":\"x\"}").unwrap();
        let entry = ManifestEntry {
            id: "a".into(),
            line: 1,
            output: "a.glb".into(),
            job: spec,
            seconds: 1.0,
            batch: 1,
        };
        let whole = serde_json::to_string(&entry).unwrap();
        // A batch of one is left out, as in manifests written before the field; 4 is kept.
        assert!(!whole.contains("batch"), "{whole}");
        let four = ManifestEntry { batch: 4, ..entry.clone() };
        let text = serde_json::to_string(&four).unwrap();
        assert!(text.contains(r#""batch":4"#), "{text}");
        assert_eq!(serde_json::from_str::<ManifestEntry>(&text).unwrap(), four);
        fs::write(dir.join("manifest-0-of-1.jsonl"), format!("{whole}\n{}", &whole[..20])).unwrap();
        let read = read_manifests(&dir).unwrap();
        assert_eq!(read.len(), 1);
        assert_eq!(read["a"], entry);
        fs::write(dir.join("manifest-0-of-1.jsonl"), format!("{}\n{whole}\n", &whole[..20])).unwrap();
        assert!(read_manifests(&dir).is_err());
        fs::remove_dir_all(&dir).unwrap();
    }
}
