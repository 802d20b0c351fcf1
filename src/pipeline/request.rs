//! What a caller asks the pipeline for: a [`Request`] per sequence, checked against the model and
//! the object before any work starts.

use std::sync::Arc;

use glam::{Affine3A, Mat3, Quat, Vec3};

use crate::diffusion::Sampler;
use crate::error::{Error, Result};
use crate::hand::{Side, NUM_BETAS};
use crate::object::{library, ArticulatedObject};

/// The longest sequence any request may ask for, in frames: a guard against absurd sizes before
/// the model's own frame count is compared (the engine's one frame limit).
pub use crate::limits::MAX_FRAMES;

/// The largest classifier-free guidance scale a request may use. Guidance extrapolates the
/// conditional prediction away from the unconditional one; beyond this it only amplifies noise.
pub const MAX_GUIDANCE: f32 = 100.0;

/// The object of a request.
#[derive(Clone, Debug)]
pub enum ObjectSource {
    /// A built-in object by name (`crate::object::library::builtin_names`).
    Builtin(String),
    /// An object the caller built or loaded (`ArticulatedObject::load` for OBJ + JSON spec).
    Object(Arc<ArticulatedObject>),
}

/// Which hands take part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Hands {
    #[default]
    Both,
    Left,
    Right,
}

impl Hands {
    /// Whether the hand on `side` takes part.
    pub fn has(self, side: Side) -> bool {
        match self {
            Hands::Both => true,
            Hands::Left => side == Side::Left,
            Hands::Right => side == Side::Right,
        }
    }

    /// The name used on the command line and in files: `both`, `left` or `right`.
    pub fn name(self) -> &'static str {
        match self {
            Hands::Both => "both",
            Hands::Left => "left",
            Hands::Right => "right",
        }
    }

    /// The hands an instruction names, if it names any: `Both` for "both hands", "two hands",
    /// "each hand" or a left and a right hand; `Left` or `Right` for "left"/"right" followed by
    /// "hand" or "one" ("with the left hand", "with one hand, the right one"); `None` otherwise.
    /// `duethoi generate` uses it when `--hands` is not given and warns when they disagree.
    pub fn named_in(text: &str) -> Option<Hands> {
        let lower = text.to_lowercase();
        let words: Vec<&str> =
            lower.split(|c: char| !c.is_alphanumeric()).filter(|w| !w.is_empty()).collect();
        let names_hand = |w: &str| matches!(w, "hand" | "hands" | "one");
        let pairs = || words.windows(2).map(|w| (w[0], w[1]));
        if pairs().any(|(a, b)| matches!(a, "both" | "two" | "each") && names_hand(b)) {
            return Some(Hands::Both);
        }
        let left = pairs().any(|(a, b)| a == "left" && names_hand(b));
        let right = pairs().any(|(a, b)| a == "right" && names_hand(b));
        match (left, right) {
            (true, true) => Some(Hands::Both),
            (true, false) => Some(Hands::Left),
            (false, true) => Some(Hands::Right),
            (false, false) => None,
        }
    }
}

/// A rigid transform applied to the whole generated scene (object and hands) after generation
/// (DESIGN.md §3: sequences are generated canonically, object at x = z = 0 with zero yaw).
/// World frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Where the canonical origin goes, metres.
    pub translation_m: Vec3,
    /// The rotation applied about the canonical origin (a unit quaternion).
    pub rotation: Quat,
}

impl Default for Placement {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Placement {
    /// No change: the canonical sequence as generated.
    pub const IDENTITY: Placement = Placement { translation_m: Vec3::ZERO, rotation: Quat::IDENTITY };

    /// A placement on the table: `translation_m`, then a turn of `yaw_rad` about +Y (up).
    pub fn on_table(translation_m: Vec3, yaw_rad: f32) -> Self {
        Self { translation_m, rotation: Quat::from_rotation_y(yaw_rad) }
    }

    /// The transform `p ↦ R p + t`.
    pub fn transform(&self) -> Affine3A {
        Affine3A::from_rotation_translation(self.rotation, self.translation_m)
    }

    /// The rotation as a matrix.
    pub fn rotation_matrix(&self) -> Mat3 {
        Mat3::from_quat(self.rotation)
    }

    /// Fails unless the translation is finite and the rotation a unit quaternion (within 1e-3).
    fn check(&self) -> std::result::Result<(), String> {
        if !self.translation_m.is_finite() {
            return Err(format!("the translation {} is not finite", self.translation_m));
        }
        let len = self.rotation.length();
        if !(self.rotation.is_finite() && (len - 1.0).abs() <= 1e-3) {
            return Err(format!("the rotation {} is not a unit quaternion (length {len})", self.rotation));
        }
        Ok(())
    }
}

/// One sequence to generate. Build it with [`Request::new`] and set the fields that differ from
/// the defaults.
#[derive(Clone, Debug)]
pub struct Request {
    /// The object to interact with.
    pub object: ObjectSource,
    /// The language instruction ("open the laptop with both hands").
    pub text: String,
    /// Which hands take part (default both).
    pub hands: Hands,
    /// The number of frames; `None` (the default) is the model's N. The model generates exactly
    /// its configured N frames, so any other number is refused.
    pub frames: Option<usize>,
    /// The seed of every random draw of the request (contact latent, articulation sample,
    /// diffusion noise); the same seed gives the same motion on a backend.
    pub seed: u64,
    /// The reverse-diffusion sampler (default DDIM with 50 steps; DDPM over all T steps is the
    /// paper's setting).
    pub sampler: Sampler,
    /// Classifier-free guidance scale g in `[0, MAX_GUIDANCE]` (default 2.5); 1 runs only the
    /// conditional branch.
    pub guidance: f32,
    /// The initial articulation γ_1 (radians for a hinge, metres for a slide), inside the
    /// object's joint range; 0 for a rigid object (default 0).
    pub initial_articulation: f32,
    /// Decode a sample of ArtPlanner's prior instead of its mean (default false: deterministic).
    pub stochastic_art: bool,
    /// Shape β of the left hand (default zeros).
    pub betas_left: [f32; NUM_BETAS],
    /// Shape β of the right hand (default zeros).
    pub betas_right: [f32; NUM_BETAS],
    /// The rigid transform applied after generation (default identity).
    pub placement: Placement,
    /// Whether the motion carries the 21 joint positions of each hand per frame (default true).
    pub joints: bool,
    /// Whether the contact fit ([`super::fit_contacts`]) runs after ProxiRefine, with the
    /// default [`super::FitParams`] (default true; false gives the model's own output).
    pub contact_fit: bool,
}

/// The default DDIM step count.
pub const DEFAULT_DDIM_STEPS: usize = 50;

/// The default guidance scale.
pub const DEFAULT_GUIDANCE: f32 = 2.5;

impl Request {
    /// A request for `object` and `text` with every other field at its default.
    pub fn new(object: ObjectSource, text: impl Into<String>) -> Self {
        Self {
            object,
            text: text.into(),
            hands: Hands::Both,
            frames: None,
            seed: 0,
            sampler: Sampler::Ddim { steps: DEFAULT_DDIM_STEPS },
            guidance: DEFAULT_GUIDANCE,
            initial_articulation: 0.0,
            stochastic_art: false,
            betas_left: [0.0; NUM_BETAS],
            betas_right: [0.0; NUM_BETAS],
            placement: Placement::IDENTITY,
            joints: true,
            contact_fit: true,
        }
    }

    /// A request for the built-in object `name`.
    pub fn builtin(name: &str, text: impl Into<String>) -> Self {
        Self::new(ObjectSource::Builtin(name.to_string()), text)
    }

    /// β of the hand on `side`.
    pub fn betas(&self, side: Side) -> &[f32; NUM_BETAS] {
        match side {
            Side::Left => &self.betas_left,
            Side::Right => &self.betas_right,
        }
    }

    /// Checks every field that does not need the text encoder against a model of `frames` frames
    /// and `diffusion_steps` steps, and resolves the object. `index` names the request in errors.
    pub(crate) fn resolve(
        &self,
        index: usize,
        frames: usize,
        diffusion_steps: usize,
    ) -> Result<Arc<ArticulatedObject>> {
        let bad = |field: &'static str, message: String| Error::InvalidRequest { index, field, message };
        let object = match &self.object {
            ObjectSource::Builtin(name) => Arc::new(library::builtin(name).map_err(|e| match e {
                Error::InvalidArgument { message, .. } => bad("object", message),
                other => bad("object", other.to_string()),
            })?),
            ObjectSource::Object(object) => Arc::clone(object),
        };
        if let Some(n) = self.frames {
            if n == 0 || n > MAX_FRAMES {
                return Err(bad("frames", format!("{n} frames; a sequence has 1 to {MAX_FRAMES}")));
            }
            if n != frames {
                return Err(bad(
                    "frames",
                    format!(
                        "{n} frames asked for, but this model generates exactly {frames} (its config's N); \
                         leave frames unset or ask for {frames}"
                    ),
                ));
            }
        }
        match self.sampler {
            Sampler::Ddpm => {}
            Sampler::Ddim { steps } if (1..=diffusion_steps).contains(&steps) => {}
            Sampler::Ddim { steps } => {
                return Err(bad(
                    "sampler",
                    format!("DDIM with {steps} steps; the model's schedule allows 1 to {diffusion_steps}"),
                ))
            }
        }
        if !(self.guidance.is_finite() && (0.0..=MAX_GUIDANCE).contains(&self.guidance)) {
            return Err(bad(
                "guidance",
                format!("{} is not a guidance scale in [0, {MAX_GUIDANCE}]", self.guidance),
            ));
        }
        let range = object.joint_range();
        let gamma = self.initial_articulation;
        if !(gamma.is_finite() && range.contains(gamma)) {
            return Err(bad(
                "initial_articulation",
                format!(
                    "{gamma} lies outside the joint range [{}, {}] of '{}' ({} joint)",
                    range.min,
                    range.max,
                    object.name(),
                    object.joint().kind()
                ),
            ));
        }
        for side in [Side::Left, Side::Right] {
            if let Some(k) = self.betas(side).iter().position(|b| !b.is_finite()) {
                return Err(bad("betas", format!("{} hand: β_{k} is {}", side.name(), self.betas(side)[k])));
            }
        }
        self.placement.check().map_err(|m| bad("placement", m))?;
        Ok(object)
    }
}

#[cfg(test)]
mod tests {
    use super::Hands;

    #[test]
    fn the_hands_an_instruction_names() {
        let cases = [
            ("open the laptop with both hands", Some(Hands::Both)),
            ("lift the box with two hands", Some(Hands::Both)),
            ("the left hand holds the mug while the right hand lifts its lid", Some(Hands::Both)),
            ("open the laptop with the left hand", Some(Hands::Left)),
            ("rotate the mug with one hand, the right one", Some(Hands::Right)),
            ("Right hand: open the Box", Some(Hands::Right)),
            ("open the laptop", None),
            ("turn the box to the right", None),
        ];
        for (text, hands) in cases {
            assert_eq!(Hands::named_in(text), hands, "{text}");
        }
    }
}
