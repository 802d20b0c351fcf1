//! Skin weights and the joint regressor of the procedural hand.
//!
//! Skin weights (at most four joints per vertex):
//! - along a digit's tube, by the vertex's station on the chain: one bone's joint, blending into
//!   the next across a band around each joint ([`DigitFrame::band_m`], about half the digit's
//!   width), with a C¹ ramp;
//! - on the palm, the wrist joint 0, handing over to a finger's MCP joint over a band from 20 mm
//!   before to 12 mm after the MCP (along the finger), shared linearly between neighbouring
//!   fingers across the gaps between them, and to the thumb's CMC joint 13 near the thumb's
//!   metacarpal (a ramp along it times a fall-off with distance from it).
//!
//! Joint regressor: each joint is a weighted mean of a set of surrounding vertices (three rings
//! around a digit joint; the finger's slots of the two palm rings around an MCP; the two palm
//! rings around the wrist; the thumb opening's border and the radial half of the palm around it
//! for the CMC), with non-negative weights, the closest to uniform, that put the mean exactly on
//! the joint: rows sum to 1 and the regressed rest joints are the intended ones.

use glam::DVec3;

use super::params::{Digit, HandParams};
use super::portable_math::ramp;
use super::surface::{
    finger_loop_slots, HandSurface, LoopSlot, Part, JOINT_RINGS, PALM_RINGS, THUMB_OPENING_RINGS,
};
use crate::error::{Error, Result};
use crate::hand::NUM_JOINTS;

/// The palm hands over to a finger from this far before its MCP (along the finger), metres.
const MCP_BAND_BEFORE_M: f64 = 0.020;
/// ... to this far after it, metres.
const MCP_BAND_AFTER_M: f64 = 0.012;
/// The palm hands over to the thumb's CMC joint between these stations along the metacarpal.
const CMC_BAND_M: [f64; 2] = [-0.025, 0.020];
/// ... within this distance of the metacarpal's axis, fading out by the second, metres.
const CMC_REACH_M: [f64; 2] = [0.012, 0.032];
/// Palm slots around the thumb's CMC joint that its regressor may use: the radial half of the
/// palm, back and front.
const CMC_SLOTS: [usize; 12] = [28, 29, 30, 31, 32, 33, 34, 35, 0, 1, 2, 3];
/// The smallest width over which the palm passes from one finger to its neighbour, metres.
const MIN_WEB_BLEND_M: f64 = 0.010;

/// `[V][16]` skin weights of `surface`; every row sums to 1 and has at most four non-zeros.
pub(super) fn skin_weights(surface: &HandSurface, params: &HandParams) -> Vec<[f64; NUM_JOINTS]> {
    surface
        .positions
        .iter()
        .zip(&surface.parts)
        .map(|(&p, part)| match *part {
            Part::Palm => palm_weights(p, params),
            Part::Digit { digit, station_m } => digit_weights(digit, station_m, params),
        })
        .collect()
}

/// Weights along a digit: its three joints by station.
fn digit_weights(digit: Digit, s: f64, params: &HandParams) -> [f64; NUM_JOINTS] {
    let frame = super::surface::DigitFrame::new(params.digit(digit));
    let [s1, s2, _] = frame.joint_stations_m();
    let t1 = ramp(s, s1 - frame.band_m(0), s1 + frame.band_m(0));
    let t2 = ramp(s, s2 - frame.band_m(1), s2 + frame.band_m(1));
    let mut w = [0.0; NUM_JOINTS];
    let j = digit.first_joint();
    w[j] = 1.0 - t1;
    w[j + 1] = t1 - t2;
    w[j + 2] = t2;
    w
}

/// Weights on the palm: the wrist, the thumb's CMC near its metacarpal, and the MCPs of the (at
/// most two) fingers the vertex lies between.
fn palm_weights(p: DVec3, params: &HandParams) -> [f64; NUM_JOINTS] {
    let mut w = [0.0; NUM_JOINTS];
    let thumb = params.digit(Digit::Thumb);
    let axis = thumb.directions[0];
    let t = (p - thumb.base_m).dot(axis);
    let reach = (p - thumb.base_m - axis * t).length();
    let cmc = ramp(t, CMC_BAND_M[0], CMC_BAND_M[1]) * (1.0 - ramp(reach, CMC_REACH_M[0], CMC_REACH_M[1]));
    w[Digit::Thumb.first_joint()] = cmc;
    for (digit, share) in finger_shares(p, params) {
        let f = params.digit(digit);
        let s = (p - f.base_m).dot(f.directions[0]);
        w[digit.first_joint()] = (1.0 - cmc) * share * ramp(s, -MCP_BAND_BEFORE_M, MCP_BAND_AFTER_M);
    }
    w[0] = 1.0 - w[1..].iter().sum::<f64>();
    w
}

/// How much of the palm at `p` belongs to each finger: all of it over a finger (within half its
/// half-width of its axis), shared linearly across the gap to the next finger (widened about its
/// middle to at least [`MIN_WEB_BLEND_M`]), the outer fingers' beyond the palm's sides.
fn finger_shares(p: DVec3, params: &HandParams) -> Vec<(Digit, f64)> {
    // Each finger's lane across the palm at the vertex's x: its axis ± half its half-width.
    let lanes: Vec<(Digit, f64, f64)> = Digit::ACROSS_PALM
        .iter()
        .map(|&d| {
            let f = params.digit(d);
            let dir = f.directions[0];
            (d, f.base_m.z + (p.x - f.base_m.x) * dir.z / dir.x, 0.5 * f.half_widths_m[0])
        })
        .collect();
    // The gaps between neighbouring lanes, as (upper, lower) z; the lanes run from +z down.
    let gaps: Vec<(f64, f64)> = lanes
        .windows(2)
        .map(|pair| {
            let (upper, lower) = (pair[0].1 - pair[0].2, pair[1].1 + pair[1].2);
            let (mid, half) = (0.5 * (upper + lower), (0.5 * (upper - lower)).max(0.5 * MIN_WEB_BLEND_M));
            (mid + half, mid - half)
        })
        .collect();
    for (k, &(upper, lower)) in gaps.iter().enumerate() {
        if p.z >= upper {
            return vec![(lanes[k].0, 1.0)];
        }
        if p.z >= lower {
            let to_next = (upper - p.z) / (upper - lower);
            return vec![(lanes[k].0, 1.0 - to_next), (lanes[k + 1].0, to_next)];
        }
    }
    vec![(lanes[3].0, 1.0)]
}

/// `[16][V]` joint regressor of `surface`: joint `j` at rest is `Σ_v J[j][v] · positions[v]`
/// and equals `params.joints_m()[j]`.
pub(super) fn joint_regressor(surface: &HandSurface, params: &HandParams) -> Result<Vec<Vec<f64>>> {
    let joints = params.joints_m();
    let v_count = surface.positions.len();
    (0..NUM_JOINTS)
        .map(|j| {
            let ids = regressor_vertices(surface, params, j);
            let weights =
                non_negative_mean_weights(&surface.positions, &ids, joints[j]).ok_or_else(|| {
                    Error::invalid(
                        "procedural hand rig",
                        format!(
                            "joint {j} is not a non-negative mean of the {} vertices around it",
                            ids.len()
                        ),
                    )
                })?;
            let mut row = vec![0.0; v_count];
            for (i, w) in weights {
                row[i as usize] = w;
            }
            Ok(row)
        })
        .collect()
}

/// The vertices whose mean stands for joint `j`.
fn regressor_vertices(surface: &HandSurface, params: &HandParams, j: usize) -> Vec<u32> {
    let palm_ring = |i: usize| surface.palm[i].iter().flatten().copied();
    let mean_x =
        |ids: &[u32]| ids.iter().map(|&i| surface.positions[i as usize].x).sum::<f64>() / ids.len() as f64;
    // The two consecutive palm rings whose vertices `slots` straddle `x`.
    let straddling = |slots: &dyn Fn(usize) -> Vec<u32>, x: f64| -> Vec<u32> {
        let i = (0..PALM_RINGS - 1).find(|&i| mean_x(&slots(i + 1)) <= x).unwrap_or(PALM_RINGS - 2);
        let mut ids = slots(i);
        ids.extend(slots(i + 1));
        ids
    };
    if j == 0 {
        return straddling(&|i| palm_ring(i).collect(), 0.0);
    }
    let digit = Digit::ALL
        .into_iter()
        .find(|d| (d.first_joint()..d.first_joint() + 3).contains(&j))
        .expect("joints 1–15 are digit joints");
    let bone = j - digit.first_joint();
    let rings = &surface.digit_rings[digit.index()];
    match (bone, Digit::ACROSS_PALM.iter().position(|&d| d == digit)) {
        (0, Some(f)) => {
            // The finger's own palm slots: its dorsal and palmar slots and the crotches or corners
            // beside them (all of its first ring but the web vertices and the palm's sides).
            let slots: Vec<usize> = finger_loop_slots(f)
                .iter()
                .enumerate()
                .filter(|&(k, _)| k != 0 && k != 6)
                .filter_map(|(_, &s)| match s {
                    LoopSlot::Palm(s) => Some(s),
                    LoopSlot::Web(_) => None,
                })
                .collect();
            let of_ring = |i: usize| slots.iter().filter_map(|&s| surface.palm[i][s]).collect::<Vec<u32>>();
            straddling(&of_ring, params.digit(digit).base_m.x)
        }
        (0, None) => {
            // The thumb's CMC: the opening's border and the palm around and above it.
            let mut ids = rings[0].to_vec();
            let first = THUMB_OPENING_RINGS[0];
            for i in first - 2..=THUMB_OPENING_RINGS[THUMB_OPENING_RINGS.len() - 1] + 1 {
                let around: Vec<u32> = CMC_SLOTS
                    .iter()
                    .filter_map(|&s| surface.palm[i][s])
                    .filter(|v| !ids.contains(v))
                    .collect();
                ids.extend(around);
            }
            ids
        }
        (b, _) => JOINT_RINGS[b - 1].iter().flat_map(|&r| rings[r]).collect::<Vec<u32>>(),
    }
}

/// Non-negative weights over (a subset of) the vertices `ids` that sum to 1 and whose weighted
/// mean is exactly `target`: [`exact_mean_weights`], dropping the vertices that come out negative
/// and solving again until none do. None when no such subset is found (`target` outside the
/// vertices' hull, or the remaining vertices coplanar).
fn non_negative_mean_weights(positions: &[DVec3], ids: &[u32], target: DVec3) -> Option<Vec<(u32, f64)>> {
    let mut kept = ids.to_vec();
    loop {
        let w = exact_mean_weights(positions, &kept, target)?;
        if w.iter().all(|&x| x >= 0.0) {
            return Some(kept.into_iter().zip(w).collect());
        }
        kept = kept.iter().zip(&w).filter(|&(_, &x)| x > 0.0).map(|(&i, _)| i).collect();
    }
}

/// Weights over the vertices `ids` that sum to 1 and whose weighted mean is exactly `target`,
/// the closest to uniform (least squares): `wᵢ = 1/n + qᵢ · y` with `qᵢ` the vertices about their
/// centroid and `(Σ qᵢ qᵢᵀ) y = target − centroid`. None when the vertices are coplanar.
fn exact_mean_weights(positions: &[DVec3], ids: &[u32], target: DVec3) -> Option<Vec<f64>> {
    if ids.len() < 4 {
        return None;
    }
    let n = ids.len() as f64;
    let centroid = ids.iter().map(|&i| positions[i as usize]).sum::<DVec3>() / n;
    let q: Vec<DVec3> = ids.iter().map(|&i| positions[i as usize] - centroid).collect();
    let mut scatter = vec![0.0; 9];
    for v in &q {
        let a = v.to_array();
        for r in 0..3 {
            for c in 0..3 {
                scatter[r * 3 + c] += a[r] * a[c];
            }
        }
    }
    let y = super::portable_math::solve(scatter, (target - centroid).to_array().to_vec(), 3, 1)?;
    let y = DVec3::new(y[0], y[1], y[2]);
    Some(q.iter().map(|v| 1.0 / n + v.dot(y)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_mean_weights_hit_the_target_and_sum_to_one() {
        let positions: Vec<DVec3> = (0..8)
            .map(|i| DVec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64 * 2.0))
            .collect();
        let ids: Vec<u32> = (0..8).collect();
        let target = DVec3::new(0.4, 0.55, 1.2);
        let w = exact_mean_weights(&positions, &ids, target).unwrap();
        let mean = ids.iter().zip(&w).map(|(&i, &w)| positions[i as usize] * w).sum::<DVec3>();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((mean - target).length() < 1e-12, "{mean}");
        let flat: Vec<u32> = vec![0, 1, 2, 3];
        assert!(exact_mean_weights(&positions, &flat, target).is_none());
    }

    #[test]
    fn non_negative_mean_weights_drop_vertices_until_none_is_negative() {
        // A cube's corners plus a far vertex that the least-squares weights make negative.
        let mut positions: Vec<DVec3> =
            (0..8).map(|i| DVec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64)).collect();
        positions.push(DVec3::new(10.0, 0.5, 0.5));
        let ids: Vec<u32> = (0..9).collect();
        let target = DVec3::new(0.2, 0.5, 0.5);
        assert!(exact_mean_weights(&positions, &ids, target).unwrap().iter().any(|&w| w < 0.0));
        let w = non_negative_mean_weights(&positions, &ids, target).unwrap();
        let mean = w.iter().map(|&(i, w)| positions[i as usize] * w).sum::<DVec3>();
        assert!(w.iter().all(|&(_, w)| w >= 0.0) && (mean - target).length() < 1e-12);
        assert!(non_negative_mean_weights(&positions, &ids, DVec3::new(-1.0, 0.5, 0.5)).is_none());
    }
}
