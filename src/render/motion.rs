//! Pictures of a whole motion (`duethoi preview`): a contact sheet of evenly spaced frames under
//! one fixed camera, labelled with frame numbers and times below and the instruction on top, and
//! an animated PNG of every frame at the motion's frame rate.

use glam::Vec3;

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
fn check_object(motion: &Motion, object: &ArticulatedObject) -> Result<()> {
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

/// Frames `frames` of `motion`, rendered under one camera that frames all of them.
fn render_frames(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    frames: &[usize],
    width: u32,
    height: u32,
) -> Result<Vec<Image>> {
    let meshes: Vec<_> =
        frames.iter().map(|&f| motion_frame(motion, object, model, f)).collect::<Result<_>>()?;
    let (lo, hi) = meshes
        .iter()
        .map(|m| bounds(m))
        .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), (a, b)| {
            (lo.min(a), hi.max(b))
        });
    meshes.iter().map(|m| render_meshes(m, lo, hi, width, height)).collect()
}

/// A contact sheet of `motion` with `object` (the one it was made with) and the hand `model`:
/// evenly spaced frames under one camera, each labelled with its frame number and time, and the
/// instruction written across the top.
pub fn motion_sheet(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    options: &PreviewOptions,
) -> Result<Image> {
    options.check()?;
    check_object(motion, object)?;
    let frames = sheet_frames(motion.frames(), options.tiles);
    let images = render_frames(motion, object, model, &frames, options.tile_width, options.tile_height)?;
    let tiles: Vec<(Image, String)> = images
        .into_iter()
        .zip(&frames)
        .map(|(img, &f)| (img, format!("frame {f}  {:.2} s", f as f32 / motion.fps)))
        .collect();
    let sheet = contact_sheet(&tiles, options.columns.min(tiles.len()))?;
    Ok(with_title(&sheet, &format!("{}  ({})", motion.text, motion.object.name)))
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

/// Every frame of `motion` as an animated PNG (APNG, looping, one frame per motion frame at its
/// frame rate), `width × height`, under one camera. Viewers without APNG show the first frame.
pub fn motion_animation_png(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    width: u32,
    height: u32,
) -> Result<Vec<u8>> {
    PreviewOptions { tile_width: width, tile_height: height, ..PreviewOptions::default() }.check()?;
    check_object(motion, object)?;
    if !(motion.fps.is_finite() && motion.fps > 0.0) {
        return Err(Error::invalid("motion", format!("fps {} is not a positive number", motion.fps)));
    }
    let frames: Vec<usize> = (0..motion.frames()).collect();
    let images = render_frames(motion, object, model, &frames, width, height)?;
    let png_err = |e: png::EncodingError| Error::invalid("animated PNG", e.to_string());
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_animated(images.len() as u32, 0).map_err(png_err)?;
        // The delay as a fraction of a second: 1000 / (fps · 1000), exact for integer rates.
        let millis = (1000.0 / motion.fps).round().clamp(1.0, u16::MAX as f32) as u16;
        encoder.set_frame_delay(millis, 1000).map_err(png_err)?;
        let mut writer = encoder.write_header().map_err(png_err)?;
        for image in &images {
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
