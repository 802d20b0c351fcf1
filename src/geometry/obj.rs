//! Wavefront OBJ, the triangle-mesh subset: `v` and `f` statements.
//!
//! Reading:
//! - `v x y z` takes the first three numbers (a fourth `w` or vertex colours are ignored); every
//!   coordinate must be finite.
//! - `f` takes three or more vertex references in any of the forms `v`, `v/vt`, `v//vn` and
//!   `v/vt/vn`. Indices count from 1; a negative index counts back from the last vertex defined
//!   so far (`-1` is the latest). A polygon is split into a fan of triangles about its first vertex.
//! - Every other statement (`vt`, `vn`, `o`, `g`, `s`, `usemtl`, `mtllib`, `l`, ...) is skipped,
//!   and so are comments (`#`). A line ending in `\` continues on the next line.
//!
//! The reader keeps the file's units and vertex order, so vertex `k` of the mesh is the file's
//! vertex `k + 1`. Problems are an [`Error::ObjFormat`] naming the file and the line.

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use glam::Vec3;

use super::TriMesh;
use crate::error::{Error, Result};
use crate::limits::{MAX_MESH_FACES, MAX_MESH_VERTICES};

/// Reads the OBJ file at `path` as a triangle mesh (coordinates as written in the file).
pub fn read_obj(path: &Path) -> Result<TriMesh> {
    crate::limits::check_file_size(path)?;
    let bytes = fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = valid.iter().filter(|&&b| b == b'\n').count() + 1;
        obj_error(path, Some(line), "not UTF-8 text (is this a binary file?)")
    })?;
    parse_obj(&text, path)
}

/// Parses OBJ `text`; `path` is the name errors give for it.
pub fn parse_obj(text: &str, path: &Path) -> Result<TriMesh> {
    let mut positions: Vec<Vec3> = Vec::new();
    // Faces keep their line for the index check at the end, which allows forward references.
    let mut polygons: Vec<(usize, Vec<i64>)> = Vec::new();
    let mut triangles = 0usize;
    for (line, statement) in statements(text) {
        let mut tokens = statement.split_whitespace();
        match tokens.next() {
            Some("v") => {
                let coords: Vec<&str> = tokens.take(3).collect();
                if coords.len() < 3 {
                    return Err(obj_error(path, Some(line), "a vertex needs three coordinates"));
                }
                let mut p = [0.0f32; 3];
                for (slot, token) in p.iter_mut().zip(&coords) {
                    *slot = token.parse().map_err(|_| {
                        obj_error(path, Some(line), format!("vertex coordinate '{token}' is not a number"))
                    })?;
                    if !slot.is_finite() {
                        return Err(obj_error(
                            path,
                            Some(line),
                            format!("vertex coordinate '{token}' is not finite"),
                        ));
                    }
                }
                positions.push(Vec3::from_array(p));
                if positions.len() > MAX_MESH_VERTICES {
                    return Err(obj_error(
                        path,
                        Some(line),
                        limit_message("vertices", positions.len(), MAX_MESH_VERTICES, "MAX_MESH_VERTICES"),
                    ));
                }
            }
            Some("f") => {
                let refs = tokens
                    .map(|token| vertex_reference(token, positions.len()))
                    .collect::<std::result::Result<Vec<i64>, String>>()
                    .map_err(|message| obj_error(path, Some(line), message))?;
                if refs.len() < 3 {
                    return Err(obj_error(
                        path,
                        Some(line),
                        format!("a face needs at least 3 vertices, got {}", refs.len()),
                    ));
                }
                triangles += refs.len() - 2;
                if triangles > MAX_MESH_FACES {
                    return Err(obj_error(
                        path,
                        Some(line),
                        limit_message("triangles", triangles, MAX_MESH_FACES, "MAX_MESH_FACES"),
                    ));
                }
                polygons.push((line, refs));
            }
            _ => {}
        }
    }
    if polygons.is_empty() {
        return Err(obj_error(path, None, format!("empty mesh: no faces ({} vertices)", positions.len())));
    }
    let mut faces = Vec::with_capacity(triangles);
    // Marks the vertices of the polygon at hand, so a repeated one is found in one pass over it.
    let mut in_polygon = vec![false; positions.len()];
    for (line, refs) in polygons {
        if let Some(&bad) = refs.iter().find(|&&v| v < 0 || v as usize >= positions.len()) {
            return Err(obj_error(
                path,
                Some(line),
                format!("vertex {} does not exist (the file has {} vertices)", bad + 1, positions.len()),
            ));
        }
        let refs: Vec<u32> = refs.into_iter().map(|v| v as u32).collect();
        let repeated = refs.iter().find(|&&v| std::mem::replace(&mut in_polygon[v as usize], true)).copied();
        refs.iter().for_each(|&v| in_polygon[v as usize] = false);
        if let Some(v) = repeated {
            return Err(obj_error(path, Some(line), format!("the face uses vertex {} twice", v + 1)));
        }
        faces.extend((1..refs.len() - 1).map(|i| [refs[0], refs[i], refs[i + 1]]));
    }
    TriMesh::new(&path.display().to_string(), positions, faces)
}

/// The statements of an OBJ text with their (first) line numbers, counting from 1: comments
/// removed, `\`-continued lines joined.
fn statements(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    for (i, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or_default().trim_end();
        let (first, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        if let Some(head) = content.strip_suffix('\\') {
            joined.push_str(head);
            joined.push(' ');
            pending = Some((first, joined));
        } else {
            joined.push_str(content);
            out.push((first, joined));
        }
    }
    out.extend(pending);
    out
}

/// The 0-based vertex of one `f` token (`v`, `v/vt`, `v//vn`, `v/vt/vn`), with `defined`
/// vertices read so far (for negative indices). A positive index is checked later.
fn vertex_reference(token: &str, defined: usize) -> std::result::Result<i64, String> {
    let index = token.split('/').next().unwrap_or_default();
    let v: i64 = index.parse().map_err(|_| format!("'{token}' is not a vertex reference"))?;
    match v {
        0 => Err(format!("'{token}': vertex indices count from 1 (or back from -1), 0 is not one")),
        v if v > 0 => Ok(v - 1),
        v => {
            let resolved = defined as i64 + v;
            if resolved < 0 {
                Err(format!("'{token}' reaches back before the first vertex ({defined} defined so far)"))
            } else {
                Ok(resolved)
            }
        }
    }
}

/// Why a file's mesh is refused for its size: its count, the limit and where it is set.
fn limit_message(what: &str, count: usize, max: usize, constant: &str) -> String {
    format!("more than {max} {what} ({count} so far; duethoi::limits::{constant} in src/limits.rs)")
}

fn obj_error(path: &Path, line: Option<usize>, message: impl Into<String>) -> Error {
    Error::ObjFormat { path: path.to_path_buf(), line, message: message.into() }
}

/// `mesh` as OBJ text: a `#` comment line per line of `comment`, then `v` lines (coordinates in
/// the shortest form that reads back to the same `f32`) and 1-based `f` lines.
pub fn obj_text(mesh: &TriMesh, comment: &str) -> String {
    let mut out = String::with_capacity(32 * (mesh.positions.len() + mesh.faces.len()));
    for line in comment.lines() {
        let _ = writeln!(out, "# {line}");
    }
    for p in &mesh.positions {
        let _ = writeln!(out, "v {} {} {}", p.x, p.y, p.z);
    }
    for [a, b, c] in &mesh.faces {
        let _ = writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1);
    }
    out
}

/// Writes `mesh` as an OBJ file (see [`obj_text`]) atomically: a failed write leaves `path` as
/// it was.
pub fn write_obj(path: &Path, mesh: &TriMesh, comment: &str) -> Result<()> {
    crate::files::write_atomically(path, obj_text(mesh, comment).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<TriMesh> {
        parse_obj(text, Path::new("test.obj"))
    }

    fn message(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn polygons_reference_forms_and_negative_indices() {
        let quad = "# a unit square\nv 0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n\
                    o square\nf 1/1/1 2/1/1 -2//1 \\\n  -1\n";
        let m = parse(quad).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions[2], Vec3::new(1.0, 1.0, 0.0));
        let forward = parse("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n").unwrap();
        assert_eq!(forward.faces, vec![[0, 1, 2]]);
    }

    #[test]
    fn written_text_reads_back_exactly() {
        let m = TriMesh::new(
            "m",
            vec![Vec3::new(0.1, -2.5e-7, 3.0), Vec3::new(1.0 / 3.0, 7.0, -0.0), Vec3::new(1e6, 0.2, 0.3)],
            vec![[0, 1, 2]],
        )
        .unwrap();
        assert_eq!(parse(&obj_text(&m, "two\nlines")).unwrap(), m);
    }

    #[test]
    fn broken_files_name_the_line_and_the_problem() {
        assert_eq!(
            message("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
            "test.obj: line 4: vertex 4 does not exist (the file has 3 vertices)"
        );
        assert!(message("v 0 0 nan\n").contains("line 1: vertex coordinate 'nan' is not finite"));
        assert!(message("v 0 0 inf\n").contains("not finite"));
        assert!(message("v 0 0\n").contains("line 1: a vertex needs three coordinates"));
        assert!(message("v 0 0 x\n").contains("'x' is not a number"));
        assert!(message("v 0 0 0\nv 1 0 0\nf 1 2\n").contains("line 3: a face needs at least 3 vertices"));
        assert!(message("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n").contains("count from 1"));
        assert!(message("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n").contains("reaches back"));
        assert!(message("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 1\n").contains("uses vertex 1 twice"));
        assert!(message("v 0 0 0\nf a b c\n").contains("'a' is not a vertex reference"));
        assert_eq!(message("# nothing\nv 0 0 0\n"), "test.obj: empty mesh: no faces (1 vertices)");
    }
}
