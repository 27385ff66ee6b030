//! The spiking side: integrate-and-fire neurons, spike trains, spiking layers, ANN-to-SNN conversion
//! and the runner that executes a network in ANN or SNN mode.

mod burst;
pub mod calibrate;
mod charge;
pub mod clock;
pub mod convert;
mod depthwise;
mod events;
pub mod landing;
pub mod layer;
mod layerwise;
pub mod mode;
pub mod neuron;
mod pool;
mod population;
pub mod route;
pub mod run;
mod run_conv;
mod run_fire;
pub mod signal;
pub mod step;
pub mod synapse;
pub mod train;

pub use calibrate::{calibrate_bias, BiasReport, Probe, SiteMeans};
pub use clock::Schedule;
pub use convert::{Calibration, Corrections, Normalisation, Thresholds};
pub use neuron::{if_step, IfParams, NeuronModel, Reset};
pub use run::{Act, Current, Mode, Runner, Signal};
pub use synapse::{Layout, StepMap, StepSpikes};
pub use train::{OnOffPair, SpikeTrain};
