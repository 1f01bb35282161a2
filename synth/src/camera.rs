//! The pinhole camera at eye height that sampling places things with.

use super::geom::Pt;

/// Hand width in metres (palm across the knuckles, about 8.5 cm for adults).
pub(crate) const HAND_WIDTH_M: f32 = 0.085;

pub(crate) struct Camera {
    /// Focal length in pixels.
    pub(crate) focal: f32,
    /// Eye height above the floor, metres.
    pub(crate) eye: f32,
    /// Horizon row.
    pub(crate) horizon: f32,
    pub(crate) vanishing: Pt,
    pub(crate) width: f32,
    pub(crate) height: f32,
}

impl Camera {
    /// Pixels per metre for something standing on the floor with its base at `row`.
    pub(crate) fn px_per_m_at(&self, row: f32) -> f32 {
        (row - self.horizon).max(1.0) / self.eye
    }

    /// Distance of a floor point seen at `row`.
    pub(crate) fn distance_at(&self, row: f32) -> f32 {
        self.focal * self.eye / (row - self.horizon).max(1.0)
    }

    pub(crate) fn min_side(&self) -> f32 {
        (0.03 * self.width.min(self.height)).max(4.0)
    }
}
