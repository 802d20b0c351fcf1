//! The hand's surface as one closed, outward-facing triangle mesh ([`HandSurface`]).
//!
//! Construction (one genus-0 surface, no boolean operations):
//! - the **palm** is a loft of [`PALM_RINGS`] rings of [`PALM_SLOTS`] vertices from the wrist
//!   (a rounded rectangle, closed by a shallow dome) to the finger webs;
//! - its last ring is the four fingers' first rings side by side: three web edges (dorsal crotch,
//!   web, palmar crotch) split it into four loops of [`RING`] vertices, and each loop is the first
//!   ring of a finger's **tube**;
//! - the **thumb**'s tube starts from the border of a 4 × 2-quad opening cut into the palm's
//!   palmar–radial side (12 vertices, one ring), through a fillet ring that rounds the junction;
//! - a tube is a sweep of elliptic sections of [`RING`] vertices along the digit's bones, with
//!   rings just before, at and after each joint (so it bends cleanly and the joint regressor has
//!   rings around every joint), closed by a rounded cap whose apex is the fingertip vertex.
//!
//! Every ring runs counter-clockwise about the direction of the next ring (the palm's rings about
//! −X, a digit's about its bone), so the quads between consecutive rings face outward.
//!
//! Vertex order is fixed by the construction and independent of the measurements, so a shape
//! direction is the difference of two surfaces built from two sets of measurements.

use glam::DVec3;

use super::params::{Digit, DigitParams, HandParams};
use super::portable_math::{radians, ramp, sin_cos, smoothstep};

/// Vertices around every digit ring (30° apart).
pub(super) const RING: usize = 12;
/// Vertices around every palm ring: the four finger loops minus the web vertices they share.
pub(super) const PALM_SLOTS: usize = 36;
/// Palm rings, wrist to webs.
pub(super) const PALM_RINGS: usize = 13;
/// Where each palm ring sits between the wrist (0) and the webs (1).
const PALM_U: [f64; PALM_RINGS] =
    [0.0, 0.09, 0.18, 0.28, 0.37, 0.46, 0.55, 0.63, 0.71, 0.78, 0.85, 0.92, 1.0];
/// Palm rings spanned by the thumb's opening, proximal first.
pub(super) const THUMB_OPENING_RINGS: [usize; 3] = [2, 3, 4];
/// Palm slots spanned by the thumb's opening, in ring order (slot 0 is the radial side). With
/// the rings they make a 4 × 2-quad opening whose border has [`RING`] vertices.
pub(super) const THUMB_OPENING_SLOTS: [usize; 5] = [33, 34, 35, 0, 1];
/// How far the fillet ring between the thumb's opening and its tube is lifted along the
/// metacarpal, metres.
const THUMB_FILLET_LIFT_M: f64 = 0.003;
/// Latitudes of the fingertip cap's rings (0° would be the last body ring, 90° the apex).
const CAP_LATITUDES_DEG: [f64; 3] = [35.0, 60.0, 80.0];
/// The wrist dome's rings: how far each moves to the wrist's centre and how far it rises (as
/// fractions of the dome height).
const WRIST_DOME: [(f64, f64); 2] = [(0.75, 0.85), (0.4, 0.5)];
/// Body rings of a digit (see [`DigitFrame::body_stations`]).
const BODY_RINGS: usize = 10;
/// Body rings just before, at and after the digit's second and third joints.
pub(super) const JOINT_RINGS: [[usize; 3]; 2] = [[3, 4, 5], [7, 8, 9]];

/// What a vertex is part of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Part {
    /// The palm, the wrist dome, the webs and the palm's border with the digits.
    Palm,
    /// A digit's tube or cap, at `station_m` along the digit's chain from its base joint.
    Digit { digit: Digit, station_m: f64 },
}

/// The hand's surface and how its vertices are laid out.
#[derive(Clone, Debug)]
pub(super) struct HandSurface {
    /// Vertex positions, metres (MANO's canonical right-hand frame).
    pub positions: Vec<DVec3>,
    /// Triangles, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// What each vertex is part of.
    pub parts: Vec<Part>,
    /// `[PALM_RINGS][PALM_SLOTS]` palm vertices (None inside the thumb's opening).
    pub palm: Vec<[Option<u32>; PALM_SLOTS]>,
    /// Per digit ([`Digit::ALL`] order): its rings, the first on the palm, each counter-clockwise
    /// about the digit from its thumb side (its lateral axis). The thumb's first ring is its
    /// opening's border; the fillet ring between that and its second ring is part of the palm
    /// and not listed.
    pub digit_rings: [Vec<[u32; RING]>; 5],
    /// Per digit: the apex of its cap, the fingertip.
    pub tips: [u32; 5],
}

/// A digit's chain and flesh, evaluated along its stations (distance from the base joint).
pub(super) struct DigitFrame<'a> {
    p: &'a DigitParams,
    joints: [DVec3; 4],
    /// Stations of the second joint, third joint and the fingertip.
    joint_stations: [f64; 3],
}

/// An elliptic cross-section of a digit: a centre, its frame and three radii.
struct Section {
    centre: DVec3,
    lateral: DVec3,
    dorsal: DVec3,
    half_width: f64,
    up: f64,
    down: f64,
}

impl Section {
    /// Vertex `k` of a ring on this section: angle 30°·k from the lateral axis towards the
    /// dorsal one.
    fn point(&self, k: usize) -> DVec3 {
        let (s, c) = sin_cos(radians(30.0 * k as f64));
        let vertical = if s >= 0.0 { self.up } else { self.down };
        self.centre + self.lateral * (self.half_width * c) + self.dorsal * (vertical * s)
    }
}

impl<'a> DigitFrame<'a> {
    /// The chain of the digit `p` describes.
    pub(super) fn new(p: &'a DigitParams) -> Self {
        let [l1, l2, l3] = p.bones_m;
        Self { p, joints: p.joints_m(), joint_stations: [l1, l1 + l2, l1 + l2 + l3] }
    }

    /// Half-width of the blend band around the second (0) or third (1) joint: the width over
    /// which skin weights pass from one bone to the next, metres.
    pub(super) fn band_m(&self, joint: usize) -> f64 {
        0.55 * self.p.half_widths_m[joint + 1]
    }

    /// Stations of the second and third joints and the fingertip, metres.
    pub(super) fn joint_stations_m(&self) -> [f64; 3] {
        self.joint_stations
    }

    /// The cap's axial extent (its rings start this far before the fingertip), metres.
    fn cap_length_m(&self) -> f64 {
        0.95 * self.p.half_widths_m[3]
    }

    /// Stations of the body rings: two along the first bone, then before, at and after the
    /// second joint, one mid-way, before, at and after the third joint, and the cap's start.
    fn body_stations(&self) -> [f64; BODY_RINGS] {
        let [s1, s2, end] = self.joint_stations;
        let (b1, b2) = (self.band_m(0), self.band_m(1));
        let start = self.p.start_m;
        let first = s1 - b1 - start;
        [
            start + 0.35 * first,
            start + 0.7 * first,
            s1 - b1,
            s1,
            s1 + b1,
            0.5 * (s1 + b1 + s2 - b2),
            s2 - b2,
            s2,
            s2 + b2,
            end - self.cap_length_m(),
        ]
    }

    /// The point on the chain at station `s` (metres).
    fn axis_point(&self, s: f64) -> DVec3 {
        let bone = self.bone_at(s);
        let from = if bone == 0 { 0.0 } else { self.joint_stations[bone - 1] };
        self.joints[bone] + self.p.directions[bone] * (s - from)
    }

    fn bone_at(&self, s: f64) -> usize {
        self.joint_stations[..2].iter().filter(|&&j| s >= j).count()
    }

    /// The section at station `s`, its lateral half-width scaled by `widen`.
    fn section(&self, s: f64, widen: f64) -> Section {
        let [s1, s2, _] = self.joint_stations;
        let d = &self.p.directions;
        // Turn smoothly from one bone's direction to the next across each joint's band.
        let t1 = ramp(s, s1 - self.band_m(0), s1 + self.band_m(0));
        let t2 = ramp(s, s2 - self.band_m(1), s2 + self.band_m(1));
        let axis = (d[0] * (1.0 - t1) + d[1] * (t1 - t2) + d[2] * t2).normalize();
        let dorsal = (self.p.dorsal - axis * self.p.dorsal.dot(axis)).normalize();
        let lateral = dorsal.cross(axis);
        let hw = &self.p.half_widths_m;
        let cap_start = self.joint_stations[2] - self.cap_length_m();
        let keys = [(self.p.start_m, hw[0]), (s1, hw[1]), (s2, hw[2]), (cap_start, hw[3])];
        let mut half_width = keys[0].1;
        for pair in keys.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if s > a.0 {
                half_width = a.1 + (b.1 - a.1) * ((s - a.0) / (b.0 - a.0)).min(1.0);
            }
        }
        // Knuckles: a little extra flesh over each joint, mostly on the back.
        let knuckle = [(s1, self.band_m(0)), (s2, self.band_m(1))]
            .iter()
            .map(|&(j, b)| 1.0 - smoothstep((s - j).abs() / (2.0 * b)))
            .sum::<f64>();
        let half_width = half_width * widen * (1.0 + 0.04 * knuckle);
        Section {
            centre: self.axis_point(s),
            lateral,
            dorsal,
            half_width,
            up: half_width * self.p.dorsal_ratio * (1.0 + 0.05 * knuckle),
            down: half_width * self.p.palmar_ratio,
        }
    }

    /// The digit's rings after its first (body rings, then the cap) and its fingertip, with the
    /// station of each.
    fn rings(&self) -> (Vec<([DVec3; RING], f64)>, DVec3) {
        let mut rings: Vec<([DVec3; RING], f64)> = self
            .body_stations()
            .iter()
            .map(|&s| {
                let section = self.section(s, 1.0);
                (std::array::from_fn(|k| section.point(k)), s)
            })
            .collect();
        let end = self.joint_stations[2];
        let cap_start = end - self.cap_length_m();
        let base = self.section(cap_start, 1.0);
        for latitude in CAP_LATITUDES_DEG {
            let (s, c) = sin_cos(radians(latitude));
            let station = cap_start + self.cap_length_m() * s;
            let centre = self.axis_point(station);
            let section = Section {
                centre,
                half_width: base.half_width * c,
                up: base.up * c,
                down: base.down * c,
                ..base
            };
            rings.push((std::array::from_fn(|k| section.point(k)), station));
        }
        (rings, self.axis_point(end))
    }
}

/// Builds faces and vertices in one fixed order.
struct Builder {
    positions: Vec<DVec3>,
    parts: Vec<Part>,
    faces: Vec<[u32; 3]>,
}

impl Builder {
    fn vertex(&mut self, p: DVec3, part: Part) -> u32 {
        self.positions.push(p);
        self.parts.push(part);
        (self.positions.len() - 1) as u32
    }

    /// Two triangles for the quad `a b c d` (counter-clockwise from outside), split along its
    /// shorter diagonal.
    fn quad(&mut self, [a, b, c, d]: [u32; 4]) {
        let p = |i: u32| self.positions[i as usize];
        if p(a).distance_squared(p(c)) <= p(b).distance_squared(p(d)) {
            self.faces.extend([[a, b, c], [a, c, d]]);
        } else {
            self.faces.extend([[a, b, d], [b, c, d]]);
        }
    }

    /// The quads between two rings of equal length, `next` one step further along the tube.
    fn strip(&mut self, ring: &[u32], next: &[u32]) {
        let n = ring.len();
        for k in 0..n {
            self.quad([ring[k], ring[(k + 1) % n], next[(k + 1) % n], next[k]]);
        }
    }
}

/// The palm's last ring (the fingers' first rings side by side) and the three web vertices,
/// from each finger's section where it leaves the palm.
struct PalmBorder {
    slots: [DVec3; PALM_SLOTS],
    webs: [DVec3; 3],
}

impl PalmBorder {
    fn new(params: &HandParams) -> Self {
        let widen = params.palm.web_widen;
        let sections: Vec<Section> = Digit::ACROSS_PALM
            .iter()
            .map(|&d| {
                let frame = DigitFrame::new(params.digit(d));
                frame.section(params.digit(d).start_m, widen)
            })
            .collect();
        let mut slots = [DVec3::ZERO; PALM_SLOTS];
        let mut webs = [DVec3::ZERO; 3];
        for (f, section) in sections.iter().enumerate() {
            for (k, &slot) in finger_loop_slots(f).iter().enumerate() {
                if let LoopSlot::Palm(slot) = slot {
                    slots[slot] = section.point(k);
                }
            }
        }
        // Shared vertices between neighbouring fingers lie mid-way between their sections.
        for f in 0..3 {
            let (a, b) = (&sections[f], &sections[f + 1]);
            slots[5 + 4 * f] = 0.5 * (a.point(5) + b.point(1));
            webs[f] = 0.5 * (a.point(6) + b.point(0));
            slots[23 + 4 * (2 - f)] = 0.5 * (a.point(7) + b.point(11));
        }
        Self { slots, webs }
    }
}

/// A vertex of a finger's first ring: a palm slot on the palm's last ring, or a web vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum LoopSlot {
    Palm(usize),
    Web(usize),
}

/// The first ring of the `f`-th finger across the palm ([`Digit::ACROSS_PALM`]), angle 30°·k from
/// its thumb side over its back. The palm's last ring runs: 0 radial side, 1 its dorsal corner,
/// then per finger three dorsal slots and a dorsal crotch (the last one the ulnar dorsal corner),
/// 18 ulnar side, 19 its palmar corner, then per finger from the little finger three palmar slots
/// and a palmar crotch (the last one, 35, the radial palmar corner).
pub(super) fn finger_loop_slots(f: usize) -> [LoopSlot; RING] {
    use LoopSlot::{Palm, Web};
    let palmar = 20 + 4 * (3 - f);
    [
        if f == 0 { Palm(0) } else { Web(f - 1) },
        Palm(if f == 0 { 1 } else { 5 + 4 * (f - 1) }),
        Palm(2 + 4 * f),
        Palm(3 + 4 * f),
        Palm(4 + 4 * f),
        Palm(if f == 3 { 17 } else { 5 + 4 * f }),
        if f == 3 { Palm(18) } else { Web(f) },
        Palm(palmar - 1),
        Palm(palmar),
        Palm(palmar + 1),
        Palm(palmar + 2),
        Palm(if f == 0 { 35 } else { palmar + 3 }),
    ]
}

/// The thumb opening's border as (palm ring, slot), counter-clockwise seen from outside: along the
/// proximal ring, up the last slot, back along the distal ring and down the first slot.
fn thumb_opening_border() -> Vec<(usize, usize)> {
    let (rings, slots) = (&THUMB_OPENING_RINGS, &THUMB_OPENING_SLOTS);
    let (first_ring, last_ring) = (rings[0], rings[rings.len() - 1]);
    let (first_slot, last_slot) = (slots[0], slots[slots.len() - 1]);
    let mut border: Vec<(usize, usize)> = slots.iter().map(|&s| (first_ring, s)).collect();
    border.extend(rings[1..].iter().map(|&r| (r, last_slot)));
    border.extend(slots.iter().rev().skip(1).map(|&s| (last_ring, s)));
    border.extend(rings[1..rings.len() - 1].iter().rev().map(|&r| (r, first_slot)));
    debug_assert_eq!(border.len(), RING);
    border
}

/// Whether palm vertex (`ring`, `slot`) lies inside the thumb's opening (and so is not made).
fn inside_thumb_opening(ring: usize, slot: usize) -> bool {
    let (rings, slots) = (&THUMB_OPENING_RINGS, &THUMB_OPENING_SLOTS);
    rings[1..rings.len() - 1].contains(&ring) && slots[1..slots.len() - 1].contains(&slot)
}

/// Whether the palm quad from (`ring`, `slot`) to (`ring` + 1, `slot` + 1) is cut out for the
/// thumb.
fn in_thumb_opening(ring: usize, slot: usize) -> bool {
    let (rings, slots) = (&THUMB_OPENING_RINGS, &THUMB_OPENING_SLOTS);
    rings[..rings.len() - 1].contains(&ring)
        && slots.windows(2).any(|w| w[0] == slot && w[1] == (slot + 1) % PALM_SLOTS)
}

impl HandSurface {
    /// The surface of the hand `params` describes. `thumb_turn` rotates the thumb's first ring
    /// against the opening's border (which border vertex is the thumb's angle 0); pass
    /// [`HandSurface::best_thumb_turn`] of the default hand so every hand has the same faces.
    pub(super) fn build(params: &HandParams, thumb_turn: usize) -> Self {
        let mut b = Builder { positions: Vec::new(), parts: Vec::new(), faces: Vec::new() };
        let border = PalmBorder::new(params);
        let palm_positions = palm_rings(params, &border);

        // Wrist dome: apex, then its rings from the apex outwards, then the palm rings.
        let palm = &params.palm;
        let [cy, cz] = palm.wrist_centre_yz_m;
        let centre = DVec3::new(palm.wrist_end_x_m, cy, cz);
        let apex = b.vertex(centre + DVec3::X * palm.wrist_dome_m, Part::Palm);
        let dome: Vec<Vec<u32>> = WRIST_DOME
            .iter()
            .map(|&(inward, rise)| {
                palm_positions[0]
                    .iter()
                    .map(|&w| {
                        b.vertex(
                            w + (centre - w) * inward + DVec3::X * (palm.wrist_dome_m * rise),
                            Part::Palm,
                        )
                    })
                    .collect()
            })
            .collect();
        let opening = thumb_opening_border();
        let palm_ids: Vec<[Option<u32>; PALM_SLOTS]> = palm_positions
            .iter()
            .enumerate()
            .map(|(i, ring)| {
                std::array::from_fn(|s| (!inside_thumb_opening(i, s)).then(|| b.vertex(ring[s], Part::Palm)))
            })
            .collect();
        let webs = border.webs.map(|w| b.vertex(w, Part::Palm));

        for k in 0..PALM_SLOTS {
            let first = dome[0][k];
            let next = dome[0][(k + 1) % PALM_SLOTS];
            b.faces.push([apex, next, first]);
        }
        b.strip(&dome[0], &dome[1]);
        let ring0: Vec<u32> = palm_ids[0].iter().map(|v| v.expect("ring 0 is whole")).collect();
        b.strip(&dome[1], &ring0);
        for i in 0..PALM_RINGS - 1 {
            for k in 0..PALM_SLOTS {
                let k1 = (k + 1) % PALM_SLOTS;
                if in_thumb_opening(i, k) {
                    continue;
                }
                let id =
                    |r: usize, s: usize| palm_ids[r][s].expect("quads outside the opening have all corners");
                b.quad([id(i, k), id(i, k1), id(i + 1, k1), id(i + 1, k)]);
            }
        }

        let mut digit_rings: [Vec<[u32; RING]>; 5] = Default::default();
        let mut tips = [0u32; 5];
        for d in Digit::ALL {
            let first: [u32; RING] = match Digit::ACROSS_PALM.iter().position(|&f| f == d) {
                Some(f) => finger_loop_slots(f).map(|slot| match slot {
                    LoopSlot::Palm(s) => palm_ids[PALM_RINGS - 1][s].expect("the last ring is whole"),
                    LoopSlot::Web(w) => webs[w],
                }),
                None => std::array::from_fn(|k| {
                    let (r, s) = opening[(k + thumb_turn) % RING];
                    palm_ids[r][s].expect("the opening's border is kept")
                }),
            };
            let frame = DigitFrame::new(params.digit(d));
            let (rings, tip) = frame.rings();
            let mut ids = vec![first];
            let mut tube = vec![first];
            if d == Digit::Thumb {
                // A fillet ring half-way between the opening's border and the thumb's first ring,
                // lifted out along the metacarpal, rounds the junction so the tube cannot fold
                // back onto the palm.
                let lift = params.digit(d).directions[0] * THUMB_FILLET_LIFT_M;
                let fillet = std::array::from_fn(|k| {
                    let p = 0.5 * (b.positions[first[k] as usize] + rings[0].0[k]) + lift;
                    b.vertex(p, Part::Palm)
                });
                tube.push(fillet);
            }
            for (ring, station) in rings {
                let part = Part::Digit { digit: d, station_m: station };
                let ring = ring.map(|p| b.vertex(p, part));
                ids.push(ring);
                tube.push(ring);
            }
            for pair in tube.windows(2) {
                b.strip(&pair[0], &pair[1]);
            }
            let end = frame.joint_stations_m()[2];
            let tip = b.vertex(tip, Part::Digit { digit: d, station_m: end });
            let last = ids.last().expect("a digit has rings");
            for k in 0..RING {
                b.faces.push([last[k], last[(k + 1) % RING], tip]);
            }
            digit_rings[d.index()] = ids;
            tips[d.index()] = tip;
        }
        Self { positions: b.positions, faces: b.faces, parts: b.parts, palm: palm_ids, digit_rings, tips }
    }

    /// The turn of the thumb's first ring (see [`HandSurface::build`]) that best matches the
    /// opening's border to the thumb's second ring: the least sum of squared distances.
    pub(super) fn best_thumb_turn(params: &HandParams) -> usize {
        let surface = Self::build(params, 0);
        let rings = &surface.digit_rings[Digit::Thumb.index()];
        let p = |i: u32| surface.positions[i as usize];
        let cost = |turn: usize| -> f64 {
            (0..RING).map(|k| p(rings[0][(k + turn) % RING]).distance_squared(p(rings[1][k]))).sum()
        };
        (0..RING).fold(0, |best, t| if cost(t) < cost(best) { t } else { best })
    }
}

/// Positions of the palm rings, wrist first: each slot moves from its place on the wrist's
/// rounded rectangle to its place on the palm's border (across the palm it widens fast and then evenly;
/// its thickness stays until the knuckles and then narrows into the fingers), with the palm's
/// relief added on top: knuckles, the pads under the finger bases, the sides bulging at the
/// knuckles, and the thenar and hypothenar mounds.
fn palm_rings(params: &HandParams, border: &PalmBorder) -> Vec<[DVec3; PALM_SLOTS]> {
    let palm = &params.palm;
    let d = &border.slots;
    // Each slot's place on the wrist: the same fraction of the way round as on the border.
    let lengths: Vec<f64> = (0..PALM_SLOTS).map(|s| d[s].distance(d[(s + 1) % PALM_SLOTS])).collect();
    let total: f64 = lengths.iter().sum();
    let [cy, cz] = palm.wrist_centre_yz_m;
    let mut along = 0.0;
    // The wrist's section is a rounded rectangle, the superellipse |y/b|⁴ + |z/a|⁴ = 1.
    let rounded = |t: f64| t.signum() * t.abs().sqrt();
    let wrist: [DVec3; PALM_SLOTS] = std::array::from_fn(|s| {
        let (sin, cos) = sin_cos(std::f64::consts::TAU * along / total);
        along += lengths[s];
        DVec3::new(
            palm.wrist_end_x_m,
            cy + palm.wrist_half_thickness_m * rounded(sin),
            cz + palm.wrist_half_width_m * rounded(cos),
        )
    });
    let slots: [(f64, f64, f64); PALM_SLOTS] = std::array::from_fn(|s| {
        let (f, k) = slot_owner(s);
        let (sin, cos) = sin_cos(radians(30.0 * k as f64));
        let mcp_x = params.digit(Digit::ACROSS_PALM[f]).base_m.x;
        let u_mcp = (mcp_x - wrist[s].x) / (d[s].x - wrist[s].x);
        (sin, cos, u_mcp)
    });
    // The thenar mound is centred on the thumb's opening, between its middle rings and on its
    // middle slot.
    let thenar_u = PALM_U[THUMB_OPENING_RINGS[1]];
    let thenar_slot = THUMB_OPENING_SLOTS[2] as f64;
    PALM_U
        .iter()
        .map(|&u| {
            let across = 1.0 - (1.0 - u) * (1.0 - u);
            let thick = u * u * u * u;
            std::array::from_fn(|s| {
                let (w, b) = (wrist[s], d[s]);
                let (sin, cos, u_mcp) = slots[s];
                let at_knuckles = bump_before_border(u, u_mcp, 0.22);
                let dorsal = sin.max(0.0);
                let palmar = (-sin).max(0.0);
                let radial_turns = ((s as f64 - thenar_slot + 18.0).rem_euclid(36.0) - 18.0) / 4.0;
                let thenar =
                    (1.0 - smoothstep(radial_turns.abs())) * (1.0 - smoothstep((u - thenar_u).abs() / 0.22));
                let hypothenar = palmar * (cos.min(0.0)).abs() * (1.0 - smoothstep((u - 0.42).abs() / 0.3));
                let relief = DVec3::new(
                    0.0,
                    at_knuckles * (palm.knuckle_rise_m * dorsal * dorsal - palm.palmar_pad_m * palmar)
                        - palm.thenar_m * 0.6 * thenar
                        - palm.hypothenar_m * hypothenar,
                    at_knuckles * palm.side_bulge_m * cos * cos * cos + palm.thenar_m * 0.8 * thenar
                        - 0.5 * palm.hypothenar_m * hypothenar,
                );
                DVec3::new(w.x + (b.x - w.x) * u, w.y + (b.y - w.y) * thick, w.z + (b.z - w.z) * across)
                    + relief
            })
        })
        .collect()
}

/// A bump along the palm that is 1 at `centre`, rises over `rise` before it and falls to 0 at
/// the border (u = 1) after it, smoothly on both sides.
fn bump_before_border(u: f64, centre: f64, rise: f64) -> f64 {
    if u < centre {
        ramp(u, centre - rise, centre)
    } else {
        1.0 - ramp(u, centre, 1.0)
    }
}

/// The finger (across the palm) and the angle step of the first finger loop that holds palm
/// slot `s`.
fn slot_owner(s: usize) -> (usize, usize) {
    (0..4)
        .find_map(|f| finger_loop_slots(f).iter().position(|&l| l == LoopSlot::Palm(s)).map(|k| (f, k)))
        .expect("every palm slot is on a finger's loop")
}
