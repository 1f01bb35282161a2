//! Box conventions. The type name says the convention, so a normalised centre box can never be
//! passed where a pixel corner box is expected.

use serde::{Deserialize, Serialize};

/// Centre x, centre y, width, height, each normalised to [0, 1] by the image size: the YOLO label
/// convention (`class cx cy w h`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct XywhNorm {
    /// Centre x / image width.
    pub cx: f32,
    /// Centre y / image height.
    pub cy: f32,
    /// Width / image width.
    pub w: f32,
    /// Height / image height.
    pub h: f32,
}

/// Left, top, right, bottom in pixels of some image (which one is the caller's business).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct XyxyPx {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
}

impl XywhNorm {
    /// Pixel corners in an image of `width` x `height`.
    pub fn to_xyxy_px(self, width: f32, height: f32) -> XyxyPx {
        XyxyPx {
            x1: (self.cx - self.w / 2.0) * width,
            y1: (self.cy - self.h / 2.0) * height,
            x2: (self.cx + self.w / 2.0) * width,
            y2: (self.cy + self.h / 2.0) * height,
        }
    }
}

impl XyxyPx {
    /// Normalised centre box in an image of `width` x `height`.
    pub fn to_xywh_norm(self, width: f32, height: f32) -> XywhNorm {
        XywhNorm {
            cx: (self.x1 + self.x2) / 2.0 / width,
            cy: (self.y1 + self.y2) / 2.0 / height,
            w: (self.x2 - self.x1) / width,
            h: (self.y2 - self.y1) / height,
        }
    }

    /// Width in pixels (never negative).
    pub fn width(&self) -> f32 {
        (self.x2 - self.x1).max(0.0)
    }

    /// Height in pixels (never negative).
    pub fn height(&self) -> f32 {
        (self.y2 - self.y1).max(0.0)
    }

    /// Area in square pixels.
    pub fn area(&self) -> f32 {
        self.width() * self.height()
    }

    /// The box clipped to `[0, width] x [0, height]`.
    pub fn clip(self, width: f32, height: f32) -> XyxyPx {
        XyxyPx {
            x1: self.x1.clamp(0.0, width),
            y1: self.y1.clamp(0.0, height),
            x2: self.x2.clamp(0.0, width),
            y2: self.y2.clamp(0.0, height),
        }
    }

    /// Whether the point lies inside the box grown by `margin` pixels on every side.
    pub fn contains(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= self.x1 - margin
            && x <= self.x2 + margin
            && y >= self.y1 - margin
            && y <= self.y2 + margin
    }
}

/// One labelled object: a class index into the dataset's `names` and its box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Label {
    /// Index into `names`.
    pub class: usize,
    /// Its box.
    pub bbox: XywhNorm,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_and_pixel_boxes_round_trip() {
        let b = XywhNorm {
            cx: 0.5,
            cy: 0.25,
            w: 0.2,
            h: 0.1,
        };
        let px = b.to_xyxy_px(640.0, 480.0);
        assert_eq!(
            px,
            XyxyPx {
                x1: 256.0,
                y1: 96.0,
                x2: 384.0,
                y2: 144.0
            }
        );
        let back = px.to_xywh_norm(640.0, 480.0);
        assert!((back.cx - b.cx).abs() < 1e-6 && (back.h - b.h).abs() < 1e-6);
    }

    #[test]
    fn clipping_keeps_boxes_inside_the_image() {
        let b = XyxyPx {
            x1: -5.0,
            y1: 10.0,
            x2: 700.0,
            y2: 20.0,
        }
        .clip(640.0, 480.0);
        assert_eq!(
            b,
            XyxyPx {
                x1: 0.0,
                y1: 10.0,
                x2: 640.0,
                y2: 20.0
            }
        );
    }
}
