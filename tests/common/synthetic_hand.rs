//! A small synthetic hand rig for tests: MANO's 16 joints and tree, each joint's bone a closed
//! 7-sided prism (23 vertices; 368 in all, not a multiple of any workgroup), smooth skin weights
//! across each joint, a joint regressor that puts every joint exactly at the centre of its bone's
//! base ring, and seeded random shape and pose directions. The real procedural rig is built
//! elsewhere; this one is only meant to be easy to reason about.

use duethoi::hand::{HandRigParts, PosePca, Side, MANO_PARENTS, NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES};
use glam::Vec3;

/// Vertices around each ring of a bone.
pub const RING: usize = 7;
/// Vertices per bone: base cap centre, three rings (base, middle, end), end cap centre.
pub const PER_BONE: usize = 3 * RING + 2;
/// Vertices of the rig.
pub const VERTICES: usize = NUM_JOINTS * PER_BONE;

/// The first vertex of bone `j`'s ring `ring` (0 base, 1 middle, 2 end).
pub fn ring_start(j: usize, ring: usize) -> usize {
    j * PER_BONE + 1 + ring * RING
}

/// The end-cap centre of bone `j` (a fingertip for the last bone of each finger).
pub fn end_cap(j: usize) -> usize {
    j * PER_BONE + PER_BONE - 1
}

/// Rest positions of the 16 joints (metres): wrist at the origin, fingers along +x, the thumb
/// towards +z.
pub fn joint_positions() -> [Vec3; NUM_JOINTS] {
    let mut joints = [Vec3::ZERO; NUM_JOINTS];
    let bones = [0.035, 0.024];
    let fingers = [
        (1, Vec3::new(0.085, 0.0, 0.025), Vec3::X),
        (4, Vec3::new(0.09, 0.0, 0.005), Vec3::X),
        (7, Vec3::new(0.075, 0.0, -0.035), Vec3::X),
        (10, Vec3::new(0.085, 0.0, -0.015), Vec3::X),
        (13, Vec3::new(0.02, -0.01, 0.025), Vec3::new(0.6, 0.0, 0.8)),
    ];
    for (first, base, dir) in fingers {
        joints[first] = base;
        joints[first + 1] = base + dir * bones[0];
        joints[first + 2] = joints[first + 1] + dir * bones[1];
    }
    joints
}

fn children(j: usize) -> Option<usize> {
    (1..NUM_JOINTS).find(|&c| MANO_PARENTS[c] == j as i32 && j != 0)
}

/// The synthetic right rig. `seed` drives the shape and pose directions; `pose_correctives`
/// false leaves the pose directions zero (for hand-computed skinning checks).
pub fn synthetic_parts(seed: u64, pose_correctives: bool) -> HandRigParts {
    let joints = joint_positions();
    let mut v_template = Vec::with_capacity(VERTICES);
    let mut weights = vec![0.0f32; VERTICES * NUM_JOINTS];
    let mut j_regressor = vec![0.0f32; NUM_JOINTS * VERTICES];
    let mut faces = Vec::new();
    for j in 0..NUM_JOINTS {
        let start = joints[j];
        let (end, radius) = match (j, children(j)) {
            (0, _) => (Vec3::new(0.07, 0.0, 0.0), 0.03),
            (_, Some(c)) => (joints[c], 0.009),
            (_, None) => (start + (start - joints[MANO_PARENTS[j] as usize]).normalize() * 0.02, 0.008),
        };
        let d = (end - start).normalize();
        let u = d.any_orthonormal_vector();
        let w = d.cross(u);
        let base = v_template.len();
        v_template.push(start);
        for t in [0.0, 0.5, 1.0] {
            let centre = start.lerp(end, t);
            for k in 0..RING {
                let a = std::f32::consts::TAU * k as f32 / RING as f32;
                v_template.push(centre + radius * (a.cos() * u + a.sin() * w));
            }
        }
        v_template.push(end);

        // Weights: the base blends with the parent, the middle ring is rigid on the joint, the
        // end blends with the child. The palm is rigid on the wrist.
        let parent = (j > 0).then(|| MANO_PARENTS[j] as usize);
        let child = children(j);
        for local in 0..PER_BONE {
            let row = &mut weights[(base + local) * NUM_JOINTS..(base + local + 1) * NUM_JOINTS];
            let ring = if local == 0 {
                0
            } else if local == PER_BONE - 1 {
                2
            } else {
                (local - 1) / RING
            };
            match (ring, parent, child) {
                (0, Some(p), _) => {
                    row[j] = 0.5;
                    row[p] = 0.5;
                }
                (2, _, Some(c)) => {
                    row[j] = 0.75;
                    row[c] = 0.25;
                }
                _ => row[j] = 1.0,
            }
        }
        for k in 0..RING {
            j_regressor[j * VERTICES + base + 1 + k] = 1.0 / RING as f32;
        }

        // Outward faces: the rings run counter-clockwise about d (u × w = d).
        let ring_v = |r: usize, k: usize| (base + 1 + r * RING + k % RING) as u32;
        let (cap0, cap1) = (base as u32, (base + PER_BONE - 1) as u32);
        for k in 0..RING {
            for r in 0..2 {
                let (a0, a1, b0, b1) =
                    (ring_v(r, k), ring_v(r, k + 1), ring_v(r + 1, k), ring_v(r + 1, k + 1));
                faces.push([a0, a1, b1]);
                faces.push([a0, b1, b0]);
            }
            faces.push([cap0, ring_v(0, k + 1), ring_v(0, k)]);
            faces.push([cap1, ring_v(2, k), ring_v(2, k + 1)]);
        }
    }
    let random = |stream: u64, n: usize, scale: f32| -> Vec<f32> {
        (0..n as u64).map(|i| duethoi::rng::normal(seed, stream, i) * scale).collect()
    };
    let posedirs = if pose_correctives {
        random(1, VERTICES * 3 * NUM_POSE_FEATURES, 1e-3)
    } else {
        vec![0.0; VERTICES * 3 * NUM_POSE_FEATURES]
    };
    HandRigParts {
        side: Side::Right,
        name: "synthetic-test-rig".to_owned(),
        source: "tests/common/synthetic_hand.rs".to_owned(),
        v_template,
        shapedirs: random(0, VERTICES * 3 * NUM_BETAS, 2e-3),
        posedirs,
        j_regressor,
        weights,
        faces,
        tip_vertex_ids: [3, 6, 9, 12, 15].map(|j| end_cap(j) as u32),
        pose_pca: Some(PosePca { components: random(2, 45 * 45, 0.2), mean: random(3, 45, 0.1) }),
    }
}
