//! The one error type of the core.

use thiserror::Error;

/// Everything that can go wrong in the core; every bad input has its own variant.
#[allow(missing_docs)] // field names say it all; each variant is documented
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// A frame buffer whose length is not `width * height * channels`.
    #[error("frame buffer has {actual} bytes, expected {expected} ({width}x{height}x{channels})")]
    FrameSize {
        width: usize,
        height: usize,
        channels: usize,
        expected: usize,
        actual: usize,
    },
    /// A frame with zero width or height.
    #[error("frame has zero area ({width}x{height})")]
    EmptyFrame { width: usize, height: usize },
    /// A frame whose size differs from the frame the tracker was initialised on.
    #[error("frame is {width}x{height} but the tracker was initialised on {expected_width}x{expected_height}")]
    FrameChanged {
        width: usize,
        height: usize,
        expected_width: usize,
        expected_height: usize,
    },
    /// A box with zero, negative or non-finite width or height.
    #[error("box {0} has zero or negative area, or a non-finite coordinate")]
    EmptyBox(String),
    /// A box that does not overlap the frame at all.
    #[error("box {bbox} lies entirely outside the {width}x{height} frame")]
    BoxOutsideFrame {
        bbox: String,
        width: usize,
        height: usize,
    },
    /// A safetensors file that cannot be parsed (truncated, corrupt header, bad offsets).
    #[error("corrupt weights file: {0}")]
    CorruptWeights(String),
    /// A tensor the architecture needs that the weights file does not hold.
    #[error("weights file has no tensor `{0}`")]
    MissingTensor(String),
    /// A tensor with the wrong shape for the architecture.
    #[error("tensor `{name}` has shape {actual:?}, expected {expected:?}")]
    TensorShape {
        name: String,
        expected: Vec<usize>,
        actual: Vec<usize>,
    },
    /// A tensor of a dtype the loader does not read.
    #[error("tensor `{name}` has unsupported dtype {dtype}")]
    TensorDtype { name: String, dtype: String },
    /// NaN or infinity in a weight tensor.
    #[error("tensor `{name}` holds a non-finite value at index {index}")]
    NonFiniteWeight { name: String, index: usize },
    /// An SNN threshold (`snn.threshold.*`) that is zero or negative: IF neurons would fire at
    /// every step (or never) and rates would divide by it.
    #[error(
        "tensor `{name}` holds threshold {value} at index {index}; SNN thresholds must be > 0"
    )]
    BadThreshold {
        name: String,
        index: usize,
        value: f32,
    },
    /// A model configuration that cannot be parsed.
    #[error("invalid model config: {0}")]
    Config(String),
    /// An architecture or preset name the engine does not know.
    #[error("unknown architecture `{0}`")]
    UnknownArchitecture(String),
    /// SNN mode with zero timesteps.
    #[error("SNN mode needs at least one timestep (got T = 0)")]
    ZeroTimesteps,
    /// SNN mode on a model that has no thresholds for an activation site.
    #[error("no SNN threshold for activation `{0}`: calibrate the model or ship thresholds")]
    MissingThreshold(String),
    /// Two tensors whose shapes do not fit the operation applied to them.
    #[error("shape mismatch in {op}: {detail}")]
    Shape { op: &'static str, detail: String },
    /// `track` called before `init` (or after `reset`).
    #[error("tracker is not initialised: call init first")]
    NotInitialised,
    /// A line of a ground-truth or result file that cannot be read (`line` is 1-based).
    #[error("line {line}: {message}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// Trajectories and ground truth that do not fit together (lengths, empty sets).
    #[error("evaluation: {0}")]
    Eval(String),
    /// A count or size over the bound [`crate::limits`] sets for it, refused before anything is
    /// allocated for it.
    #[error("{what} = {value} exceeds the limit {limit}")]
    OverLimit {
        /// What was counted (`SNN timesteps`, `frame width`, ...).
        what: String,
        value: f64,
        limit: f64,
    },
    /// A value outside the range [`crate::limits`] sets for it (a frame rate, an angle): refused
    /// rather than clamped or wrapped.
    #[error("{what} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// What was given (`--fps`, `forward_deg`, ...).
        what: String,
        value: f64,
        min: f64,
        max: f64,
    },
    /// A frame too small to start tracking on ([`crate::limits::MIN_FRAME_SIDE`]).
    #[error("frame is {width}x{height}: the tracker needs at least {min}x{min} pixels")]
    FrameTooSmall {
        width: usize,
        height: usize,
        min: usize,
    },
    /// A NaN or infinite audio sample (`frame` counts sample frames from the start of the stream,
    /// 0-based): the block is refused whole, nothing of it is taken.
    #[error("audio sample frame {frame}, channel {channel} is {value}: samples must be finite")]
    NonFiniteSample {
        frame: u64,
        channel: usize,
        value: f32,
    },
    /// Image decoding failed (only with the `image` feature).
    #[error("cannot decode image: {0}")]
    Decode(String),
    /// Audio that cannot be read: a WAV header that is not one, a sample format the listener does
    /// not take, a block whose length is not a whole number of sample frames.
    #[error("audio: {0}")]
    Audio(String),
    /// Audio with another channel count than the microphone array has microphones.
    #[error("audio has {channels} channels but the array `{array}` has {mics} microphones")]
    ChannelMismatch {
        channels: usize,
        mics: usize,
        array: String,
    },
    /// A microphone array that cannot be used: an unknown preset, a malformed geometry file, fewer
    /// than two microphones, two microphones at the same place.
    #[error("microphone array: {0}")]
    MicArray(String),
}

/// The core's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
