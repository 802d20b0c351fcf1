//! Smooth motion: the minimum-jerk profile, keyframed rigid tracks and hand paths.
//!
//! Every scripted motion runs along the minimum-jerk profile `10s³ − 15s⁴ + 6s⁵` (zero velocity
//! and acceleration at both ends, Flash & Hogan 1985), so trajectories are smooth up to their
//! jerk, which stays bounded.

use glam::{Mat3, Quat, Vec3};

/// The minimum-jerk profile on `[0, 1]` (clamped outside).
pub(crate) fn min_jerk(s: f32) -> f32 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// Where `frame` lies in `[start, end)` as a fraction (0 before, 1 after).
pub(crate) fn progress(frame: usize, start: usize, end: usize) -> f32 {
    if end <= start {
        return if frame >= end { 1.0 } else { 0.0 };
    }
    ((frame as f32 - start as f32) / (end - start) as f32).clamp(0.0, 1.0)
}

/// `s` remapped so that the window `[from, to]` of `[0, 1]` runs the full profile.
pub(crate) fn window(s: f32, from: f32, to: f32) -> f32 {
    min_jerk((s - from) / (to - from))
}

/// A rigid pose: rotation and translation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Pose {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Pose {
    pub fn new(rotation: Mat3, translation: Vec3) -> Self {
        Self { rotation: Quat::from_mat3(&rotation).normalize(), translation }
    }

    /// The pose a fraction `s` (already shaped) of the way to `to`.
    pub fn towards(&self, to: &Pose, s: f32) -> Pose {
        Pose {
            rotation: self.rotation.slerp(to.rotation, s).normalize(),
            translation: self.translation.lerp(to.translation, s),
        }
    }

    pub fn matrix(&self) -> Mat3 {
        Mat3::from_quat(self.rotation)
    }
}

/// A track of rigid poses through keyframes `(frame, pose)` in frame order: still before the
/// first and after the last, minimum-jerk between neighbours (so it comes to rest at each key).
#[derive(Clone, Debug, Default)]
pub(crate) struct Track {
    pub keys: Vec<(usize, Pose)>,
}

impl Track {
    pub fn at(&self, frame: usize) -> Pose {
        let keys = &self.keys;
        let next = keys.partition_point(|(f, _)| *f <= frame);
        if next == 0 {
            return keys[0].1;
        }
        if next == keys.len() {
            return keys[keys.len() - 1].1;
        }
        let ((f0, a), (f1, b)) = (keys[next - 1], keys[next]);
        a.towards(&b, min_jerk(progress(frame, f0, f1)))
    }
}

/// Seconds a minimum-jerk move over `distance` metres and `angle` radians needs to keep its peak
/// speed (1.875 × the mean) below 1.5 m/s and 3 rad/s, a brisk human reach.
pub(crate) fn move_seconds(distance: f32, angle: f32) -> f32 {
    (1.25 * distance).max(0.6 * angle) + 0.1
}

/// Moves the inner keys of `keys` (frame order, the first at `start`, the last at `end`) so each
/// segment that moves gets at least [`move_seconds`] at `fps`, sharing the spare frames out in
/// proportion to the segments' original lengths. `false` when `end − start` is too short.
pub(crate) fn retime(keys: &mut [(usize, Pose)], fps: f32) -> bool {
    if keys.len() < 2 {
        return true;
    }
    let (start, end) = (keys[0].0, keys[keys.len() - 1].0);
    let needed: Vec<f32> = keys
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].1, w[1].1);
            let angle = a.rotation.angle_between(b.rotation);
            let distance = a.translation.distance(b.translation);
            if distance < 1e-6 && angle < 1e-6 {
                0.0
            } else {
                move_seconds(distance, angle) * fps
            }
        })
        .collect();
    let total = (end - start) as f32;
    let need: f32 = needed.iter().sum();
    if need > total {
        return false;
    }
    let spare = total - need;
    let original: Vec<f32> = keys.windows(2).map(|w| (w[1].0 - w[0].0) as f32).collect();
    let weight: f32 = original.iter().sum::<f32>().max(1.0);
    let mut at = start as f32;
    for (k, (n, o)) in needed.iter().zip(&original).enumerate() {
        at += n + spare * o / weight;
        if k + 2 < keys.len() {
            keys[k + 1].0 = at.round() as usize;
        }
    }
    true
}

/// A cubic Bézier curve through `p0` and `p3` with the inner control points `p1`, `p2`.
pub(crate) fn bezier(p0: Vec3, p1: Vec3, p2: Vec3, p3: Vec3, s: f32) -> Vec3 {
    let t = 1.0 - s;
    p0 * (t * t * t) + p1 * (3.0 * t * t * s) + p2 * (3.0 * t * s * s) + p3 * (s * s * s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_jerk_starts_and_ends_at_rest() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-6);
        let h = 1e-3;
        for s in [0.0f32, 1.0] {
            let slope = (min_jerk(s + h) - min_jerk(s - h)) / (2.0 * h);
            assert!(slope.abs() < 1e-3, "velocity at {s} is {slope}");
        }
        // Monotone in between.
        let mut last = 0.0;
        for i in 1..=100 {
            let v = min_jerk(i as f32 / 100.0);
            assert!(v >= last);
            last = v;
        }
    }

    #[test]
    fn a_track_holds_its_keys_and_moves_smoothly_between_them() {
        let a = Pose::new(Mat3::IDENTITY, Vec3::ZERO);
        let b = Pose::new(Mat3::from_rotation_y(1.0), Vec3::new(0.0, 0.2, 0.0));
        let track = Track { keys: vec![(5, a), (15, b)] };
        assert_eq!(track.at(0), a);
        assert_eq!(track.at(5), a);
        assert_eq!(track.at(15).translation, b.translation);
        assert_eq!(track.at(40).translation, b.translation);
        let mid = track.at(10);
        assert!((mid.translation.y - 0.1).abs() < 1e-6);
    }
}
