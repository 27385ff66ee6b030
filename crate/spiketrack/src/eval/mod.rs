//! Scoring trajectories as the benchmarks do: OTB one-pass evaluation ([`otb`]), VOT's supervised
//! experiment with accuracy, robustness and EAO ([`vot`]), the paper's robot accuracy ([`robot`]), VOT's raster overlap ([`region`]) and the
//! benchmarks' file formats ([`text`]). Pure functions over boxes and strings; the CLI runs the
//! tracker and does the file I/O.
pub mod otb;
pub mod region;
pub mod robot;
pub mod text;
pub mod vot;

pub use region::{vot_overlap, Region};
