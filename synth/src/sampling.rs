//! Sampling a scene from a seeded RNG with no pixel work: backdrop, rack, lighting, cartons on
//! the floor and shelf, the held carton and its grip, clutter, the bin and the gaze point.

use rand::Rng;

use super::camera::{Camera, HAND_WIDTH_M};
use super::geom::{Cuboid, Face, Pt};
use super::hands::{add_free_hands, grip_hands, palm_centre};
use super::palette::*;
use super::scene::*;
use gazegate_dataset::XyxyPx;

/// Probability that a frame shows no carton at all (background image).
pub(crate) const P_BACKGROUND: f64 = 0.04;
/// Probability that a non-background frame shows a held carton. With the resting-carton counts
/// below this gives about one grasped to two not-grasped boxes, like the paper's set (622 : 1360).
pub(crate) const P_HELD: f64 = 0.55;
/// Probability that a frame without a held carton shows one right in front of the camera with the
/// hands approaching it (the moment before the grasp), so that size and position alone never give
/// the class away.
pub(crate) const P_PRE_GRASP: f64 = 0.6;
/// Probability that the gaze is aimed at a carton when there is one.
pub(crate) const P_GAZE_ON_BOX: f64 = 0.7;
impl Scene {
    /// A random scene of `width` x `height` pixels; everything is drawn from `rng`.
    pub fn random(rng: &mut impl Rng, width: u32, height: u32) -> Scene {
        Self::random_seen_from(rng, width, height, None)
    }

    /// [`Scene::random`] with the camera about `eye` metres above the floor (±8%) instead of
    /// about 1.6 m (a stooping or a tall worker); `rng` is used exactly as without it.
    pub fn random_seen_from(
        rng: &mut impl Rng,
        width: u32,
        height: u32,
        eye: Option<f32>,
    ) -> Scene {
        let (w, h) = (width as f32, height as f32);
        let focal = 0.8 * w * rng.random_range(0.9..1.1);
        // Looking down at the floor (horizon above the frame) or ahead at a wall and rack.
        let looking_down = rng.random_bool(0.5);
        let horizon = if looking_down {
            h * rng.random_range(-0.9..-0.1)
        } else {
            h * rng.random_range(0.08..0.35)
        };
        let vanishing = Pt::new(w * (0.5 + rng.random_range(-0.12..0.12)), horizon);
        let cam = Camera {
            focal,
            eye: eye.unwrap_or(1.6) * rng.random_range(0.92..1.08),
            horizon,
            vanishing,
            width: w,
            height: h,
        };

        let backdrop = random_backdrop(rng, &cam, looking_down);
        let floor_top = backdrop.wall.map_or(0.0, |(_, row)| row).max(0.0);
        let lighting = random_lighting(rng, w);
        let worker = Worker {
            skin: vary(rng, &SKIN, 0.05),
            glove: rng.random_bool(0.3).then(|| vary(rng, &GLOVES, 0.08)),
            sleeve: vary(rng, &SLEEVES, 0.1),
            bare_forearm: if rng.random_bool(0.4) {
                rng.random_range(0.8..2.5)
            } else {
                0.0
            },
            mittens: false,
        };

        let mut cartons: Vec<Carton> = Vec::new();
        let mut hands: Vec<Hand> = Vec::new();
        let background = rng.random_bool(P_BACKGROUND);
        let held = !background && rng.random_bool(P_HELD);
        // A close carton: held, or (the hard negative) about to be grasped, hands just short of it.
        let close = if held {
            random_close(rng, &cam, worker, true)
        } else if !background && rng.random_bool(P_PRE_GRASP) {
            random_close(rng, &cam, worker, false)
        } else {
            None
        };
        if let Some((carton, close_hands)) = close {
            cartons.push(carton);
            hands.extend(close_hands);
        }

        // Resting cartons: fewer when the worker already holds one.
        let resting = if background {
            0
        } else if cartons.is_empty() {
            pick(
                rng,
                &[1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2, 3, 3, 4],
            )
        } else {
            pick(
                rng,
                &[0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 3],
            )
        };
        let mut bin = None;
        if rng.random_bool(0.35) {
            bin = random_bin(rng, &cam, floor_top, &cartons, &hands);
        }
        let clutter = random_clutter(rng, &cam, floor_top);
        let shelf_slots = backdrop
            .rack
            .as_ref()
            .map(|r| r.beams.clone())
            .unwrap_or_default();
        let mut attempts = 0;
        while cartons
            .iter()
            .filter(|c| c.class() == CLASS_NOT_GRASPED)
            .count()
            < resting
            && attempts < 40
        {
            attempts += 1;
            let on_shelf = !shelf_slots.is_empty() && rng.random_bool(0.35);
            let candidate = if on_shelf {
                let beam = shelf_slots[rng.random_range(0..shelf_slots.len())];
                random_shelf_carton(
                    rng,
                    &cam,
                    &beam,
                    backdrop.rack.as_ref().expect("slots come from the rack"),
                )
            } else {
                random_floor_carton(rng, &cam, floor_top, backdrop.rack.as_ref())
            };
            if placement_ok(&candidate, &cam, &cartons, bin.as_ref(), &clutter, &hands) {
                cartons.push(candidate);
            }
        }
        if background {
            cartons.clear();
        }

        add_free_hands(rng, &cam, worker, &cartons, &mut hands);
        let gaze = random_gaze(rng, &cam, &cartons, &hands);
        Scene {
            width,
            height,
            vanishing,
            backdrop,
            clutter,
            bin,
            cartons,
            hands,
            lighting,
            gaze,
            workshop: None,
            surfaces: None,
        }
    }
}

pub(crate) fn random_backdrop(rng: &mut impl Rng, cam: &Camera, looking_down: bool) -> Backdrop {
    let floor_near = vary(rng, &FLOORS, 0.12);
    let floor_far = shade(floor_near, rng.random_range(0.75..1.05));
    let mut wall = None;
    let mut rack = None;
    if !looking_down {
        let wall_dist = rng.random_range(4.0..9.0);
        let row = cam.horizon + cam.focal * cam.eye / wall_dist;
        if row < cam.height * 0.8 {
            wall = Some((vary(rng, &WALLS, 0.1), row));
            if rng.random_bool(0.65) {
                rack = Some(random_rack(rng, cam, wall_dist - 0.5));
            }
        }
    }
    let mut markings = Vec::new();
    if rng.random_bool(0.45) {
        // A lane line on the floor, converging on the vanishing point.
        let colour = pick(rng, &[[220, 190, 40], [230, 230, 225], [40, 120, 200]]);
        let x_near = cam.width * rng.random_range(-0.3..1.3);
        let near = Pt::new(x_near, cam.height * 1.2);
        let half = cam.width * rng.random_range(0.01..0.025);
        let far_t = 0.55;
        let a = Pt::new(near.x - half, near.y);
        let b = Pt::new(near.x + half, near.y);
        markings.push((
            [
                cam.vanishing.lerp(a, far_t),
                cam.vanishing.lerp(b, far_t),
                b,
                a,
            ],
            colour,
        ));
    }
    let floor_top = wall.map_or(0.0, |(_, row)| row).max(0.0);
    let mut stains = Vec::new();
    for _ in 0..pick(rng, &[0, 1, 2, 3, 4]) {
        let rx = cam.width * rng.random_range(0.04..0.25);
        let ry = rx * rng.random_range(0.2..0.5);
        let centre = Pt::new(
            cam.width * rng.random_range(0.0..1.0),
            rng.random_range((floor_top + ry).min(cam.height)..cam.height + ry),
        );
        stains.push((
            super::geom::ellipse(centre, rx, ry, rng.random_range(-0.2..0.2), 14),
            rng.random_range(0.9..0.97),
        ));
    }
    let mut wall_features = Vec::new();
    if let Some((wall_colour, row)) = wall {
        let k = cam.px_per_m_at(row);
        for _ in 0..pick(rng, &[0, 1, 1, 2]) {
            let x = cam.width * rng.random_range(-0.1..1.0);
            let (w, h, bottom, colour) = match rng.random_range(0..3) {
                // A door reaching the floor.
                0 => (
                    0.9 * k,
                    2.1 * k,
                    row,
                    pick(rng, &[[70, 90, 120], [120, 120, 124], [150, 60, 40]]),
                ),
                // A window high on the wall.
                1 => (1.2 * k, 0.8 * k, row - 1.2 * k, [206, 222, 236]),
                // A safety sign.
                _ => (
                    0.3 * k,
                    0.3 * k,
                    row - 1.5 * k,
                    pick(rng, &[[30, 140, 70], [200, 30, 30], [230, 190, 30]]),
                ),
            };
            let quad = [
                Pt::new(x, bottom - h),
                Pt::new(x + w, bottom - h),
                Pt::new(x + w, bottom),
                Pt::new(x, bottom),
            ];
            wall_features.push((
                quad,
                if colour == wall_colour {
                    shade(colour, 0.8)
                } else {
                    colour
                },
            ));
        }
    }
    Backdrop {
        floor_near,
        floor_far,
        wall,
        markings,
        rack,
        stains,
        wall_features,
    }
}

pub(crate) fn random_rack(rng: &mut impl Rng, cam: &Camera, dist: f32) -> Rack {
    let base_row = cam.horizon + cam.focal * cam.eye / dist;
    let k = cam.focal / dist;
    let x0 = cam.width * rng.random_range(-0.3..0.5);
    let span = cam.width * rng.random_range(0.45..1.0);
    let post = (0.08 * k).max(2.0);
    let mut uprights = Vec::new();
    let bays = if span > cam.width * 0.7 { 2 } else { 1 };
    for i in 0..=bays {
        let x = x0 + span * i as f32 / bays as f32;
        uprights.push([
            Pt::new(x - post / 2.0, -2.0),
            Pt::new(x + post / 2.0, -2.0),
            Pt::new(x + post / 2.0, base_row),
            Pt::new(x - post / 2.0, base_row),
        ]);
    }
    let beam = (0.1 * k).max(2.0);
    let mut beams = Vec::new();
    for level in [0.15, 1.1, 2.05] {
        let top = base_row - level * k - beam;
        if top + beam > 0.0 {
            beams.push([
                Pt::new(x0, top),
                Pt::new(x0 + span, top),
                Pt::new(x0 + span, top + beam),
                Pt::new(x0, top + beam),
            ]);
        }
    }
    Rack {
        uprights,
        beams,
        upright_colour: pick(rng, &[[40, 80, 160], [60, 62, 66], [200, 90, 30]]),
        beam_colour: pick(rng, &[[230, 110, 30], [220, 180, 30], [60, 90, 170]]),
        base_row,
        span: (x0, x0 + span),
    }
}

pub(crate) fn random_lighting(rng: &mut impl Rng, w: f32) -> Lighting {
    let warm = rng.random_range(-0.08..0.08f32);
    Lighting {
        exposure: rng.random_range(0.65..1.2),
        gradient: Pt::new(rng.random_range(-0.35..0.35), rng.random_range(-0.35..0.3)),
        tint: [1.0 + warm, 1.0 + rng.random_range(-0.03..0.03), 1.0 - warm],
        vignette: rng.random_range(0.0..0.45),
        light_from: rng.random_range(-1.0..1.0),
        noise_sigma: rng.random_range(1.5..7.0),
        motion_blur: rng.random_bool(0.35).then(|| MotionBlur {
            direction: pick(
                rng,
                &[
                    BlurDirection::Horizontal,
                    BlurDirection::Horizontal,
                    BlurDirection::Vertical,
                    BlurDirection::Diagonal,
                    BlurDirection::AntiDiagonal,
                ],
            ),
            length: ((w / 640.0) * rng.random_range(3.0..14.0)).round().max(2.0) as u32,
        }),
        defocus: u32::from(rng.random_bool(0.5)),
    }
}

pub(crate) fn random_look(rng: &mut impl Rng, kind: BoxKind) -> Look {
    let kraft = vary(rng, &KRAFT, 0.06);
    let tape_colour = vary(rng, &TAPES, 0.05);
    let tape_w = rng.random_range(0.1..0.17);
    let mut decals = Vec::new();
    let label_on_front = |rng: &mut dyn rand::RngCore| {
        let u0 = rng.random_range(0.08..0.45);
        let v0 = rng.random_range(0.12..0.4);
        Decal {
            face: Face::Front,
            rect: [
                u0,
                v0,
                u0 + rng.random_range(0.3..0.45),
                v0 + rng.random_range(0.3..0.45),
            ],
            kind: DecalKind::ShippingLabel,
        }
    };
    let (board, tape) = match kind {
        BoxKind::Shipping => {
            if rng.random_bool(0.8) {
                decals.push(label_on_front(rng));
            }
            if rng.random_bool(0.5) {
                decals.push(Decal {
                    face: Face::Top,
                    rect: [0.6, 0.15, 0.9, 0.55],
                    kind: DecalKind::Barcode,
                });
            }
            (
                kraft,
                Tape::Seam {
                    colour: tape_colour,
                    width: tape_w,
                },
            )
        }
        BoxKind::Cube => (
            kraft,
            Tape::HTape {
                colour: tape_colour,
                width: tape_w,
            },
        ),
        BoxKind::Mailer => {
            decals.push(Decal {
                face: Face::Top,
                rect: [0.1, 0.2, 0.5, 0.75],
                kind: DecalKind::ShippingLabel,
            });
            let board = if rng.random_bool(0.5) {
                jitter(rng, [232, 232, 228], 0.04)
            } else {
                kraft
            };
            (
                board,
                Tape::Band {
                    colour: tape_colour,
                    width: 0.12,
                },
            )
        }
        BoxKind::Tall => {
            decals.push(Decal {
                face: Face::Front,
                rect: [0.15, 0.06, 0.85, 0.26],
                kind: DecalKind::Arrows([30, 30, 30]),
            });
            decals.push(Decal {
                face: Face::Right,
                rect: [0.2, 0.06, 0.8, 0.22],
                kind: DecalKind::Arrows([30, 30, 30]),
            });
            decals.push(Decal {
                face: Face::Left,
                rect: [0.2, 0.06, 0.8, 0.22],
                kind: DecalKind::Arrows([30, 30, 30]),
            });
            if rng.random_bool(0.5) {
                decals.push(Decal {
                    face: Face::Front,
                    rect: [0.2, 0.55, 0.8, 0.8],
                    kind: DecalKind::Barcode,
                });
            }
            (
                kraft,
                Tape::Seam {
                    colour: tape_colour,
                    width: tape_w,
                },
            )
        }
        BoxKind::Moving => {
            for face in [Face::Left, Face::Right, Face::Front] {
                decals.push(Decal {
                    face,
                    rect: [0.38, 0.14, 0.62, 0.24],
                    kind: DecalKind::HandHole,
                });
            }
            let word = pick(rng, &WORDS);
            decals.push(Decal {
                face: Face::Front,
                rect: [0.15, 0.45, 0.85, 0.65],
                kind: DecalKind::Text(word, [25, 25, 30]),
            });
            (
                shade(kraft, 1.06),
                Tape::Seam {
                    colour: tape_colour,
                    width: tape_w,
                },
            )
        }
        BoxKind::Retail => {
            let band = pick(rng, &PRINTS);
            let logo = pick(rng, &PRINTS);
            decals.push(Decal {
                face: Face::Front,
                rect: [0.0, 0.25, 1.0, 0.75],
                kind: DecalKind::Print { band, logo },
            });
            decals.push(Decal {
                face: Face::Top,
                rect: [0.0, 0.3, 1.0, 0.7],
                kind: DecalKind::Print { band, logo },
            });
            decals.push(Decal {
                face: Face::Right,
                rect: [0.55, 0.6, 0.9, 0.9],
                kind: DecalKind::Barcode,
            });
            let board = if rng.random_bool(0.6) {
                jitter(rng, [236, 236, 232], 0.03)
            } else {
                kraft
            };
            (board, Tape::None)
        }
        BoxKind::Parcel => {
            decals.push(Decal {
                face: Face::Front,
                rect: [0.55, 0.15, 0.8, 0.85],
                kind: DecalKind::ShippingLabel,
            });
            (
                kraft,
                Tape::Band {
                    colour: tape_colour,
                    width: 0.1,
                },
            )
        }
        BoxKind::Fragile => {
            decals.push(Decal {
                face: Face::Front,
                rect: [0.1, 0.6, 0.9, 0.8],
                kind: DecalKind::Text("FRAGILE", [200, 30, 30]),
            });
            (
                kraft,
                Tape::Seam {
                    colour: [205, 40, 36],
                    width: 0.18,
                },
            )
        }
    };
    Look {
        board,
        tape,
        decals,
    }
}

/// A held carton in front of the camera plus the hands holding it; `None` when no sampled pose
/// keeps the box and its hands in view.
/// A carton right in front of the camera with the hands that hold it (`held`), or the same pose
/// a moment before the grasp: the carton resting and the hands backed off along their pointing
/// direction until no part of them touches it. `None` when no sampled pose keeps the box and its
/// hands in view.
pub(crate) fn random_close(
    rng: &mut impl Rng,
    cam: &Camera,
    worker: Worker,
    held: bool,
) -> Option<(Carton, Vec<Hand>)> {
    for _ in 0..20 {
        let kind = pick(rng, &BoxKind::ALL);
        let [bw, bh, bd] = kind.dimensions().map(|d| d * rng.random_range(0.9..1.1));
        // Held at 0.45-0.8 m from the eye, but never wider than 75% of the view.
        let mut z: f32 = rng.random_range(0.45..0.8);
        z = z
            .max(cam.focal * bw / (0.75 * cam.width))
            .max(cam.focal * bh / (0.8 * cam.height));
        let (pw, ph) = (cam.focal * bw / z, cam.focal * bh / z);
        let cx = cam.width * rng.random_range(0.35..0.65);
        // Held below eye level: the top face is in view.
        let top_min = cam.horizon.max(0.0) + 0.1 * cam.height;
        let cy = (cam.height * rng.random_range(0.5..0.85)).max(top_min + ph / 2.0);
        let roll = rng.random_range(-0.12..0.12);
        let solid = Cuboid::new(Pt::new(cx, cy), pw, ph, roll, cam.vanishing, z / (z + bd));
        if visible_fraction(&solid, cam) < 0.6 {
            continue;
        }
        // Before a grasp the hands come from the sides or from below; an arm reaching over the
        // top edge would lie across the carton.
        let grips: &[Grip] = if held {
            &[
                Grip::BothSides,
                Grip::BothSides,
                Grip::BothBottom,
                Grip::OneSide(Side::Left),
                Grip::OneSide(Side::Right),
                Grip::TopEdge(Side::Left),
                Grip::TopEdge(Side::Right),
            ]
        } else {
            &[
                Grip::BothSides,
                Grip::BothSides,
                Grip::BothBottom,
                Grip::OneSide(Side::Left),
                Grip::OneSide(Side::Right),
            ]
        };
        let grip = pick(rng, grips);
        let hw = cam.focal * HAND_WIDTH_M / z * rng.random_range(0.9..1.1);
        let hands = grip_hands(rng, cam, &solid, grip, hw, worker, 0);
        let margin = 0.03 * cam.width.min(cam.height);
        let in_view = |p: Pt| {
            p.x > margin && p.x < cam.width - margin && p.y > margin && p.y < cam.height - margin
        };
        let outline = solid.silhouette();
        if held {
            if hands
                .iter()
                .all(|hand| in_view(palm_centre(hand)) && hand.hand_touches(&outline, 0.0))
            {
                let carton = Carton {
                    kind,
                    grasp: Grasp::Held(grip),
                    solid,
                    look: random_look(rng, kind),
                };
                return Some((carton, hands));
            }
            continue;
        }
        let mut reaching = Vec::with_capacity(hands.len());
        for hand in hands {
            let back = Pt::from_angle(hand.direction);
            let mut gap = rng.random_range(0.25..0.9) * hw;
            for _ in 0..10 {
                let mut moved = hand.clone();
                moved.role = HandRole::Reaching(0);
                moved.wrist = hand.wrist.add_scaled(back, -gap);
                moved.shoulder = hand.shoulder.add_scaled(back, -gap);
                if !moved.touches(&outline, 0.015 * cam.width) {
                    let palm = palm_centre(&moved);
                    if palm.x > 0.0 && palm.x < cam.width && palm.y > 0.0 && palm.y < cam.height {
                        reaching.push(moved);
                    }
                    break;
                }
                gap += 0.3 * hw;
            }
        }
        if reaching.is_empty() {
            continue;
        }
        let carton = Carton {
            kind,
            grasp: Grasp::Resting(Surface::Floor),
            solid,
            look: random_look(rng, kind),
        };
        return Some((carton, reaching));
    }
    None
}

pub(crate) fn visible_fraction(solid: &Cuboid, cam: &Camera) -> f32 {
    let b = solid.bbox();
    let area = b.area();
    if area <= 0.0 {
        0.0
    } else {
        b.clip(cam.width, cam.height).area() / area
    }
}

pub(crate) fn overlap_fraction(a: &XyxyPx, b: &XyxyPx) -> f32 {
    let inter = XyxyPx {
        x1: a.x1.max(b.x1),
        y1: a.y1.max(b.y1),
        x2: a.x2.min(b.x2),
        y2: a.y2.min(b.y2),
    }
    .area();
    let small = a.area().min(b.area());
    if small <= 0.0 { 1.0 } else { inter / small }
}

/// A resting carton is kept when it is mostly in view, big enough to label, not hidden behind
/// another carton, the bin or clutter standing in front of it, and clear of every hand (so hands
/// on a box mean "grasped").
pub(crate) fn placement_ok(
    carton: &Carton,
    cam: &Camera,
    cartons: &[Carton],
    bin: Option<&Bin>,
    clutter: &[Clutter],
    hands: &[Hand],
) -> bool {
    let solid = &carton.solid;
    let b = solid.bbox();
    let clipped = b.clip(cam.width, cam.height);
    if visible_fraction(solid, cam) < MIN_VISIBLE_FRACTION + 0.1
        || clipped.width() < cam.min_side()
        || clipped.height() < cam.min_side()
    {
        return false;
    }
    if cartons
        .iter()
        .any(|c| overlap_fraction(&b, &c.solid.bbox()) > 0.3)
    {
        return false;
    }
    if bin.is_some_and(|bin| overlap_fraction(&b, &bin.solid.bbox()) > 0.2) {
        return false;
    }
    let base = carton.base_row();
    let covered = |c: &Clutter| {
        let cb = c.bounds();
        let inter = XyxyPx {
            x1: b.x1.max(cb.x1),
            y1: b.y1.max(cb.y1),
            x2: b.x2.min(cb.x2),
            y2: b.y2.min(cb.y2),
        }
        .area();
        c.base_row() > base && inter > 0.1 * b.area()
    };
    if clutter.iter().any(covered) {
        return false;
    }
    let outline = solid.silhouette();
    let margin = 0.02 * cam.width;
    !hands.iter().any(|h| h.touches(&outline, margin))
}

pub(crate) fn random_floor_carton(
    rng: &mut impl Rng,
    cam: &Camera,
    floor_top: f32,
    rack: Option<&Rack>,
) -> Carton {
    let kind = pick(rng, &BoxKind::ALL);
    let [bw, bh, bd] = kind.dimensions().map(|d| d * rng.random_range(0.9..1.1));
    let mut lowest = floor_top + 0.03 * cam.height;
    let cx = cam.width * rng.random_range(-0.05..1.05);
    if let Some(r) = rack
        && cx > r.span.0
        && cx < r.span.1
    {
        lowest = lowest.max(r.base_row + 0.02 * cam.height);
    }
    let base = rng.random_range(lowest.min(cam.height)..cam.height * 1.05);
    let k = cam.px_per_m_at(base);
    let z = cam.distance_at(base);
    let (pw, ph) = (bw * k, bh * k);
    let solid = Cuboid::new(
        Pt::new(cx, base - ph / 2.0),
        pw,
        ph,
        rng.random_range(-0.04..0.04),
        cam.vanishing,
        z / (z + bd),
    );
    Carton {
        kind,
        grasp: Grasp::Resting(Surface::Floor),
        solid,
        look: random_look(rng, kind),
    }
}

pub(crate) fn random_shelf_carton(
    rng: &mut impl Rng,
    cam: &Camera,
    beam: &[Pt; 4],
    rack: &Rack,
) -> Carton {
    let kind = pick(rng, &BoxKind::ALL);
    let [bw, bh, bd] = kind.dimensions().map(|d| d * rng.random_range(0.9..1.1));
    let dist = cam.distance_at(rack.base_row);
    let k = cam.focal / dist;
    let (pw, ph) = (bw * k, bh * k);
    let top = beam[0].y;
    let cx = rng
        .random_range(beam[0].x + pw / 2.0..(beam[1].x - pw / 2.0).max(beam[0].x + pw / 2.0 + 1.0));
    let solid = Cuboid::new(
        Pt::new(cx, top - ph / 2.0),
        pw,
        ph,
        0.0,
        cam.vanishing,
        dist / (dist + bd),
    );
    Carton {
        kind,
        grasp: Grasp::Resting(Surface::Shelf),
        solid,
        look: random_look(rng, kind),
    }
}

pub(crate) fn random_bin(
    rng: &mut impl Rng,
    cam: &Camera,
    floor_top: f32,
    cartons: &[Carton],
    hands: &[Hand],
) -> Option<Bin> {
    for _ in 0..6 {
        let base =
            rng.random_range((floor_top + 0.1 * cam.height).min(cam.height)..cam.height * 1.1);
        let k = cam.px_per_m_at(base);
        let z = cam.distance_at(base);
        let (bw, bh, bd) = (0.6 * k, 0.32 * k, 0.4);
        let cx = cam.width * rng.random_range(0.0..1.0);
        let solid = Cuboid::new(
            Pt::new(cx, base - bh / 2.0),
            bw,
            bh,
            0.0,
            cam.vanishing,
            z / (z + bd),
        );
        let b = solid.bbox();
        let outline = solid.silhouette();
        if cartons
            .iter()
            .all(|c| overlap_fraction(&b, &c.solid.bbox()) < 0.2)
            && !hands.iter().any(|h| h.touches(&outline, 0.0))
        {
            return Some(Bin {
                solid,
                colour: vary(rng, &PLASTICS, 0.08),
            });
        }
    }
    None
}

pub(crate) fn random_clutter(rng: &mut impl Rng, cam: &Camera, floor_top: f32) -> Vec<Clutter> {
    let count = pick(rng, &[0, 1, 1, 2, 2, 3, 4, 5]);
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let base =
            rng.random_range((floor_top + 0.02 * cam.height).min(cam.height)..cam.height * 1.1);
        let k = cam.px_per_m_at(base);
        let z = cam.distance_at(base);
        let x = cam.width * rng.random_range(-0.1..1.1);
        let item = match rng.random_range(0..5) {
            0 => Clutter::Pallet(Cuboid::new(
                Pt::new(x, base - 0.07 * k),
                1.2 * k,
                0.14 * k,
                0.0,
                cam.vanishing,
                z / (z + 0.8),
            )),
            1 => Clutter::Cone {
                base: Pt::new(x, base),
                height: 0.5 * k,
            },
            2 => Clutter::TapeRoll {
                centre: Pt::new(x, base),
                radius: 0.05 * k,
                colour: vary(rng, &TAPES, 0.05),
            },
            3 => {
                let (hw, hd) = (0.15 * k, 0.1 * k);
                let a = rng.random_range(-0.6..0.6);
                let c = Pt::new(x, base);
                let quad = [
                    Pt::new(x - hw, base - hd),
                    Pt::new(x + hw, base - hd),
                    Pt::new(x + hw, base),
                    Pt::new(x - hw, base),
                ]
                .map(|p| p.rotate_about(c, a));
                Clutter::Sheet {
                    quad,
                    colour: pick(rng, &[[236, 236, 232], [200, 210, 220], [240, 235, 200]]),
                }
            }
            _ => {
                let mut p = Pt::new(x, base);
                let mut angle = rng.random_range(0.0..std::f32::consts::TAU);
                let mut path = vec![p];
                for _ in 0..4 {
                    angle += rng.random_range(-0.8..0.8);
                    p = p.add_scaled(Pt::from_angle(angle), 0.25 * k);
                    path.push(p);
                }
                Clutter::Strap {
                    path,
                    width: (0.03 * k).max(2.0),
                    colour: pick(rng, &[[20, 20, 20], [220, 180, 30], [30, 60, 160]]),
                }
            }
        };
        out.push(item);
    }
    out
}

/// The gaze: on a carton most of the time (the held one first), elsewhere otherwise, with a few
/// pixels of tracker jitter.
pub(crate) fn random_gaze(
    rng: &mut impl Rng,
    cam: &Camera,
    cartons: &[Carton],
    hands: &[Hand],
) -> Gaze {
    let jitter_px = 0.006 * cam.width;
    let normal = |rng: &mut dyn rand::RngCore| {
        // Box-Muller: one normal deviate from two uniforms.
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    };
    let clamp = |p: Pt| {
        Pt::new(
            p.x.clamp(0.0, cam.width - 1.0),
            p.y.clamp(0.0, cam.height - 1.0),
        )
    };
    if !cartons.is_empty() && rng.random_bool(P_GAZE_ON_BOX) {
        // The held carton, else one a hand reaches for, else any.
        let held = cartons.iter().position(|c| c.class() == CLASS_GRASPED);
        let reached = hands.iter().find_map(|h| match h.role {
            HandRole::Reaching(i) => Some(i),
            _ => None,
        });
        let target = held
            .or(reached)
            .unwrap_or_else(|| rng.random_range(0..cartons.len()));
        let b = cartons[target].solid.bbox().clip(cam.width, cam.height);
        let p = Pt::new(
            b.x1 + b.width() * rng.random_range(0.25..0.75),
            b.y1 + b.height() * rng.random_range(0.25..0.75),
        );
        let p = Pt::new(p.x + normal(rng) * jitter_px, p.y + normal(rng) * jitter_px);
        return Gaze {
            point: clamp(p),
            intended: Some(target),
        };
    }
    // Elsewhere: at a hand, or at a spot on the floor or wall away from every carton.
    let boxes: Vec<XyxyPx> = cartons.iter().map(|c| c.solid.bbox()).collect();
    let mut p = Pt::new(cam.width / 2.0, cam.height / 2.0);
    for _ in 0..10 {
        p = match hands.first() {
            Some(h) if rng.random_bool(0.25) => palm_centre(h),
            _ => Pt::new(
                rng.random_range(0.0..cam.width),
                rng.random_range(0.0..cam.height),
            ),
        };
        p = clamp(Pt::new(
            p.x + normal(rng) * jitter_px,
            p.y + normal(rng) * jitter_px,
        ));
        if !boxes.iter().any(|b| b.contains(p.x, p.y, 0.02 * cam.width)) {
            break;
        }
    }
    Gaze {
        point: p,
        intended: None,
    }
}
