//! The dataset: generating N sequences (in parallel, deterministic given the seed), splitting
//! them, embedding their instructions, and writing shards of safetensors with a JSON index
//! (`docs/synth.md` has the format). The dataset is written into a staging folder beside `out`
//! and moved into place at the end, so a failed or interrupted (SIGINT, SIGTERM) run leaves no
//! half-written dataset; the staging folder of a killed run is removed by the next run.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::kinematics::HandKinematics;
use super::labels::{label, PointGrid};
use super::language::{instruction, template_ids};
use super::scene::SynthObject;
use super::script::{rng_key, slot, Banks, Draw, Failure, Handling, Mode, Scripted, Scripter};
use crate::error::{Error, Result};
use crate::hand::{HandModel, Side, NUM_BETAS, NUM_OUTPUT_JOINTS, POSE_ROT6D_LEN};
use crate::object::{library, ArticulatedObject, PartId};

/// The dataset format's name, in the index and each shard's metadata.
pub const SYNTH_FORMAT: &str = "duethoi.synth/1";
/// The index file in a dataset folder.
pub const INDEX_FILE: &str = "index.json";
/// The dataset's folder of object specs (`duethoi.object/1` JSON + OBJ part meshes at γ = 0).
pub const OBJECTS_DIR: &str = "objects";

/// Streams of the dataset seed's random numbers.
const SPLIT_STREAM: u64 = 1;
const SEQUENCE_STREAM: u64 = 2;
const TRIAL_STREAM: u64 = 3;
/// Trial scripts per (object, mode) pair before a run; a pair none of them can script is left out.
const TRIAL_SCRIPTS: u64 = 16;
/// Scripting attempts per sequence, and per drawn (object, mode) pair within them. A pair whose
/// scripts pass one time in four (the two-hand laptop opening) fails 32 in a row once in 10^4.
const SEQUENCE_DRAWS: usize = 32;
const PAIR_ATTEMPTS: usize = 4;
/// The shortest sequence that can reach, grasp, move and release, in frames.
const MIN_FRAMES: usize = 16;
/// The frame rates the generator makes and the reader accepts.
const FPS_RANGE: std::ops::RangeInclusive<f32> = 5.0..=240.0;

/// What to generate.
#[derive(Clone, Debug)]
pub struct SynthOptions {
    /// The dataset folder to create (must not exist, or be empty).
    pub out: PathBuf,
    pub sequences: usize,
    pub seed: u64,
    /// Built-in object names or paths of user object specs (`*.json`); empty = the whole library.
    pub objects: Vec<String>,
    /// Modes to generate; empty = all four.
    pub modes: Vec<Mode>,
    pub frames: usize,
    pub fps: f32,
    /// Label points per object (M).
    pub points: usize,
    /// Sequences per shard.
    pub shard_size: usize,
    /// Fractions of sequences in the validation and test splits (the rest train).
    pub val_fraction: f32,
    pub test_fraction: f32,
    /// `None`: this process writes the whole dataset into a staging folder renamed to `out`
    /// when complete. `Some(part)`: one task of several writes its part of the shard files
    /// (shard `s` is in part `s mod N`) into `out` itself, resumably, and whichever task finds
    /// every shard there writes the index (docs/synth.md, "Sharded runs").
    pub task: Option<crate::batch::Shard>,
}

/// The data split of a sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// One sequence's entry in the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceEntry {
    pub id: usize,
    pub split: Split,
    pub shard: usize,
    pub row: usize,
    pub object: String,
    /// `builtin`, or the path of the user spec the object was loaded from.
    pub source: String,
    pub category: String,
    pub unseen: bool,
    pub mode: String,
    /// What each hand does: `actuate`, `steady`, `hold`, or absent.
    pub left: Option<String>,
    pub right: Option<String>,
    pub verb: String,
    pub text: String,
    pub template: String,
    pub held_out_phrasing: bool,
    /// The articulation at the first and last frame.
    pub articulation: [f32; 2],
    /// Label points in contact.
    pub contact_points: usize,
    pub attempts: u32,
}

/// One shard's entry in the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    pub file: String,
    pub first: usize,
    pub sequences: usize,
}

/// The dataset index (`index.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetIndex {
    pub format: String,
    pub generator: String,
    pub seed: u64,
    pub fps: f32,
    pub frames: usize,
    pub points: usize,
    pub text_dim: usize,
    pub hand_rig: String,
    pub objects: Vec<String>,
    pub modes: Vec<String>,
    pub splits: BTreeMap<String, usize>,
    /// Template ids kept out of training.
    pub held_out_templates: Vec<String>,
    /// Grasps found per object, hand and role.
    pub grasp_banks: Vec<BankEntry>,
    /// Per (object, mode) pair asked for: how many sequences it got, and why it got none.
    #[serde(default)]
    pub coverage: Vec<CoverageEntry>,
    pub shards: Vec<ShardEntry>,
    pub sequences: Vec<SequenceEntry>,
}

/// One (object, mode) pair of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoverageEntry {
    pub object: String,
    pub mode: String,
    /// Sequences of the pair in the dataset.
    pub sequences: usize,
    /// Times the pair was drawn for a sequence (each draw tries up to 40 scripts).
    pub drawn: usize,
    /// Why the pair has no sequence: left out before the run (no grasps, or its trial scripts
    /// failed) or every draw failed; the most frequent failure. `None` when it has sequences.
    pub left_out: Option<String>,
}

/// How many grasps a bank holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BankEntry {
    pub object: String,
    pub hand: String,
    pub role: String,
    pub grasps: usize,
}

impl DatasetIndex {
    /// Reads `dir/index.json` and checks that it describes a dataset: its format, sizes within
    /// the generator's ranges and the engine's limits, known modes, shards that tile the
    /// sequences in order, and each sequence's id, shard, row, object, mode and the split counts
    /// consistent with the rest. A problem is an [`Error::InvalidArgument`] naming the file and
    /// the field (`sequences[12].row`).
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(INDEX_FILE);
        crate::limits::check_file_size(&path)?;
        let text = fs::read_to_string(&path).map_err(|source| Error::Io { path: path.clone(), source })?;
        let index: DatasetIndex = serde_json::from_str(&text).map_err(|e| {
            Error::invalid("synth dataset", format!("{}: not a dataset index: {e}", path.display()))
        })?;
        if index.format != SYNTH_FORMAT {
            return Err(Error::invalid(
                "synth dataset",
                format!("{}: format is '{}', expected '{SYNTH_FORMAT}'", path.display(), index.format),
            ));
        }
        index.check().map_err(|m| Error::invalid("synth dataset", format!("{}: {m}", path.display())))?;
        Ok(index)
    }

    /// Everything [`DatasetIndex::read`] checks past the format; the message names the field.
    fn check(&self) -> std::result::Result<(), String> {
        use crate::limits::{MAX_FRAMES, MAX_POINTS, MAX_WIDTH};
        if !FPS_RANGE.contains(&self.fps) {
            return Err(format!("fps = {} is outside {FPS_RANGE:?}", self.fps));
        }
        for (field, value, range) in [
            ("frames", self.frames, MIN_FRAMES..=MAX_FRAMES),
            ("points", self.points, 1..=MAX_POINTS),
            ("text_dim", self.text_dim, 1..=MAX_WIDTH),
        ] {
            if !range.contains(&value) {
                return Err(format!("{field} = {value} is outside {range:?}"));
            }
        }
        if let Some(m) = self.modes.iter().find(|m| Mode::from_name(m).is_none()) {
            let known = Mode::ALL.map(|m| m.name()).join(", ");
            return Err(format!("modes: unknown mode '{m}' (the modes are {known})"));
        }
        let mut next = 0;
        for (k, shard) in self.shards.iter().enumerate() {
            if shard.file.is_empty() || shard.file.contains(['/', '\\']) || shard.file.starts_with('.') {
                return Err(format!(
                    "shards[{k}].file = {:?} is not a file name in the dataset folder",
                    shard.file
                ));
            }
            if shard.first != next || shard.sequences == 0 {
                return Err(format!(
                    "shards[{k}]: first = {}, sequences = {}; shards must tile the sequences in order \
                     (this one should start at {next} and hold at least one)",
                    shard.first, shard.sequences
                ));
            }
            next += shard.sequences;
        }
        if next != self.sequences.len() {
            return Err(format!(
                "the shards hold {next} sequences but the index lists {}",
                self.sequences.len()
            ));
        }
        for (i, e) in self.sequences.iter().enumerate() {
            let field = |name: &str| format!("sequences[{i}].{name}");
            if e.id != i {
                return Err(format!("{} = {}, expected {i} (ids count from 0 in order)", field("id"), e.id));
            }
            let Some(shard) = self.shards.get(e.shard) else {
                return Err(format!(
                    "{} = {} but there are {} shards",
                    field("shard"),
                    e.shard,
                    self.shards.len()
                ));
            };
            if shard.first + e.row != i {
                return Err(format!(
                    "{} = {}: shard {} holds sequences {}..{}, so sequence {i} is its row {}",
                    field("row"),
                    e.row,
                    e.shard,
                    shard.first,
                    shard.first + shard.sequences,
                    i.wrapping_sub(shard.first)
                ));
            }
            if !self.objects.contains(&e.object) {
                return Err(format!("{} = '{}' is not in the index's objects", field("object"), e.object));
            }
            if !self.modes.contains(&e.mode) {
                return Err(format!("{} = '{}' is not in the index's modes", field("mode"), e.mode));
            }
        }
        for split in Split::ALL {
            let counted = self.sequences.iter().filter(|e| e.split == split).count();
            let stated = self.splits.get(split.name()).copied();
            if stated != Some(counted) {
                return Err(format!(
                    "splits.{} = {stated:?} but {counted} sequences are in that split",
                    split.name()
                ));
            }
        }
        if let Some(extra) = self.splits.keys().find(|k| Split::ALL.iter().all(|s| s.name() != k.as_str())) {
            return Err(format!("splits: unknown split '{extra}' (the splits are train, val, test)"));
        }
        Ok(())
    }
}

/// Loads the objects named in `names` (all built-ins when empty) for the generator.
pub(crate) fn load_objects(names: &[String], points: usize) -> Result<Vec<SynthObject>> {
    let named: Vec<(ArticulatedObject, String)> = if names.is_empty() {
        library::library()?.into_iter().map(|o| (o, "builtin".to_owned())).collect()
    } else {
        names
            .iter()
            .map(|name| {
                let (object, spec) = library::builtin_or_spec(name)?;
                Ok((object, spec.map_or_else(|| "builtin".to_owned(), |_| name.clone())))
            })
            .collect::<Result<_>>()?
    };
    let mut seen = std::collections::HashSet::new();
    for (object, _) in &named {
        if !seen.insert(object.name().to_owned()) {
            return Err(Error::invalid("synth", format!("object '{}' is named twice", object.name())));
        }
    }
    named.into_par_iter().map(|(object, source)| SynthObject::new(object, source, points)).collect()
}

/// The handling verbs of an object that the generator can script.
pub(crate) fn scriptable_verbs(object: &SynthObject) -> Vec<String> {
    object.object.info().wording.handling.iter().filter(|v| Handling::of(v).is_some()).cloned().collect()
}

/// The handling verbs of `object`'s wording that no scripted motion shows.
fn skipped_verbs(object: &SynthObject) -> Vec<String> {
    object.object.info().wording.handling.iter().filter(|v| Handling::of(v).is_none()).cloned().collect()
}

/// Turns instructions into embeddings, `[texts][dim]` (the CLI passes the MiniLM text encoder).
pub type Embedder<'a> = dyn Fn(&[&str]) -> Result<Vec<Vec<f32>>> + 'a;

/// What a run did, for the CLI.
#[derive(Clone, Debug)]
pub struct SynthSummary {
    /// The dataset's index; `None` while a sharded run's other parts are missing.
    pub index: Option<DatasetIndex>,
    /// Shard files this run wrote, found written by an earlier run (skipped), and missing
    /// (other parts', not yet written).
    pub shards_written: usize,
    pub shards_done_before: usize,
    pub shards_missing: usize,
    /// (object, mode) pairs without a sequence, with the reason.
    pub unsupported: Vec<(String, Mode, String)>,
    /// Per object, the handling verbs of its wording the generator cannot show (a screw cap
    /// opened, a phone called with), which no sequence uses.
    pub skipped_verbs: Vec<(String, Vec<String>)>,
    pub unique_texts: usize,
}

/// How the draws of one (object, mode) pair went: times drawn, times scripted, failures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct PairDraws {
    drawn: usize,
    scripted: usize,
    failures: BTreeMap<Failure, usize>,
}

/// What one shard adds to the index: kept in memory by a single run, and written beside the
/// shard (`parts/shard-NNNNN.json`) by a sharded one, for the task that writes the index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct ShardRecord {
    shard: ShardEntry,
    sequences: Vec<SequenceEntry>,
    /// Per kept pair, in the run's pair order.
    draws: Vec<PairDraws>,
    /// The shard's distinct instructions, sorted.
    texts: Vec<String>,
    text_dim: usize,
}

/// The folder of a sharded run's shard records and its options file.
const PARTS_DIR: &str = "parts";
const RUN_FILE: &str = "run.json";

/// One generated, labelled sequence before it is written.
struct Sample {
    entry: SequenceEntry,
    scripted: Scripted,
    joints: [Vec<[glam::Vec3; NUM_OUTPUT_JOINTS]>; 2],
    contact: Vec<bool>,
    /// The (pair index, failure) of every draw this sequence made, the last one successful.
    draws: Vec<(usize, Option<Failure>)>,
}

/// Generates the dataset of `options` with the hand `model`; `embed` turns instructions into
/// embeddings (`[texts][dim]`); `progress(stage, done, total)` is called as each stage starts
/// and, for the stage `sequences`, with 0 and then as sequences finish.
pub fn synthesize(
    options: &SynthOptions,
    model: &HandModel,
    hand_rig_name: &str,
    embed: &Embedder<'_>,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<SynthSummary> {
    check_options(options)?;
    if options.task.is_some() {
        prepare_shared_out(options, hand_rig_name)?;
        return synthesize_into(options, model, hand_rig_name, embed, progress, &options.out);
    }
    let staging = prepare_out(&options.out)?;
    let result = synthesize_into(options, model, hand_rig_name, embed, progress, &staging);
    match result {
        Ok(summary) => {
            if options.out.exists() {
                fs::remove_dir(&options.out)
                    .map_err(|source| Error::Io { path: options.out.clone(), source })?;
            }
            fs::rename(&staging, &options.out)
                .map_err(|source| Error::Io { path: options.out.clone(), source })?;
            Ok(summary)
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

/// What decides a dataset's bytes, as a sharded run records it in `parts/run.json`: every task
/// of one dataset must agree on it.
fn run_record(o: &SynthOptions, hand_rig_name: &str) -> serde_json::Value {
    serde_json::json!({
        "format": SYNTH_FORMAT,
        "generator": format!("duethoi {}", env!("CARGO_PKG_VERSION")),
        "sequences": o.sequences,
        "seed": o.seed,
        "objects": o.objects,
        "modes": o.modes.iter().map(|m| m.name()).collect::<Vec<_>>(),
        "frames": o.frames,
        "fps": o.fps,
        "points": o.points,
        "shard_size": o.shard_size,
        "val_fraction": o.val_fraction,
        "test_fraction": o.test_fraction,
        "hand_rig": hand_rig_name,
    })
}

/// Makes or checks the folder a sharded run shares with its other tasks: new or empty, or
/// holding the same run's `parts/run.json` (and what its tasks wrote).
fn prepare_shared_out(o: &SynthOptions, hand_rig_name: &str) -> Result<()> {
    let out = &o.out;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    let parts = out.join(PARTS_DIR);
    let run_file = parts.join(RUN_FILE);
    let record = run_record(o, hand_rig_name);
    let text =
        serde_json::to_string_pretty(&record).map_err(|e| Error::invalid("synth", e.to_string()))? + "\n";
    if !run_file.is_file() {
        if out.is_dir() && fs::read_dir(out).map_err(io(out))?.next().is_some() && !parts.is_dir() {
            return Err(Error::invalid(
                "synth",
                format!("{} exists and holds no sharded run; give a new folder", out.display()),
            ));
        }
        fs::create_dir_all(&parts).map_err(io(&parts))?;
        // Written whole beside it, then linked into place only if no task was first: of tasks
        // starting together one record wins, and the others compare theirs against it.
        let temp = crate::files::partial_path(&run_file);
        fs::File::create(&temp)
            .and_then(|mut f| std::io::Write::write_all(&mut f, text.as_bytes()).and_then(|()| f.sync_all()))
            .map_err(io(&temp))?;
        let linked = fs::hard_link(&temp, &run_file);
        let _ = fs::remove_file(&temp);
        match linked {
            Ok(()) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(source) => return Err(Error::Io { path: run_file, source }),
        }
    }
    let found = fs::read_to_string(&run_file).map_err(io(&run_file))?;
    if found != text {
        return Err(Error::invalid(
            "synth",
            format!(
                "{} belongs to another run (its options, generator or hand rig differ); give the \
                 options it was started with, or a new folder",
                run_file.display()
            ),
        ));
    }
    Ok(())
}

fn check_options(o: &SynthOptions) -> Result<()> {
    let bad = |m: String| Err(Error::invalid("synth", m));
    if o.sequences == 0 {
        return bad("--sequences must be at least 1".into());
    }
    use crate::limits::{check, MAX_FRAMES, MAX_POINTS, MAX_SEQUENCES, MAX_SHARD_SEQUENCES};
    check("--sequences", o.sequences, MAX_SEQUENCES, "MAX_SEQUENCES")?;
    check("--frames", o.frames, MAX_FRAMES, "MAX_FRAMES")?;
    check("--points", o.points, MAX_POINTS, "MAX_POINTS")?;
    check("--shard-size", o.shard_size, MAX_SHARD_SEQUENCES, "MAX_SHARD_SEQUENCES")?;
    crate::limits::check_memory(
        format!("a shard of {} sequences at {} frames and {} points", o.shard_size, o.frames, o.points),
        shard_bytes(o),
    )?;
    if o.frames < MIN_FRAMES {
        return bad(format!(
            "--frames must be at least {MIN_FRAMES} to reach, grasp, move and release, got {}",
            o.frames
        ));
    }
    if !FPS_RANGE.contains(&o.fps) {
        return bad(format!("--fps must be in {FPS_RANGE:?}, got {}", o.fps));
    }
    let seconds = o.frames as f32 / o.fps;
    if seconds < 2.0 {
        return bad(format!(
            "{} frames at {} fps last {seconds:.2} s; a scripted sequence needs at least 2 s",
            o.frames, o.fps
        ));
    }
    if o.points == 0 || o.shard_size == 0 {
        return bad("--points and --shard-size must be at least 1".into());
    }
    let (v, t) = (o.val_fraction, o.test_fraction);
    if !(v.is_finite() && t.is_finite() && v >= 0.0 && t >= 0.0 && v + t < 1.0) {
        return bad(format!("the val and test fractions must be ≥ 0 and sum below 1, got {v} and {t}"));
    }
    Ok(())
}

/// About how much memory one shard takes while it is built: its tensors (`write_shard`) for
/// `shard_size` sequences, three times over (the samples, the tensors, the serialised file).
fn shard_bytes(o: &SynthOptions) -> u64 {
    let (n, m) = (o.frames as u64, o.points as u64);
    let floats = n * (10 + 2 * (3 + POSE_ROT6D_LEN as u64 + 3 * NUM_OUTPUT_JOINTS as u64)) + 3 * m + 404;
    let bytes = 4 * floats + 2 * n + 2 * m + 3;
    3 * o.shard_size as u64 * bytes
}

/// Checks `out` can take a dataset and makes the staging folder beside it.
fn prepare_out(out: &Path) -> Result<PathBuf> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    if out.exists() {
        let mut entries = fs::read_dir(out).map_err(io(out))?;
        if entries.next().is_some() {
            return Err(Error::invalid(
                "synth",
                format!("{} exists and is not empty; give a new folder (nothing was written)", out.display()),
            ));
        }
    }
    if out.file_name().is_none() {
        return Err(Error::invalid("synth", format!("{} is not a folder path", out.display())));
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !parent.is_dir() {
        return Err(Error::invalid(
            "synth",
            format!("the parent folder {} does not exist", parent.display()),
        ));
    }
    // A killed run could not remove its staging folder; the next run in the same place does.
    crate::files::remove_stale_partials(&[out.to_path_buf()])?;
    let staging = crate::files::partial_path(out);
    if staging.exists() {
        fs::remove_dir_all(&staging).map_err(io(&staging))?;
    }
    fs::create_dir(&staging).map_err(io(&staging))?;
    Ok(staging)
}

fn synthesize_into(
    options: &SynthOptions,
    model: &HandModel,
    hand_rig_name: &str,
    embed: &Embedder<'_>,
    progress: &mut dyn FnMut(&str, usize, usize),
    staging: &Path,
) -> Result<SynthSummary> {
    let modes: Vec<Mode> = if options.modes.is_empty() { Mode::ALL.to_vec() } else { options.modes.clone() };
    progress("objects", 0, 1);
    let objects = load_objects(&options.objects, options.points)?;
    let kins = [HandKinematics::new(model.rig(Side::Left))?, HandKinematics::new(model.rig(Side::Right))?];
    progress("grasps", 0, 1);
    let verbs: Vec<Vec<String>> = objects.iter().map(scriptable_verbs).collect();
    let handlings: Vec<Vec<Handling>> =
        verbs.iter().map(|v| v.iter().filter_map(|v| Handling::of(v)).collect()).collect();
    let banks = Banks::build(&objects, &kins, &modes, &handlings, options.seed);
    crate::interrupt::check("synth")?;
    // Every pair that makes sense (a rigid object has no articulated modes), and why a pair
    // is left out before the run.
    let mut pairs = Vec::new();
    let mut left_out: Vec<((usize, Mode), String)> = Vec::new();
    for (o, object) in objects.iter().enumerate() {
        for &mode in &modes {
            if mode.articulated() && !object.articulated() {
                continue;
            }
            if banks.supports(o, mode, &handlings[o]) {
                pairs.push((o, mode));
            } else if handlings[o].is_empty() && !mode.articulated() {
                left_out.push(((o, mode), Failure::NoVerb.reason().to_owned()));
            } else {
                left_out.push(((o, mode), "no grasp passed the search".to_owned()));
            }
        }
    }
    let scripter = Scripter {
        objects: &objects,
        kins: &kins,
        banks: &banks,
        frames: options.frames,
        fps: options.fps,
        refits: Default::default(),
    };
    // A pair whose trial scripts all fail the checks is left out rather than stalling the run.
    let trials: Vec<std::result::Result<(), Failure>> = pairs
        .par_iter()
        .map(|&(o, mode)| {
            let mut last = Ok(());
            for t in 0..TRIAL_SCRIPTS {
                if crate::interrupt::requested() {
                    break; // checked below
                }
                let mut draw =
                    Draw::new(options.seed, rng_key(&[TRIAL_STREAM, o as u64, mode.code() as u64, t]));
                match scripter.script(o, mode, &verbs[o], &mut draw) {
                    Ok(_) => return Ok(()),
                    Err(f) => last = Err(f),
                }
            }
            last
        })
        .collect();
    crate::interrupt::check("synth")?;
    let mut kept = Vec::new();
    for (pair, trial) in pairs.into_iter().zip(trials) {
        match trial {
            Ok(()) => kept.push(pair),
            Err(f) => left_out.push((pair, format!("{TRIAL_SCRIPTS} trial scripts failed: {}", f.reason()))),
        }
    }
    let pairs = kept;
    if pairs.is_empty() {
        let why: Vec<String> = left_out
            .iter()
            .map(|((o, m), why)| format!("{} on '{}': {why}", m.name(), objects[*o].name()))
            .collect();
        return Err(Error::invalid(
            "synth",
            format!("no object supports any of the requested modes ({})", why.join("; ")),
        ));
    }
    let grids: Vec<PointGrid> = objects.iter().map(PointGrid::new).collect();

    let shard_count = options.sequences.div_ceil(options.shard_size);
    let sharded = options.task.is_some();
    let owns = |shard: usize| options.task.is_none_or(|t| t.owns(shard));
    let shard_file = |shard: usize| format!("shard-{shard:05}.safetensors");
    let record_path = |shard: usize| staging.join(PARTS_DIR).join(format!("shard-{shard:05}.json"));
    let shard_len = |shard: usize| options.shard_size.min(options.sequences - shard * options.shard_size);
    // A shard is done when its record is there (written after the shard file) and the file too.
    let finished = |shard: usize| -> Result<Option<ShardRecord>> {
        let path = record_path(shard);
        let Ok(text) = fs::read_to_string(&path) else { return Ok(None) };
        let record: ShardRecord = serde_json::from_str(&text)
            .map_err(|e| Error::invalid("synth", format!("{}: not a shard record ({e})", path.display())))?;
        Ok(staging.join(&record.shard.file).is_file().then_some(record))
    };
    let mine: Vec<usize> = (0..shard_count).filter(|&shard| owns(shard)).collect();
    let mut records: Vec<Option<ShardRecord>> = vec![None; shard_count];
    let (mut written, mut done_before) = (0, 0);
    let total: usize = mine.iter().map(|&shard| shard_len(shard)).sum();
    let mut done = 0;
    progress("sequences", 0, total);
    for &shard in &mine {
        let (first, count) = (shard * options.shard_size, shard_len(shard));
        if sharded {
            if let Some(record) = finished(shard)? {
                records[shard] = Some(record);
                done_before += 1;
                done += count;
                progress("sequences", done, total);
                continue;
            }
        }
        // Progress per finished sequence; the samples are the same with or without it.
        let samples: Vec<Sample> = super::progress::counting(
            |finished| {
                (first..first + count)
                    .into_par_iter()
                    .map(|id| {
                        sample(options, &scripter, &grids, &pairs, &verbs, id).map(|mut s| {
                            s.entry.shard = shard;
                            s.entry.row = id - first;
                            s
                        })
                    })
                    .inspect(|_| _ = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
                    .collect::<Result<_>>()
            },
            &mut |n| progress("sequences", done + n, total),
        )?;
        // The shard's own instructions, sorted, 32 to a call: a shard's bytes depend on nothing
        // before it, so the tasks of a sharded run write what one process would.
        let mut texts: Vec<&str> = samples.iter().map(|s| s.entry.text.as_str()).collect();
        texts.sort_unstable();
        texts.dedup();
        let mut embeddings: HashMap<String, Vec<f32>> = HashMap::new();
        let mut text_dim = 0;
        for batch in texts.chunks(32) {
            for (text, e) in batch.iter().zip(embed(batch)?) {
                text_dim = e.len();
                embeddings.insert((*text).to_owned(), e);
            }
        }
        let file = shard_file(shard);
        write_shard(&staging.join(&file), &samples, &objects, &embeddings, options)?;
        let mut draws = vec![PairDraws::default(); pairs.len()];
        for sample in &samples {
            for &(pair, failure) in &sample.draws {
                let tally = &mut draws[pair];
                tally.drawn += 1;
                match failure {
                    None => tally.scripted += 1,
                    Some(f) => *tally.failures.entry(f).or_default() += 1,
                }
            }
        }
        let texts: Vec<String> = texts.iter().map(|t| (*t).to_owned()).collect();
        let record = ShardRecord {
            shard: ShardEntry { file, first, sequences: count },
            sequences: samples.into_iter().map(|s| s.entry).collect(),
            draws,
            texts,
            text_dim,
        };
        if sharded {
            let json = serde_json::to_string(&record).map_err(|e| Error::invalid("synth", e.to_string()))?;
            crate::files::write_atomically(&record_path(shard), json.as_bytes())?;
        }
        records[shard] = Some(record);
        written += 1;
        done += count;
        progress("sequences", done, total);
    }
    if sharded {
        for (shard, record) in records.iter_mut().enumerate() {
            if record.is_none() {
                *record = finished(shard)?;
            }
        }
    }
    let skipped_verbs = objects
        .iter()
        .filter_map(|object| {
            let skipped = skipped_verbs(object);
            (!skipped.is_empty()).then(|| (object.name().to_owned(), skipped))
        })
        .collect();
    let missing = records.iter().filter(|r| r.is_none()).count();
    if missing > 0 {
        return Ok(SynthSummary {
            index: None,
            shards_written: written,
            shards_done_before: done_before,
            shards_missing: missing,
            unsupported: Vec::new(),
            skipped_verbs,
            unique_texts: 0,
        });
    }
    let records: Vec<ShardRecord> = records.into_iter().flatten().collect();
    let text_dim = records.iter().map(|r| r.text_dim).find(|&d| d > 0).unwrap_or(0);
    let unique_texts = records.iter().flat_map(|r| &r.texts).collect::<std::collections::HashSet<_>>().len();
    let mut draws = vec![PairDraws::default(); pairs.len()];
    for record in &records {
        if record.draws.len() != pairs.len() {
            return Err(Error::invalid(
                "synth",
                format!("the record of {} counts another set of object-mode pairs", record.shard.file),
            ));
        }
        for (sum, d) in draws.iter_mut().zip(&record.draws) {
            sum.drawn += d.drawn;
            sum.scripted += d.scripted;
            for (f, n) in &d.failures {
                *sum.failures.entry(*f).or_default() += n;
            }
        }
    }
    let shards: Vec<ShardEntry> = records.iter().map(|r| r.shard.clone()).collect();
    let entries: Vec<SequenceEntry> = records.into_iter().flat_map(|r| r.sequences).collect();
    let mut splits = BTreeMap::new();
    for split in Split::ALL {
        splits.insert(split.name().to_owned(), entries.iter().filter(|e| e.split == split).count());
    }
    let grasp_banks = banks
        .sizes()
        .into_iter()
        .map(|((o, side, role), grasps)| BankEntry {
            object: objects[o].name().to_owned(),
            hand: side.name().to_owned(),
            role: role.name().to_owned(),
            grasps,
        })
        .collect();
    let mut coverage = Vec::new();
    for (&(o, mode), d) in pairs.iter().zip(&draws) {
        let why = (d.scripted == 0).then(|| {
            match d.failures.iter().max_by_key(|(f, n)| (**n, std::cmp::Reverse(**f))) {
                Some((f, _)) => format!("every draw failed: {}", f.reason()),
                None => "never drawn".to_owned(),
            }
        });
        coverage.push(((o, mode), d.drawn, d.scripted, why));
    }
    coverage.extend(left_out.into_iter().map(|(pair, why)| (pair, 0, 0, Some(why))));
    coverage.sort_by_key(|((o, m), ..)| (*o, *m));
    let unsupported = coverage
        .iter()
        .filter_map(|((o, m), _, _, why)| why.clone().map(|w| (objects[*o].name().to_owned(), *m, w)))
        .collect();
    let coverage = coverage
        .into_iter()
        .map(|((o, mode), drawn, sequences, left_out)| CoverageEntry {
            object: objects[o].name().to_owned(),
            mode: mode.name().to_owned(),
            sequences,
            drawn,
            left_out,
        })
        .collect();
    let index = DatasetIndex {
        format: SYNTH_FORMAT.to_owned(),
        generator: format!("duethoi {}", env!("CARGO_PKG_VERSION")),
        seed: options.seed,
        fps: options.fps,
        frames: options.frames,
        points: options.points,
        text_dim,
        hand_rig: hand_rig_name.to_owned(),
        objects: objects.iter().map(|o| o.name().to_owned()).collect(),
        modes: modes.iter().map(|m| m.name().to_owned()).collect(),
        splits,
        held_out_templates: template_ids()
            .into_iter()
            .filter(|(_, h)| *h)
            .map(|(id, _)| id.to_owned())
            .collect(),
        grasp_banks,
        coverage,
        shards,
        sequences: entries,
    };
    // Every object's joint spec and part meshes at γ = 0, so that a reader can pose the label
    // points and meshes per frame as the engine does, without the engine (docs/synth.md). The
    // tasks of a sharded run that each find every shard there race to put it in place.
    let folder = staging.join(OBJECTS_DIR);
    if !folder.is_dir() {
        let partial = crate::files::partial_path(&folder);
        let _ = fs::remove_dir_all(&partial);
        fs::create_dir(&partial).map_err(|source| Error::Io { path: partial.clone(), source })?;
        for o in objects.iter() {
            o.object.save(&partial, 0.0)?;
        }
        if let Err(source) = fs::rename(&partial, &folder) {
            let _ = fs::remove_dir_all(&partial);
            if !folder.is_dir() {
                return Err(Error::Io { path: folder, source });
            }
        }
    }
    let json =
        serde_json::to_string_pretty(&index).map_err(|e| Error::invalid("synth", format!("index: {e}")))?;
    crate::files::write_atomically(&staging.join(INDEX_FILE), json.as_bytes())?;
    Ok(SynthSummary {
        unique_texts,
        index: Some(index),
        shards_written: written,
        shards_done_before: done_before,
        shards_missing: 0,
        unsupported,
        skipped_verbs,
    })
}

/// Scripts and labels sequence `id`.
fn sample(
    options: &SynthOptions,
    scripter: &Scripter<'_>,
    grids: &[PointGrid],
    pairs: &[(usize, Mode)],
    verbs: &[Vec<String>],
    id: usize,
) -> Result<Sample> {
    crate::interrupt::check("synth")?;
    let objects = scripter.objects;
    let u = crate::rng::uniform(options.seed, SPLIT_STREAM, id as u64);
    let mut split = if u < options.test_fraction {
        Split::Test
    } else if u < options.test_fraction + options.val_fraction {
        Split::Val
    } else {
        Split::Train
    };
    // Unseen objects never train.
    let mut pool: Vec<(usize, Mode)> = pairs
        .iter()
        .copied()
        .filter(|&(o, _)| split != Split::Train || !objects[o].object.info().unseen)
        .collect();
    if pool.is_empty() {
        split = Split::Test;
        pool = pairs.to_vec();
    }
    let mut draw = Draw::new(options.seed, rng_key(&[SEQUENCE_STREAM, id as u64]));
    // A sequence must touch at least one label point, or ContactVAE learns nothing from it.
    let mut found = None;
    let mut draws = Vec::new();
    // A drawn pair gets PAIR_ATTEMPTS scripts before another pair is drawn, so that a pair's
    // share of the data follows the uniform draw rather than how often its scripts pass (the
    // two-hand laptop opening passes about one draw in four).
    let mut p = pool[0];
    for attempt in 0..SEQUENCE_DRAWS {
        if attempt % PAIR_ATTEMPTS == 0 {
            p = pool[draw.index(pool.len())];
        }
        let pair = pairs.iter().position(|&q| q == p).expect("the pool holds pairs");
        let (o, mode) = p;
        let s = match scripter.script(o, mode, &verbs[o], &mut draw) {
            Ok(s) => s,
            Err(f) => {
                draws.push((pair, Some(f)));
                continue;
            }
        };
        let labels = label(&objects[o], &grids[o], scripter.kins, &s)?;
        if labels.contact.iter().any(|&c| c) {
            draws.push((pair, None));
            found = Some((s, labels));
            break;
        }
        draws.push((pair, Some(Failure::NoContact)));
    }
    let (scripted, labels) = found.ok_or_else(|| {
        Error::invalid(
            "synth",
            format!("sequence {id}: no scripted attempt passed the contact and penetration checks"),
        )
    })?;
    let object = &objects[scripted.object];
    let info = object.object.info();
    let words = instruction(&info.wording, scripted.plan.action(), draw.uniform(), split != Split::Train)?;
    let role = |side: Side| scripted.hands[slot(side)].as_ref().map(|(r, _)| r.name().to_owned());
    let entry = SequenceEntry {
        id,
        split,
        shard: 0,
        row: 0,
        object: object.name().to_owned(),
        source: object.source.clone(),
        category: info.category.clone(),
        unseen: info.unseen,
        mode: scripted.mode.name().to_owned(),
        left: role(Side::Left),
        right: role(Side::Right),
        verb: scripted.plan.verb(object),
        text: words.text,
        template: words.template.to_owned(),
        held_out_phrasing: words.held_out,
        articulation: [
            scripted.states[0].articulation,
            scripted.states[scripted.states.len() - 1].articulation,
        ],
        contact_points: labels.contact.iter().filter(|&&c| c).count(),
        attempts: scripted.attempts,
    };
    Ok(Sample { entry, joints: labels.joints, contact: labels.contact, scripted, draws })
}

/// Writes one shard (see `docs/synth.md` for its tensors).
fn write_shard(
    path: &Path,
    samples: &[Sample],
    objects: &[SynthObject],
    embeddings: &HashMap<String, Vec<f32>>,
    options: &SynthOptions,
) -> Result<()> {
    use safetensors::tensor::TensorView;
    use safetensors::Dtype;
    let (s, n, m) = (samples.len(), options.frames, options.points);
    let text_dim = samples.first().and_then(|x| embeddings.get(&x.entry.text)).map_or(0, Vec::len);
    let mut f32s: Vec<(&str, Vec<usize>, Vec<f32>)> = Vec::new();
    let mut u8s: Vec<(&str, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut object_state = Vec::with_capacity(s * n * 10);
    let mut wrist = Vec::with_capacity(s * n * 2 * 3);
    let mut pose = Vec::with_capacity(s * n * 2 * POSE_ROT6D_LEN);
    let mut joints = Vec::with_capacity(s * n * 2 * NUM_OUTPUT_JOINTS * 3);
    let mut present = Vec::with_capacity(s * 2);
    let mut betas = Vec::with_capacity(s * 2 * NUM_BETAS);
    let mut phase = Vec::with_capacity(s * n * 2);
    let mut points = Vec::with_capacity(s * m * 3);
    let mut parts = Vec::with_capacity(s * m);
    let mut contact = Vec::with_capacity(s * m);
    let mut text = Vec::with_capacity(s * text_dim);
    let mut mode = Vec::with_capacity(s);
    let identity = crate::hand::HandPose::identity().to_rot6d();
    for sample in samples {
        let sc = &sample.scripted;
        for (i, state) in sc.states.iter().enumerate() {
            object_state.extend(state.to_array());
            for k in 0..2 {
                match &sc.hands[k] {
                    Some((_, frames)) => {
                        let f = &frames[i];
                        wrist.extend(f.wrist.to_array());
                        pose.extend(f.pose.to_rot6d());
                        joints.extend(sample.joints[k][i].iter().flat_map(|j| j.to_array()));
                        phase.push(f.phase as u8);
                    }
                    None => {
                        wrist.extend([0.0; 3]);
                        pose.extend(identity);
                        joints.extend([0.0; NUM_OUTPUT_JOINTS * 3]);
                        phase.push(0);
                    }
                }
            }
        }
        present.extend(sc.hands.iter().map(|h| u8::from(h.is_some())));
        betas.extend(sc.betas.iter().flatten());
        let object = &objects[sc.object];
        points.extend(object.points.points.iter().flat_map(|p| p.to_array()));
        parts.extend(object.points.part_ids.iter().map(|&id| u8::from(id == PartId::Moving)));
        contact.extend(sample.contact.iter().map(|&c| u8::from(c)));
        let e = embeddings.get(&sample.entry.text).expect("every text was embedded");
        text.extend_from_slice(e);
        mode.push(sc.mode.code());
    }
    f32s.push(("object_state", vec![s, n, 10], object_state));
    f32s.push(("hand_wrist", vec![s, n, 2, 3], wrist));
    f32s.push(("hand_pose", vec![s, n, 2, POSE_ROT6D_LEN], pose));
    f32s.push(("hand_joints", vec![s, n, 2, NUM_OUTPUT_JOINTS, 3], joints));
    f32s.push(("hand_betas", vec![s, 2, NUM_BETAS], betas));
    f32s.push(("points", vec![s, m, 3], points));
    f32s.push(("text_embedding", vec![s, text_dim], text));
    u8s.push(("hand_present", vec![s, 2], present));
    u8s.push(("hand_phase", vec![s, n, 2], phase));
    u8s.push(("point_parts", vec![s, m], parts));
    u8s.push(("contact", vec![s, m], contact));
    u8s.push(("mode", vec![s], mode));
    let bytes: Vec<(&str, Vec<usize>, Dtype, Vec<u8>)> = f32s
        .into_iter()
        .map(|(name, shape, v)| (name, shape, Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .chain(u8s.into_iter().map(|(name, shape, v)| (name, shape, Dtype::U8, v)))
        .collect();
    let format_error =
        |e: safetensors::SafeTensorError| Error::invalid("synth", format!("{}: {e}", path.display()));
    let views = bytes
        .iter()
        .map(|(name, shape, dtype, data)| TensorView::new(*dtype, shape.clone(), data).map(|v| (*name, v)))
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(format_error)?;
    // One metadata entry: the header writes a map's entries in its (random) iteration order,
    // and a dataset must be the same bytes for the same seed. The index has the rest.
    let metadata = HashMap::from([("format".to_owned(), SYNTH_FORMAT.to_owned())]);
    let data = safetensors::serialize(views, Some(metadata)).map_err(format_error)?;
    crate::files::write_atomically(path, &data)
}
