//! What the workshop test look (`looks`) puts in a scene for the painter to read: the
//! floor's material and the blinds' shadows. Plain data, below both the scene and the looks.

/// The floor's material in [`Workshop`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum FloorPattern {
    /// Square tiles with grout lines, every other tile a shade darker.
    Tiles {
        /// Tile side, metres.
        side_m: f32,
        /// Grout colour.
        grout: [u8; 3],
    },
    /// Wooden planks running away from the camera, with grain.
    Planks {
        /// Plank width, metres.
        width_m: f32,
    },
    /// Steel checker plate: rows of raised diagonal lugs.
    CheckerPlate {
        /// Lug spacing, metres.
        pitch_m: f32,
    },
}

/// Light through window blinds: parallel bands of shadow over the whole picture.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Blinds {
    /// Direction across the bands, radians.
    pub angle: f32,
    /// Band period, pixels.
    pub period_px: f32,
    /// Brightness in the shadows (the lit bands keep 1).
    pub shadow: f32,
}

/// Materials and light of [`TestLook::Workshop`], read by the painter.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Workshop {
    /// The floor's material.
    pub floor: FloorPattern,
    /// Blinds' shadows, in about two thirds of the frames.
    pub blinds: Option<Blinds>,
}
