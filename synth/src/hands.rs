//! Hands: their outline parts, hands gripping a carton, and hands that hold nothing.

use rand::Rng;

use super::camera::{Camera, HAND_WIDTH_M};
use super::geom::{Cuboid, Face, Pt, capsule, convex_hull, convex_overlap};
use super::palette::{pick, shade};
use super::scene::*;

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
        let fingers: [(f32, f32, f32); 4] = [
            (0.35, 0.78, 0.25),
            (0.12, 0.88, 0.26),
            (-0.12, 0.82, 0.25),
            (-0.35, 0.64, 0.22),
        ];
        let finger_shapes = fingers
            .into_iter()
            .enumerate()
            .map(|(i, (across, len, w))| {
                let base = at(0.93, across * thumb_side);
                let splay = (i as f32 - 1.5) * -0.035 * thumb_side;
                let tip =
                    base.add_scaled(Pt::from_angle(self.direction + splay), len * hw * self.curl);
                capsule(base, tip, w * hw, w * hw * 0.85)
            });
        if self.worker.mittens {
            // One pouch round all four fingers, as long as the middle finger.
            let points: Vec<Pt> = finger_shapes.flatten().collect();
            parts.push(HandPart {
                kind: HandPartKind::Finger,
                shape: convex_hull(&points),
                colour: shade(hand_colour, 0.94),
            });
        } else {
            parts.extend(finger_shapes.map(|shape| HandPart {
                kind: HandPartKind::Finger,
                shape,
                colour: shade(hand_colour, 0.94),
            }));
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

pub(crate) fn palm_centre(hand: &Hand) -> Pt {
    hand.wrist
        .add_scaled(Pt::from_angle(hand.direction), 0.5 * hand.width)
}

/// Hands placed so that their palms straddle the carton's outline.
pub(crate) fn grip_hands(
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
pub(crate) fn make_hand(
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

/// Hands that hold nothing: reaching for a carton (stopping short of it) or idle at the bottom.
pub(crate) fn add_free_hands(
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
