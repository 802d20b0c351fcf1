//! The paper's ten metrics (Phy, C-F1, MPJPE_A, OTE, ORE, SD, OD, C-Rate, C-Stab, NN-Rel) with
//! articulation error and penetration depth and volume, over prompts whose generated samples
//! and ground truth were measured by one [`super::Measurer`] (docs/metrics.md defines each, with
//! its units and the public evaluation code it follows).

use serde::Serialize;

use super::{rotation_angle_rad, Measured, MotionTrack};
use crate::error::{Error, Result};
use crate::hand::NUM_OUTPUT_JOINTS;

/// How an object's articulation is measured: in degrees (a hinge), centimetres (a slide), or not
/// at all (rigid).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Articulation {
    Rigid,
    Revolute,
    Prismatic,
}

impl Articulation {
    /// The articulation kind of `joint`.
    pub fn of(joint: &crate::object::Joint) -> Self {
        match joint {
            crate::object::Joint::Rigid => Self::Rigid,
            crate::object::Joint::Prismatic { .. } => Self::Prismatic,
            _ => Self::Revolute,
        }
    }
}

/// Counts of a contact comparison: true positives, false positives, false negatives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ContactCounts {
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
}

impl ContactCounts {
    /// Counts `predicted` against `truth`, entry by entry.
    fn of(predicted: &[bool], truth: &[bool]) -> Self {
        let mut c = Self::default();
        for (&p, &t) in predicted.iter().zip(truth) {
            c.tp += usize::from(p && t);
            c.fp += usize::from(p && !t);
            c.fn_ += usize::from(!p && t);
        }
        c
    }

    fn add(self, o: Self) -> Self {
        Self { tp: self.tp + o.tp, fp: self.fp + o.fp, fn_: self.fn_ + o.fn_ }
    }

    /// `2·tp / (2·tp + fp + fn)`; `None` when neither side has a contact.
    pub fn f1(&self) -> Option<f64> {
        let all = 2 * self.tp + self.fp + self.fn_;
        (all > 0).then(|| 2.0 * self.tp as f64 / all as f64)
    }
}

/// One generated motion against its ground truth (both of the same frames, object and hands).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// Mean over frames, hands present in both and their 21 joints of the joint position error,
    /// world frame (metres); `None` when no hand is in both.
    pub mpjpe_a_m: Option<f64>,
    /// The same with each hand's joints taken relative to its wrist (ARCTIC's MPJPE-RA), metres.
    pub mpjpe_ra_m: Option<f64>,
    /// Mean over frames of the object translation error `‖α̂ − α‖` (metres).
    pub ote_m: f64,
    /// Mean over frames of the object rotation error, the angle of `R̂ᵀ R` (radians).
    pub ore_rad: f64,
    /// Mean over frames of `|γ̂ − γ|` (radians or metres, as the joint); `None` for a rigid object.
    pub articulation_error: Option<f64>,
    /// Object surface points in contact, frame by frame (pooled over frames).
    pub contact: ContactCounts,
    /// The static contact map (a point in contact in any frame), as ContactVAE's label.
    pub contact_map: ContactCounts,
    /// ARCTIC's motion deviation over the truth's stable contact windows.
    pub mdev: Deviation,
}

/// Motion deviation (ARCTIC's `compute_mdev`) summed over contact windows: per window of the
/// truth (a hand vertex holding one point of a part, [`super::ContactWindow`]), the mean over
/// its frame pairs of `‖Δv − Δo‖`, where `Δv` is the generated vertex's step and `Δo` the step
/// of the held point carried by the generated object's part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Deviation {
    /// Windows measured (the truth's windows of hands the generated motion has).
    pub windows: usize,
    /// The sum of the windows' mean deviations (metres).
    pub sum_m: f64,
}

/// [`Deviation`] of `generated` over `truth`'s windows. Fails when a generated hand's vertices
/// were forgotten before the comparison.
fn motion_deviation(generated: &MotionTrack, truth: &MotionTrack) -> Result<Deviation> {
    let mut d = Deviation::default();
    for w in &truth.windows {
        if generated.joints_m[w.hand].is_none() {
            continue;
        }
        let Some(vertices) = &generated.vertices_m[w.hand] else {
            return Err(Error::invalid("eval", "a generated motion's vertices are gone before MDev"));
        };
        let at = |i: usize| {
            (vertices[i][w.vertex as usize], generated.part_transforms[i][w.part].transform_point3(w.point))
        };
        let mut sum = 0.0f64;
        for i in w.first + 1..=w.last {
            let ((v0, o0), (v1, o1)) = (at(i - 1), at(i));
            sum += f64::from(((v1 - v0) - (o1 - o0)).length());
        }
        d.windows += 1;
        d.sum_m += sum / (w.last - w.first) as f64;
    }
    Ok(d)
}

fn mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.into_iter().fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Mean over frames, the hands both tracks have and their 21 joints of `‖f(a) − f(b)‖`, where
/// `f(track, frame, hand, joint)` gives a joint position; `None` when no hand is in both.
fn joint_distance(
    a: &MotionTrack,
    b: &MotionTrack,
    f: impl Fn(&MotionTrack, usize, usize, usize) -> glam::Vec3,
) -> Option<f64> {
    let frames = a.states.len().min(b.states.len());
    let hands: Vec<usize> = (0..2).filter(|&k| a.joints_m[k].is_some() && b.joints_m[k].is_some()).collect();
    mean(hands.iter().flat_map(|&k| {
        let f = &f;
        (0..frames).flat_map(move |i| {
            (0..NUM_OUTPUT_JOINTS).map(move |j| f64::from(f(a, i, k, j).distance(f(b, i, k, j))))
        })
    }))
}

fn joint(t: &MotionTrack, i: usize, k: usize, j: usize) -> glam::Vec3 {
    t.joints_m[k].as_ref().expect("a hand both tracks have")[i][j]
}

/// `generated` against `truth`. Fails when their frame counts differ.
pub fn compare(
    generated: &MotionTrack,
    truth: &MotionTrack,
    articulation: Articulation,
) -> Result<Comparison> {
    let frames = truth.states.len();
    if generated.states.len() != frames {
        return Err(Error::invalid(
            "eval",
            format!("a generated motion has {} frames, its ground truth {frames}", generated.states.len()),
        ));
    }
    let pairs = || generated.states.iter().zip(&truth.states);
    let per_frame = |f: &dyn Fn(&crate::object::ObjectState, &crate::object::ObjectState) -> f32| {
        mean(pairs().map(|(g, t)| f64::from(f(g, t)))).unwrap_or(0.0)
    };
    let contact = generated
        .point_contacts
        .iter()
        .zip(&truth.point_contacts)
        .map(|(g, t)| ContactCounts::of(g, t))
        .fold(ContactCounts::default(), ContactCounts::add);
    let map = |t: &MotionTrack| -> Vec<bool> {
        let n = t.point_contacts.first().map_or(0, Vec::len);
        (0..n).map(|p| t.point_contacts.iter().any(|frame| frame[p])).collect()
    };
    Ok(Comparison {
        mpjpe_a_m: joint_distance(generated, truth, joint),
        mpjpe_ra_m: joint_distance(generated, truth, |t, i, k, j| joint(t, i, k, j) - joint(t, i, k, 0)),
        ote_m: per_frame(&|g, t| g.translation.distance(t.translation)),
        ore_rad: per_frame(&|g, t| rotation_angle_rad(g.rotation(), t.rotation())),
        articulation_error: (articulation != Articulation::Rigid)
            .then(|| per_frame(&|g, t| (g.articulation - t.articulation).abs())),
        contact,
        contact_map: ContactCounts::of(&map(generated), &map(truth)),
        mdev: motion_deviation(generated, truth)?,
    })
}

/// The distance between two motions that diversity averages: mean over frames, shared hands and
/// joints of the world-frame joint distance (metres; BimArt's APD pair term on joints). `None`
/// when they share no hand.
pub fn motion_distance_m(a: &MotionTrack, b: &MotionTrack) -> Option<f64> {
    joint_distance(a, b, joint)
}

/// The distance NN-Rel takes its nearest neighbour by: mean over frames, shared hands and joints
/// of the distance between joints expressed in each motion's object frame, `Rᵀ(J − α)`
/// (metres). `None` when they share no hand.
pub fn object_frame_distance_m(a: &MotionTrack, b: &MotionTrack) -> Option<f64> {
    joint_distance(a, b, |t, i, k, j| {
        let s = &t.states[i];
        s.rotation().transpose() * (joint(t, i, k, j) - s.translation)
    })
}

/// Mean over all pairs of `tracks` of [`motion_distance_m`] (pairs sharing no hand left out);
/// `None` when no pair counts.
pub fn mean_pairwise_distance_m(tracks: &[&MotionTrack]) -> Option<f64> {
    mean(
        tracks
            .iter()
            .enumerate()
            .flat_map(|(i, a)| tracks[i + 1..].iter().filter_map(move |b| motion_distance_m(a, b))),
    )
}

/// The nearest of `reference` to `track` by [`object_frame_distance_m`], and that distance
/// (metres); `None` when no reference shares a hand with it.
pub fn nearest_neighbour_m(track: &MotionTrack, reference: &[&MotionTrack]) -> Option<f64> {
    reference.iter().filter_map(|r| object_frame_distance_m(track, r)).reduce(f64::min)
}

/// One prompt: its generated samples and its ground truth, measured, with their comparisons.
#[derive(Clone, Debug)]
pub struct PromptMeasures {
    pub articulation: Articulation,
    /// The generated samples (at least one).
    pub samples: Vec<Measured>,
    pub truth: Measured,
    /// Each sample against the truth.
    pub comparisons: Vec<Comparison>,
    /// Per sample, the distance to its nearest training sequence of the same object
    /// ([`nearest_neighbour_m`]); `None` where no reference was given or none shares a hand.
    pub nearest_m: Vec<Option<f64>>,
    /// The truth against itself (the sanity row's comparison).
    truth_itself: Comparison,
}

impl PromptMeasures {
    /// Measures `samples` against `truth` and, where `reference` is given (training sequences
    /// of the same object), each sample's nearest neighbour in it.
    pub fn new(
        samples: Vec<Measured>,
        truth: Measured,
        articulation: Articulation,
        reference: Option<&[&MotionTrack]>,
    ) -> Result<Self> {
        if samples.is_empty() {
            return Err(Error::invalid("eval", "a prompt has no generated sample"));
        }
        let comparisons =
            samples.iter().map(|s| compare(&s.track, &truth.track, articulation)).collect::<Result<_>>()?;
        let truth_itself = compare(&truth.track, &truth.track, articulation)?;
        let nearest_m =
            samples.iter().map(|s| reference.and_then(|r| nearest_neighbour_m(&s.track, r))).collect();
        // The vertices (about 0.6 MB a hand) were needed only for MDev.
        let (mut samples, mut truth) = (samples, truth);
        for m in samples.iter_mut().chain(std::iter::once(&mut truth)) {
            m.track.forget_vertices();
        }
        Ok(Self { articulation, samples, truth, comparisons, nearest_m, truth_itself })
    }

    /// The same prompt with its ground truth as its only sample (whose nearest training
    /// sequence is `truth_nearest_m` away): the sanity row's input.
    pub fn truth_as_sample(&self, truth_nearest_m: Option<f64>) -> Result<Self> {
        Ok(Self {
            articulation: self.articulation,
            samples: vec![self.truth.clone()],
            truth: self.truth.clone(),
            comparisons: vec![self.truth_itself.clone()],
            nearest_m: vec![truth_nearest_m],
            truth_itself: self.truth_itself.clone(),
        })
    }
}

/// The paper's metrics over a set of prompts (`None` where no prompt gives the metric a value).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PaperMetrics {
    pub prompts: usize,
    pub samples: usize,
    /// Plausible frames / frames, over all samples.
    pub phy: Option<f64>,
    /// Mean over samples of the frame-by-frame contact F1 of the object's surface points.
    pub c_f1: Option<f64>,
    /// The same for the static contact map.
    pub c_f1_map: Option<f64>,
    pub mpjpe_a_mm: Option<f64>,
    pub mpjpe_ra_mm: Option<f64>,
    pub ote_cm: Option<f64>,
    pub ore_deg: Option<f64>,
    /// Mean over samples of hinged objects of the articulation error, degrees.
    pub articulation_error_deg: Option<f64>,
    /// Mean over samples of sliding objects of the articulation error, centimetres.
    pub articulation_error_cm: Option<f64>,
    /// Mean over prompts with two or more samples of their mean pairwise distance, cm.
    pub sd_cm: Option<f64>,
    /// Mean pairwise distance between the first samples of different prompts, cm.
    pub od_cm: Option<f64>,
    /// Moving frames with a hand in contact / moving frames, over all samples.
    pub c_rate: Option<f64>,
    /// Stable in-contact frame pairs / in-contact frame pairs, over all samples.
    pub c_stab: Option<f64>,
    /// Mean over samples of the distance to the nearest training sequence, metres.
    pub nn_rel_m: Option<f64>,
    /// Mean over samples of the mean over frames of the deepest hand's depth as a solid, mm.
    pub penetration_depth_mm: Option<f64>,
    /// The same with the deepest vertex (DiffH2O's depth), mm.
    pub penetration_vertex_depth_mm: Option<f64>,
    /// The deepest any hand goes, over all samples, mm.
    pub penetration_max_mm: Option<f64>,
    /// Mean over samples of the mean over frames of the hand–object volume, cm³.
    pub penetration_volume_cm3: Option<f64>,
    /// Frames with a hand deeper than 1 cm / frames (BimArt's penetration rate).
    pub penetrating_frames: Option<f64>,
    /// Mean over samples of DiffH2O's contact ratio.
    pub vertex_contact_ratio: Option<f64>,
    /// ARCTIC's motion deviation: mean over the truth's stable contact windows, over all
    /// samples, mm.
    pub mdev_mm: Option<f64>,
    /// The windows MDev averages.
    pub mdev_windows: usize,
}

/// `num / den` as a fraction; `None` for `den = 0`.
fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// The paper's metrics over `prompts` (docs/metrics.md).
pub fn paper_metrics(prompts: &[&PromptMeasures]) -> PaperMetrics {
    let samples = || prompts.iter().flat_map(|p| p.samples.iter().map(|s| &s.measure));
    let comparisons = || prompts.iter().flat_map(|p| p.comparisons.iter());
    let sum = |f: &dyn Fn(&super::MotionMeasure) -> usize| samples().map(f).sum::<usize>();
    let each = |f: &dyn Fn(&super::MotionMeasure) -> f32, scale: f64| {
        mean(samples().map(|m| f64::from(f(m)) * scale))
    };
    let articulation =
        |kind: Articulation, scale: f64| {
            mean(prompts.iter().filter(|p| p.articulation == kind).flat_map(|p| {
                p.comparisons.iter().filter_map(move |c| c.articulation_error.map(|e| e * scale))
            }))
        };
    let sd = mean(prompts.iter().filter(|p| p.samples.len() >= 2).filter_map(|p| {
        let tracks: Vec<&MotionTrack> = p.samples.iter().map(|s| &s.track).collect();
        mean_pairwise_distance_m(&tracks)
    }));
    let firsts: Vec<&MotionTrack> = prompts.iter().map(|p| &p.samples[0].track).collect();
    let windows = comparisons().map(|c| c.mdev.windows).sum::<usize>();
    PaperMetrics {
        prompts: prompts.len(),
        samples: samples().count(),
        phy: ratio(sum(&|m| m.frames - m.implausible_frames), sum(&|m| m.frames)),
        c_f1: mean(comparisons().filter_map(|c| c.contact.f1())),
        c_f1_map: mean(comparisons().filter_map(|c| c.contact_map.f1())),
        mpjpe_a_mm: mean(comparisons().filter_map(|c| c.mpjpe_a_m)).map(|e| e * 1e3),
        mpjpe_ra_mm: mean(comparisons().filter_map(|c| c.mpjpe_ra_m)).map(|e| e * 1e3),
        ote_cm: mean(comparisons().map(|c| c.ote_m * 1e2)),
        ore_deg: mean(comparisons().map(|c| c.ore_rad.to_degrees())),
        articulation_error_deg: articulation(Articulation::Revolute, 180.0 / std::f64::consts::PI),
        articulation_error_cm: articulation(Articulation::Prismatic, 1e2),
        sd_cm: sd.map(|d| d * 1e2),
        od_cm: mean_pairwise_distance_m(&firsts).map(|d| d * 1e2),
        c_rate: ratio(sum(&|m| m.moving_in_contact), sum(&|m| m.moving_frames)),
        c_stab: ratio(sum(&|m| m.stable_pairs), sum(&|m| m.contact_pairs)),
        nn_rel_m: mean(prompts.iter().flat_map(|p| p.nearest_m.iter().flatten().copied())),
        penetration_depth_mm: each(&|m| m.mean_depth_m, 1e3),
        penetration_vertex_depth_mm: each(&|m| m.mean_vertex_depth_m, 1e3),
        penetration_max_mm: samples().map(|m| f64::from(m.max_depth_m) * 1e3).reduce(f64::max),
        penetration_volume_cm3: each(&|m| m.mean_volume_m3, 1e6),
        penetrating_frames: ratio(sum(&|m| m.penetrating_frames), sum(&|m| m.frames)),
        vertex_contact_ratio: each(&|m| m.vertex_contact_ratio, 1.0),
        mdev_mm: (windows > 0)
            .then(|| comparisons().map(|c| c.mdev.sum_m).sum::<f64>() / windows as f64 * 1e3),
        mdev_windows: windows,
    }
}

/// Rows of [`PaperMetrics`] (a name each) as a text table in the paper's column order, with
/// articulation error and penetration after; `-` where a metric has no value.
pub fn paper_table(rows: &[(String, PaperMetrics)]) -> String {
    let columns: [(&str, fn(&PaperMetrics) -> Option<f64>); 16] = [
        ("Phy↑", |m| m.phy),
        ("C-F1↑", |m| m.c_f1),
        ("MPJPE_A↓mm", |m| m.mpjpe_a_mm),
        ("OTE↓cm", |m| m.ote_cm),
        ("ORE↓°", |m| m.ore_deg),
        ("SD↑cm", |m| m.sd_cm),
        ("OD↑cm", |m| m.od_cm),
        ("C-Rate↑", |m| m.c_rate),
        ("C-Stab↑", |m| m.c_stab),
        ("NN-Rel↓m", |m| m.nn_rel_m),
        ("AE↓°", |m| m.articulation_error_deg),
        ("AE↓cm", |m| m.articulation_error_cm),
        ("PD↓mm", |m| m.penetration_depth_mm),
        ("PV↓cm³", |m| m.penetration_volume_cm3),
        ("MPJPE_RA↓mm", |m| m.mpjpe_ra_mm),
        ("MDev↓mm", |m| m.mdev_mm),
    ];
    let name_width = rows.iter().map(|(n, _)| n.chars().count()).max().unwrap_or(0).max(4);
    let mut out = format!("{:<name_width$} {:>7}", "rows", "prompts");
    for (name, _) in &columns {
        out += &format!(" {name:>11}");
    }
    out.push('\n');
    for (name, m) in rows {
        out += &format!("{name:<name_width$} {:>7}", m.prompts);
        for (_, value) in &columns {
            out += &match value(m) {
                Some(v) => format!(" {v:>11.3}"),
                None => format!(" {:>11}", "-"),
            };
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f1_counts_both_kinds_of_miss_and_is_undefined_without_contact() {
        let c = ContactCounts::of(&[true, true, false, false], &[true, false, true, false]);
        assert_eq!(c, ContactCounts { tp: 1, fp: 1, fn_: 1 });
        assert!((c.f1().unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(ContactCounts::of(&[false; 3], &[false; 3]).f1(), None);
        assert_eq!(ContactCounts::of(&[true], &[true]).f1(), Some(1.0));
    }
}
