//! `duethoi eval`: prompts measured next to their ground truth with one implementation
//! ([`Measurer`]), in two ways: the model run on a dataset split's prompts ([`evaluate`]), or
//! motions generated elsewhere read from a folder and matched to their ground truth by id
//! ([`evaluate_files`]). Both give [`PromptResult`]s, reported per row ([`report_rows`]) with the
//! paper's metrics and the provisional checks.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;

use serde::Serialize;

use super::paper::{paper_metrics, Articulation, Comparison, PaperMetrics, PromptMeasures};
use super::{checks, truth_as_generated, Check, Evaluated, Measured, Measurer, MotionTrack};
use crate::diffusion::Sampler;
use crate::error::{Error, Result};
use crate::hand::{HandModel, NUM_BETAS};
use crate::object::{library, ArticulatedObject};
use crate::pipeline::{Hands, Model, ModelBackend, Motion, ObjectOrigin, ObjectSource, Request};
use crate::synth::{DatasetIndex, SequenceEntry, SequenceReader, Split};

/// How prompts are generated.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    pub split: Split,
    /// At most this many prompts (the split's first ones, in index order).
    pub limit: Option<usize>,
    pub sampler: Sampler,
    pub guidance: f32,
    /// Sample `k` of the prompt of sequence `id` is generated with seed `seed + id + k·2³²`
    /// ([`sample_seed`]).
    pub seed: u64,
    /// Samples generated per prompt (SD needs two or more).
    pub samples: usize,
    /// Prompts generated together in one batch.
    pub batch: usize,
    /// Whether the contact fit runs after ProxiRefine ([`crate::pipeline::fit_contacts`]).
    pub contact_fit: bool,
}

/// The seed of sample `k` of the prompt of sequence `id`: `seed + id + k·2³²`, so the first
/// sample's seed is `seed + id` whatever the sample count, and no two samples of a dataset's
/// prompts share a seed.
pub fn sample_seed(seed: u64, id: usize, k: usize) -> u64 {
    seed.wrapping_add(id as u64).wrapping_add((k as u64) << 32)
}

/// What a prompt is, for the rows it is reported in.
#[derive(Clone, Debug, Serialize)]
pub struct PromptInfo {
    pub id: usize,
    pub object: String,
    /// The dataset's mode name (`bimanual_articulated`, ...).
    pub mode: String,
    pub text: String,
    /// Whether its object is of a category kept out of training.
    pub unseen: bool,
    /// Whether its instruction uses a phrasing kept out of training.
    pub held_out_phrasing: bool,
}

/// One prompt's result.
#[derive(Clone, Debug, Serialize)]
pub struct PromptResult {
    #[serde(flatten)]
    pub info: PromptInfo,
    /// The first sample's seed (model-driven evaluation only).
    pub seed: Option<u64>,
    /// The first sample's and the truth's measures, for the provisional checks.
    #[serde(flatten)]
    pub evaluated: Evaluated,
    /// Every sample against the truth.
    pub comparisons: Vec<Comparison>,
    /// Every sample's distance to its nearest training sequence (metres).
    pub nearest_m: Vec<Option<f64>>,
    /// The truth's distance to its nearest training sequence (metres).
    pub truth_nearest_m: Option<f64>,
    #[serde(skip)]
    pub measures: PromptMeasures,
    /// The generated motion (kept for pictures; not serialised).
    #[serde(skip)]
    pub motion: Option<Motion>,
}

impl PromptResult {
    /// Measures a prompt's generated `samples` (at least one) and its `truth` of `measurer`'s
    /// object, with each one's nearest neighbour among `reference` (other sequences of the
    /// object, the prompt's own id left out) where given.
    fn measure(
        info: PromptInfo,
        measurer: &Measurer,
        hands: &HandModel,
        samples: &[Motion],
        truth: &Motion,
        reference: Option<&[(usize, MotionTrack)]>,
    ) -> Result<Self> {
        let samples: Vec<Measured> =
            samples.iter().map(|s| measurer.measure_track(s, hands)).collect::<Result<_>>()?;
        let truth = measurer.measure_track(truth, hands)?;
        let others: Option<Vec<&MotionTrack>> =
            reference.map(|r| r.iter().filter(|(id, _)| *id != info.id).map(|(_, t)| t).collect());
        let articulation = Articulation::of(measurer.object().joint());
        let first = samples.first().ok_or_else(|| Error::invalid("eval", "a prompt has no sample"))?;
        let evaluated = Evaluated {
            generated: first.measure.clone(),
            truth: truth.measure.clone(),
            prismatic: articulation == Articulation::Prismatic,
        };
        let truth_nearest_m =
            others.as_deref().and_then(|r| super::paper::nearest_neighbour_m(&truth.track, r));
        let measures = PromptMeasures::new(samples, truth, articulation, others.as_deref())?;
        Ok(Self {
            info,
            seed: None,
            evaluated,
            comparisons: measures.comparisons.clone(),
            nearest_m: measures.nearest_m.clone(),
            truth_nearest_m,
            measures,
            motion: None,
        })
    }
}

/// The hands a sequence has.
fn hands_of(entry: &SequenceEntry) -> Result<Hands> {
    match (entry.left.is_some(), entry.right.is_some()) {
        (true, true) => Ok(Hands::Both),
        (true, false) => Ok(Hands::Left),
        (false, true) => Ok(Hands::Right),
        (false, false) => Err(Error::invalid("synth dataset", format!("sequence {} has no hand", entry.id))),
    }
}

fn info_of(entry: &SequenceEntry) -> PromptInfo {
    PromptInfo {
        id: entry.id,
        object: entry.object.clone(),
        mode: entry.mode.clone(),
        text: entry.text.clone(),
        unseen: entry.unseen,
        held_out_phrasing: entry.held_out_phrasing,
    }
}

/// One measurer (an object's solids) per object, and the object's training sequences as
/// nearest-neighbour references, each built once and shared by all prompts of the object.
struct Objects {
    measurers: HashMap<(String, String), Rc<Measurer>>,
    references: HashMap<(String, String), Rc<Vec<(usize, MotionTrack)>>>,
    /// The dataset whose train split gives the references.
    train: Option<SequenceReader>,
}

impl Objects {
    fn new(train: Option<SequenceReader>) -> Self {
        Self { measurers: HashMap::new(), references: HashMap::new(), train }
    }

    /// The measurer of `object` (`source`: `builtin` or a spec path).
    fn measurer(
        &mut self,
        source: &str,
        object: impl FnOnce() -> Result<ArticulatedObject>,
    ) -> Result<Rc<Measurer>> {
        let object = object()?;
        let key = (source.to_string(), object.name().to_string());
        if let Some(m) = self.measurers.get(&key) {
            return Ok(m.clone());
        }
        let m = Rc::new(Measurer::new(&object)?);
        self.measurers.insert(key, m.clone());
        Ok(m)
    }

    /// The training sequences of `measurer`'s object (from `source`), tracked; `None` without a
    /// training set.
    fn reference(
        &mut self,
        source: &str,
        measurer: &Measurer,
        hands: &HandModel,
    ) -> Result<Option<Rc<Vec<(usize, MotionTrack)>>>> {
        let Some(train) = &mut self.train else { return Ok(None) };
        let key = (source.to_string(), measurer.object().name().to_string());
        if let Some(r) = self.references.get(&key) {
            return Ok(Some(r.clone()));
        }
        let entries: Vec<SequenceEntry> = train
            .index()
            .sequences
            .iter()
            .filter(|s| s.split == Split::Train && s.source == key.0 && s.object == key.1)
            .cloned()
            .collect();
        let mut tracks = Vec::with_capacity(entries.len());
        for entry in &entries {
            tracks.push((entry.id, MotionTrack::joints_of(&train.motion(entry)?, hands)?));
        }
        let r = Rc::new(tracks);
        self.references.insert(key, r.clone());
        Ok(Some(r))
    }
}

/// The first `limit` sequences of `split`, in index order; fails when there is none.
fn prompts_of(index: &DatasetIndex, split: Split, limit: Option<usize>) -> Result<Vec<&SequenceEntry>> {
    let mut entries: Vec<&SequenceEntry> = index.sequences.iter().filter(|s| s.split == split).collect();
    entries.truncate(limit.unwrap_or(usize::MAX));
    if entries.is_empty() {
        return Err(Error::invalid("eval", format!("the dataset has no {} sequences", split.name())));
    }
    Ok(entries)
}

/// Runs `model` on the prompts of `reader`'s split: per prompt the object, the instruction, the
/// hands and the first frame's articulation of its sequence (so generation starts where the
/// truth does) and the truth's hand shapes, then measures both, with the split's training
/// sequences as NN-Rel's reference. `on_prompt(done, total)` reports progress.
pub fn evaluate<B: ModelBackend>(
    b: &B,
    model: &Model<B>,
    reader: &mut SequenceReader,
    train: Option<SequenceReader>,
    options: &EvalOptions,
    on_prompt: &mut dyn FnMut(usize, usize),
) -> Result<Vec<PromptResult>> {
    if options.batch == 0 {
        return Err(Error::invalid("--batch", "at least one prompt per batch"));
    }
    if options.samples == 0 {
        return Err(Error::invalid("--samples", "at least one sample per prompt"));
    }
    let index = reader.index().clone();
    if index.frames != model.config().frames {
        return Err(Error::invalid(
            "eval",
            format!(
                "the dataset has {} frames per sequence, the model {}",
                index.frames,
                model.config().frames
            ),
        ));
    }
    let entries = prompts_of(&index, options.split, options.limit)?;
    let hands = model.hand_model();
    let mut results = Vec::with_capacity(entries.len());
    let mut objects = Objects::new(train);
    for chunk in entries.chunks(options.batch) {
        let mut measurers = Vec::new();
        let mut truths = Vec::new();
        let mut requests = Vec::new();
        for entry in chunk {
            let measurer = objects.measurer(&entry.source, || reader.object(entry))?;
            let object = measurer.object();
            let truth = reader.motion(entry)?;
            let mut r = Request::new(
                if entry.source == "builtin" {
                    ObjectSource::Builtin(entry.object.clone())
                } else {
                    ObjectSource::Object(Arc::new(object.clone()))
                },
                entry.text.clone(),
            );
            r.hands = hands_of(entry)?;
            r.sampler = options.sampler;
            r.guidance = options.guidance;
            r.initial_articulation = entry.articulation[0];
            r.joints = false;
            r.contact_fit = options.contact_fit;
            // The truth's hand shapes, so both are measured with the same hands.
            r.betas_left = truth.left.as_ref().map_or([0.0; NUM_BETAS], |h| h.betas);
            r.betas_right = truth.right.as_ref().map_or([0.0; NUM_BETAS], |h| h.betas);
            for k in 0..options.samples {
                let mut sample = r.clone();
                sample.seed = sample_seed(options.seed, entry.id, k);
                requests.push(sample);
            }
            measurers.push(measurer);
            truths.push(truth);
        }
        let mut motions = model.generate(b, &requests)?.into_iter();
        let prompts = chunk.iter().zip(&measurers).zip(truths).zip(requests.chunks(options.samples));
        for (((entry, measurer), truth), sampled) in prompts {
            let reference = objects.reference(&entry.source, measurer, hands)?;
            let samples: Vec<Motion> = motions.by_ref().take(options.samples).collect();
            let mut result = PromptResult::measure(
                info_of(entry),
                measurer,
                hands,
                &samples,
                &truth,
                reference.as_deref().map(Vec::as_slice),
            )?;
            result.seed = Some(sampled[0].seed);
            result.motion = samples.into_iter().next();
            results.push(result);
            on_prompt(results.len(), entries.len());
        }
    }
    Ok(results)
}

/// The retrieval baseline ([`evaluate_retrieval`]): which training sequence a prompt was given.
#[derive(Clone, Debug, Serialize)]
pub struct Retrieved {
    /// The prompt's sequence id.
    pub id: usize,
    /// The training sequence retrieved for it.
    pub retrieved: usize,
    pub retrieved_text: String,
    /// The cosine similarity of the two instructions' embeddings.
    pub similarity: f32,
}

/// The retrieval baseline, the floor a model's numbers are read against: for each prompt of the
/// split, the training sequence of the same object (same source and name) with the same hands
/// whose instruction's embedding (`embed`, unit rows) is nearest by cosine similarity (ties: the
/// lowest id), measured as the prompt's one sample. A prompt whose object has no training
/// sequence with its hands (the unseen objects) has no retrieval: it is left out and named in
/// the second list with the reason. NN-Rel of a retrieved motion is 0 (it is a training
/// sequence).
pub fn evaluate_retrieval(
    hands: &HandModel,
    reader: &mut SequenceReader,
    train: SequenceReader,
    embed: &mut dyn FnMut(&[&str]) -> Result<Vec<Vec<f32>>>,
    split: Split,
    limit: Option<usize>,
    on_prompt: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<PromptResult>, Vec<Retrieved>, Vec<(usize, String)>)> {
    let index = reader.index().clone();
    let entries = prompts_of(&index, split, limit)?;
    let pool: Vec<SequenceEntry> =
        train.index().sequences.iter().filter(|s| s.split == Split::Train).cloned().collect();
    // One embedding per distinct instruction, prompts and pool together.
    let mut texts: Vec<&str> =
        entries.iter().map(|e| e.text.as_str()).chain(pool.iter().map(|e| e.text.as_str())).collect();
    texts.sort_unstable();
    texts.dedup();
    let mut embedding: HashMap<&str, Vec<f32>> = HashMap::new();
    for chunk in texts.chunks(64) {
        for (text, e) in chunk.iter().zip(embed(chunk)?) {
            embedding.insert(text, e);
        }
    }
    let cosine = |a: &[f32], b: &[f32]| {
        let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt().max(f32::MIN_POSITIVE);
        dot / (norm(a) * norm(b))
    };
    let same_hands = |a: &SequenceEntry, b: &SequenceEntry| {
        a.left.is_some() == b.left.is_some() && a.right.is_some() == b.right.is_some()
    };
    let mut objects = Objects::new(Some(train));
    let (mut results, mut retrieved, mut skipped) = (Vec::new(), Vec::new(), Vec::new());
    for (done, entry) in entries.iter().enumerate() {
        let query = &embedding[entry.text.as_str()];
        let best = pool
            .iter()
            .filter(|c| c.source == entry.source && c.object == entry.object && same_hands(c, entry))
            .map(|c| (c, cosine(query, &embedding[c.text.as_str()])))
            .fold(None::<(&SequenceEntry, f32)>, |best, (c, sim)| match best {
                Some((_, s)) if s >= sim => best,
                _ => Some((c, sim)),
            });
        let Some((found, similarity)) = best else {
            skipped.push((entry.id, format!("no training sequence of '{}' with its hands", entry.object)));
            on_prompt(done + 1, entries.len());
            continue;
        };
        let measurer = objects.measurer(&entry.source, || reader.object(entry))?;
        let truth = reader.motion(entry)?;
        let sample = {
            let train = objects.train.as_mut().expect("given above");
            train.motion(found)?
        };
        let reference = objects.reference(&entry.source, &measurer, hands)?;
        let mut result = PromptResult::measure(
            info_of(entry),
            &measurer,
            hands,
            std::slice::from_ref(&sample),
            &truth,
            reference.as_deref().map(Vec::as_slice),
        )?;
        result.motion = Some(sample);
        results.push(result);
        retrieved.push(Retrieved {
            id: entry.id,
            retrieved: found.id,
            retrieved_text: found.text.clone(),
            similarity,
        });
        on_prompt(done + 1, entries.len());
    }
    Ok((results, retrieved, skipped))
}

/// Motions read from a folder: a dataset (`index.json`, its `split` sequences) or `duethoi.motion/1`
/// files named `ID.json` or `ID_anything.json` (ID: the sequence id; several files of one id are
/// samples of one prompt, in file-name order).
pub enum MotionFolder {
    Dataset { reader: SequenceReader, split: Split },
    Files(BTreeMap<usize, Vec<PathBuf>>),
}

impl MotionFolder {
    /// Opens `dir`: as a dataset where it has an `index.json`, else as motion files.
    pub fn open(dir: &Path, split: Split) -> Result<Self> {
        if dir.join("index.json").is_file() {
            return Ok(Self::Dataset { reader: SequenceReader::open(dir)?, split });
        }
        let listing =
            std::fs::read_dir(dir).map_err(|source| Error::Io { path: dir.to_path_buf(), source })?;
        let mut files: BTreeMap<usize, Vec<PathBuf>> = BTreeMap::new();
        for item in listing {
            let path = item.map_err(|source| Error::Io { path: dir.to_path_buf(), source })?.path();
            if path.extension().and_then(|e| e.to_str()) != Some("json") {
                continue;
            }
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
            let digits: String = stem.chars().take_while(char::is_ascii_digit).collect();
            let rest = &stem[digits.len()..];
            match digits.parse::<usize>() {
                Ok(id) if rest.is_empty() || rest.starts_with('_') => files.entry(id).or_default().push(path),
                _ => {
                    return Err(Error::invalid(
                        "eval",
                        format!(
                            "{}: a motion file's name must start with its sequence id (ID.json or ID_anything.json)",
                            path.display()
                        ),
                    ))
                }
            }
        }
        if files.is_empty() {
            return Err(Error::invalid(
                "eval",
                format!("{} has neither an index.json nor motion files (ID.json)", dir.display()),
            ));
        }
        for paths in files.values_mut() {
            paths.sort();
        }
        Ok(Self::Files(files))
    }

    /// The ids it holds, ascending.
    fn ids(&self) -> Vec<usize> {
        match self {
            Self::Dataset { reader, split } => {
                let mut ids: Vec<usize> =
                    reader.index().sequences.iter().filter(|s| s.split == *split).map(|s| s.id).collect();
                ids.sort_unstable();
                ids
            }
            Self::Files(files) => files.keys().copied().collect(),
        }
    }

    fn entry(&self, id: usize) -> Option<SequenceEntry> {
        match self {
            Self::Dataset { reader, .. } => reader.index().sequences.iter().find(|s| s.id == id).cloned(),
            Self::Files(_) => None,
        }
    }

    /// The motions of `id` (one per sample).
    fn motions(&mut self, id: usize) -> Result<Vec<Motion>> {
        match self {
            Self::Dataset { reader, .. } => {
                let entry = reader.index().sequences.iter().find(|s| s.id == id).cloned();
                let entry = entry.ok_or_else(|| Error::invalid("eval", format!("no sequence {id}")))?;
                Ok(vec![reader.motion(&entry)?])
            }
            Self::Files(files) => {
                files.get(&id).into_iter().flatten().map(|p| Motion::read_json(p)).collect()
            }
        }
    }
}

/// The dataset's mode name for a motion of `object` with the hands it has.
fn mode_of(motion: &Motion, object: &ArticulatedObject) -> String {
    let hands = if motion.left.is_some() && motion.right.is_some() { "bimanual" } else { "single" };
    let kind = if Articulation::of(object.joint()) == Articulation::Rigid { "rigid" } else { "articulated" };
    format!("{hands}_{kind}")
}

/// Measures the motions of `predicted` against those of `truth` with the same ids (every id of
/// `predicted` must have one ground truth), with `train`'s training sequences as NN-Rel's
/// reference. A motion file's object is the ground truth's dataset entry's, else the built-in
/// of its name, else `object` (a user object). At most `limit` prompts, in id order.
pub fn evaluate_files(
    predicted: &mut MotionFolder,
    truth: &mut MotionFolder,
    train: Option<SequenceReader>,
    hands: &HandModel,
    object: Option<&ArticulatedObject>,
    limit: Option<usize>,
    on_prompt: &mut dyn FnMut(usize, usize),
) -> Result<Vec<PromptResult>> {
    let mut ids = predicted.ids();
    ids.truncate(limit.unwrap_or(usize::MAX));
    if ids.is_empty() {
        return Err(Error::invalid("eval", "--pred holds no motion to evaluate"));
    }
    let truth_ids = truth.ids();
    if let Some(missing) = ids.iter().find(|id| truth_ids.binary_search(id).is_err()) {
        return Err(Error::invalid(
            "eval",
            format!("sequence {missing} of --pred has no ground truth in --gt"),
        ));
    }
    let mut objects = Objects::new(train);
    let mut results = Vec::with_capacity(ids.len());
    for &id in &ids {
        let samples = predicted.motions(id)?;
        let truths = truth.motions(id)?;
        let [truth_motion] = <[Motion; 1]>::try_from(truths).map_err(|t| {
            Error::invalid("eval", format!("sequence {id} has {} ground truths in --gt, not one", t.len()))
        })?;
        let entry = truth.entry(id);
        let (source, info) = match &entry {
            Some(entry) => (entry.source.clone(), Some(info_of(entry))),
            None => (truth_motion.object.origin.name().to_string(), None),
        };
        let measurer = objects.measurer(&source, || match (&entry, &truth, truth_motion.object.origin) {
            (Some(entry), MotionFolder::Dataset { reader, .. }, _) => reader.object(entry),
            (_, _, ObjectOrigin::Builtin) => library::builtin(&truth_motion.object.name),
            (_, _, ObjectOrigin::User) => object.cloned().ok_or_else(|| {
                Error::invalid(
                    "eval",
                    format!(
                        "sequence {id} shows the user object '{}': give its spec with --object-file",
                        truth_motion.object.name
                    ),
                )
            }),
        })?;
        let info = info.unwrap_or_else(|| PromptInfo {
            id,
            object: truth_motion.object.name.clone(),
            mode: mode_of(&truth_motion, measurer.object()),
            text: truth_motion.text.clone(),
            unseen: false,
            held_out_phrasing: false,
        });
        let reference = objects.reference(&source, &measurer, hands)?;
        results.push(PromptResult::measure(
            info,
            &measurer,
            hands,
            &samples,
            &truth_motion,
            reference.as_deref().map(Vec::as_slice),
        )?);
        on_prompt(results.len(), ids.len());
    }
    Ok(results)
}

/// The paper's name of a dataset mode.
pub fn paper_mode_name(mode: &str) -> &str {
    match mode {
        "bimanual_articulated" => "Bim.-Art.",
        "bimanual_rigid" => "Bim.-Rig.",
        "single_articulated" => "Single-Art.",
        "single_rigid" => "Single-Rig.",
        other => other,
    }
}

/// One row of a report: a set of prompts, the paper's metrics and the checks of their generated
/// motion and of their ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub name: String,
    pub prompts: usize,
    pub metrics: PaperMetrics,
    pub truth_metrics: PaperMetrics,
    pub checks: Vec<Check>,
    pub truth_checks: Vec<Check>,
}

/// The rows of a report: one per mode in the paper's order (Bim.-Art., Bim.-Rig., Single-Art.,
/// Single-Rig.), then the unseen objects and the held-out phrasings where there are any, then
/// all prompts.
pub fn report_rows(results: &[PromptResult]) -> Result<Vec<Row>> {
    let order = ["bimanual_articulated", "bimanual_rigid", "single_articulated", "single_rigid"];
    let mut modes: Vec<&str> = results.iter().map(|r| r.info.mode.as_str()).collect();
    modes.sort_by_key(|m| (order.iter().position(|o| o == m).unwrap_or(order.len()), *m));
    modes.dedup();
    type Filter<'a> = Box<dyn Fn(&PromptResult) -> bool + 'a>;
    let mut sets: Vec<(String, Filter)> = modes
        .into_iter()
        .map(|mode| {
            (
                paper_mode_name(mode).to_string(),
                Box::new(move |r: &PromptResult| r.info.mode == mode) as Filter,
            )
        })
        .collect();
    sets.push(("unseen objects".into(), Box::new(|r: &PromptResult| r.info.unseen)));
    sets.push(("held-out phrasings".into(), Box::new(|r: &PromptResult| r.info.held_out_phrasing)));
    sets.push(("all".into(), Box::new(|_: &PromptResult| true)));
    let mut rows = Vec::new();
    for (name, keep) in sets {
        let chosen: Vec<&PromptResult> = results.iter().filter(|r| keep(r)).collect();
        if chosen.is_empty() {
            continue;
        }
        let measures: Vec<&PromptMeasures> = chosen.iter().map(|r| &r.measures).collect();
        let truths: Vec<PromptMeasures> =
            chosen.iter().map(|r| r.measures.truth_as_sample(r.truth_nearest_m)).collect::<Result<_>>()?;
        let evaluated: Vec<Evaluated> = chosen.iter().map(|r| r.evaluated.clone()).collect();
        rows.push(Row {
            name,
            prompts: chosen.len(),
            metrics: paper_metrics(&measures),
            truth_metrics: paper_metrics(&truths.iter().collect::<Vec<_>>()),
            checks: checks(&evaluated),
            truth_checks: checks(&truth_as_generated(&evaluated)),
        });
    }
    Ok(rows)
}
