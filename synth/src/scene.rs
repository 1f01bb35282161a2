//! The scene model: what one egocentric frame contains, sampled from a seeded RNG with no pixel
//! work. [`Scene::random`] places a pinhole camera at eye height, a floor (and sometimes a wall
//! with a shelf rack), clutter, a bin, cartons on the floor and shelf, at most one carton held in
//! one or two hands, other hands reaching or idle, lighting, and a gaze point. Rendering is in
//! `paint.rs`; labels come straight from the model, so they can never disagree with the picture.

use rand::Rng;
use serde::Serialize;

use super::geom::{Cuboid, Face, Pt, bounds, capsule, convex_overlap};
use crate::{Label, XyxyPx};

/// An sRGB colour.
pub type Rgb = [u8; 3];

/// Class index of a carton held in one or two hands (`names[0]`).
pub const CLASS_GRASPED: usize = 0;
/// Class index of every other carton (`names[1]`).
pub const CLASS_NOT_GRASPED: usize = 1;

/// A labelled box must keep at least this fraction of its outline's area inside the frame.
pub const MIN_VISIBLE_FRACTION: f32 = 0.4;

/// The kinds of carton a worker handles; each has its own size, proportions and print.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BoxKind {
    /// Regular slotted shipping carton, tape along the seam, a shipping label.
    Shipping,
    /// Small cube with an H-tape.
    Cube,
    /// Flat mailer (low and wide), white or kraft.
    Mailer,
    /// Tall carton with "this side up" arrows.
    Tall,
    /// Large moving box with hand holes and a marker word.
    Moving,
    /// Colour-printed retail box with a logo band and barcode.
    Retail,
    /// Long narrow parcel.
    Parcel,
    /// Carton sealed with red "FRAGILE" tape.
    Fragile,
}

impl BoxKind {
    /// Every kind, for sampling.
    pub const ALL: [BoxKind; 8] = [
        BoxKind::Shipping,
        BoxKind::Cube,
        BoxKind::Mailer,
        BoxKind::Tall,
        BoxKind::Moving,
        BoxKind::Retail,
        BoxKind::Parcel,
        BoxKind::Fragile,
    ];

    /// Width, height and depth in metres (front face = width x height).
    pub fn dimensions(self) -> [f32; 3] {
        match self {
            BoxKind::Shipping => [0.40, 0.30, 0.30],
            BoxKind::Cube => [0.25, 0.25, 0.25],
            BoxKind::Mailer => [0.45, 0.11, 0.34],
            BoxKind::Tall => [0.30, 0.55, 0.30],
            BoxKind::Moving => [0.50, 0.40, 0.40],
            BoxKind::Retail => [0.34, 0.24, 0.22],
            BoxKind::Parcel => [0.70, 0.17, 0.20],
            BoxKind::Fragile => [0.36, 0.32, 0.28],
        }
    }
}

/// Left or right (of the worker, so also of the image).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Side {
    /// The worker's left hand / the image's left.
    Left,
    /// The worker's right hand / the image's right.
    Right,
}

/// How a held carton is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Grip {
    /// Both hands on the left and right sides.
    BothSides,
    /// Both hands under the bottom edge, fingers up the front.
    BothBottom,
    /// One hand on one side.
    OneSide(Side),
    /// One hand hooked over the top front edge.
    TopEdge(Side),
}

/// Where a carton that nobody holds rests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Surface {
    /// On the floor.
    Floor,
    /// On a shelf beam of the rack.
    Shelf,
}

/// Whether a carton is held: the only thing its class depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Grasp {
    /// In the worker's hands (class `box-grasped`).
    Held(Grip),
    /// Resting somewhere (class `box-not-grasped`).
    Resting(Surface),
}

/// A printed or stuck-on mark on one face, in face-local coordinates `[u0, v0, u1, v1]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Decal {
    /// The face it is on (drawn only when that face is visible).
    pub face: Face,
    /// Face-local rectangle, each coordinate in [0, 1].
    pub rect: [f32; 4],
    /// What it is.
    pub kind: DecalKind,
}

/// What a decal shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum DecalKind {
    /// White shipping label with address lines and a barcode.
    ShippingLabel,
    /// A plain barcode.
    Barcode,
    /// Two "this side up" arrows.
    Arrows(Rgb),
    /// Printed words.
    Text(&'static str, Rgb),
    /// A colour band with a round logo (retail print).
    Print {
        /// The band.
        band: Rgb,
        /// The logo disc.
        logo: Rgb,
    },
    /// A hand hole punched through the side.
    HandHole,
}

/// Packing tape on a carton.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Tape {
    /// No tape.
    None,
    /// One strip along the top seam front to back, running down the front face.
    Seam {
        /// Tape colour.
        colour: Rgb,
        /// Strip width as a fraction of the top's width.
        width: f32,
    },
    /// One strip across the top left to right, running down both sides.
    Band {
        /// Tape colour.
        colour: Rgb,
        /// Strip width as a fraction of the top's depth.
        width: f32,
    },
    /// A seam strip plus strips across both ends of the top.
    HTape {
        /// Tape colour.
        colour: Rgb,
        /// Strip width as a fraction of the top's width.
        width: f32,
    },
}

/// How a carton looks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Look {
    /// Base colour of the board.
    pub board: Rgb,
    /// Packing tape.
    pub tape: Tape,
    /// Labels, prints and holes.
    pub decals: Vec<Decal>,
}

/// One carton in the scene.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Carton {
    /// Which kind.
    pub kind: BoxKind,
    /// Held or resting.
    pub grasp: Grasp,
    /// Its solid in the image.
    pub solid: Cuboid,
    /// Its board colour, tape and decals.
    pub look: Look,
}

impl Carton {
    /// Class index: [`CLASS_GRASPED`] when held, else [`CLASS_NOT_GRASPED`].
    pub fn class(&self) -> usize {
        match self.grasp {
            Grasp::Held(_) => CLASS_GRASPED,
            Grasp::Resting(_) => CLASS_NOT_GRASPED,
        }
    }

    /// Row of the carton's lowest front corner (where it stands), for painting far to near.
    pub fn base_row(&self) -> f32 {
        self.solid
            .front
            .iter()
            .map(|p| p.y)
            .fold(f32::NEG_INFINITY, f32::max)
    }
}

/// What a hand is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum HandRole {
    /// Holding the carton with this index in [`Scene::cartons`].
    Holding(usize),
    /// Reaching towards the carton with this index, not touching it.
    Reaching(usize),
    /// Hanging at the bottom of the view.
    Idle,
}

/// Which part of a hand a polygon is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum HandPartKind {
    /// Sleeve (shirt or jacket).
    Sleeve,
    /// Bare forearm skin.
    Forearm,
    /// Glove cuff.
    Cuff,
    /// Palm / back of the hand.
    Palm,
    /// The thumb.
    Thumb,
    /// One of the four fingers.
    Finger,
}

/// One convex polygon of a hand, with its colour.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HandPart {
    /// What it is.
    pub kind: HandPartKind,
    /// Its outline (convex).
    pub shape: Vec<Pt>,
    /// Its colour.
    pub colour: Rgb,
}

/// The worker's look, shared by both hands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Worker {
    /// Skin tone.
    pub skin: Rgb,
    /// Work gloves, if worn.
    pub glove: Option<Rgb>,
    /// Sleeve colour.
    pub sleeve: Rgb,
    /// Bare forearm between wrist and sleeve, in palm widths (0 = long sleeves).
    pub bare_forearm: f32,
}

/// One hand with its forearm, seen from behind (the wearer's view).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hand {
    /// Which hand.
    pub side: Side,
    /// What it does.
    pub role: HandRole,
    /// The wrist.
    pub wrist: Pt,
    /// Direction from wrist to fingers, radians (0 = right, positive = clockwise on screen).
    pub direction: f32,
    /// Palm width in pixels.
    pub width: f32,
    /// Where the arm leaves the frame (off-screen, towards the shoulder).
    pub shoulder: Pt,
    /// Finger extension, 0.35 (fist) to 1 (straight).
    pub curl: f32,
    /// The worker's skin, gloves and sleeves.
    pub worker: Worker,
}

impl Hand {
    /// The convex polygons that make up the arm and hand, in painting order.
    pub fn parts(&self) -> Vec<HandPart> {
        let d = Pt::from_angle(self.direction);
        let n = d.perp();
        let hw = self.width;
        // The wearer sees the back of the hand: with the fingers pointing up, the left hand's
        // thumb is on the right (+n, a quarter turn clockwise from the fingers), the right hand's
        // on the left.
        let thumb_side = match self.side {
            Side::Left => 1.0,
            Side::Right => -1.0,
        };
        let at = |along: f32, across: f32| {
            self.wrist
                .add_scaled(d, along * hw)
                .add_scaled(n, across * hw)
        };
        let skin = self.worker.skin;
        let hand_colour = self.worker.glove.unwrap_or(skin);
        let mut parts = Vec::with_capacity(10);

        let arm_dir = self.wrist.minus(self.shoulder).unit();
        let bare = self.worker.bare_forearm * hw;
        let elbow_side = self.wrist.add_scaled(arm_dir, -bare);
        if bare > 0.0 {
            parts.push(HandPart {
                kind: HandPartKind::Forearm,
                shape: capsule(self.wrist, elbow_side, 0.78 * hw, 0.9 * hw),
                colour: shade(skin, 0.92),
            });
        }
        let sleeve_start = if bare > 0.0 {
            elbow_side
        } else {
            self.wrist.add_scaled(arm_dir, -0.25 * hw)
        };
        parts.push(HandPart {
            kind: HandPartKind::Sleeve,
            shape: capsule(sleeve_start, self.shoulder, 1.0 * hw, 1.5 * hw),
            colour: self.worker.sleeve,
        });
        if let Some(glove) = self.worker.glove {
            parts.push(HandPart {
                kind: HandPartKind::Cuff,
                shape: capsule(
                    self.wrist.add_scaled(arm_dir, 0.1 * hw),
                    self.wrist.add_scaled(arm_dir, -0.45 * hw),
                    0.85 * hw,
                    0.9 * hw,
                ),
                colour: shade(glove, 0.8),
            });
        }
        let palm = vec![
            at(0.0, -0.37),
            at(0.25, -0.47),
            at(0.85, -0.5),
            at(1.0, -0.42),
            at(1.0, 0.42),
            at(0.85, 0.5),
            at(0.25, 0.47),
            at(0.0, 0.37),
        ];
        parts.push(HandPart {
            kind: HandPartKind::Palm,
            shape: palm,
            colour: hand_colour,
        });
        let thumb_base = at(0.25, 0.4 * thumb_side);
        let thumb_dir = Pt::from_angle(self.direction + 0.55 * thumb_side);
        let thumb_tip = thumb_base.add_scaled(thumb_dir, 0.55 * hw * (0.6 + 0.4 * self.curl));
        parts.push(HandPart {
            kind: HandPartKind::Thumb,
            shape: capsule(thumb_base, thumb_tip, 0.3 * hw, 0.24 * hw),
            colour: shade(hand_colour, 0.95),
        });
        // Index (thumb side) to little finger: offset across the knuckles, length, width.
        let fingers = [
            (0.35, 0.78, 0.25),
            (0.12, 0.88, 0.26),
            (-0.12, 0.82, 0.25),
            (-0.35, 0.64, 0.22),
        ];
        for (i, (across, len, w)) in fingers.into_iter().enumerate() {
            let base = at(0.93, across * thumb_side);
            let splay = (i as f32 - 1.5) * -0.035 * thumb_side;
            let tip = base.add_scaled(Pt::from_angle(self.direction + splay), len * hw * self.curl);
            parts.push(HandPart {
                kind: HandPartKind::Finger,
                shape: capsule(base, tip, w * hw, w * hw * 0.85),
                colour: shade(hand_colour, 0.94),
            });
        }
        parts
    }

    /// Whether any part of this hand overlaps `outline` (convex), grown by `margin` pixels.
    pub fn touches(&self, outline: &[Pt], margin: f32) -> bool {
        self.parts()
            .iter()
            .any(|p| convex_overlap(&p.shape, outline, margin))
    }

    /// Whether the hand proper (palm, thumb, fingers; not the arm) overlaps `outline`.
    pub fn hand_touches(&self, outline: &[Pt], margin: f32) -> bool {
        self.parts()
            .iter()
            .filter(|p| {
                matches!(
                    p.kind,
                    HandPartKind::Palm | HandPartKind::Thumb | HandPartKind::Finger
                )
            })
            .any(|p| convex_overlap(&p.shape, outline, margin))
    }
}

/// A plastic crate standing on the floor (open top).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bin {
    /// Its solid.
    pub solid: Cuboid,
    /// Plastic colour.
    pub colour: Rgb,
}

/// Things on the floor that are not cartons.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Clutter {
    /// A wooden pallet.
    Pallet(Cuboid),
    /// A traffic cone: base centre and height in pixels.
    Cone {
        /// Centre of its base.
        base: Pt,
        /// Height in pixels.
        height: f32,
    },
    /// A roll of tape lying flat: centre, outer radius in pixels, tape colour.
    TapeRoll {
        /// Centre.
        centre: Pt,
        /// Outer radius.
        radius: f32,
        /// Tape colour.
        colour: Rgb,
    },
    /// A sheet of paper or plastic on the floor.
    Sheet {
        /// Its corners.
        quad: [Pt; 4],
        /// Its colour.
        colour: Rgb,
    },
    /// A strap or cable lying on the floor.
    Strap {
        /// Its centre line.
        path: Vec<Pt>,
        /// Width in pixels.
        width: f32,
        /// Colour.
        colour: Rgb,
    },
}

impl Clutter {
    /// Axis-aligned bounds in pixels.
    pub fn bounds(&self) -> XyxyPx {
        match self {
            Clutter::Pallet(c) => c.bbox(),
            Clutter::Cone { base, height } => XyxyPx {
                x1: base.x - 0.38 * height,
                y1: base.y - height,
                x2: base.x + 0.38 * height,
                y2: base.y,
            },
            Clutter::TapeRoll { centre, radius, .. } => XyxyPx {
                x1: centre.x - radius,
                y1: centre.y - 0.5 * radius,
                x2: centre.x + radius,
                y2: centre.y + 0.5 * radius,
            },
            Clutter::Sheet { quad, .. } => bounds(quad.iter().copied()),
            Clutter::Strap { path, width, .. } => {
                let b = bounds(path.iter().copied());
                XyxyPx {
                    x1: b.x1 - width,
                    y1: b.y1 - width,
                    x2: b.x2 + width,
                    y2: b.y2 + width,
                }
            }
        }
    }

    /// Row where it touches the floor, for painting far to near.
    pub fn base_row(&self) -> f32 {
        match self {
            Clutter::Pallet(c) => c.front[2].y.max(c.front[3].y),
            Clutter::Cone { base, .. } => base.y,
            Clutter::TapeRoll { centre, radius, .. } => centre.y + radius * 0.5,
            Clutter::Sheet { quad, .. } => bounds(quad.iter().copied()).y2,
            Clutter::Strap { path, .. } => bounds(path.iter().copied()).y2,
        }
    }
}

/// A shelf rack against the back wall.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rack {
    /// Upright posts (quads).
    pub uprights: Vec<[Pt; 4]>,
    /// Beams (quads); cartons on the shelf stand on their top edges.
    pub beams: Vec<[Pt; 4]>,
    /// Upright colour.
    pub upright_colour: Rgb,
    /// Beam colour.
    pub beam_colour: Rgb,
    /// Row where the rack stands on the floor.
    pub base_row: f32,
    /// Columns it spans.
    pub span: (f32, f32),
}

/// Floor (and wall) behind everything.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Backdrop {
    /// Floor colour near the camera.
    pub floor_near: Rgb,
    /// Floor colour towards the horizon.
    pub floor_far: Rgb,
    /// Wall colour and the row where wall meets floor, when the wall is in view.
    pub wall: Option<(Rgb, f32)>,
    /// Painted floor lines (quads) and their colour.
    pub markings: Vec<([Pt; 4], Rgb)>,
    /// Shelf rack, if any.
    pub rack: Option<Rack>,
    /// Stains and worn patches on the floor: outline and how much they darken (0..1 multiplier).
    pub stains: Vec<(Vec<Pt>, f32)>,
    /// Doors, windows and signs on the wall.
    pub wall_features: Vec<([Pt; 4], Rgb)>,
}

/// Direction of a motion blur.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BlurDirection {
    /// Left-right (head turning).
    Horizontal,
    /// Up-down (nodding, stooping).
    Vertical,
    /// Down-right diagonal.
    Diagonal,
    /// Up-right diagonal.
    AntiDiagonal,
}

/// Camera motion blur.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct MotionBlur {
    /// Direction of travel.
    pub direction: BlurDirection,
    /// Length in pixels.
    pub length: u32,
}

/// Exposure and sensor effects.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Lighting {
    /// Overall gain (1 = nominal).
    pub exposure: f32,
    /// Gain change from image centre to the right and bottom edges (a light gradient).
    pub gradient: Pt,
    /// Per-channel white balance multipliers.
    pub tint: [f32; 3],
    /// Corner darkening (0 = none).
    pub vignette: f32,
    /// Where the light comes from sideways, -1 (left) to 1 (right): shades side faces and casts
    /// shadows.
    pub light_from: f32,
    /// Standard deviation of sensor noise, in 8-bit levels.
    pub noise_sigma: f32,
    /// Motion blur, if the head moved during exposure.
    pub motion_blur: Option<MotionBlur>,
    /// Defocus blur radius in pixels when there is no motion blur (0 = sharp).
    pub defocus: u32,
}

/// Where the wearer looks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gaze {
    /// Gaze point in pixels.
    pub point: Pt,
    /// The carton the wearer meant to look at, if any (index into [`Scene::cartons`]).
    pub intended: Option<usize>,
}

/// One egocentric frame of a pick-and-place task.
///
/// Every field is public so that a caller can script a sequence (say, a carton lifted a little
/// more each frame) by editing a sampled scene before painting it:
///
/// ```
/// use gazegate_dataset::synth::{CLASS_GRASPED, Grasp, HandRole, Scene, image_rng};
///
/// let mut rng = image_rng(7, 0);
/// let mut scene = Scene::random(&mut rng, 160, 120);
/// assert_eq!(scene.labels().len(), scene.cartons.len());
/// // Lift every held carton (and the hands on it) by 5 pixels.
/// for carton in scene.cartons.iter_mut().filter(|c| matches!(c.grasp, Grasp::Held(_))) {
///     for p in carton.solid.front.iter_mut().chain(carton.solid.back.iter_mut()) {
///         p.y -= 5.0;
///     }
///     assert_eq!(carton.class(), CLASS_GRASPED);
/// }
/// for hand in scene.hands.iter_mut().filter(|h| matches!(h.role, HandRole::Holding(_))) {
///     hand.wrist.y -= 5.0;
/// }
/// let frame = scene.render(&mut rng);
/// assert_eq!(frame.dimensions(), (160, 120));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scene {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Vanishing point of the camera axis (on the horizon).
    pub vanishing: Pt,
    /// Floor, wall and rack.
    pub backdrop: Backdrop,
    /// Non-carton things on the floor.
    pub clutter: Vec<Clutter>,
    /// A plastic crate, sometimes.
    pub bin: Option<Bin>,
    /// Every carton, one label each, in label order.
    pub cartons: Vec<Carton>,
    /// Zero, one or two hands.
    pub hands: Vec<Hand>,
    /// Light and sensor.
    pub lighting: Lighting,
    /// The gaze point.
    pub gaze: Gaze,
}

/// Probability that a frame shows no carton at all (background image).
const P_BACKGROUND: f64 = 0.04;
/// Probability that a non-background frame shows a held carton. With the resting-carton counts
/// below this gives about one grasped to two not-grasped boxes, like the paper's set (622 : 1360).
const P_HELD: f64 = 0.55;
/// Probability that a frame without a held carton shows one right in front of the camera with the
/// hands approaching it (the moment before the grasp), so that size and position alone never give
/// the class away.
const P_PRE_GRASP: f64 = 0.6;
/// Probability that the gaze is aimed at a carton when there is one.
const P_GAZE_ON_BOX: f64 = 0.7;
/// Hand width in metres (palm across the knuckles, about 8.5 cm for adults).
const HAND_WIDTH_M: f32 = 0.085;

struct Camera {
    /// Focal length in pixels.
    focal: f32,
    /// Eye height above the floor, metres.
    eye: f32,
    /// Horizon row.
    horizon: f32,
    vanishing: Pt,
    width: f32,
    height: f32,
}

impl Camera {
    /// Pixels per metre for something standing on the floor with its base at `row`.
    fn px_per_m_at(&self, row: f32) -> f32 {
        (row - self.horizon).max(1.0) / self.eye
    }

    /// Distance of a floor point seen at `row`.
    fn distance_at(&self, row: f32) -> f32 {
        self.focal * self.eye / (row - self.horizon).max(1.0)
    }

    fn min_side(&self) -> f32 {
        (0.03 * self.width.min(self.height)).max(4.0)
    }
}

fn shade(c: Rgb, k: f32) -> Rgb {
    c.map(|v| (v as f32 * k).round().clamp(0.0, 255.0) as u8)
}

fn jitter(rng: &mut impl Rng, c: Rgb, amount: f32) -> Rgb {
    let k = 1.0 + rng.random_range(-amount..amount);
    let mut out = shade(c, k);
    for v in &mut out {
        *v = (*v as f32 + rng.random_range(-6.0..6.0f32))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    out
}

/// A colour from `palette`, varied a little.
fn vary(rng: &mut impl Rng, palette: &[Rgb], amount: f32) -> Rgb {
    let c = pick(rng, palette);
    jitter(rng, c, amount)
}

fn pick<T: Copy>(rng: &mut impl Rng, items: &[T]) -> T {
    items[rng.random_range(0..items.len())]
}

const KRAFT: [Rgb; 5] = [
    [184, 139, 94],
    [198, 156, 109],
    [166, 124, 82],
    [205, 170, 125],
    [150, 108, 70],
];
const SKIN: [Rgb; 8] = [
    [241, 204, 178],
    [224, 172, 140],
    [198, 144, 106],
    [170, 118, 82],
    [141, 94, 62],
    [110, 72, 48],
    [232, 190, 160],
    [186, 128, 92],
];
const SLEEVES: [Rgb; 8] = [
    [40, 48, 70],
    [28, 28, 30],
    [90, 90, 96],
    [200, 200, 204],
    [150, 40, 30],
    [35, 80, 60],
    [230, 120, 20],
    [210, 220, 40],
];
const GLOVES: [Rgb; 5] = [
    [200, 200, 196],
    [60, 70, 150],
    [230, 200, 40],
    [70, 70, 74],
    [220, 110, 40],
];
const TAPES: [Rgb; 4] = [
    [196, 160, 112],
    [150, 110, 70],
    [222, 214, 196],
    [160, 150, 130],
];
const PLASTICS: [Rgb; 6] = [
    [40, 90, 170],
    [80, 84, 90],
    [190, 40, 36],
    [50, 140, 70],
    [230, 180, 30],
    [30, 30, 34],
];
const FLOORS: [Rgb; 5] = [
    [150, 150, 146],
    [120, 122, 120],
    [110, 130, 118],
    [172, 168, 160],
    [140, 128, 112],
];
const WALLS: [Rgb; 5] = [
    [214, 214, 206],
    [190, 196, 200],
    [222, 212, 190],
    [160, 172, 180],
    [200, 190, 180],
];
const PRINTS: [Rgb; 6] = [
    [30, 80, 160],
    [190, 30, 40],
    [30, 130, 70],
    [240, 240, 236],
    [240, 150, 20],
    [20, 20, 24],
];
const WORDS: [&str; 6] = ["KITCHEN", "BOOKS", "OFFICE", "TOOLS", "PARTS", "DISHES"];

impl Scene {
    /// A random scene of `width` x `height` pixels; everything is drawn from `rng`.
    pub fn random(rng: &mut impl Rng, width: u32, height: u32) -> Scene {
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
            eye: 1.6 * rng.random_range(0.92..1.08),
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
        }
    }

    /// One YOLO label per carton, in [`Scene::cartons`] order: class and the bounding box of the
    /// whole solid, clipped to the image.
    pub fn labels(&self) -> Vec<Label> {
        let (w, h) = (self.width as f32, self.height as f32);
        self.cartons
            .iter()
            .map(|c| Label {
                class: c.class(),
                bbox: c.solid.bbox().clip(w, h).to_xywh_norm(w, h),
            })
            .collect()
    }

    /// The label line the gaze point falls in: the intended carton if its box contains the point,
    /// else the first box that does.
    pub fn gaze_box(&self) -> Option<usize> {
        let (w, h) = (self.width as f32, self.height as f32);
        let boxes: Vec<XyxyPx> = self
            .cartons
            .iter()
            .map(|c| c.solid.bbox().clip(w, h))
            .collect();
        let p = self.gaze.point;
        if let Some(i) = self.gaze.intended
            && boxes.get(i).is_some_and(|b| b.contains(p.x, p.y, 0.0))
        {
            return Some(i);
        }
        boxes.iter().position(|b| b.contains(p.x, p.y, 0.0))
    }

    /// Draw the scene; `rng` supplies sensor noise only.
    pub fn render(&self, rng: &mut impl Rng) -> image::RgbImage {
        super::paint::render(self, rng)
    }
}

fn random_backdrop(rng: &mut impl Rng, cam: &Camera, looking_down: bool) -> Backdrop {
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

fn random_rack(rng: &mut impl Rng, cam: &Camera, dist: f32) -> Rack {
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

fn random_lighting(rng: &mut impl Rng, w: f32) -> Lighting {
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

fn random_look(rng: &mut impl Rng, kind: BoxKind) -> Look {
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
fn random_close(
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

fn palm_centre(hand: &Hand) -> Pt {
    hand.wrist
        .add_scaled(Pt::from_angle(hand.direction), 0.5 * hand.width)
}

/// Hands placed so that their palms straddle the carton's outline.
fn grip_hands(
    rng: &mut impl Rng,
    cam: &Camera,
    solid: &Cuboid,
    grip: Grip,
    hw: f32,
    worker: Worker,
    index: usize,
) -> Vec<Hand> {
    let f = solid.front;
    let right = f[1].minus(f[0]).unit();
    let roll = right.y.atan2(right.x);
    let up = f[0].minus(f[3]).unit();
    let faces = solid.visible_faces();
    // A point on the outline's left or right edge at height t (0 = top, 1 = bottom).
    let side_point = |side: Side, t: f32| {
        let (front, back) = match side {
            Side::Left => (f[0].lerp(f[3], t), solid.back[0].lerp(solid.back[3], t)),
            Side::Right => (f[1].lerp(f[2], t), solid.back[1].lerp(solid.back[2], t)),
        };
        let face = if side == Side::Left {
            Face::Left
        } else {
            Face::Right
        };
        if faces.contains(&face) {
            front.lerp(back, 0.6)
        } else {
            front
        }
    };
    let place = |rng: &mut dyn rand::RngCore, side: Side, palm: Pt, direction: f32, curl: f32| {
        let d = Pt::from_angle(direction);
        let wrist = palm.add_scaled(d, -0.5 * hw);
        make_hand(
            rng,
            cam,
            side,
            HandRole::Holding(index),
            wrist,
            direction,
            hw,
            curl,
            worker,
        )
    };
    let side_grip = |rng: &mut dyn rand::RngCore, side: Side| -> (Pt, f32) {
        let t = rng.random_range(0.4..0.85);
        let inward = if side == Side::Left {
            right
        } else {
            Pt::new(-right.x, -right.y)
        };
        let palm = side_point(side, t).add_scaled(inward, rng.random_range(0.0..0.25) * hw);
        let tilt = rng.random_range(0.0..0.6);
        let direction = match side {
            Side::Left => roll - tilt,
            Side::Right => roll + std::f32::consts::PI + tilt,
        };
        (palm, direction)
    };
    let half_pi = std::f32::consts::FRAC_PI_2;
    match grip {
        Grip::BothSides => [Side::Left, Side::Right]
            .into_iter()
            .map(|side| {
                let (palm, dir) = side_grip(rng, side);
                let curl = rng.random_range(0.45..0.8);
                place(rng, side, palm, dir, curl)
            })
            .collect(),
        Grip::OneSide(side) => {
            let (palm, dir) = side_grip(rng, side);
            let curl = rng.random_range(0.45..0.8);
            vec![place(rng, side, palm, dir, curl)]
        }
        Grip::BothBottom => {
            let spots = [
                (Side::Left, rng.random_range(0.1..0.3)),
                (Side::Right, rng.random_range(0.7..0.9)),
            ];
            spots
                .into_iter()
                .map(|(side, u)| {
                    let palm = f[3]
                        .lerp(f[2], u)
                        .add_scaled(up, rng.random_range(0.05..0.3) * hw);
                    let dir = roll - half_pi + rng.random_range(-0.35..0.35);
                    let curl = rng.random_range(0.6..1.0);
                    place(rng, side, palm, dir, curl)
                })
                .collect()
        }
        Grip::TopEdge(side) => {
            let u = match side {
                Side::Left => rng.random_range(0.2..0.5),
                Side::Right => rng.random_range(0.5..0.8),
            };
            let palm = f[0]
                .lerp(f[1], u)
                .add_scaled(up, rng.random_range(-0.2..0.15) * hw);
            let dir = roll - half_pi + rng.random_range(-0.3..0.3);
            let curl = rng.random_range(0.5..0.9);
            vec![place(rng, side, palm, dir, curl)]
        }
    }
}

/// A hand with its arm running off the bottom of the frame; the wrist bends at most ~50 degrees
/// away from the forearm.
#[allow(clippy::too_many_arguments)]
fn make_hand(
    rng: &mut dyn rand::RngCore,
    cam: &Camera,
    side: Side,
    role: HandRole,
    wrist: Pt,
    direction: f32,
    hw: f32,
    curl: f32,
    worker: Worker,
) -> Hand {
    let sign = if side == Side::Left { -1.0 } else { 1.0 };
    let shoulder = Pt::new(
        wrist.x + sign * cam.width * rng.random_range(0.05..0.3),
        cam.height * rng.random_range(1.3..1.6),
    );
    let arm = wrist.minus(shoulder);
    let arm_angle = arm.y.atan2(arm.x);
    let mut bend = direction - arm_angle;
    while bend > std::f32::consts::PI {
        bend -= std::f32::consts::TAU;
    }
    while bend < -std::f32::consts::PI {
        bend += std::f32::consts::TAU;
    }
    let max_bend = 0.9;
    let direction = arm_angle + bend.clamp(-max_bend, max_bend);
    Hand {
        side,
        role,
        wrist,
        direction,
        width: hw,
        shoulder,
        curl,
        worker,
    }
}

fn visible_fraction(solid: &Cuboid, cam: &Camera) -> f32 {
    let b = solid.bbox();
    let area = b.area();
    if area <= 0.0 {
        0.0
    } else {
        b.clip(cam.width, cam.height).area() / area
    }
}

fn overlap_fraction(a: &XyxyPx, b: &XyxyPx) -> f32 {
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
fn placement_ok(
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

fn random_floor_carton(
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

fn random_shelf_carton(rng: &mut impl Rng, cam: &Camera, beam: &[Pt; 4], rack: &Rack) -> Carton {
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

fn random_bin(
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

/// Hands that hold nothing: reaching for a carton (stopping short of it) or idle at the bottom.
fn add_free_hands(
    rng: &mut impl Rng,
    cam: &Camera,
    worker: Worker,
    cartons: &[Carton],
    hands: &mut Vec<Hand>,
) {
    let wanted = match hands.len() {
        2 => 0,
        1 => usize::from(rng.random_bool(0.7)),
        _ => pick(rng, &[0, 0, 1, 1, 1, 2, 2, 2]),
    };
    let outlines: Vec<Vec<Pt>> = cartons.iter().map(|c| c.solid.silhouette()).collect();
    let clear = |hand: &Hand| outlines.iter().all(|o| !hand.touches(o, 0.015 * cam.width));
    let resting: Vec<usize> = (0..cartons.len())
        .filter(|&i| cartons[i].class() == CLASS_NOT_GRASPED)
        .collect();
    for _ in 0..wanted {
        let side = match hands.first().map(|h| h.side) {
            Some(Side::Left) => Side::Right,
            Some(Side::Right) => Side::Left,
            None => pick(rng, &[Side::Left, Side::Right]),
        };
        let hw = cam.focal * HAND_WIDTH_M / rng.random_range(0.5..0.75);
        let curl = rng.random_range(0.55..1.0);
        let reach_for = (!resting.is_empty() && rng.random_bool(0.7))
            .then(|| resting[rng.random_range(0..resting.len())]);
        let mut placed = None;
        if let Some(target) = reach_for {
            let b = cartons[target].solid.bbox();
            let goal = Pt::new(
                rng.random_range(b.x1 + 0.2 * b.width()..b.x2 - 0.2 * b.width() + 0.01),
                b.y2 - 0.1 * b.height(),
            );
            let shoulder = Pt::new(
                if side == Side::Left { 0.15 } else { 0.85 } * cam.width,
                1.4 * cam.height,
            );
            let d = goal.minus(shoulder).unit();
            let direction = d.y.atan2(d.x);
            let reach = (1.0 + 0.86 * curl) * hw;
            let mut gap = rng.random_range(0.3..1.2) * hw;
            for _ in 0..6 {
                let wrist = goal.add_scaled(d, -(reach + gap + 0.1 * b.height()));
                let hand = make_hand(
                    rng,
                    cam,
                    side,
                    HandRole::Reaching(target),
                    wrist,
                    direction,
                    hw,
                    curl,
                    worker,
                );
                let palm = palm_centre(&hand);
                if clear(&hand) && palm.y < cam.height && palm.x > 0.0 && palm.x < cam.width {
                    placed = Some(hand);
                    break;
                }
                gap += 0.35 * hw;
            }
        }
        if placed.is_none() {
            let x = cam.width
                * if side == Side::Left {
                    rng.random_range(0.08..0.38)
                } else {
                    rng.random_range(0.62..0.92)
                };
            let wrist = Pt::new(x, cam.height * rng.random_range(0.88..1.05));
            let direction = -std::f32::consts::FRAC_PI_2 + rng.random_range(-0.5..0.5);
            let hand = make_hand(
                rng,
                cam,
                side,
                HandRole::Idle,
                wrist,
                direction,
                hw,
                curl,
                worker,
            );
            if clear(&hand) {
                placed = Some(hand);
            }
        }
        if let Some(hand) = placed {
            hands.push(hand);
        }
    }
}

fn random_clutter(rng: &mut impl Rng, cam: &Camera, floor_top: f32) -> Vec<Clutter> {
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
fn random_gaze(rng: &mut impl Rng, cam: &Camera, cartons: &[Carton], hands: &[Hand]) -> Gaze {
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
