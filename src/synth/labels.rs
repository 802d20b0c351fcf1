//! Labels of a scripted sequence: the 21 joints per frame and hand, and the static contact map
//! (DESIGN.md §5: a label point is in contact when it lies within 1 cm of a hand vertex in any
//! frame, measured in the frame of the part it belongs to).

use std::collections::HashMap;

use glam::Vec3;

use super::kinematics::{HandKinematics, VertexCache};
use super::scene::SynthObject;
use super::script::Scripted;
use crate::error::Result;
use crate::hand::NUM_OUTPUT_JOINTS;
use crate::object::ObjectState;

/// The contact label's radius (metres).
pub const CONTACT_RADIUS_M: f32 = 0.01;

/// Joints and contact labels of one sequence.
pub(crate) struct Labels {
    /// Per hand (left, right), per frame, the 21 joints; empty for an absent hand.
    pub joints: [Vec<[Vec3; NUM_OUTPUT_JOINTS]>; 2],
    /// Per label point, whether some hand touched it.
    pub contact: Vec<bool>,
}

/// The label points of each part in a grid of [`CONTACT_RADIUS_M`] cells, in the part's frame.
pub(crate) struct PointGrid {
    /// Per part (scene order): cell → indices into the object's label points.
    cells: Vec<HashMap<[i32; 3], Vec<u32>>>,
}

impl PointGrid {
    pub fn new(object: &SynthObject) -> Self {
        let cells = object
            .parts
            .iter()
            .map(|part| {
                let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
                for (i, (&p, &id)) in object.points.points.iter().zip(&object.points.part_ids).enumerate() {
                    if id == part.id {
                        cells.entry(cell(p)).or_default().push(i as u32);
                    }
                }
                cells
            })
            .collect();
        Self { cells }
    }
}

fn cell(p: Vec3) -> [i32; 3] {
    (p / CONTACT_RADIUS_M).floor().as_ivec3().to_array()
}

/// How far a hand vertex can be from its wrist (metres): the hand's reach with room for large
/// hand shapes.
const HAND_REACH_M: f32 = 0.25;

/// Runs the hand forward (with each hand's shape) over every frame of `s` and marks the contact
/// map.
pub(crate) fn label(
    object: &SynthObject,
    grid: &PointGrid,
    kins: &[HandKinematics<'_>; 2],
    s: &Scripted,
) -> Result<Labels> {
    let mut joints: [Vec<[Vec3; NUM_OUTPUT_JOINTS]>; 2] = [Vec::new(), Vec::new()];
    let mut contact = vec![false; object.points.points.len()];
    for (k, hand) in s.hands.iter().enumerate() {
        let Some((_, frames)) = hand else { continue };
        let rig = kins[k].rig;
        let shaped = rig.shaped(&s.betas[k])?;
        let (mut cache, mut vertices) = (VertexCache::default(), Vec::new());
        for (f, state) in frames.iter().zip(&s.states) {
            joints[k].push(rig.pose_joints(&shaped, &f.pose, f.wrist));
            cache.vertices(rig, &shaped, &f.pose, f.wrist, &kins[k].all, &mut vertices);
            grid.mark(object, state, &vertices, f.wrist, &mut contact);
        }
    }
    Ok(Labels { joints, contact })
}

impl PointGrid {
    /// Marks in `contact` (one entry per label point of `object`) the label points within
    /// [`CONTACT_RADIUS_M`] of one of a hand's posed `vertices` (world frame, the hand's wrist
    /// at `wrist`) with the object at `state`, each measured in the frame of its part.
    pub fn mark(
        &self,
        object: &SynthObject,
        state: &ObjectState,
        vertices: &[Vec3],
        wrist: Vec3,
        contact: &mut [bool],
    ) {
        let r2 = CONTACT_RADIUS_M * CONTACT_RADIUS_M;
        for (part, cells) in object.parts.iter().zip(&self.cells) {
            let to_world = object.object.part_transform(part.id, state);
            // Skip a part the hand cannot reach at this frame: its box as posed now (an
            // opened part reaches beyond the closed object's box).
            let centre = to_world.transform_point3(0.5 * (part.lo + part.hi));
            let radius = 0.5 * (part.hi - part.lo).length() + HAND_REACH_M + CONTACT_RADIUS_M;
            if wrist.distance(centre) > radius {
                continue;
            }
            let to_part = to_world.inverse();
            for &v in vertices {
                let q = to_part.transform_point3(v);
                if q.cmplt(part.lo - CONTACT_RADIUS_M).any() || q.cmpgt(part.hi + CONTACT_RADIUS_M).any() {
                    continue;
                }
                let [x, y, z] = cell(q);
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        for dz in -1..=1 {
                            let Some(ids) = cells.get(&[x + dx, y + dy, z + dz]) else { continue };
                            for &i in ids {
                                if object.points.points[i as usize].distance_squared(q) <= r2 {
                                    contact[i as usize] = true;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}
