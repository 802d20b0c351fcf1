//! Triangle rasterisation with a z-buffer.

use glam::{Vec3, Vec4Swizzles};

use crate::geometry::TriMesh;

/// Supersampling factor per axis (2 → 4 samples per pixel).
const SUPERSAMPLE: u32 = 2;

/// An 8-bit RGB image, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width · height · 3` bytes, row-major.
    pub rgb: Vec<u8>,
}

impl Image {
    /// An image of one colour.
    pub fn filled(width: u32, height: u32, color: [u8; 3]) -> Self {
        Self { width, height, rgb: color.repeat((width * height) as usize) }
    }

    /// The colour at `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Sets the colour at `(x, y)`; outside the image, nothing happens.
    pub fn set_pixel(&mut self, x: u32, y: u32, color: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = ((y * self.width + x) * 3) as usize;
            self.rgb[i..i + 3].copy_from_slice(&color);
        }
    }

    /// Copies `src` with its top-left corner at `(x0, y0)`, clipped to this image.
    pub fn blit(&mut self, src: &Image, x0: u32, y0: u32) {
        for y in 0..src.height {
            for x in 0..src.width {
                self.set_pixel(x0 + x, y0 + y, src.pixel(x, y));
            }
        }
    }
}

/// A perspective camera (right-handed, looking from `eye` at `target`).
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    /// Vertical field of view in radians.
    pub fov_y: f32,
}

impl Camera {
    /// A camera that frames the box `[min, max]`, looking at its centre from the given azimuth
    /// (about +Y, from +Z towards +X) and elevation (above the horizon), both in radians.
    pub fn framing(min: Vec3, max: Vec3, azimuth: f32, elevation: f32) -> Self {
        let fov_y = 30f32.to_radians();
        let centre = (min + max) * 0.5;
        let radius = ((max - min).length() * 0.5).max(1e-3);
        let dir =
            Vec3::new(elevation.cos() * azimuth.sin(), elevation.sin(), elevation.cos() * azimuth.cos());
        let distance = radius / (fov_y * 0.5).sin() * 1.05;
        Self { eye: centre + dir * distance, target: centre, up: Vec3::Y, fov_y }
    }
}

/// A mesh to draw and its colour (linear RGB in `[0, 1]`).
#[derive(Clone, Copy, Debug)]
pub struct RenderMesh<'a> {
    pub mesh: &'a TriMesh,
    pub color: [f32; 3],
}

/// Renders `meshes` seen by `camera` into a `width × height` image on a light background.
/// Faces are shaded flat (Lambert, a light at the camera plus one from above); triangles with a
/// vertex behind the camera are skipped.
pub fn render(meshes: &[RenderMesh<'_>], camera: &Camera, width: u32, height: u32) -> Image {
    let (w, h) = (width * SUPERSAMPLE, height * SUPERSAMPLE);
    let aspect = w as f32 / h.max(1) as f32;
    let view = glam::camera::rh::view::look_at_mat4(camera.eye, camera.target, camera.up);
    let proj = glam::camera::rh::proj::directx::perspective(camera.fov_y, aspect, 1e-3, 1e3);
    let clip_from_world = proj * view;
    let background = [0.96f32, 0.96, 0.96];
    let mut color = vec![background; (w * h) as usize];
    let mut depth = vec![f32::INFINITY; (w * h) as usize];
    let top_light = Vec3::new(0.3, 1.0, 0.2).normalize();
    // A directional light from the camera: the same shade across a flat face.
    let to_eye = (camera.eye - camera.target).normalize_or(Vec3::Z);

    for m in meshes {
        for f in 0..m.mesh.faces.len() {
            let tri = m.mesh.triangle(f);
            let clip = tri.map(|p| clip_from_world * p.extend(1.0));
            if clip.iter().any(|c| c.w <= 1e-3) {
                continue;
            }
            let screen = clip.map(|c| {
                let ndc = c.xyz() / c.w;
                Vec3::new((ndc.x + 1.0) * 0.5 * w as f32, (1.0 - ndc.y) * 0.5 * h as f32, ndc.z)
            });
            let normal = m.mesh.face_normal(f);
            // Closed meshes hide their back faces behind front faces; shading both sides keeps
            // open user meshes readable.
            let n = if normal.dot(to_eye) < 0.0 { -normal } else { normal };
            let shade = 0.22 + 0.55 * n.dot(to_eye).max(0.0) + 0.3 * n.dot(top_light).max(0.0);
            let rgb = m.color.map(|c| (c * shade).min(1.0));
            fill_triangle(&screen, w, h, |x, y, z| {
                let i = (y * w + x) as usize;
                if z < depth[i] {
                    depth[i] = z;
                    color[i] = rgb;
                }
            });
        }
    }
    downsample(&color, width, height)
}

/// Calls `plot(x, y, depth)` for every sample centre inside the screen-space triangle.
fn fill_triangle(p: &[Vec3; 3], w: u32, h: u32, mut plot: impl FnMut(u32, u32, f32)) {
    let edge = |a: Vec3, b: Vec3, x: f32, y: f32| (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x);
    let area = edge(p[0], p[1], p[2].x, p[2].y);
    if area.abs() < 1e-12 {
        return;
    }
    let min_x = p.iter().map(|v| v.x).fold(f32::INFINITY, f32::min).floor().max(0.0) as u32;
    let max_x = p.iter().map(|v| v.x).fold(f32::NEG_INFINITY, f32::max).ceil().min(w as f32 - 1.0);
    let min_y = p.iter().map(|v| v.y).fold(f32::INFINITY, f32::min).floor().max(0.0) as u32;
    let max_y = p.iter().map(|v| v.y).fold(f32::NEG_INFINITY, f32::max).ceil().min(h as f32 - 1.0);
    if max_x < 0.0 || max_y < 0.0 {
        return;
    }
    for y in min_y..=max_y as u32 {
        for x in min_x..=max_x as u32 {
            let (sx, sy) = (x as f32 + 0.5, y as f32 + 0.5);
            let w0 = edge(p[1], p[2], sx, sy) / area;
            let w1 = edge(p[2], p[0], sx, sy) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                plot(x, y, w0 * p[0].z + w1 * p[1].z + w2 * p[2].z);
            }
        }
    }
}

/// Box-filters the supersampled colours down to 8-bit pixels (with sRGB-like gamma).
fn downsample(color: &[[f32; 3]], width: u32, height: u32) -> Image {
    let w = width * SUPERSAMPLE;
    let mut img = Image::filled(width, height, [0, 0, 0]);
    let n = (SUPERSAMPLE * SUPERSAMPLE) as f32;
    for y in 0..height {
        for x in 0..width {
            let mut acc = [0.0f32; 3];
            for dy in 0..SUPERSAMPLE {
                for dx in 0..SUPERSAMPLE {
                    let c = color[((y * SUPERSAMPLE + dy) * w + x * SUPERSAMPLE + dx) as usize];
                    (0..3).for_each(|k| acc[k] += c[k]);
                }
            }
            img.set_pixel(x, y, acc.map(|a| ((a / n).powf(1.0 / 2.2) * 255.0).round() as u8));
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Affine3A;

    fn cube(centre: Vec3, half: f32) -> TriMesh {
        let p: Vec<Vec3> = (0..8)
            .map(|i| {
                centre
                    + half
                        * Vec3::new(
                            if i & 1 == 0 { -1.0 } else { 1.0 },
                            if i & 2 == 0 { -1.0 } else { 1.0 },
                            if i & 4 == 0 { -1.0 } else { 1.0 },
                        )
            })
            .collect();
        let faces = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        TriMesh::new("cube", p, faces).unwrap()
    }

    #[test]
    fn a_cube_covers_the_centre_and_leaves_the_corners_empty() {
        let c = cube(Vec3::ZERO, 0.1);
        assert!(c.check_watertight().is_ok() && c.signed_volume() > 0.0);
        let (lo, hi) = c.bounds();
        let img = render(
            &[RenderMesh { mesh: &c, color: [0.8, 0.2, 0.2] }],
            &Camera::framing(lo, hi, 0.6, 0.4),
            64,
            48,
        );
        let centre = img.pixel(32, 24);
        assert!(centre[0] > centre[1] + 40, "centre {centre:?} is not the cube's red");
        assert_eq!(img.pixel(0, 0), [250, 250, 250]);
    }

    #[test]
    fn nearer_surfaces_hide_farther_ones() {
        let far = cube(Vec3::ZERO, 0.1);
        let near = far.transformed(&Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.5)));
        let cam = Camera { eye: Vec3::new(0.0, 0.0, 2.0), target: Vec3::ZERO, up: Vec3::Y, fov_y: 0.5 };
        for order in [[&far, &near], [&near, &far]] {
            let meshes = [
                RenderMesh { mesh: order[0], color: [0.0, 0.0, 1.0] },
                RenderMesh { mesh: order[1], color: [1.0, 0.0, 0.0] },
            ];
            let img = render(&meshes, &cam, 40, 40);
            let px = img.pixel(20, 20);
            let near_is_red = std::ptr::eq(order[1], &near);
            assert_eq!(px[0] > px[2], near_is_red, "pixel {px:?}");
        }
    }
}
