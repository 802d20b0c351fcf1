//! A small software rasteriser for looking at geometry headless: renders triangle meshes with a
//! z-buffer, Lambert shading and 2× supersampling into an RGB image, lays images out as a labelled
//! contact sheet, and writes PNG. Used for the pictures in the docs (objects, hand poses, sampled
//! frames of generated motion, `duethoi preview`), not for anything the models compute.

mod font;
pub mod gltf;
pub mod motion;
mod raster;
pub mod scene;

pub use gltf::{GlbFile, GltfScene};
pub use motion::{animation_png, motion_sheet, sheet, MotionFrames, PreviewOptions, SceneFrames};
pub use raster::{render, Camera, Image, RenderMesh};

use std::path::Path;

use crate::error::{Error, Result};

impl Image {
    /// Writes the image as an 8-bit RGB PNG, atomically (a temporary file in the same folder,
    /// then a rename), so a failed write leaves no half-written picture.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let png_err =
            |e: png::EncodingError| Error::Io { path: path.to_path_buf(), source: std::io::Error::other(e) };
        let mut bytes = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut bytes, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(png_err)?;
            writer.write_image_data(&self.rgb).map_err(png_err)?;
            writer.finish().map_err(png_err)?;
        }
        crate::files::write_atomically(path, &bytes)
    }
}

/// Lays `tiles` (all the same size) out in rows of `columns`, each with its label drawn below it
/// on a white strip, on a white background.
pub fn contact_sheet(tiles: &[(Image, String)], columns: usize) -> Result<Image> {
    let Some((first, _)) = tiles.first() else {
        return Err(Error::invalid("contact sheet", "no images to lay out"));
    };
    if columns == 0 {
        return Err(Error::invalid("contact sheet", "columns must be at least 1"));
    }
    let (tw, th) = (first.width, first.height);
    if let Some((img, label)) = tiles.iter().find(|(img, _)| img.width != tw || img.height != th) {
        return Err(Error::invalid(
            "contact sheet",
            format!("tile {label:?} is {}x{}, the first is {tw}x{th}", img.width, img.height),
        ));
    }
    let label_h = font::GLYPH_HEIGHT * font::SCALE + 8;
    let rows = tiles.len().div_ceil(columns);
    let mut sheet = Image::filled(tw * columns as u32, (th + label_h) * rows as u32, [255, 255, 255]);
    for (i, (img, label)) in tiles.iter().enumerate() {
        let (x0, y0) = ((i % columns) as u32 * tw, (i / columns) as u32 * (th + label_h));
        sheet.blit(img, x0, y0);
        let label = fit_label(label, tw.saturating_sub(4));
        let tx = x0 + tw.saturating_sub(font::text_width(&label)) / 2;
        font::draw_text(&mut sheet, &label, tx, y0 + th + 4, [30, 30, 30]);
    }
    Ok(sheet)
}

/// `label`, cut short with ".." where it is wider than `width` pixels, so that captions of
/// neighbouring tiles do not run into each other.
fn fit_label(label: &str, width: u32) -> String {
    if font::text_width(label) <= width {
        return label.to_owned();
    }
    let mut chars: Vec<char> = label.chars().collect();
    while !chars.is_empty() && font::text_width(&format!("{}..", chars.iter().collect::<String>())) > width {
        chars.pop();
    }
    format!("{}..", chars.into_iter().collect::<String>())
}

/// A contact sheet of `objects`, each opened to the fraction `open` of its joint range (0 closed,
/// 1 fully open) and framed alone, five to a row, each named below (`duethoi render-objects`).
/// An `open` outside [0, 1] is an error naming it as `what` (the caller's name for the value).
pub fn object_sheet(
    objects: &[crate::object::ArticulatedObject],
    what: &'static str,
    open: f32,
) -> Result<Image> {
    if !(0.0..=1.0).contains(&open) {
        return Err(Error::InvalidArgument { what, message: format!("{open} is not a fraction in [0, 1]") });
    }
    let tiles = objects
        .iter()
        .map(|object| {
            let range = object.joint_range();
            let state = object.canonical_state(range.min + range.span() * open);
            let posed = object.posed_meshes(&state);
            let colors = [crate::export::BASE_COLOR, crate::export::MOVING_COLOR];
            let meshes: Vec<RenderMesh> = posed
                .iter()
                .zip(colors)
                .map(|((_, mesh), c)| RenderMesh { mesh, color: [c[0], c[1], c[2]] })
                .collect();
            let (lo, hi) = posed.iter().map(|(_, m)| m.bounds()).fold(
                (glam::Vec3::splat(f32::INFINITY), glam::Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), (a, b)| (lo.min(a), hi.max(b)),
            );
            let camera = Camera::framing(lo, hi, 35f32.to_radians(), 25f32.to_radians());
            (render(&meshes, &camera, 240, 200), object.name().replace('_', " "))
        })
        .collect::<Vec<_>>();
    contact_sheet(&tiles, 5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_caption_stays_within_its_tile() {
        let tile = || Image::filled(120, 40, [200, 200, 200]);
        let long = "1234 espresso_machine_with_a_very_long_name manipulate f63".to_owned();
        let sheet = contact_sheet(&[(tile(), long), (tile(), String::new())], 2).unwrap();
        // The second tile has no caption, so its caption strip must stay white.
        let dark = (120..240)
            .flat_map(|x| (40..sheet.height).map(move |y| (x, y)))
            .filter(|&(x, y)| sheet.pixel(x, y) != [255, 255, 255])
            .count();
        assert_eq!(dark, 0, "the first caption runs into the second tile");
        assert!(fit_label("short", 120) == "short");
    }
}
