//! Plane geometry for scene building: points, convex polygons, the separating-axis overlap test
//! that keeps hands off boxes they do not hold, and the one-point-perspective cuboid.

use gazegate_dataset::{Label, XyxyPx};

/// A point in image pixels (x right, y down).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pt {
    /// Column.
    pub x: f32,
    /// Row.
    pub y: f32,
}

impl Pt {
    /// The point `(x, y)`.
    pub const fn new(x: f32, y: f32) -> Pt {
        Pt { x, y }
    }

    /// Unit vector at `angle` radians (0 = right, positive = clockwise on screen, since y is down).
    pub fn from_angle(angle: f32) -> Pt {
        Pt::new(angle.cos(), angle.sin())
    }

    /// `self + other * k`.
    pub fn add_scaled(self, other: Pt, k: f32) -> Pt {
        Pt::new(self.x + other.x * k, self.y + other.y * k)
    }

    /// Linear interpolation towards `other`.
    pub fn lerp(self, other: Pt, t: f32) -> Pt {
        Pt::new(
            self.x + (other.x - self.x) * t,
            self.y + (other.y - self.y) * t,
        )
    }

    /// The vector rotated a quarter turn (clockwise on screen).
    pub fn perp(self) -> Pt {
        Pt::new(-self.y, self.x)
    }

    /// Euclidean length.
    pub fn norm(self) -> f32 {
        self.x.hypot(self.y)
    }

    /// `self - other`.
    pub fn minus(self, other: Pt) -> Pt {
        Pt::new(self.x - other.x, self.y - other.y)
    }

    /// Unit vector in the same direction (the zero vector stays zero).
    pub fn unit(self) -> Pt {
        let n = self.norm();
        if n > 0.0 {
            Pt::new(self.x / n, self.y / n)
        } else {
            self
        }
    }

    fn dot(self, other: Pt) -> f32 {
        self.x * other.x + self.y * other.y
    }

    /// Rotated by `angle` radians about `centre`.
    pub fn rotate_about(self, centre: Pt, angle: f32) -> Pt {
        let (s, c) = angle.sin_cos();
        let d = self.minus(centre);
        Pt::new(centre.x + d.x * c - d.y * s, centre.y + d.x * s + d.y * c)
    }
}

/// Twice the signed area (positive = clockwise on screen, y down).
pub fn signed_area2(poly: &[Pt]) -> f32 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum()
}

/// Axis-aligned bounds of some points.
pub fn bounds(points: impl IntoIterator<Item = Pt>) -> XyxyPx {
    let mut b = XyxyPx {
        x1: f32::INFINITY,
        y1: f32::INFINITY,
        x2: f32::NEG_INFINITY,
        y2: f32::NEG_INFINITY,
    };
    for p in points {
        b.x1 = b.x1.min(p.x);
        b.y1 = b.y1.min(p.y);
        b.x2 = b.x2.max(p.x);
        b.y2 = b.y2.max(p.y);
    }
    b
}

/// A label of `class` for the box `b` (pixels, already clipped to a `width` x `height` frame), or
/// `None` when it keeps under 2 px a side: too little of the carton is left to label.
pub fn visible_label(class: usize, b: XyxyPx, width: f32, height: f32) -> Option<Label> {
    (b.width() >= 2.0 && b.height() >= 2.0).then(|| Label {
        class,
        bbox: b.to_xywh_norm(width, height),
    })
}

/// Whether two convex polygons overlap once `a` is grown by `margin` pixels (separating-axis
/// theorem: convex shapes are apart exactly when some edge normal separates their projections).
pub fn convex_overlap(a: &[Pt], b: &[Pt], margin: f32) -> bool {
    for poly in [a, b] {
        let n = poly.len();
        for i in 0..n {
            let axis = poly[(i + 1) % n].minus(poly[i]).perp().unit();
            if axis == Pt::new(0.0, 0.0) {
                continue;
            }
            let (amin, amax) = project(a, axis);
            let (bmin, bmax) = project(b, axis);
            if amax + margin < bmin || bmax + margin < amin {
                return false;
            }
        }
    }
    true
}

fn project(poly: &[Pt], axis: Pt) -> (f32, f32) {
    poly.iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            let d = p.dot(axis);
            (lo.min(d), hi.max(d))
        })
}

/// Convex hull (monotone chain), clockwise on screen.
pub fn convex_hull(points: &[Pt]) -> Vec<Pt> {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: Pt, a: Pt, b: Pt| (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    let mut hull: Vec<Pt> = Vec::with_capacity(pts.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Pt>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// An elongated convex shape from `a` to `b`: width `wa` at `a`, `wb` at `b`, with pointed-round
/// ends made of two extra vertices each (fingers, forearms, straps).
pub fn capsule(a: Pt, b: Pt, wa: f32, wb: f32) -> Vec<Pt> {
    let d = b.minus(a).unit();
    let n = d.perp();
    let (ha, hb) = (wa / 2.0, wb / 2.0);
    vec![
        a.add_scaled(n, ha * 0.6).add_scaled(d, -ha * 0.8),
        a.add_scaled(n, ha),
        b.add_scaled(n, hb),
        b.add_scaled(n, hb * 0.6).add_scaled(d, hb * 0.8),
        b.add_scaled(n, -hb * 0.6).add_scaled(d, hb * 0.8),
        b.add_scaled(n, -hb),
        a.add_scaled(n, -ha),
        a.add_scaled(n, -ha * 0.6).add_scaled(d, -ha * 0.8),
    ]
}

/// A regular polygon approximating an ellipse with semi-axes `rx`, `ry` rotated by `angle`.
pub fn ellipse(centre: Pt, rx: f32, ry: f32, angle: f32, sides: usize) -> Vec<Pt> {
    (0..sides)
        .map(|i| {
            let t = i as f32 / sides as f32 * std::f32::consts::TAU;
            Pt::new(centre.x + rx * t.cos(), centre.y + ry * t.sin()).rotate_about(centre, angle)
        })
        .collect()
}

/// One face of a cuboid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Face {
    /// Facing the camera (always visible).
    Front,
    /// The top.
    Top,
    /// The bottom (seen only from below).
    Bottom,
    /// The left side.
    Left,
    /// The right side.
    Right,
}

/// A box-shaped solid drawn in one-point perspective: its front face is parallel to the image
/// plane, its back face is the front face shrunk towards the vanishing point (the horizon centre),
/// as a pinhole camera sees an object whose faces are aligned with the camera axes. A small roll
/// about the front centre tilts the whole solid (a box held slightly askew).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Cuboid {
    /// Front corners: top-left, top-right, bottom-right, bottom-left.
    pub front: [Pt; 4],
    /// Back corners, in the same order.
    pub back: [Pt; 4],
}

impl Cuboid {
    /// A cuboid whose front face is `width` x `height` pixels centred at `centre`, rolled by
    /// `roll` radians; the back face is the front face scaled by `depth_scale` (= z / (z + depth)
    /// for a front face at distance z) towards `vanishing`.
    pub fn new(
        centre: Pt,
        width: f32,
        height: f32,
        roll: f32,
        vanishing: Pt,
        depth_scale: f32,
    ) -> Cuboid {
        let (hw, hh) = (width / 2.0, height / 2.0);
        let front = [
            Pt::new(centre.x - hw, centre.y - hh),
            Pt::new(centre.x + hw, centre.y - hh),
            Pt::new(centre.x + hw, centre.y + hh),
            Pt::new(centre.x - hw, centre.y + hh),
        ];
        let back = front.map(|p| vanishing.lerp(p, depth_scale));
        let rot = |p: Pt| p.rotate_about(centre, roll);
        Cuboid {
            front: front.map(rot),
            back: back.map(rot),
        }
    }

    /// All eight corners.
    pub fn corners(&self) -> impl Iterator<Item = Pt> + '_ {
        self.front.iter().chain(self.back.iter()).copied()
    }

    /// Bounds of the whole solid: the projection of a convex solid is the hull of its projected
    /// corners, so this is exactly the outline's bounding box.
    pub fn bbox(&self) -> XyxyPx {
        bounds(self.corners())
    }

    /// The outline (convex hull of the corners).
    pub fn silhouette(&self) -> Vec<Pt> {
        convex_hull(&self.corners().collect::<Vec<_>>())
    }

    /// The quad of one face, corners ordered so that face-local `(u, v)` = (0,0), (1,0), (1,1),
    /// (0,1); every visible face is then clockwise on screen, like the front face.
    pub fn face(&self, face: Face) -> [Pt; 4] {
        let (f, b) = (self.front, self.back);
        match face {
            Face::Front => f,
            Face::Top => [b[0], b[1], f[1], f[0]],
            Face::Right => [f[1], b[1], b[2], f[2]],
            Face::Bottom => [f[3], f[2], b[2], b[3]],
            Face::Left => [b[0], f[0], f[3], b[3]],
        }
    }

    /// The faces the camera sees, in painting order (sides first, front last). A side face is
    /// visible when its winding agrees with the front face's.
    pub fn visible_faces(&self) -> Vec<Face> {
        let front = signed_area2(&self.front);
        let mut faces: Vec<Face> = [Face::Top, Face::Bottom, Face::Left, Face::Right]
            .into_iter()
            .filter(|&face| signed_area2(&self.face(face)) * front.signum() > 0.5)
            .collect();
        faces.push(Face::Front);
        faces
    }
}

/// Bilinear map of face-local `(u, v)` in [0,1]^2 onto a quad.
pub fn quad_point(q: &[Pt; 4], u: f32, v: f32) -> Pt {
    let top = q[0].lerp(q[1], u);
    let bottom = q[3].lerp(q[2], u);
    top.lerp(bottom, v)
}

/// The sub-quad `[u0, u1] x [v0, v1]` of a face.
pub fn sub_quad(q: &[Pt; 4], u0: f32, v0: f32, u1: f32, v1: f32) -> [Pt; 4] {
    [
        quad_point(q, u0, v0),
        quad_point(q, u1, v0),
        quad_point(q, u1, v1),
        quad_point(q, u0, v1),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cuboid_below_and_left_of_the_vanishing_point_shows_its_top_and_right_faces() {
        let c = Cuboid::new(
            Pt::new(100.0, 300.0),
            80.0,
            60.0,
            0.0,
            Pt::new(320.0, 0.0),
            0.8,
        );
        assert_eq!(c.visible_faces(), vec![Face::Top, Face::Right, Face::Front]);
        let b = c.bbox();
        // Front: x 60..140, y 270..330. Back corners = vp + (front - vp) * 0.8, so the back top
        // edge is at y 270 * 0.8 = 216 and the back right edge at 320 + (140 - 320) * 0.8 = 176.
        assert_eq!((b.x1, b.y1, b.x2, b.y2), (60.0, 216.0, 176.0, 330.0));
    }

    #[test]
    fn overlapping_and_separated_squares_are_told_apart() {
        let sq = |x: f32| {
            vec![
                Pt::new(x, 0.0),
                Pt::new(x + 10.0, 0.0),
                Pt::new(x + 10.0, 10.0),
                Pt::new(x, 10.0),
            ]
        };
        assert!(convex_overlap(&sq(0.0), &sq(5.0), 0.0));
        assert!(!convex_overlap(&sq(0.0), &sq(12.0), 0.0));
        assert!(convex_overlap(&sq(0.0), &sq(12.0), 3.0));
    }

    #[test]
    fn the_hull_of_a_square_and_its_centre_is_the_square() {
        let pts = [
            Pt::new(0.0, 0.0),
            Pt::new(4.0, 0.0),
            Pt::new(2.0, 2.0),
            Pt::new(4.0, 4.0),
            Pt::new(0.0, 4.0),
        ];
        assert_eq!(convex_hull(&pts).len(), 4);
    }
}
