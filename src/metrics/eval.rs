//! `duethoi eval`: the model run on a dataset split's prompts, each generated motion measured
//! next to its ground truth with the same code ([`measure_motion`]), and the provisional checks
//! over them.

use std::collections::HashMap;
use std::rc::Rc;
use std::sync::Arc;

use serde::Serialize;

use super::{checks, truth_as_generated, Check, Evaluated, Measurer};
use crate::diffusion::Sampler;
use crate::error::{Error, Result};
use crate::hand::NUM_BETAS;
use crate::object::Joint;
use crate::pipeline::{Hands, Model, ModelBackend, Motion, ObjectSource, Request};
use crate::synth::{SequenceEntry, SequenceReader, Split};

/// How prompts are generated.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    pub split: Split,
    /// At most this many prompts (the split's first ones, in index order).
    pub limit: Option<usize>,
    pub sampler: Sampler,
    pub guidance: f32,
    /// Prompt `i` is generated with seed `seed + id` (its sequence id).
    pub seed: u64,
    /// Prompts generated together in one batch.
    pub batch: usize,
}

/// One prompt's result.
#[derive(Clone, Debug, Serialize)]
pub struct PromptResult {
    pub id: usize,
    pub object: String,
    pub mode: String,
    pub text: String,
    pub seed: u64,
    #[serde(flatten)]
    pub evaluated: Evaluated,
    /// The generated motion (kept for pictures; not serialised).
    #[serde(skip)]
    pub motion: Option<Motion>,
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

/// Runs `model` on the prompts of `reader`'s split: per prompt the object, the instruction, the
/// hands and the first frame's articulation of its sequence (so generation starts where the
/// truth does) and the truth's hand shapes, then measures both. `on_prompt(done, total)` reports progress.
pub fn evaluate<B: ModelBackend>(
    b: &B,
    model: &Model<B>,
    reader: &mut SequenceReader,
    options: &EvalOptions,
    on_prompt: &mut dyn FnMut(usize, usize),
) -> Result<Vec<PromptResult>> {
    if options.batch == 0 {
        return Err(Error::invalid("--batch", "at least one prompt per batch"));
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
    let mut entries: Vec<&SequenceEntry> =
        index.sequences.iter().filter(|s| s.split == options.split).collect();
    entries.truncate(options.limit.unwrap_or(usize::MAX));
    if entries.is_empty() {
        return Err(Error::invalid("eval", format!("the dataset has no {} sequences", options.split.name())));
    }
    let mut results = Vec::with_capacity(entries.len());
    // One measurer (the object's solids) per object, shared by its prompts and their truths.
    let mut measurers: HashMap<(String, String), Rc<Measurer>> = HashMap::new();
    for chunk in entries.chunks(options.batch) {
        let mut objects = Vec::new();
        let mut truths = Vec::new();
        let mut requests = Vec::new();
        for entry in chunk {
            let key = (entry.source.clone(), entry.object.clone());
            let measurer = match measurers.get(&key) {
                Some(m) => m.clone(),
                None => {
                    let m = Rc::new(Measurer::new(&reader.object(entry)?)?);
                    measurers.insert(key, m.clone());
                    m
                }
            };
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
            r.seed = options.seed.wrapping_add(entry.id as u64);
            r.sampler = options.sampler;
            r.guidance = options.guidance;
            r.initial_articulation = entry.articulation[0];
            r.joints = false;
            // The truth's hand shapes, so both are measured with the same hands.
            r.betas_left = truth.left.as_ref().map_or([0.0; NUM_BETAS], |h| h.betas);
            r.betas_right = truth.right.as_ref().map_or([0.0; NUM_BETAS], |h| h.betas);
            requests.push(r);
            objects.push(measurer);
            truths.push(truth);
        }
        let motions = model.generate(b, &requests)?;
        let prompts = chunk.iter().zip(&objects).zip(truths).zip(motions.into_iter().zip(&requests));
        for (((entry, measurer), truth), (motion, request)) in prompts {
            let hands = model.hand_model();
            results.push(PromptResult {
                id: entry.id,
                object: entry.object.clone(),
                mode: entry.mode.clone(),
                text: entry.text.clone(),
                seed: request.seed,
                evaluated: Evaluated {
                    generated: measurer.measure(&motion, hands)?,
                    truth: measurer.measure(&truth, hands)?,
                    prismatic: matches!(measurer.object().joint(), Joint::Prismatic { .. }),
                },
                motion: Some(motion),
            });
            on_prompt(results.len(), entries.len());
        }
    }
    Ok(results)
}

/// The checks over `results`, per mode and for all of them: `(mode or "all", prompts, checks
/// of the generated motion, the same checks of the ground truth)`.
pub fn checks_by_mode(results: &[PromptResult]) -> Vec<(String, usize, Vec<Check>, Vec<Check>)> {
    let mut modes: Vec<String> = results.iter().map(|r| r.mode.clone()).collect();
    modes.sort();
    modes.dedup();
    modes.push("all".to_string());
    modes
        .into_iter()
        .map(|mode| {
            let e: Vec<Evaluated> = results
                .iter()
                .filter(|r| mode == "all" || r.mode == mode)
                .map(|r| r.evaluated.clone())
                .collect();
            (mode, e.len(), checks(&e), checks(&truth_as_generated(&e)))
        })
        .collect()
}
