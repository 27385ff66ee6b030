//! # spiketrack
//!
//! The core of a spike-based single-object tracker: pysot's SiamRPN whose ReLUs become
//! integrate-and-fire neurons by ANN-to-SNN conversion, with per-frame energy accounting.
//! Pure Rust: no I/O, no clock; frames are `&[u8]` plus a size, weights are safetensors bytes. With
//! the `threads` feature (native) the kernels split their outputs across a rayon pool ([`par`]), bit
//! for bit the one-thread result. Builds for the host, `wasm32-unknown-unknown` and `wasm32-wasip1`.
//!
//! Conventions (stated once, here and in docs/design.md):
//! * boxes are `[x, y, w, h]`, 0-based, top-left corner, pixels ([`BBox`]); centres follow pysot,
//!   `x + (w - 1) / 2`;
//! * networks see CHW float32 crops in **BGR** order, 0..255 ([`subwindow`]);
//! * IF neurons fire at `V >= V_thr` and reset by subtraction ([`snn::neuron`]);
//! * energy is `4.6 pJ x MACs + 0.9 pJ x ACs` by default ([`energy`]).
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
#![warn(missing_docs)]

pub mod anchors;
pub mod audio;
pub mod control;
pub mod decode;
pub mod detect;
pub mod energy;
pub mod error;
pub mod eval;
pub mod frame;
pub mod limits;
pub mod model;
pub mod motion;
pub mod nn;
pub mod par;
pub mod select;
pub mod session;
pub mod snn;
pub mod subwindow;
pub mod tracker;
pub mod yuv;

pub use detect::{Detection, Detections, Detector, DetectorConfig};
pub use energy::{Energy, EnergyModel, OpCounts};
pub use error::{Error, Result};
pub use frame::{BBox, Frame, PixelFormat};
pub use model::{ModelConfig, SiamRpn};
pub use session::{FrameRecord, Session, SessionConfig};
pub use snn::Mode;
pub use tracker::{Track, Tracker};
