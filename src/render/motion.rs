//! Pictures of a whole motion (`duethoi preview`), from a motion file or a glTF scene: a contact
//! sheet of evenly spaced frames under one fixed camera, labelled with frame numbers and times
//! below and a title on top, and an animated PNG of every frame at the motion's frame rate.

use glam::Vec3;

use super::gltf::GltfScene;
use super::scene::{bounds, frame_meshes, render_meshes, SceneHand};
use super::{contact_sheet, font, Image};
use crate::error::{Error, Result};
use crate::geometry::TriMesh;
use crate::hand::{HandModel, Side};
use crate::object::ArticulatedObject;
use crate::pipeline::Motion;

/// The largest tile side in pixels, and the most tiles on one sheet.
pub const MAX_TILE_PX: u32 = 2048;
/// The most frames one sheet shows.
pub const MAX_TILES: usize = 256;

/// How a sheet or an animation is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PreviewOptions {
    /// Frames shown on a sheet, evenly spaced from the first to the last (all of them when the
    /// motion has fewer).
    pub tiles: usize,
    /// Tiles per row.
    pub columns: usize,
    /// Size of one frame's picture in pixels.
    pub tile_width: u32,
    pub tile_height: u32,
}

impl Default for PreviewOptions {
    fn default() -> Self {
        Self { tiles: 8, columns: 4, tile_width: 320, tile_height: 240 }
    }
}

impl PreviewOptions {
    /// Checks the numbers (each error names the option).
    pub fn check(&self) -> Result<()> {
        if !(1..=MAX_TILES).contains(&self.tiles) {
            return Err(Error::invalid(
                "--frames",
                format!("{} frames; a sheet shows 1 to {MAX_TILES}", self.tiles),
            ));
        }
        if self.columns == 0 {
            return Err(Error::invalid("--columns", "a sheet needs at least one column"));
        }
        for (what, px) in [("tile width", self.tile_width), ("tile height", self.tile_height)] {
            if !(16..=MAX_TILE_PX).contains(&px) {
                return Err(Error::invalid(
                    "--size",
                    format!("{what} {px} px is outside 16 to {MAX_TILE_PX}"),
                ));
            }
        }
        Ok(())
    }
}

/// The frames a sheet of `tiles` shows for a motion of `frames` frames: evenly spaced, the first
/// and the last included, each once.
pub fn sheet_frames(frames: usize, tiles: usize) -> Vec<usize> {
    if frames == 0 || tiles == 0 {
        return Vec::new();
    }
    if tiles >= frames {
        return (0..frames).collect();
    }
    if tiles == 1 {
        return vec![0];
    }
    let mut out: Vec<usize> =
        (0..tiles).map(|i| (i * (frames - 1) + (tiles - 1) / 2) / (tiles - 1)).collect();
    out.dedup();
    out
}

/// The meshes of `frame` of `motion`: `object` at the frame's state and the hands that take part.
fn motion_frame(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    frame: usize,
) -> Result<Vec<(TriMesh, [f32; 3])>> {
    let hands: Vec<SceneHand<'_>> = [Side::Left, Side::Right]
        .into_iter()
        .filter_map(|side| {
            motion.hand(side).map(|h| SceneHand {
                side,
                betas: &h.betas,
                pose: &h.poses[frame],
                wrist: h.wrist_m[frame],
            })
        })
        .collect();
    frame_meshes(object, &motion.object_states[frame], &hands, model)
}

/// Checks that `object` is the one `motion` was made with, as far as a motion file can tell: the
/// articulation stays inside the object's joint range.
pub fn check_object(motion: &Motion, object: &ArticulatedObject) -> Result<()> {
    if motion.frames() == 0 {
        return Err(Error::invalid("motion", "it has no frames"));
    }
    if motion.object.name != object.name() {
        return Err(Error::invalid(
            "object",
            format!("the motion is of {:?}, the object given is {:?}", motion.object.name, object.name()),
        ));
    }
    let range = object.joint_range();
    let slack = 1e-3 * (range.max - range.min).abs().max(1.0);
    let outside = |g: f32| !(range.min - slack..=range.max + slack).contains(&g);
    if let Some((i, s)) = motion.object_states.iter().enumerate().find(|(_, s)| outside(s.articulation)) {
        return Err(Error::invalid(
            "object",
            format!(
                "frame {i}'s articulation {} is outside {:?}'s joint range [{}, {}]: not the motion's object",
                s.articulation,
                object.name(),
                range.min,
                range.max
            ),
        ));
    }
    Ok(())
}

/// Something with frames to draw: a motion with its object and hands, or a glTF scene.
pub trait FrameSource {
    /// How many frames there are.
    fn frame_count(&self) -> usize;
    /// The time of `frame`, seconds.
    fn time(&self, frame: usize) -> f32;
    /// The world-space meshes of `frame` with their colours.
    fn meshes(&self, frame: usize) -> Result<Vec<(TriMesh, [f32; 3])>>;
}

/// A motion with the object it shows and the hand model, checked to belong together.
pub struct MotionFrames<'a> {
    motion: &'a Motion,
    object: &'a ArticulatedObject,
    model: &'a HandModel,
}

impl<'a> MotionFrames<'a> {
    /// Fails unless `object` can be `motion`'s (see [`check_object`]) and the motion has frames
    /// at a positive frame rate.
    pub fn new(motion: &'a Motion, object: &'a ArticulatedObject, model: &'a HandModel) -> Result<Self> {
        check_object(motion, object)?;
        if !(motion.fps.is_finite() && motion.fps > 0.0) {
            return Err(Error::invalid("motion", format!("fps {} is not a positive number", motion.fps)));
        }
        Ok(Self { motion, object, model })
    }
}

impl FrameSource for MotionFrames<'_> {
    fn frame_count(&self) -> usize {
        self.motion.frames()
    }

    fn time(&self, frame: usize) -> f32 {
        frame as f32 / self.motion.fps
    }

    fn meshes(&self, frame: usize) -> Result<Vec<(TriMesh, [f32; 3])>> {
        motion_frame(self.motion, self.object, self.model, frame)
    }
}

/// A glTF scene's animation, one frame per key time of its longest channel (one frame for a
/// still scene).
pub struct SceneFrames<'a> {
    scene: &'a GltfScene,
    times: Vec<f32>,
}

impl<'a> SceneFrames<'a> {
    pub fn new(scene: &'a GltfScene) -> Self {
        let times = scene.key_times();
        Self { scene, times: if times.is_empty() { vec![0.0] } else { times } }
    }
}

impl FrameSource for SceneFrames<'_> {
    fn frame_count(&self) -> usize {
        self.times.len()
    }

    fn time(&self, frame: usize) -> f32 {
        self.times[frame]
    }

    fn meshes(&self, frame: usize) -> Result<Vec<(TriMesh, [f32; 3])>> {
        self.scene.meshes_at(self.times[frame])
    }
}

/// Frames `frames` of `source`, rendered under one camera that frames all of them.
fn render_frames(source: &dyn FrameSource, frames: &[usize], width: u32, height: u32) -> Result<Vec<Image>> {
    let meshes: Vec<_> = frames.iter().map(|&f| source.meshes(f)).collect::<Result<_>>()?;
    let (lo, hi) = meshes
        .iter()
        .map(|m| bounds(m))
        .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), (a, b)| {
            (lo.min(a), hi.max(b))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return Err(Error::invalid("preview", "there is nothing to draw: no triangle meshes"));
    }
    meshes.iter().map(|m| render_meshes(m, lo, hi, width, height)).collect()
}

/// A contact sheet of `source`: evenly spaced frames under one camera, each labelled with its
/// frame number and time, and `title` written across the top.
pub fn sheet(source: &dyn FrameSource, title: &str, options: &PreviewOptions) -> Result<Image> {
    options.check()?;
    let frames = sheet_frames(source.frame_count(), options.tiles);
    let images = render_frames(source, &frames, options.tile_width, options.tile_height)?;
    let tiles: Vec<(Image, String)> = images
        .into_iter()
        .zip(&frames)
        .map(|(img, &f)| (img, format!("frame {f}  {:.2} s", source.time(f))))
        .collect();
    let sheet = contact_sheet(&tiles, options.columns.min(tiles.len()))?;
    Ok(with_title(&sheet, title))
}

/// A contact sheet of `motion` with `object` (the one it was made with) and the hand `model`
/// ([`sheet`]), titled with the instruction and the object.
pub fn motion_sheet(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    options: &PreviewOptions,
) -> Result<Image> {
    let source = MotionFrames::new(motion, object, model)?;
    sheet(&source, &format!("{}  ({})", motion.text, motion.object.name), options)
}

/// `image` with `title` written on a white strip above it (cut to fit the width).
pub fn with_title(image: &Image, title: &str) -> Image {
    let strip = font::GLYPH_HEIGHT * font::SCALE + 12;
    let mut out = Image::filled(image.width, image.height + strip, [255, 255, 255]);
    out.blit(image, 0, strip);
    let mut text: String =
        title.chars().map(|c| if c.is_ascii_graphic() || c == ' ' { c } else { ' ' }).collect();
    while !text.is_empty() && font::text_width(&text) + 12 > image.width {
        text.pop();
    }
    font::draw_text(&mut out, &text, 6, 6, [20, 20, 20]);
    out
}

/// Every frame of `source` as an animated PNG (APNG, looping, each frame shown until the next
/// one's time), `width × height`, under one camera. Viewers without APNG show the first frame.
pub fn animation_png(source: &dyn FrameSource, width: u32, height: u32) -> Result<Vec<u8>> {
    PreviewOptions { tile_width: width, tile_height: height, ..PreviewOptions::default() }.check()?;
    let n = source.frame_count();
    let frames: Vec<usize> = (0..n).collect();
    let images = render_frames(source, &frames, width, height)?;
    let png_err = |e: png::EncodingError| Error::invalid("animated PNG", e.to_string());
    // A frame's delay in milliseconds: until the next frame, the last one as long as the one before.
    let delay = |i: usize| -> u16 {
        let dt = match (i + 1 < n, i > 0) {
            (true, _) => source.time(i + 1) - source.time(i),
            (false, true) => source.time(i) - source.time(i - 1),
            (false, false) => 0.1,
        };
        (dt * 1000.0).round().clamp(1.0, f32::from(u16::MAX)) as u16
    };
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_animated(images.len() as u32, 0).map_err(png_err)?;
        encoder.set_frame_delay(delay(0), 1000).map_err(png_err)?;
        let mut writer = encoder.write_header().map_err(png_err)?;
        for (i, image) in images.iter().enumerate() {
            writer.set_frame_delay(delay(i), 1000).map_err(png_err)?;
            writer.write_image_data(&image.rgb).map_err(png_err)?;
        }
        writer.finish().map_err(png_err)?;
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sheet_frames_are_spread_and_include_both_ends() {
        assert_eq!(sheet_frames(64, 8), vec![0, 9, 18, 27, 36, 45, 54, 63]);
        assert_eq!(sheet_frames(5, 8), vec![0, 1, 2, 3, 4]);
        assert_eq!(sheet_frames(64, 1), vec![0]);
        assert_eq!(sheet_frames(64, 2), vec![0, 63]);
        assert_eq!(sheet_frames(0, 4), Vec::<usize>::new());
        for (n, k) in [(64, 7), (150, 12), (3, 3), (10, 9)] {
            let f = sheet_frames(n, k);
            assert_eq!(f.len(), k.min(n), "{n} frames, {k} tiles: {f:?}");
            assert!(f.windows(2).all(|w| w[0] < w[1]) && f[0] == 0 && *f.last().unwrap() == n - 1);
        }
    }

    #[test]
    fn bad_options_name_the_option() {
        let bad = [
            PreviewOptions { tiles: 0, ..Default::default() },
            PreviewOptions { tiles: MAX_TILES + 1, ..Default::default() },
            PreviewOptions { columns: 0, ..Default::default() },
            PreviewOptions { tile_width: 8, ..Default::default() },
            PreviewOptions { tile_height: MAX_TILE_PX + 1, ..Default::default() },
        ];
        for o in bad {
            let e = o.check().unwrap_err().to_string();
            assert!(e.contains("--"), "{o:?}: {e}");
        }
        PreviewOptions::default().check().unwrap();
    }
}
