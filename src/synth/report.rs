//! The quality report of a dataset (`duethoi synth --report DIR`): per mode and object, how deep
//! hands go into objects, whether every manipulation frame is in contact, how large the contact
//! maps are and how far and fast articulations move, measured from the stored sequences (the
//! shards, not the generator's own bookkeeping), the distribution of grasp depths in holds, and
//! contact sheets of sampled frames (one over all modes, and one per mode).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use glam::Vec3;
use rayon::prelude::*;
use safetensors::SafeTensors;

use super::dataset::{load_objects, CoverageEntry, DatasetIndex, SequenceEntry, SYNTH_FORMAT};
use super::kinematics::HandKinematics;
use super::scene::SynthObject;
use super::script::Phase;
use crate::error::{Error, Result};
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS, POSE_ROT6D_LEN};
use crate::object::{Joint, ObjectState};
use crate::render::scene::{render_frame, SceneHand};
use crate::render::{contact_sheet, Image};

/// A manipulation frame counts as in contact when some hand vertex is this close to the object
/// (metres).
pub const CONTACT_REPORT_M: f32 = 0.005;

/// One shard's tensors, checked against the index.
pub(crate) struct Shard {
    pub object_state: Vec<f32>,
    pub hand_wrist: Vec<f32>,
    pub hand_pose: Vec<f32>,
    pub hand_betas: Vec<f32>,
    pub hand_present: Vec<u8>,
    pub hand_phase: Vec<u8>,
    pub contact: Vec<u8>,
}

impl Shard {
    pub fn read(path: &Path, sequences: usize, frames: usize, points: usize) -> Result<Self> {
        crate::limits::check_file_size(path)?;
        let bytes = fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        let bad = |m: String| Error::invalid("synth dataset", format!("{}: {m}", path.display()));
        let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let (_, metadata) =
            SafeTensors::read_metadata(&bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let format = metadata.metadata().as_ref().and_then(|m| m.get("format").cloned());
        if format.as_deref() != Some(SYNTH_FORMAT) {
            return Err(bad(format!("metadata format is {format:?}, expected '{SYNTH_FORMAT}'")));
        }
        let tensor = |name: &str, shape: &[usize], dtype: safetensors::Dtype| -> Result<Vec<u8>> {
            let t = st.tensor(name).map_err(|_| bad(format!("missing tensor `{name}`")))?;
            if t.shape() != shape || t.dtype() != dtype {
                return Err(bad(format!(
                    "`{name}` is {:?} {:?}, expected {dtype:?} {shape:?}",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok(t.data().to_vec())
        };
        let f32s = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let data = tensor(name, shape, safetensors::Dtype::F32)?;
            let values: Vec<f32> =
                data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("`{name}` holds a non-finite value at {i}")));
            }
            Ok(values)
        };
        let (s, n, m) = (sequences, frames, points);
        Ok(Self {
            object_state: f32s("object_state", &[s, n, 10])?,
            hand_wrist: f32s("hand_wrist", &[s, n, 2, 3])?,
            hand_pose: f32s("hand_pose", &[s, n, 2, POSE_ROT6D_LEN])?,
            hand_betas: f32s("hand_betas", &[s, 2, NUM_BETAS])?,
            hand_present: tensor("hand_present", &[s, 2], safetensors::Dtype::U8)?,
            hand_phase: tensor("hand_phase", &[s, n, 2], safetensors::Dtype::U8)?,
            contact: tensor("contact", &[s, m], safetensors::Dtype::U8)?,
        })
    }
}

/// One stored sequence, decoded.
pub(crate) struct Stored {
    pub states: Vec<ObjectState>,
    /// Per hand (left, right): per frame wrist, pose and phase; `None` when absent.
    pub hands: [Option<Vec<(Vec3, HandPose, u8)>>; 2],
    /// Per hand: its shape β.
    pub betas: [[f32; NUM_BETAS]; 2],
    pub contact_points: usize,
}

impl Stored {
    pub(crate) fn from_shard(shard: &Shard, row: usize, frames: usize, points: usize) -> Result<Self> {
        let states = (0..frames)
            .map(|i| {
                let o = (row * frames + i) * 10;
                let mut a = [0.0; 10];
                a.copy_from_slice(&shard.object_state[o..o + 10]);
                ObjectState::from_array(a)
            })
            .collect();
        let mut hands: [Option<Vec<(Vec3, HandPose, u8)>>; 2] = [None, None];
        for (k, hand) in hands.iter_mut().enumerate() {
            if shard.hand_present[row * 2 + k] == 0 {
                continue;
            }
            let frames = (0..frames)
                .map(|i| {
                    let slot = (row * frames + i) * 2 + k;
                    let w = &shard.hand_wrist[slot * 3..slot * 3 + 3];
                    let pose = HandPose::from_rot6d(
                        &shard.hand_pose[slot * POSE_ROT6D_LEN..(slot + 1) * POSE_ROT6D_LEN],
                    )?;
                    Ok((Vec3::from_slice(w), pose, shard.hand_phase[slot]))
                })
                .collect::<Result<Vec<_>>>()?;
            *hand = Some(frames);
        }
        let contact_points =
            shard.contact[row * points..(row + 1) * points].iter().filter(|&&c| c != 0).count();
        let betas = std::array::from_fn(|k| {
            let at = (row * 2 + k) * NUM_BETAS;
            std::array::from_fn(|b| shard.hand_betas[at + b])
        });
        Ok(Self { states, hands, betas, contact_points })
    }
}

/// What one sequence measures.
#[derive(Clone, Debug, Default)]
struct Measured {
    /// Per frame with a hand present: the deepest hand vertex inside the object (metres).
    depths: Vec<f32>,
    /// Per (frame, hand) holding: the deepest vertex of the holding hand (metres).
    hold_depths: Vec<f32>,
    /// (frame, hand) pairs away (phase 0) with a vertex within [`CONTACT_REPORT_M`] of the object.
    away_touching: usize,
    /// Hand-frames with two fingers passing into each other ([`HandKinematics::fingers_collide`]).
    self_colliding: usize,
    /// Frames at which the object moves with no hand holding it (see [`object_moved`]).
    unheld_moves: usize,
    hold_frames: usize,
    hold_in_contact: usize,
    contact_points: usize,
    /// |γ_last − γ_first| and the largest per-frame speed (units per second).
    travel: f32,
    speed: f32,
}

/// Measures one stored sequence. The depth of a hand as a solid uses the facing vertex pairs
/// ([`HandKinematics::across`]) of the hand's stored shape, the pairs the generator checked, and
/// the self-collision check its finger capsules.
fn measure(object: &SynthObject, model: &HandModel, s: &Stored, fps: f32) -> Result<Measured> {
    let mut m = Measured { contact_points: s.contact_points, ..Default::default() };
    let mut kins: [Option<HandKinematics<'_>>; 2] = [None, None];
    for (k, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        if s.hands[k].is_some() {
            kins[k] = Some(HandKinematics::shaped(model.rig(side), &s.betas[k])?);
        }
    }
    for (i, state) in s.states.iter().enumerate() {
        let posed = object.posed(state, false);
        let mut deepest: Option<f32> = None;
        for (k, hand) in s.hands.iter().enumerate() {
            let Some(frames) = hand else { continue };
            let (wrist, pose, phase) = &frames[i];
            let side = if k == 0 { Side::Left } else { Side::Right };
            let hand = model.rig(side).forward(&s.betas[k], pose, *wrist)?;
            let kin = kins[k].as_ref().expect("a present hand has kinematics");
            let depth = posed.hand_depth(&hand.vertices_m, &kin.across);
            if kin.capsules.collide(&hand.joints_m, 0.0) {
                m.self_colliding += 1;
            }
            deepest = Some(deepest.map_or(depth, |d: f32| d.max(depth)));
            if *phase == Phase::Hold as u8 {
                m.hold_frames += 1;
                m.hold_depths.push(depth);
                if posed.touches(&hand.vertices_m, CONTACT_REPORT_M) {
                    m.hold_in_contact += 1;
                }
            }
            if *phase == Phase::Away as u8 && posed.touches(&hand.vertices_m, CONTACT_REPORT_M) {
                m.away_touching += 1;
            }
        }
        if let Some(d) = deepest {
            m.depths.push(d);
        }
    }
    let holding = |i: usize| s.hands.iter().flatten().any(|frames| frames[i].2 == Phase::Hold as u8);
    m.unheld_moves = (1..s.states.len())
        .filter(|&i| object_moved(&s.states[i - 1], &s.states[i]) && !holding(i - 1) && !holding(i))
        .count();
    let gammas: Vec<f32> = s.states.iter().map(|x| x.articulation).collect();
    m.travel = (gammas[gammas.len() - 1] - gammas[0]).abs();
    m.speed = gammas.windows(2).map(|w| (w[1] - w[0]).abs() * fps).fold(0.0, f32::max);
    Ok(m)
}

/// Whether the object moves between two stored frames: its place by more than 0.1 mm, its
/// rotation (rot6d) by more than 1e-4 in an element (about 0.006°), or its articulation by more
/// than 1e-4 (rad or m). A still object's stored states are equal.
fn object_moved(a: &ObjectState, b: &ObjectState) -> bool {
    a.translation.distance(b.translation) > 1e-4
        || a.rot6d.iter().zip(&b.rot6d).any(|(x, y)| (x - y).abs() > 1e-4)
        || (a.articulation - b.articulation).abs() > 1e-4
}

/// A row of the report: one (mode, object) pair.
#[derive(Clone, Debug, Default)]
pub struct ReportRow {
    pub mode: String,
    pub object: String,
    pub sequences: usize,
    pub depth_mean_mm: f32,
    pub depth_p95_mm: f32,
    pub depth_max_mm: f32,
    /// The deepest vertex of holding hands: 95th percentile and maximum (mm).
    pub hold_depth_p95_mm: f32,
    pub hold_depth_max_mm: f32,
    /// Hand-frames away from the object (phase 0) yet within [`CONTACT_REPORT_M`] of it.
    pub away_touching: usize,
    /// Hand-frames with two fingers passing into each other (finger capsules, see the
    /// generator's self-collision check in docs/synth.md).
    pub self_colliding: usize,
    /// Frames at which the object moves while no hand holds it (in that frame or the one
    /// before).
    pub unheld_moves: usize,
    pub hold_frames: usize,
    pub hold_in_contact: usize,
    pub contact_points_mean: f32,
    pub contact_points_min: usize,
    pub contact_points_max: usize,
    /// Mean articulation travel and largest speed, in degrees (revolute) or cm (prismatic).
    pub travel_mean: f32,
    pub speed_max: f32,
    pub units: &'static str,
}

/// The upper edges (mm) of the bins of a [`DepthHistogram`]: a depth falls in the first bin
/// whose upper edge it does not pass, so a depth on an edge counts in the bin below it; 0 (no
/// penetration) is a bin of its own and depths past the last edge make the last bin.
pub const DEPTH_BIN_EDGES_MM: [f32; 6] = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0];

/// The bins' names, in order: `0`, `0-0.5` (above 0 up to 0.5 mm), …, `2.0-3.0`, `>3.0`.
pub const DEPTH_BIN_LABELS: [&str; 7] = ["0", "0-0.5", "0.5-1.0", "1.0-1.5", "1.5-2.0", "2.0-3.0", ">3.0"];

/// How deep holding hands are in their object: over the hand-frames of one mode (or of all)
/// with `hand_phase` = hold, the hand-as-solid depth the report measures for `hold mm p95/max`,
/// binned by [`DEPTH_BIN_EDGES_MM`], with percentiles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DepthHistogram {
    /// A mode's name, or `all`.
    pub mode: String,
    /// Hand-frames per bin of [`DEPTH_BIN_LABELS`].
    pub counts: [usize; 7],
    /// Percentiles (nearest rank, as the table's p95) and the maximum, mm; 0 without frames.
    pub p50_mm: f32,
    pub p95_mm: f32,
    pub p99_mm: f32,
    pub max_mm: f32,
}

impl DepthHistogram {
    /// The histogram of `depths_mm` (mm, any order).
    pub fn of(mode: &str, depths_mm: &[f32]) -> Self {
        let mut sorted = depths_mm.to_vec();
        sorted.sort_by(f32::total_cmp);
        let mut counts = [0; 7];
        for &d in &sorted {
            counts[DEPTH_BIN_EDGES_MM.iter().position(|&edge| d <= edge).unwrap_or(6)] += 1;
        }
        Self {
            mode: mode.to_owned(),
            counts,
            p50_mm: quantile(&sorted, 0.50),
            p95_mm: quantile(&sorted, 0.95),
            p99_mm: quantile(&sorted, 0.99),
            max_mm: quantile(&sorted, 1.0),
        }
    }

    /// The hand-frames counted.
    pub fn total(&self) -> usize {
        self.counts.iter().sum()
    }

    /// The share of bin `bin` in percent (0 without frames).
    pub fn percent(&self, bin: usize) -> f32 {
        100.0 * self.counts[bin] as f32 / self.total().max(1) as f32
    }
}

/// A contact sheet: the picture, and the sequences on it, one row each (id and instruction),
/// top to bottom.
#[derive(Clone, Debug)]
pub struct ModeSheet {
    /// The mode whose sequences it shows.
    pub mode: String,
    pub image: Image,
    pub sequences: Vec<(usize, String)>,
}

/// Rows of a mode's own contact sheet ([`Report::mode_sheets`]).
pub const MODE_SHEET_ROWS: usize = 6;

/// Where the contact sheet of `mode` goes when the overall one goes to `sheet`: beside it, its
/// stem with `_<mode>` added (`contact_sheet.png` → `contact_sheet_bimanual_rigid.png`).
pub fn mode_sheet_path(sheet: &Path, mode: &str) -> PathBuf {
    let stem = sheet.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let ext = sheet.extension().map_or_else(|| "png".to_owned(), |e| e.to_string_lossy().into_owned());
    sheet.with_file_name(format!("{stem}_{mode}.{ext}"))
}

/// The report: rows per (mode, object), an overall row, the grasp depths in holds, and the
/// contact sheets.
pub struct Report {
    pub rows: Vec<ReportRow>,
    pub overall: ReportRow,
    /// Grasp depths in holds per mode present (in the table's order), then over all (`all`).
    pub hold_depths: Vec<DepthHistogram>,
    /// The overall contact sheet: per mode the first sequences of two objects.
    pub sheet: Image,
    /// The sequences on the contact sheet, one row each: id and instruction.
    pub sheet_sequences: Vec<(usize, String)>,
    /// One contact sheet per mode present (in the index's order of modes): up to
    /// [`MODE_SHEET_ROWS`] sequences, a sequence of each object first.
    pub mode_sheets: Vec<ModeSheet>,
    /// The run's coverage of (object, mode) pairs, from the index.
    pub coverage: Vec<CoverageEntry>,
}

impl Report {
    /// The report as a text table.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<22} {:<17} {:>5} {:>24} {:>14} {:>5} {:>5} {:>7} {:>16} {:>17} {:>22}\n",
            "mode",
            "object",
            "seqs",
            "penetration mm mean/p95/max",
            "hold mm p95/max",
            "away",
            "self",
            "unheld",
            "hold in contact",
            "contact pts mean/min/max",
            "articulation travel / max speed"
        );
        for row in self.rows.iter().chain(std::iter::once(&self.overall)) {
            let contact = if row.hold_frames == 0 {
                "-".to_owned()
            } else {
                format!(
                    "{}/{} ({:.1}%)",
                    row.hold_in_contact,
                    row.hold_frames,
                    100.0 * row.hold_in_contact as f32 / row.hold_frames as f32
                )
            };
            let art = if row.units.is_empty() {
                "-".to_owned()
            } else {
                format!("{:.1} {u} / {:.1} {u}/s", row.travel_mean, row.speed_max, u = row.units)
            };
            out.push_str(&format!(
                "{:<22} {:<17} {:>5} {:>8.2}/{:>5.2}/{:>5.2} {:>9.2}/{:>5.2} {:>5} {:>5} {:>7} {:>26} {:>8.1}/{:>4}/{:>4} {:>24}\n",
                row.mode,
                row.object,
                row.sequences,
                row.depth_mean_mm,
                row.depth_p95_mm,
                row.depth_max_mm,
                row.hold_depth_p95_mm,
                row.hold_depth_max_mm,
                row.away_touching,
                row.self_colliding,
                row.unheld_moves,
                contact,
                row.contact_points_mean,
                row.contact_points_min,
                row.contact_points_max,
                art
            ));
        }
        out.push_str(&self.hold_depth_table());
        if !self.coverage.is_empty() {
            let scripted = self.coverage.iter().filter(|c| c.sequences > 0).count();
            out.push_str(&format!(
                "\ncoverage: {scripted} of {} (object, mode) pairs have sequences\n{:<22} {:<17} {:>5} {:>6}  left out because\n",
                self.coverage.len(),
                "mode",
                "object",
                "seqs",
                "drawn"
            ));
            for c in &self.coverage {
                out.push_str(&format!(
                    "{:<22} {:<17} {:>5} {:>6}  {}\n",
                    c.mode,
                    c.object,
                    c.sequences,
                    c.drawn,
                    c.left_out.as_deref().unwrap_or("")
                ));
            }
        }
        out
    }

    /// The grasp depths in holds ([`Report::hold_depths`]) as a text table: per mode and over
    /// all, hand-frames per bin with their share, and the percentiles.
    pub fn hold_depth_table(&self) -> String {
        let mut out = format!(
            "\ngrasp depth in holds: hand-frames holding (hand_phase = hold) per depth of the hand as a solid, mm\n{:<22} {:>11}",
            "mode", "hand-frames"
        );
        for label in DEPTH_BIN_LABELS {
            out.push_str(&format!(" {label:>15}"));
        }
        out.push_str(&format!(" {:>5} {:>5} {:>5} {:>5}\n", "p50", "p95", "p99", "max"));
        for h in &self.hold_depths {
            out.push_str(&format!("{:<22} {:>11}", h.mode, h.total()));
            for (bin, count) in h.counts.iter().enumerate() {
                out.push_str(&format!(" {:>15}", format!("{count} ({:.1}%)", h.percent(bin))));
            }
            out.push_str(&format!(
                " {:>5.2} {:>5.2} {:>5.2} {:>5.2}\n",
                h.p50_mm, h.p95_mm, h.p99_mm, h.max_mm
            ));
        }
        out
    }
}

/// Measures the dataset in `dir` with the hand `model` (the rig it was made with).
pub fn report(dir: &Path, model: &HandModel, progress: &mut dyn FnMut(usize, usize)) -> Result<Report> {
    let index = DatasetIndex::read(dir)?;
    let mut names: Vec<String> = Vec::new();
    for e in &index.sequences {
        let name = if e.source == "builtin" { e.object.clone() } else { e.source.clone() };
        if !names.contains(&name) {
            names.push(name);
        }
    }
    let objects = load_objects(&names, index.points)?;
    // Each sequence's object, by its position in `objects`; an index whose `source` loads
    // another object than the entry names is refused here.
    let object_of: Vec<usize> = index
        .sequences
        .iter()
        .map(|e| {
            objects.iter().position(|o| o.name() == e.object).ok_or_else(|| {
                Error::invalid(
                    "synth dataset",
                    format!(
                        "{}: sequences[{}]: object '{}' is not what its source '{}' defines",
                        dir.join(super::dataset::INDEX_FILE).display(),
                        e.id,
                        e.object,
                        e.source
                    ),
                )
            })
        })
        .collect::<Result<_>>()?;
    let mut measured: Vec<(usize, Measured)> = Vec::with_capacity(index.sequences.len());
    for shard_entry in &index.shards {
        let shard =
            Shard::read(&dir.join(&shard_entry.file), shard_entry.sequences, index.frames, index.points)?;
        let rows = index
            .sequences
            .get(shard_entry.first..shard_entry.first + shard_entry.sequences)
            .ok_or_else(|| {
                Error::invalid(
                    "synth dataset",
                    format!("{}: the index lists fewer sequences than its shards", dir.display()),
                )
            })?;
        let results: Vec<(usize, Measured)> = rows
            .par_iter()
            .map(|e| {
                let stored = Stored::from_shard(&shard, e.row, index.frames, index.points)?;
                Ok((e.id, measure(&objects[object_of[e.id]], model, &stored, index.fps)?))
            })
            .collect::<Result<_>>()?;
        measured.extend(results);
        progress(measured.len(), index.sequences.len());
    }
    // Per mode, the first sequence of each object in id order: the overall sheet takes the
    // first two, the mode's own sheet up to MODE_SHEET_ROWS, filled up with the mode's next
    // sequences where it has fewer objects.
    let present: Vec<&String> =
        index.modes.iter().filter(|m| index.sequences.iter().any(|e| &e.mode == *m)).collect();
    let mut overall_rows: Vec<usize> = Vec::new();
    let mut mode_rows: Vec<(String, Vec<usize>)> = Vec::new();
    for mode in &present {
        let of_mode: Vec<&SequenceEntry> = index.sequences.iter().filter(|e| &e.mode == *mode).collect();
        let mut picked: Vec<&SequenceEntry> = Vec::new();
        for e in &of_mode {
            if !picked.iter().any(|p| p.object == e.object) {
                picked.push(e);
            }
        }
        overall_rows.extend(picked.iter().take(2).map(|e| e.id));
        picked.truncate(MODE_SHEET_ROWS);
        for e in &of_mode {
            if picked.len() == MODE_SHEET_ROWS {
                break;
            }
            if !picked.iter().any(|p| p.id == e.id) {
                picked.push(e);
            }
        }
        mode_rows.push(((*mode).clone(), picked.iter().map(|e| e.id).collect()));
    }
    // Each sequence drawn is rendered once, its shard read once.
    let mut drawn: Vec<usize> =
        overall_rows.iter().chain(mode_rows.iter().flat_map(|(_, r)| r)).copied().collect();
    drawn.sort_unstable();
    drawn.dedup();
    let mut stored: Vec<(usize, Stored)> = Vec::with_capacity(drawn.len());
    for (k, shard_entry) in index.shards.iter().enumerate() {
        let rows: Vec<usize> = drawn.iter().copied().filter(|&id| index.sequences[id].shard == k).collect();
        if rows.is_empty() {
            continue;
        }
        let shard =
            Shard::read(&dir.join(&shard_entry.file), shard_entry.sequences, index.frames, index.points)?;
        for id in rows {
            stored
                .push((id, Stored::from_shard(&shard, index.sequences[id].row, index.frames, index.points)?));
        }
    }
    let tiles: BTreeMap<usize, Vec<(Image, String)>> = stored
        .par_iter()
        .map(|(id, s)| Ok((*id, sequence_tiles(&index, &objects[object_of[*id]], model, *id, s)?)))
        .collect::<Result<_>>()?;
    let sheet_of = |ids: &[usize]| -> Result<(Image, Vec<(usize, String)>)> {
        let picture: Vec<(Image, String)> = ids.iter().flat_map(|id| tiles[id].iter().cloned()).collect();
        if picture.is_empty() {
            return Err(Error::invalid("synth report", "the dataset has no sequences to draw"));
        }
        let rows = ids.iter().map(|&id| (id, index.sequences[id].text.clone())).collect();
        Ok((contact_sheet(&picture, 4)?, rows))
    };
    let (sheet, sheet_sequences) = sheet_of(&overall_rows)?;
    let mode_sheets = mode_rows
        .iter()
        .map(|(mode, ids)| {
            let (image, sequences) = sheet_of(ids)?;
            Ok(ModeSheet { mode: mode.clone(), image, sequences })
        })
        .collect::<Result<_>>()?;
    let mut groups: BTreeMap<(String, String), Vec<&Measured>> = BTreeMap::new();
    for (id, m) in &measured {
        let e = &index.sequences[*id];
        groups.entry((e.mode.clone(), e.object.clone())).or_default().push(m);
    }
    let units_of = |name: &str| match objects.iter().find(|o| o.name() == name).map(|o| *o.object.joint()) {
        Some(Joint::Revolute { .. }) => "deg",
        Some(Joint::Prismatic { .. }) => "cm",
        _ => "",
    };
    let rows: Vec<ReportRow> = groups
        .iter()
        .map(|((mode, object), ms)| {
            summarise(mode, object, ms, if mode.contains("articulated") { units_of(object) } else { "" })
        })
        .collect();
    let all: Vec<&Measured> = measured.iter().map(|(_, m)| m).collect();
    let overall = summarise("all", "all", &all, "");
    // The depths of the table's `hold mm` columns, binned per mode (the table's order) and over all.
    let mut hold_mm: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
    for (id, m) in &measured {
        let depths = hold_mm.entry(index.sequences[*id].mode.as_str()).or_default();
        depths.extend(m.hold_depths.iter().map(|d| d * 1e3));
    }
    let every: Vec<f32> = hold_mm.values().flatten().copied().collect();
    let mut hold_depths: Vec<DepthHistogram> =
        hold_mm.iter().map(|(mode, depths)| DepthHistogram::of(mode, depths)).collect();
    hold_depths.push(DepthHistogram::of("all", &every));
    Ok(Report {
        rows,
        overall,
        hold_depths,
        sheet,
        sheet_sequences,
        mode_sheets,
        coverage: index.coverage.clone(),
    })
}

/// The quantile `q` of sorted `values` (nearest rank; 0 when empty).
fn quantile(values: &[f32], q: f32) -> f32 {
    values.get(((values.len() as f32 - 1.0) * q).round() as usize).copied().unwrap_or(0.0)
}

/// The quantile `q` of sorted `values` (metres), in mm.
fn quantile_mm(values: &[f32], q: f32) -> f32 {
    quantile(values, q) * 1e3
}

fn summarise(mode: &str, object: &str, ms: &[&Measured], units: &'static str) -> ReportRow {
    let sorted = |of: fn(&Measured) -> &Vec<f32>| {
        let mut v: Vec<f32> = ms.iter().flat_map(|m| of(m).iter().copied()).collect();
        v.sort_by(f32::total_cmp);
        v
    };
    let depths = sorted(|m| &m.depths);
    let hold_depths = sorted(|m| &m.hold_depths);
    let contact: Vec<usize> = ms.iter().map(|m| m.contact_points).collect();
    let scale = match units {
        "deg" => 180.0 / std::f32::consts::PI,
        "cm" => 100.0,
        _ => 0.0,
    };
    ReportRow {
        mode: mode.to_owned(),
        object: object.to_owned(),
        sequences: ms.len(),
        depth_mean_mm: depths.iter().sum::<f32>() / depths.len().max(1) as f32 * 1e3,
        depth_p95_mm: quantile_mm(&depths, 0.95),
        depth_max_mm: quantile_mm(&depths, 1.0),
        hold_depth_p95_mm: quantile_mm(&hold_depths, 0.95),
        hold_depth_max_mm: quantile_mm(&hold_depths, 1.0),
        away_touching: ms.iter().map(|m| m.away_touching).sum(),
        self_colliding: ms.iter().map(|m| m.self_colliding).sum(),
        unheld_moves: ms.iter().map(|m| m.unheld_moves).sum(),
        hold_frames: ms.iter().map(|m| m.hold_frames).sum(),
        hold_in_contact: ms.iter().map(|m| m.hold_in_contact).sum(),
        contact_points_mean: contact.iter().sum::<usize>() as f32 / contact.len().max(1) as f32,
        contact_points_min: contact.iter().copied().min().unwrap_or(0),
        contact_points_max: contact.iter().copied().max().unwrap_or(0),
        travel_mean: ms.iter().map(|m| m.travel).sum::<f32>() / ms.len().max(1) as f32 * scale,
        speed_max: ms.iter().map(|m| m.speed).fold(0.0, f32::max) * scale,
        units,
    }
}

/// Four frames of a sampled sequence (mid-reach, the grasp, mid-manipulation, mid-release),
/// labelled.
fn sequence_tiles(
    index: &DatasetIndex,
    object: &SynthObject,
    model: &HandModel,
    id: usize,
    s: &Stored,
) -> Result<Vec<(Image, String)>> {
    let e = &index.sequences[id];
    let phase_frames = |phase: Phase| -> Vec<usize> {
        (0..index.frames).filter(|&i| s.hands.iter().flatten().any(|f| f[i].2 == phase as u8)).collect()
    };
    let mid = |v: &[usize]| v.get(v.len() / 2).copied();
    let reach = phase_frames(Phase::Reach);
    let hold = phase_frames(Phase::Hold);
    let release = phase_frames(Phase::Release);
    let picks = [
        ("reach", mid(&reach)),
        ("grasp", hold.first().copied()),
        ("manipulate", hold.get(hold.len() * 3 / 4).copied()),
        ("release", mid(&release)),
    ];
    let mut tiles = Vec::with_capacity(picks.len());
    for (what, frame) in picks {
        let frame = frame.unwrap_or(0);
        let hands: Vec<SceneHand<'_>> = s
            .hands
            .iter()
            .enumerate()
            .filter_map(|(k, h)| {
                let (wrist, pose, _) = &h.as_ref()?[frame];
                let side = if k == 0 { Side::Left } else { Side::Right };
                Some(SceneHand { side, betas: &s.betas[k], pose, wrist: *wrist })
            })
            .collect();
        let image = render_frame(&object.object, &s.states[frame], &hands, model, 320, 250)?;
        tiles.push((image, format!("{} {} {} f{frame}", e.id, e.object, what)));
    }
    Ok(tiles)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depths_on_a_bin_edge_count_in_the_bin_below_it() {
        // 0 has a bin of its own; each edge belongs to the bin it closes; past 3 mm is the last.
        let depths = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 3.01, 0.25, 0.0, 2.5];
        let h = DepthHistogram::of("single_rigid", &depths);
        assert_eq!(h.mode, "single_rigid");
        assert_eq!(h.counts, [2, 2, 1, 1, 1, 2, 1]);
        assert_eq!(h.total(), depths.len());
        assert_eq!(h.percent(0), 20.0);
        assert_eq!(h.percent(6), 10.0);
        // Sorted: 0 0 0.25 0.5 1 1.5 2 2.5 3 3.01; nearest ranks 4.5 → 5, 8.55 → 9, 8.91 → 9.
        assert_eq!((h.p50_mm, h.p95_mm, h.p99_mm, h.max_mm), (1.5, 3.01, 3.01, 3.01));
    }

    #[test]
    fn percentiles_pick_the_nearest_rank_in_any_order() {
        let depths: Vec<f32> = (0..=100).rev().map(|i| i as f32 / 10.0).collect();
        let h = DepthHistogram::of("all", &depths);
        assert_eq!((h.p50_mm, h.p95_mm, h.p99_mm, h.max_mm), (5.0, 9.5, 9.9, 10.0));
        // 0, then 5 per half millimetre up to 2 mm, 10 up to 3 mm, and 70 past it.
        assert_eq!(h.counts, [1, 5, 5, 5, 5, 10, 70]);
    }

    #[test]
    fn no_hold_frames_make_an_empty_histogram() {
        let h = DepthHistogram::of("bimanual_rigid", &[]);
        assert_eq!((h.total(), h.percent(3), h.p50_mm, h.max_mm), (0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn a_modes_sheet_sits_beside_the_overall_one() {
        assert_eq!(
            mode_sheet_path(Path::new("data/contact_sheet.png"), "bimanual_articulated"),
            Path::new("data/contact_sheet_bimanual_articulated.png")
        );
        assert_eq!(
            mode_sheet_path(Path::new("docs/img/synth.png"), "single_rigid"),
            Path::new("docs/img/synth_single_rigid.png")
        );
        assert_eq!(mode_sheet_path(Path::new("sheet"), "single_rigid"), Path::new("sheet_single_rigid.png"));
    }
}
