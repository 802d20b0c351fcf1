//! Listings of objects (`duethoi objects`): one summary per object, as a table for people or
//! as JSON for machines.

use std::fmt::Write as _;

use serde::Serialize;

use super::{ArticulatedObject, Joint, Wording};

/// What a listing shows of an object. Serialises to the JSON of `duethoi objects --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObjectSummary {
    /// The object's identifier.
    pub name: String,
    /// Its category.
    pub category: String,
    /// The description of the object and its joint.
    pub description: String,
    /// The joint.
    pub joint: JointSummary,
    /// Bounding-box size at articulation 0 (width x, height y, depth z), centimetres.
    pub size_cm: [f32; 3],
    /// Number of parts (1 rigid, 2 articulated).
    pub parts: usize,
    /// Number of closed shells over all parts.
    pub shells: usize,
    /// Vertices over all parts.
    pub vertices: usize,
    /// Triangles over all parts.
    pub faces: usize,
    /// Whether the category is kept out of training.
    pub unseen: bool,
    /// Words for language templates.
    pub wording: Wording,
}

/// The joint as a listing shows it, in engine units (metres, radians).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct JointSummary {
    /// "rigid", "revolute" or "prismatic".
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// Unit axis in the object frame (absent for a rigid object).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f32; 3]>,
    /// A point on a revolute axis, metres, object frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pivot: Option<[f32; 3]>,
    /// `[min, max]` articulation in `units` (absent for a rigid object).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub range: Option<[f32; 2]>,
    /// "rad" or "m".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub units: Option<&'static str>,
}

impl ObjectSummary {
    /// The summary of `object`.
    pub fn of(object: &ArticulatedObject) -> Self {
        let range = object.joint_range();
        let joint = match *object.joint() {
            Joint::Rigid => JointSummary { kind: "rigid", axis: None, pivot: None, range: None, units: None },
            Joint::Revolute { axis, pivot, .. } => JointSummary {
                kind: "revolute",
                axis: Some(axis.to_array()),
                pivot: Some(pivot.to_array()),
                range: Some([range.min, range.max]),
                units: Some("rad"),
            },
            Joint::Prismatic { axis, .. } => JointSummary {
                kind: "prismatic",
                axis: Some(axis.to_array()),
                pivot: None,
                range: Some([range.min, range.max]),
                units: Some("m"),
            },
        };
        let (lo, hi) = object.bounds(0.0);
        let info = object.info();
        Self {
            name: info.name.clone(),
            category: info.category.clone(),
            description: info.description.clone(),
            joint,
            size_cm: ((hi - lo) * 100.0).to_array(),
            parts: object.parts().count(),
            shells: object.parts().map(|(_, p)| p.shells().len()).sum(),
            vertices: object.vertex_count(),
            faces: object.face_count(),
            unseen: info.unseen,
            wording: info.wording.clone(),
        }
    }

    /// The range as people read it: "0–135°", "0–30 cm", or "–" for a rigid object.
    pub fn range_text(&self) -> String {
        match (self.joint.range, self.joint.units) {
            (Some([min, max]), Some("rad")) => {
                format!("{}–{}°", short(min.to_degrees()), short(max.to_degrees()))
            }
            (Some([min, max]), _) => format!("{}–{} cm", short(min * 100.0), short(max * 100.0)),
            _ => "–".into(),
        }
    }
}

/// `v` rounded to 0.1, without a trailing ".0".
fn short(v: f32) -> String {
    let r = (v * 10.0).round() / 10.0;
    if r.fract() == 0.0 {
        format!("{r:.0}")
    } else {
        format!("{r:.1}")
    }
}

/// The summaries as an aligned text table with a header line: name, category, joint, range,
/// size (W × H × D, cm), parts, vertices, faces, and a note for unseen categories.
pub fn summary_table(rows: &[ObjectSummary]) -> String {
    let header = ["name", "category", "joint", "range", "size W×H×D cm", "parts", "vertices", "faces", ""];
    let cells: Vec<[String; 9]> = rows
        .iter()
        .map(|r| {
            let [w, h, d] = r.size_cm.map(|v| format!("{v:.1}"));
            [
                r.name.clone(),
                r.category.clone(),
                r.joint.kind.to_string(),
                r.range_text(),
                format!("{w} × {h} × {d}"),
                r.parts.to_string(),
                r.vertices.to_string(),
                r.faces.to_string(),
                if r.unseen { "unseen (kept out of training)".into() } else { String::new() },
            ]
        })
        .collect();
    let mut widths = header.map(|h| h.chars().count());
    for row in &cells {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    let mut line = |row: &[String]| {
        let text: Vec<String> = row.iter().zip(&widths).map(|(c, &w)| format!("{c:<w$}")).collect();
        let _ = writeln!(out, "{}", text.join("  ").trim_end());
    };
    line(&header.map(String::from));
    for row in &cells {
        line(row);
    }
    out
}
