//! The scene model: what one egocentric frame contains. [`Scene::random`] (in `sampling.rs`)
//! places a pinhole camera at eye height, a floor (and sometimes a wall with a shelf rack),
//! clutter, a bin, cartons on the floor and shelf, at most one carton held in one or two hands,
//! other hands reaching or idle, lighting, and a gaze point. Hands are in `hands.rs`, colours in
//! `palette.rs`, rendering in `paint.rs`; labels come straight from the model, so they can never
//! disagree with the picture.

use serde::Serialize;

use super::geom::{Cuboid, Face, Pt, bounds};
use gazegate_dataset::{Label, XyxyPx};

pub use super::palette::Rgb;

pub use gazegate_dataset::{CLASS_GRASPED, CLASS_NOT_GRASPED};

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
    /// Knitted mittens (fingers in one pouch, thumb apart) rather than fingered hands: the hand
    /// model of the workshop test look.
    pub mittens: bool,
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
/// use gazegate_synth::{CLASS_GRASPED, Grasp, HandRole, Scene, image_rng};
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
    /// The workshop test look's floor and light, when the scene wears it.
    pub workshop: Option<super::workshop::Workshop>,
    /// Grime and cast shadows of [`super::randomize::Style::WideSurfaces`].
    pub surfaces: Option<super::surfaces::Surfaces>,
}

impl Scene {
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
}
