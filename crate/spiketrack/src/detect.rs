//! Detections (the detector itself lands with `model::fastestdet`).

use crate::energy::Energy;
use crate::frame::BBox;

/// One detected object.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Detection {
    /// Its box in frame pixels.
    pub bbox: BBox,
    /// Detection score in `[0, 1]`.
    pub score: f32,
    /// Class index into the detector's class names.
    pub class: usize,
}

/// The detections of one frame and what they cost.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detections {
    /// Above the detector's threshold, after NMS.
    pub detections: Vec<Detection>,
    /// Operation counts and joules of the detection pass.
    pub energy: Energy,
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
}
