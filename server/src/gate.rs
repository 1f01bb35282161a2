//! The gaze gate (SPEC section 5; the paper's "Vision-Based Assistance").
//!
//! Per frame t, with the gaze point (gx, gy) in frame pixels:
//!
//! ```text
//! chi+_t = 1  if (gx, gy) lies in some box of class Grasped      (box grown by margin_px)
//! chi-_t = 1  if (gx, gy) lies in some box of class Not-Grasped  (box grown by margin_px)
//! r_on   = (1 / N_on)  * sum of chi+ over the last N_on frames
//! r_off  = (1 / N_off) * sum of chi- over the last N_off frames
//! gate: off -> on when r_on >= rho_on;  on -> off when r_off >= rho_off;  starts off
//! ```
//!
//! Missing, NaN or out-of-frame gaze counts as chi+ = chi- = 0 and is reported in
//! [`GazeStatus`]. Three decisions the paper leaves open are made explicit here:
//! - [`BothClasses`]: a gaze inside boxes of both classes (one carton reported as both, which
//!   class-aware NMS keeps) gives one class, never both: by default the most confident box under
//!   the gaze decides. Otherwise chi+ and chi- are both 1 and the gate rises on r_on, then falls
//!   on r_off while the user only looks at the carton.
//! - Before a window has seen N frames the missing frames count as 0 (the mean always divides by
//!   N), so the gate never switches on from a single lucky frame at the start.
//! - [`WindowsAtEdge`]: by default both windows restart at an edge. Otherwise evidence from just
//!   before the edge undoes it: a user looks at a not-grasped box (chi- = 1), grasps it (chi+ = 1,
//!   the gate goes on) and r_off still holds the chi- of the frames before the grasp, so the gate
//!   would fall at the next frame. `Keep` gives the literal sliding means for comparison.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One detected box: the inference crate's type (corners in frame pixels, score, class index),
/// so the detector's answer reaches the gate unconverted. The gate needs no ONNX Runtime for it:
/// `gazegate-infer` loads the runtime only when a detector session is opened.
pub use gazegate_infer::{Detection, XyxyPx};

/// Whether `(x, y)` lies inside `d`'s box grown by `margin` pixels on every side (edges count as
/// inside).
pub fn contains(d: &Detection, x: f64, y: f64, margin: f64) -> bool {
    let b = &d.bbox;
    x >= f64::from(b.x1) - margin
        && x <= f64::from(b.x2) + margin
        && y >= f64::from(b.y1) - margin
        && y <= f64::from(b.y2) + margin
}

/// The gate's output: the binary signal 1_box of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateLevel {
    /// No box held.
    Off,
    /// A box held.
    On,
}

/// A change of level at a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Edge {
    /// Off -> on.
    Rising,
    /// On -> off.
    Falling,
}

/// How a gaze point is expressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeUnits {
    /// Fractions of the frame width / height, origin top-left (Tobii `gaze2d`).
    Normalized,
    /// Frame pixels, origin top-left (Pupil Labs `gaze x [px]`).
    Pixels,
}

/// A gaze point as it arrives (coordinates may be NaN: a missing sample).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GazePoint {
    /// Horizontal coordinate.
    pub x: f64,
    /// Vertical coordinate.
    pub y: f64,
    /// Units of `x` and `y`.
    pub units: GazeUnits,
}

impl GazePoint {
    /// A missing sample (Tobii's empty `data`, Pupil's `worn = 0` or blink).
    pub const MISSING: Self = Self {
        x: f64::NAN,
        y: f64::NAN,
        units: GazeUnits::Pixels,
    };

    /// A normalized point.
    pub fn normalized(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            units: GazeUnits::Normalized,
        }
    }

    /// A point in pixels.
    pub fn pixels(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            units: GazeUnits::Pixels,
        }
    }
}

/// What became of the gaze for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeStatus {
    /// A finite point inside the frame was used.
    Valid,
    /// No sample for this frame (none within the sync tolerance).
    Missing,
    /// NaN or infinite coordinates.
    Invalid,
    /// The point lies outside the frame.
    OutOfFrame,
}

/// The gaze of one frame, resolved to pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ResolvedGaze {
    /// A usable point in frame pixels.
    Valid {
        /// Horizontal pixel.
        x_px: f64,
        /// Vertical pixel.
        y_px: f64,
    },
    /// Unusable, and why (never [`GazeStatus::Valid`]).
    Unusable(GazeStatus),
}

impl ResolvedGaze {
    /// Resolve `gaze` (or its absence) against a `width` x `height` frame. The frame spans
    /// `[0, width] x [0, height]` pixels (`[0, 1]^2` normalized), edges included.
    pub fn resolve(gaze: Option<GazePoint>, width: u32, height: u32) -> Self {
        let Some(g) = gaze else {
            return Self::Unusable(GazeStatus::Missing);
        };
        if !(g.x.is_finite() && g.y.is_finite()) {
            return Self::Unusable(GazeStatus::Invalid);
        }
        let (w, h) = (f64::from(width), f64::from(height));
        let (x_px, y_px) = match g.units {
            GazeUnits::Normalized => (g.x * w, g.y * h),
            GazeUnits::Pixels => (g.x, g.y),
        };
        if (0.0..=w).contains(&x_px) && (0.0..=h).contains(&y_px) {
            Self::Valid { x_px, y_px }
        } else {
            Self::Unusable(GazeStatus::OutOfFrame)
        }
    }

    /// The status to report.
    pub fn status(&self) -> GazeStatus {
        match self {
            Self::Valid { .. } => GazeStatus::Valid,
            Self::Unusable(s) => *s,
        }
    }

    /// The point, if usable.
    pub fn point(&self) -> Option<(f64, f64)> {
        match *self {
            Self::Valid { x_px, y_px } => Some((x_px, y_px)),
            Self::Unusable(_) => None,
        }
    }
}

/// Which detector classes the gate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GateClasses {
    /// Class id of a grasped box (chi+).
    pub grasped: u32,
    /// Class id of a not-grasped box (chi-).
    pub not_grasped: u32,
}

impl Default for GateClasses {
    /// The order of `gazegate dataset synth` (`box-grasped`, `box-not-grasped`).
    fn default() -> Self {
        Self {
            grasped: 0,
            not_grasped: 1,
        }
    }
}

impl GateClasses {
    /// Find the two classes by name in a model's class list: a name containing "not" (as in
    /// `box-not-grasped`, `not_grasped`) is Not-Grasped, another containing "grasp" is Grasped.
    /// `None` when either is not found.
    pub fn from_names<S: AsRef<str>>(names: &[S]) -> Option<Self> {
        let lower: Vec<String> = names
            .iter()
            .map(|n| n.as_ref().to_ascii_lowercase())
            .collect();
        let not = lower
            .iter()
            .position(|n| n.contains("grasp") && n.contains("not"))?;
        let yes = lower
            .iter()
            .position(|n| n.contains("grasp") && !n.contains("not"))?;
        Some(Self {
            grasped: u32::try_from(yes).ok()?,
            not_grasped: u32::try_from(not).ok()?,
        })
    }
}

/// chi+ and chi- of one frame ([`hit_test`] never sets both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hits {
    /// Gaze in a Grasped box.
    pub chi_plus: bool,
    /// Gaze in a Not-Grasped box.
    pub chi_minus: bool,
}

impl Hits {
    /// No box under the gaze.
    pub const NONE: Self = Self {
        chi_plus: false,
        chi_minus: false,
    };
}

/// The rule for a gaze inside boxes of both classes (SPEC section 5: the gate states one, so
/// chi+ and chi- are never both 1).
///
/// TOML: `both_classes = "most_confident"` or `both_classes = { suppress_iou = 0.5 }`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BothClasses {
    /// The most confident box under the gaze decides the frame's class (the default).
    #[default]
    MostConfident,
    /// Class-agnostic suppression first: a box is dropped when a more confident box of the
    /// other class overlaps it by at least this IoU (anywhere in the frame, so a box the gaze
    /// only grazes is still outvoted by its twin); then the most confident box left under the
    /// gaze decides.
    SuppressIou(f32),
}

/// The two classes the gate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BoxClass {
    Grasped,
    NotGrasped,
}

/// The class a detection counts for, if the gate reads it at all.
fn class_of(d: &Detection, classes: GateClasses) -> Option<BoxClass> {
    match u32::try_from(d.class).ok()? {
        c if c == classes.grasped => Some(BoxClass::Grasped),
        c if c == classes.not_grasped => Some(BoxClass::NotGrasped),
        _ => None,
    }
}

/// Whether `a` outranks `b`: a higher score, and on a tie Not-Grasped, so that ambiguous
/// evidence never switches the box torque on.
fn outranks(a: (&Detection, BoxClass), b: (&Detection, BoxClass)) -> bool {
    a.0.score > b.0.score
        || (a.0.score == b.0.score && a.1 == BoxClass::NotGrasped && b.1 == BoxClass::Grasped)
}

/// The hit tests: `chi+` / `chi-` of a frame's detections under its gaze, at most one of them
/// (`config.both_classes` decides between the classes). Detections below
/// `config.min_confidence` and of other classes are ignored; unusable gaze gives no hit.
pub fn hit_test(detections: &[Detection], gaze: &ResolvedGaze, config: &GateConfig) -> Hits {
    let Some((x, y)) = gaze.point() else {
        return Hits::NONE;
    };
    let read: Vec<(&Detection, BoxClass)> = detections
        .iter()
        .filter(|d| d.score >= config.min_confidence)
        .filter_map(|d| Some((d, class_of(d, config.classes)?)))
        .collect();
    let suppressed = |a: (&Detection, BoxClass)| match config.both_classes {
        BothClasses::MostConfident => false,
        BothClasses::SuppressIou(t) => read.iter().any(|&b| {
            b.1 != a.1 && outranks(b, a) && gazegate_infer::iou(&a.0.bbox, &b.0.bbox) >= t
        }),
    };
    let decider = read
        .iter()
        .copied()
        .filter(|&(d, _)| contains(d, x, y, config.margin_px))
        .filter(|&a| !suppressed(a))
        .reduce(|best, a| if outranks(a, best) { a } else { best });
    match decider.map(|(_, class)| class) {
        Some(BoxClass::Grasped) => Hits {
            chi_plus: true,
            chi_minus: false,
        },
        Some(BoxClass::NotGrasped) => Hits {
            chi_plus: false,
            chi_minus: true,
        },
        None => Hits::NONE,
    }
}

/// A sliding mean of a binary signal over the last `n` frames (frames not yet seen count 0).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DwellWindow {
    ring: Vec<bool>,
    next: usize,
    ones: usize,
}

impl DwellWindow {
    /// A window of `n` frames, all 0.
    ///
    /// # Panics
    /// If `n` is 0 ([`GateConfig::validate`] rejects that first).
    pub fn new(n: usize) -> Self {
        assert!(n > 0, "a dwell window needs at least one frame");
        Self {
            ring: vec![false; n],
            next: 0,
            ones: 0,
        }
    }

    /// Push the next frame's value, dropping the oldest; returns the new mean.
    pub fn push(&mut self, hit: bool) -> f64 {
        let old = std::mem::replace(&mut self.ring[self.next], hit);
        self.ones = self.ones + usize::from(hit) - usize::from(old);
        self.next = (self.next + 1) % self.ring.len();
        self.mean()
    }

    /// The mean over the window.
    pub fn mean(&self) -> f64 {
        self.ones as f64 / self.ring.len() as f64
    }

    /// Forget everything (all frames 0).
    pub fn clear(&mut self) {
        self.ring.fill(false);
        self.ones = 0;
        self.next = 0;
    }

    /// Window length in frames.
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    /// Always false: a window has at least one frame.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// What happens to the windows at an edge (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowsAtEdge {
    /// Both windows restart from 0 at every edge.
    #[default]
    Restart,
    /// The windows slide on across edges (the literal means).
    Keep,
}

/// Per-session gate parameters.
///
/// The defaults are chosen for 25 fps scene video in the paper's style (a dwell of a few hundred
/// milliseconds, majority thresholds, a longer off-window so a glance away does not drop a held
/// box); the paper's own N / rho values are not restated in our SPEC, so change them per study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// N_on: frames in the on-window. Default 8 (0.32 s at 25 fps).
    pub n_on: usize,
    /// N_off: frames in the off-window. Default 12 (0.48 s at 25 fps).
    pub n_off: usize,
    /// rho_on: the gate goes on when r_on >= rho_on. Default 0.6.
    pub rho_on: f64,
    /// rho_off: the gate goes off when r_off >= rho_off. Default 0.6.
    pub rho_off: f64,
    /// Boxes are grown by this many pixels for tracker accuracy. Default 8: about 0.5 degrees on
    /// a Glasses 3 scene camera (9 px is its stated 0.6 degrees, 15-30 px its field accuracy).
    /// With 0 a gaze on the edge of a put-down carton that the detector boxes a little tight
    /// gives no chi- and the gate stays on (`bench gate`, docs/gate.md).
    pub margin_px: f64,
    /// Detections below this confidence are ignored. Default 0.25 (the detector's own
    /// confidence filter is usually at or above it).
    pub min_confidence: f32,
    /// Frame/gaze pairing tolerance in seconds. Default 0.020 (one 50 Hz gaze period).
    pub sync_tolerance_s: f64,
    /// The classes read.
    pub classes: GateClasses,
    /// Windows at an edge.
    pub windows_at_edge: WindowsAtEdge,
    /// A gaze inside boxes of both classes. Default: the most confident box decides.
    pub both_classes: BothClasses,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            n_on: 8,
            n_off: 12,
            rho_on: 0.6,
            rho_off: 0.6,
            margin_px: 8.0,
            min_confidence: 0.25,
            sync_tolerance_s: 0.020,
            classes: GateClasses::default(),
            windows_at_edge: WindowsAtEdge::Restart,
            both_classes: BothClasses::MostConfident,
        }
    }
}

impl GateConfig {
    /// Longest window accepted (10 s at 100 fps): bounds each session's memory.
    pub const MAX_WINDOW: usize = 1000;

    /// Check every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, message: String| Err(Error::Config { name, message });
        for (name, n) in [("n_on", self.n_on), ("n_off", self.n_off)] {
            if n == 0 || n > Self::MAX_WINDOW {
                return bad(
                    name,
                    format!("{n} frames: must be 1..={}", Self::MAX_WINDOW),
                );
            }
        }
        for (name, rho) in [("rho_on", self.rho_on), ("rho_off", self.rho_off)] {
            // rho = 0 would switch at every frame; rho > 1 never.
            if !(rho > 0.0 && rho <= 1.0) {
                return bad(name, format!("{rho}: must be in (0, 1]"));
            }
        }
        if !(self.margin_px.is_finite() && self.margin_px >= 0.0) {
            return bad(
                "margin_px",
                format!("{}: must be finite and >= 0", self.margin_px),
            );
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return bad(
                "min_confidence",
                format!("{}: must be in [0, 1]", self.min_confidence),
            );
        }
        if !(self.sync_tolerance_s.is_finite()
            && self.sync_tolerance_s >= 0.0
            && self.sync_tolerance_s <= 1.0)
        {
            return bad(
                "sync_tolerance_s",
                format!("{}: must be in [0, 1] s", self.sync_tolerance_s),
            );
        }
        if self.classes.grasped == self.classes.not_grasped {
            return bad(
                "classes",
                format!(
                    "grasped and not_grasped are both class {}",
                    self.classes.grasped
                ),
            );
        }
        if let BothClasses::SuppressIou(t) = self.both_classes {
            // IoU 0 would let any box of the other class, however far, suppress.
            if !(t > 0.0 && t <= 1.0) {
                return bad(
                    "both_classes",
                    format!("suppress_iou {t}: must be in (0, 1]"),
                );
            }
        }
        Ok(())
    }
}

/// The gate's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateStep {
    /// The frame's hits.
    pub hits: Hits,
    /// r_on after this frame.
    pub r_on: f64,
    /// r_off after this frame.
    pub r_off: f64,
    /// Level after this frame.
    pub level: GateLevel,
    /// Edge at this frame.
    pub edge: Option<Edge>,
}

/// One wearer's gate: two dwell windows and the level.
#[derive(Debug, Clone)]
pub struct Gate {
    config: GateConfig,
    on: DwellWindow,
    off: DwellWindow,
    level: GateLevel,
    frames: u64,
    rising: u64,
    falling: u64,
}

impl Gate {
    /// A gate, off, with empty windows.
    pub fn new(config: GateConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            on: DwellWindow::new(config.n_on),
            off: DwellWindow::new(config.n_off),
            config,
            level: GateLevel::Off,
            frames: 0,
            rising: 0,
            falling: 0,
        })
    }

    /// The parameters.
    pub fn config(&self) -> &GateConfig {
        &self.config
    }

    /// The current level.
    pub fn level(&self) -> GateLevel {
        self.level
    }

    /// Frames seen.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Rising and falling edges so far.
    pub fn edges(&self) -> (u64, u64) {
        (self.rising, self.falling)
    }

    /// Current (r_on, r_off).
    pub fn ratios(&self) -> (f64, f64) {
        (self.on.mean(), self.off.mean())
    }

    /// One frame: hit tests on `detections` under `gaze`, then [`Gate::step`].
    pub fn frame(&mut self, detections: &[Detection], gaze: &ResolvedGaze) -> GateStep {
        let hits = hit_test(detections, gaze, &self.config);
        self.step(hits)
    }

    /// One frame given its hits.
    pub fn step(&mut self, hits: Hits) -> GateStep {
        self.frames += 1;
        let mut r_on = self.on.push(hits.chi_plus);
        let mut r_off = self.off.push(hits.chi_minus);
        let edge = match self.level {
            GateLevel::Off if r_on >= self.config.rho_on => Some(Edge::Rising),
            GateLevel::On if r_off >= self.config.rho_off => Some(Edge::Falling),
            _ => None,
        };
        if let Some(edge) = edge {
            match edge {
                Edge::Rising => {
                    self.level = GateLevel::On;
                    self.rising += 1;
                }
                Edge::Falling => {
                    self.level = GateLevel::Off;
                    self.falling += 1;
                }
            }
            if self.config.windows_at_edge == WindowsAtEdge::Restart {
                // Report the ratios that caused the edge, then start afresh.
                self.on.clear();
                self.off.clear();
            }
        }
        if edge.is_none() {
            (r_on, r_off) = (self.on.mean(), self.off.mean());
        }
        GateStep {
            hits,
            r_on,
            r_off,
            level: self.level,
            edge,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRASPED: u32 = 0;
    const NOT_GRASPED: u32 = 1;

    fn det(class: u32, x1: f32, y1: f32, x2: f32, y2: f32) -> Detection {
        Detection {
            bbox: XyxyPx { x1, y1, x2, y2 },
            score: 0.9,
            class: class as usize,
        }
    }

    /// The default rule with this margin and confidence floor.
    fn reading(margin_px: f64, min_confidence: f32) -> GateConfig {
        GateConfig {
            margin_px,
            min_confidence,
            ..GateConfig::default()
        }
    }

    fn hits(p: bool, m: bool) -> Hits {
        Hits {
            chi_plus: p,
            chi_minus: m,
        }
    }

    fn gate(n_on: usize, n_off: usize, rho_on: f64, rho_off: f64) -> Gate {
        Gate::new(GateConfig {
            n_on,
            n_off,
            rho_on,
            rho_off,
            ..GateConfig::default()
        })
        .unwrap()
    }

    /// Feeds a sequence written as characters ('+' chi+, '-' chi-, '.' neither, 'b' both) and
    /// returns the frame indices of rising and falling edges.
    fn edges_of(g: &mut Gate, seq: &str) -> (Vec<usize>, Vec<usize>) {
        let (mut up, mut down) = (vec![], vec![]);
        for (i, c) in seq.chars().enumerate() {
            let h = match c {
                '+' => hits(true, false),
                '-' => hits(false, true),
                'b' => hits(true, true),
                _ => hits(false, false),
            };
            match g.step(h).edge {
                Some(Edge::Rising) => up.push(i),
                Some(Edge::Falling) => down.push(i),
                None => {}
            }
        }
        (up, down)
    }

    macro_rules! edge_case {
        ($name:ident, ($n_on:expr, $n_off:expr, $rho_on:expr, $rho_off:expr), $seq:expr, $up:expr, $down:expr) => {
            #[test]
            fn $name() {
                let mut g = gate($n_on, $n_off, $rho_on, $rho_off);
                let (up, down) = edges_of(&mut g, $seq);
                let (want_up, want_down): (Vec<usize>, Vec<usize>) = ($up, $down);
                assert_eq!(up, want_up, "rising edges of {}", $seq);
                assert_eq!(down, want_down, "falling edges of {}", $seq);
            }
        };
    }

    // Expected indices worked by hand: the on-window of N frames needs ceil(rho * N) hits.
    edge_case!(
        rises_at_the_third_hit_for_n3_rho1,
        (3, 3, 1.0, 1.0),
        "..+++..",
        vec![4],
        vec![]
    );
    edge_case!(
        rises_when_two_of_four_for_rho_half,
        (4, 4, 0.5, 0.5),
        "+.+...",
        vec![2],
        vec![]
    );
    edge_case!(
        a_single_frame_never_switches_a_longer_window,
        (5, 5, 0.6, 0.6),
        "+....+....",
        vec![],
        vec![]
    );
    edge_case!(
        falls_after_off_window_fills_since_the_rise,
        (2, 3, 1.0, 1.0),
        "++--+---",
        vec![1],
        vec![7]
    );
    edge_case!(
        asymmetric_windows_fall_sooner_than_they_rise,
        (6, 2, 1.0, 1.0),
        "++++++--",
        vec![5],
        vec![7]
    );
    edge_case!(
        chi_minus_while_off_does_nothing,
        (3, 3, 1.0, 1.0),
        "------",
        vec![],
        vec![]
    );
    edge_case!(
        chi_plus_while_on_does_not_fall,
        (2, 2, 1.0, 1.0),
        "++++++",
        vec![1],
        vec![]
    );
    edge_case!(
        rises_again_after_a_fall,
        (2, 2, 1.0, 1.0),
        "++--++",
        vec![1, 5],
        vec![3]
    );
    edge_case!(
        both_hits_raise_then_lower,
        (2, 2, 1.0, 1.0),
        "bbbb",
        vec![1],
        vec![3]
    );

    #[test]
    fn the_gate_starts_off_with_zero_ratios() {
        let g = gate(3, 4, 0.5, 0.5);
        assert_eq!(g.level(), GateLevel::Off);
        assert_eq!(g.ratios(), (0.0, 0.0));
    }

    #[test]
    fn hysteresis_stops_flicker_on_an_alternating_sequence() {
        // Gaze alternates between a grasped and a not-grasped box every frame: with rho = 0.6
        // over 5 frames neither mean reaches the threshold (at most 3/5 once both windows fill,
        // and the restart at an edge empties them), so after the first rise there is no flicker.
        let mut g = gate(5, 5, 0.8, 0.8);
        let seq: String = "+-".repeat(50);
        let (up, down) = edges_of(&mut g, &seq);
        assert!(up.is_empty() && down.is_empty(), "up {up:?} down {down:?}");
        // Versus a window of 1 frame, which follows every frame.
        let mut g1 = gate(1, 1, 1.0, 1.0);
        let (up, down) = edges_of(&mut g1, &seq);
        assert_eq!((up.len(), down.len()), (50, 50));
    }

    #[test]
    fn literal_windows_let_old_chi_minus_undo_a_rise_and_restart_does_not() {
        // Look at a not-grasped box for 10 frames, then grasp it (chi+ for 10 frames).
        let seq = format!("{}{}", "-".repeat(10), "+".repeat(10));
        let cfg = GateConfig {
            n_on: 3,
            n_off: 6,
            rho_on: 1.0,
            rho_off: 0.3,
            ..GateConfig::default()
        };
        let mut restart = Gate::new(cfg.clone()).unwrap();
        assert_eq!(edges_of(&mut restart, &seq), (vec![12], vec![]));
        let mut keep = Gate::new(GateConfig {
            windows_at_edge: WindowsAtEdge::Keep,
            ..cfg
        })
        .unwrap();
        // Rises at 12 (chi+ at 10-12). At 13 the off-window (frames 8-13) still holds the chi- of
        // frames 8 and 9 -> r_off = 2/6 >= 0.3 -> falls, then rises again at 14: the flicker the
        // restart prevents.
        assert_eq!(edges_of(&mut keep, &seq), (vec![12, 14], vec![13]));
    }

    #[test]
    fn the_edge_frame_reports_the_ratios_that_caused_it() {
        let mut g = gate(2, 2, 1.0, 1.0);
        g.step(hits(true, false));
        let s = g.step(hits(true, false));
        assert_eq!(s.edge, Some(Edge::Rising));
        assert_eq!(s.r_on, 1.0);
        assert_eq!(g.ratios(), (0.0, 0.0), "windows restarted after the edge");
        assert_eq!(g.edges(), (1, 0));
        assert_eq!(g.frames(), 2);
    }

    #[test]
    fn the_papers_four_panels() {
        // A 640x480 frame with a not-grasped box on the left and the same box, once grasped,
        // on the right; gaze goes (a) outside boxes, (b) on the not-grasped box, (c) on the
        // grasped box -> gate on, (d) the box is put down (not-grasped again) -> off.
        let mut g = Gate::new(GateConfig {
            n_on: 4,
            n_off: 4,
            rho_on: 0.75,
            rho_off: 0.75,
            ..GateConfig::default()
        })
        .unwrap();
        let resting = [det(NOT_GRASPED, 100.0, 200.0, 200.0, 300.0)];
        let held = [det(GRASPED, 100.0, 200.0, 200.0, 300.0)];
        let on_box = ResolvedGaze::resolve(Some(GazePoint::pixels(150.0, 250.0)), 640, 480);
        let away = ResolvedGaze::resolve(Some(GazePoint::normalized(0.9, 0.1)), 640, 480);
        let mut run = |dets: &[Detection], gaze: &ResolvedGaze, n: usize| {
            (0..n).map(|_| g.frame(dets, gaze)).collect::<Vec<_>>()
        };
        let a = run(&resting, &away, 5);
        assert!(
            a.iter()
                .all(|s| s.level == GateLevel::Off && !s.hits.chi_plus && !s.hits.chi_minus)
        );
        let b = run(&resting, &on_box, 5);
        assert!(
            b.iter()
                .all(|s| s.level == GateLevel::Off && s.hits.chi_minus)
        );
        let c = run(&held, &on_box, 5);
        // 3 of 4 chi+ reach rho_on = 0.75 at the third grasped frame.
        assert_eq!(c.iter().position(|s| s.edge == Some(Edge::Rising)), Some(2));
        assert_eq!(c.last().unwrap().level, GateLevel::On);
        let d = run(&resting, &on_box, 5);
        assert_eq!(
            d.iter().position(|s| s.edge == Some(Edge::Falling)),
            Some(2)
        );
        assert_eq!(d.last().unwrap().level, GateLevel::Off);
    }

    #[test]
    fn unusable_gaze_counts_zero_and_is_reported() {
        let dets = [det(GRASPED, 0.0, 0.0, 640.0, 480.0)];
        let cases = [
            (None, GazeStatus::Missing),
            (Some(GazePoint::MISSING), GazeStatus::Invalid),
            (
                Some(GazePoint::normalized(f64::NAN, 0.5)),
                GazeStatus::Invalid,
            ),
            (
                Some(GazePoint::pixels(f64::INFINITY, 1.0)),
                GazeStatus::Invalid,
            ),
            (
                Some(GazePoint::normalized(1.02, 0.5)),
                GazeStatus::OutOfFrame,
            ),
            (Some(GazePoint::pixels(-1.0, 10.0)), GazeStatus::OutOfFrame),
            (Some(GazePoint::pixels(10.0, 481.0)), GazeStatus::OutOfFrame),
        ];
        for (gaze, status) in cases {
            let r = ResolvedGaze::resolve(gaze, 640, 480);
            assert_eq!(r.status(), status, "{gaze:?}");
            let h = hit_test(&dets, &r, &reading(1000.0, 0.0));
            assert!(
                !h.chi_plus && !h.chi_minus,
                "{gaze:?} must not hit even a frame-sized box"
            );
        }
        let ok = ResolvedGaze::resolve(Some(GazePoint::normalized(0.5, 0.25)), 640, 480);
        assert_eq!(
            ok,
            ResolvedGaze::Valid {
                x_px: 320.0,
                y_px: 120.0
            }
        );
    }

    #[test]
    fn the_margin_grows_boxes_and_low_confidence_boxes_are_ignored() {
        let d = det(GRASPED, 100.0, 100.0, 200.0, 200.0);
        let just_outside = ResolvedGaze::resolve(Some(GazePoint::pixels(205.0, 150.0)), 640, 480);
        assert!(!hit_test(&[d], &just_outside, &reading(0.0, 0.0)).chi_plus);
        assert!(!hit_test(&[d], &just_outside, &reading(4.9, 0.0)).chi_plus);
        assert!(hit_test(&[d], &just_outside, &reading(5.0, 0.0)).chi_plus);
        let on_edge = ResolvedGaze::resolve(Some(GazePoint::pixels(200.0, 100.0)), 640, 480);
        assert!(
            hit_test(&[d], &on_edge, &reading(0.0, 0.0)).chi_plus,
            "edges are inside"
        );
        let weak = Detection { score: 0.2, ..d };
        let inside = ResolvedGaze::resolve(Some(GazePoint::pixels(150.0, 150.0)), 640, 480);
        assert!(!hit_test(&[weak], &inside, &reading(0.0, 0.25)).chi_plus);
        assert!(hit_test(&[weak], &inside, &reading(0.0, 0.2)).chi_plus);
        let other = Detection { class: 7, ..d };
        assert_eq!(
            hit_test(&[other], &inside, &reading(0.0, 0.0)),
            hits(false, false),
            "other classes are ignored"
        );
    }

    #[test]
    fn by_default_a_gaze_a_few_pixels_off_a_tight_box_still_reads_it() {
        // bench gate's gaze-leaves-held-out-2002: the put-down carton boxed a little tight, the
        // gaze on its edge; with no margin no chi- came and the gate stayed on.
        let put_down = det(NOT_GRASPED, 100.0, 100.0, 200.0, 200.0);
        let on_its_edge = pixel(207.0, 150.0);
        let default = GateConfig::default();
        assert_eq!(default.margin_px, 8.0);
        assert!(hit_test(&[put_down], &on_its_edge, &default).chi_minus);
        assert!(!hit_test(&[put_down], &on_its_edge, &reading(0.0, 0.25)).chi_minus);
        assert!(!hit_test(&[put_down], &pixel(209.0, 150.0), &default).chi_minus);
    }

    fn scored(class: u32, score: f32, x1: f32, y1: f32, x2: f32, y2: f32) -> Detection {
        Detection {
            score,
            ..det(class, x1, y1, x2, y2)
        }
    }

    fn pixel(x: f64, y: f64) -> ResolvedGaze {
        ResolvedGaze::resolve(Some(GazePoint::pixels(x, y)), 640, 480)
    }

    /// The reading without a rule: chi+ and chi- each from any box of its class.
    fn literal_hits(dets: &[Detection], gaze: &ResolvedGaze) -> Hits {
        let (x, y) = gaze.point().unwrap();
        let hit = |class: u32| {
            dets.iter()
                .any(|d| d.class == class as usize && contains(d, x, y, 0.0))
        };
        hits(hit(GRASPED), hit(NOT_GRASPED))
    }

    #[test]
    fn one_carton_reported_as_both_classes_does_not_flicker_before_the_grasp() {
        // The full demo's flicker: while the wearer eyes a resting carton, the detector reports it
        // as not-grasped and, overlapping, as grasped (class-aware NMS keeps one box per class),
        // and the gaze lies inside both. At the grasp the grasped box becomes the confident one.
        let eyed = [
            scored(NOT_GRASPED, 0.7, 100.0, 200.0, 200.0, 300.0),
            scored(GRASPED, 0.4, 104.0, 196.0, 206.0, 302.0),
        ];
        let held = [
            scored(NOT_GRASPED, 0.35, 100.0, 200.0, 200.0, 300.0),
            scored(GRASPED, 0.8, 104.0, 196.0, 206.0, 302.0),
        ];
        let gaze = pixel(150.0, 250.0);
        let frames: Vec<&[Detection]> = std::iter::repeat_n(&eyed[..], 20)
            .chain(std::iter::repeat_n(&held[..], 20))
            .collect();

        // Without a rule (default windows): chi+ and chi- are both 1, the gate rises on r_on and
        // falls on r_off before the grasp at frame 20.
        let mut literal = Gate::new(GateConfig::default()).unwrap();
        let seq: String = frames
            .iter()
            .map(|d| {
                if literal_hits(d, &gaze) == hits(true, true) {
                    'b'
                } else {
                    '?'
                }
            })
            .collect();
        assert!(seq.chars().all(|c| c == 'b'), "{seq}");
        let (up, down) = edges_of(&mut literal, &seq);
        assert!(
            up.contains(&4) && down.iter().any(|&i| i < 20),
            "the flicker: up {up:?} down {down:?}"
        );

        // With the rule: chi- while eyed, chi+ once held, one rising edge at the fifth held frame.
        let mut g = Gate::new(GateConfig::default()).unwrap();
        let steps: Vec<GateStep> = frames.iter().map(|d| g.frame(d, &gaze)).collect();
        assert!(
            steps[..20]
                .iter()
                .all(|s| s.hits == hits(false, true) && s.level == GateLevel::Off)
        );
        assert!(steps[20..].iter().all(|s| s.hits == hits(true, false)));
        let edges: Vec<(usize, Edge)> = steps
            .iter()
            .enumerate()
            .filter_map(|(i, s)| Some((i, s.edge?)))
            .collect();
        assert_eq!(edges, [(24, Edge::Rising)]);
    }

    #[test]
    fn the_most_confident_box_under_the_gaze_decides() {
        let most = reading(0.0, 0.25);
        let inside_both = pixel(150.0, 250.0);
        let pair = |g: f32, n: f32| {
            [
                scored(GRASPED, g, 100.0, 200.0, 200.0, 300.0),
                scored(NOT_GRASPED, n, 100.0, 200.0, 200.0, 300.0),
            ]
        };
        assert_eq!(
            hit_test(&pair(0.8, 0.5), &inside_both, &most),
            hits(true, false)
        );
        assert_eq!(
            hit_test(&pair(0.5, 0.8), &inside_both, &most),
            hits(false, true)
        );
        assert_eq!(
            hit_test(&pair(0.6, 0.6), &inside_both, &most),
            hits(false, true),
            "a tie never switches assistance on"
        );
        // A box below min_confidence is not read, so it neither decides nor outvotes.
        assert_eq!(
            hit_test(&pair(0.3, 0.2), &inside_both, &most),
            hits(true, false)
        );
        // Only boxes under the gaze count: a confident twin the gaze misses does not outvote.
        let twins = [
            scored(GRASPED, 0.4, 100.0, 200.0, 200.0, 300.0),
            scored(NOT_GRASPED, 0.9, 110.0, 200.0, 200.0, 300.0),
        ];
        assert_eq!(
            hit_test(&twins, &pixel(105.0, 250.0), &most),
            hits(true, false)
        );
        assert_eq!(
            hit_test(&twins, &pixel(150.0, 250.0), &most),
            hits(false, true)
        );
        // Boxes of one class only: the paper's reading.
        let two_grasped = [
            scored(GRASPED, 0.3, 0.0, 0.0, 300.0, 300.0),
            scored(GRASPED, 0.9, 100.0, 100.0, 200.0, 200.0),
        ];
        assert_eq!(
            hit_test(&two_grasped, &pixel(250.0, 250.0), &most),
            hits(true, false)
        );
    }

    #[test]
    fn suppression_drops_a_box_outvoted_by_an_overlapping_box_of_the_other_class() {
        // IoU of the twins: 9000 / 10000 = 0.9.
        let twins = [
            scored(GRASPED, 0.4, 100.0, 200.0, 200.0, 300.0),
            scored(NOT_GRASPED, 0.9, 110.0, 200.0, 200.0, 300.0),
        ];
        let grazed = pixel(105.0, 250.0);
        let suppress = |t: f32| GateConfig {
            both_classes: BothClasses::SuppressIou(t),
            ..reading(0.0, 0.25)
        };
        assert_eq!(
            hit_test(&twins, &grazed, &suppress(0.5)),
            Hits::NONE,
            "the grasped twin is suppressed"
        );
        assert_eq!(
            hit_test(&twins, &grazed, &suppress(0.95)),
            hits(true, false),
            "overlap below the IoU: kept"
        );
        assert_eq!(
            hit_test(&twins, &pixel(150.0, 250.0), &suppress(0.5)),
            hits(false, true)
        );
        // Suppression is across the two classes only: boxes of one class are NMS's business.
        let same = [
            scored(GRASPED, 0.4, 100.0, 200.0, 200.0, 300.0),
            scored(GRASPED, 0.9, 110.0, 200.0, 200.0, 300.0),
        ];
        assert_eq!(hit_test(&same, &grazed, &suppress(0.5)), hits(true, false));
        // Left apart by suppression (IoU below it), the most confident box under the gaze decides.
        let apart = [
            scored(GRASPED, 0.8, 100.0, 200.0, 200.0, 300.0),
            scored(NOT_GRASPED, 0.5, 150.0, 200.0, 250.0, 300.0),
        ];
        assert_eq!(
            hit_test(&apart, &pixel(175.0, 250.0), &suppress(0.5)),
            hits(true, false)
        );
    }

    #[test]
    fn the_rule_reads_from_toml_and_a_bad_iou_names_the_field() {
        let c: GateConfig = toml::from_str("both_classes = \"most_confident\"").unwrap();
        assert_eq!(c.both_classes, BothClasses::MostConfident);
        let c: GateConfig = toml::from_str("both_classes = { suppress_iou = 0.5 }").unwrap();
        assert_eq!(c.both_classes, BothClasses::SuppressIou(0.5));
        assert_eq!(
            GateConfig::default().both_classes,
            BothClasses::MostConfident
        );
        assert!(
            toml::from_str::<GateConfig>("both_classes = \"both\"")
                .unwrap_err()
                .to_string()
                .contains("both_classes")
        );
        for t in [0.0, -0.1, 1.5, f32::NAN] {
            let e = GateConfig {
                both_classes: BothClasses::SuppressIou(t),
                ..GateConfig::default()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("both_classes"), "{e}");
        }
    }

    proptest::proptest! {
        #[test]
        fn chi_plus_and_chi_minus_are_never_both_one(
            boxes in proptest::collection::vec((0u32..3, 0.0f32..1.0, 0.0f32..60.0, 0.0f32..60.0, 1.0f32..40.0, 1.0f32..40.0), 0..8),
            gx in 0.0f64..100.0,
            gy in 0.0f64..100.0,
            iou in 0.05f32..1.0,
            suppress in proptest::bool::ANY,
        ) {
            let dets: Vec<Detection> = boxes.iter().map(|&(c, s, x, y, w, h)| scored(c, s, x, y, x + w, y + h)).collect();
            let both_classes = if suppress { BothClasses::SuppressIou(iou) } else { BothClasses::MostConfident };
            let config = GateConfig { both_classes, ..reading(0.0, 0.25) };
            let gaze = pixel(gx, gy);
            let h = hit_test(&dets, &gaze, &config);
            proptest::prop_assert!(!(h.chi_plus && h.chi_minus), "{h:?} for {dets:?}");
            if !suppress {
                // Some read box under the gaze: exactly one class is reported.
                let any = dets.iter().any(|d| d.class < 2 && d.score >= 0.25 && contains(d, gx, gy, 0.0));
                proptest::prop_assert_eq!(h.chi_plus || h.chi_minus, any);
            }
        }
    }

    #[test]
    fn the_dwell_window_slides() {
        let mut w = DwellWindow::new(3);
        assert_eq!(w.push(true), 1.0 / 3.0);
        assert_eq!(w.push(true), 2.0 / 3.0);
        assert_eq!(w.push(false), 2.0 / 3.0);
        assert_eq!(w.push(false), 1.0 / 3.0, "the first hit left the window");
        assert_eq!(w.push(false), 0.0);
        w.push(true);
        w.clear();
        assert_eq!(w.mean(), 0.0);
        assert_eq!(w.len(), 3);
    }

    #[test]
    fn bad_configs_name_the_field() {
        let cases: [(GateConfig, &str); 8] = [
            (
                GateConfig {
                    n_on: 0,
                    ..GateConfig::default()
                },
                "n_on",
            ),
            (
                GateConfig {
                    n_off: 5000,
                    ..GateConfig::default()
                },
                "n_off",
            ),
            (
                GateConfig {
                    rho_on: 0.0,
                    ..GateConfig::default()
                },
                "rho_on",
            ),
            (
                GateConfig {
                    rho_off: f64::NAN,
                    ..GateConfig::default()
                },
                "rho_off",
            ),
            (
                GateConfig {
                    margin_px: -1.0,
                    ..GateConfig::default()
                },
                "margin_px",
            ),
            (
                GateConfig {
                    sync_tolerance_s: 2.0,
                    ..GateConfig::default()
                },
                "sync_tolerance_s",
            ),
            (
                GateConfig {
                    classes: GateClasses {
                        grasped: 1,
                        not_grasped: 1,
                    },
                    ..GateConfig::default()
                },
                "classes",
            ),
            (
                GateConfig {
                    both_classes: BothClasses::SuppressIou(0.0),
                    ..GateConfig::default()
                },
                "both_classes",
            ),
        ];
        for (cfg, field) in cases {
            let e = Gate::new(cfg).unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        assert!(GateConfig::default().validate().is_ok());
    }

    #[test]
    fn classes_are_found_by_name() {
        assert_eq!(
            GateClasses::from_names(&["box-grasped", "box-not-grasped"]),
            Some(GateClasses {
                grasped: 0,
                not_grasped: 1
            })
        );
        assert_eq!(
            GateClasses::from_names(&["Not_Grasped", "person", "Grasped"]),
            Some(GateClasses {
                grasped: 2,
                not_grasped: 0
            })
        );
        assert_eq!(GateClasses::from_names(&["cat", "dog"]), None);
    }
}
