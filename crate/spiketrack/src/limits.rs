//! Bounds on the counts and sizes an input may ask for: a model's JSON, a command line, a frame
//! header or an event stream. Each is checked before anything is allocated for it, so an absurd
//! value is an [`Error::OverLimit`] naming the value and the bound instead of an allocation abort
//! (native) or a `capacity overflow` panic (wasm32). The model config ([`crate::ModelConfig::validate`]),
//! the DVS emulator ([`crate::motion::DvsConfig::validate`]) and the CLI's flags and decoders all use
//! these same constants, so a flag and a model file are refused alike.
use crate::error::{Error, Result};

/// Most SNN timesteps `T` per frame. The SNN runs `T` steps per frame and keeps one current (and one
/// spike bit) per neuron and step for layers fed by spikes, so memory and time grow linearly in `T`
/// (the AlexNet test model: about 0.66 MB and 6 ms per step and frame). The default model ships
/// `T = 16` (QCFS, exact at `T = L`) and rate-coded conversions stop improving after a few hundred
/// steps; 1024 is 64x the default and the point past which no setting in this project gains anything.
pub const MAX_TIMESTEPS: u32 = 1024;

/// Most tower blocks (`num_convs`) in an anchor-free head: NanoTrack v2 has 4, the default model 6.
pub const MAX_TOWER_CONVS: usize = 64;

/// Most anchors per score-map position (`anchor.ratios` x `anchor.scales`; pysot: 5).
pub const MAX_ANCHORS: usize = 64;

/// Largest score map side `(instance - exemplar) / stride + 1 + base_size` (pysot: 17 to 25, the
/// default model 16); bounds the anchor and window tables built from it.
pub const MAX_SCORE_SIZE: usize = 512;

/// Largest frame side in pixels, for decoded images and Y4M streams alike.
pub const MAX_FRAME_SIDE: usize = 16384;

/// Most pixels in a frame (2^26, e.g. 8192x8192: 192 MiB as RGB), for images and Y4M alike.
pub const MAX_FRAME_PIXELS: usize = 1 << 26;

/// Highest leak and shot-noise rate of the DVS emulator, events per pixel per second. Real sensors
/// leak and fire noise at 0.01 to a few Hz (v2e's defaults are 0.1 Hz and below); 100 Hz is already
/// three noise events per pixel in every 30 fps frame.
pub const MAX_EVENT_RATE_HZ: f32 = 100.0;

/// Most events the DVS emulator hands out for one frame interval (2^22, 64 MiB as [`crate::motion::events::Event`]s):
/// ten times what a DAVIS346's 12 Mev/s readout delivers in a 30 fps frame. Past it,
/// [`crate::motion::DvsEmulator::step_events`] stops collecting and returns an error.
pub const MAX_EVENTS_PER_FRAME: usize = 1 << 22;

/// Most levels `L` of a model trained with QCFS activations (`snn.qcfs_levels`, `site_levels`)
/// or of burst neurons in one without (`snn.burst_levels`). The conversion is exact at `T = L` and
/// `T` stops at [`MAX_TIMESTEPS`], so a larger `L` could never be run at its exact point; shipped
/// models use 8 (the tracker) and 64 (the detector's burst neurons).
pub const MAX_QCFS_LEVELS: u32 = MAX_TIMESTEPS;

/// Most channels of any layer a model's JSON names (neck, head, tower widths, template cells):
/// four times ResNet-50's widest stage (2048).
pub const MAX_CHANNELS: usize = 8192;

/// Most residual blocks in one ResNet stage (`blocks`; ResNet-152 has 36).
pub const MAX_BLOCKS_PER_STAGE: usize = 64;

/// Smallest frame side the tracker starts on, pixels: the default backbone's stride (16). A frame
/// narrower than one score-map cell leaves the template and search crops almost all padding,
/// resampled up to 127 and 255 pixels, and the tracker would "track" that padding.
pub const MIN_FRAME_SIDE: usize = 16;

/// Slowest frame rate a video may give (frames per second): one frame every 10 s.
pub const MIN_FPS: f64 = 0.1;

/// Fastest frame rate a video may give (frames per second): past every camera's.
pub const MAX_FPS: f64 = 1000.0;

/// Largest angle an input may give, degrees, either sign: a bearing, a forward azimuth, a gate.
/// One full turn; anything beyond is a unit mistake (radians for degrees, or garbage), and wrapping
/// it would turn the robot somewhere arbitrary (`1e308` degrees wraps to -116).
pub const MAX_ANGLE_DEG: f64 = 360.0;

fn over(what: impl Into<String>, value: f64, limit: f64) -> Error {
    Error::OverLimit {
        what: what.into(),
        value,
        limit,
    }
}

/// Checks an SNN simulation length: `1 ..= MAX_TIMESTEPS`.
///
/// ```
/// use spiketrack::limits::{check_timesteps, MAX_TIMESTEPS};
/// assert!(check_timesteps(16).is_ok());
/// assert!(check_timesteps(0).is_err());
/// let e = check_timesteps(1_000_000_000).unwrap_err().to_string();
/// assert_eq!(e, "SNN timesteps = 1000000000 exceeds the limit 1024");
/// ```
pub fn check_timesteps(t: u32) -> Result<()> {
    if t == 0 {
        return Err(Error::ZeroTimesteps);
    }
    if t > MAX_TIMESTEPS {
        return Err(over("SNN timesteps", t as f64, MAX_TIMESTEPS as f64));
    }
    Ok(())
}

/// Checks a frame size against [`MAX_FRAME_SIDE`] and [`MAX_FRAME_PIXELS`] (zero sizes are left to
/// the frame's own checks).
///
/// ```
/// use spiketrack::limits::check_frame_size;
/// assert!(check_frame_size(640, 480).is_ok());
/// assert!(check_frame_size(20000, 20).is_err());
/// assert!(check_frame_size(16384, 16384).is_err());
/// ```
pub fn check_frame_size(width: usize, height: usize) -> Result<()> {
    if width > MAX_FRAME_SIDE {
        return Err(over("frame width", width as f64, MAX_FRAME_SIDE as f64));
    }
    if height > MAX_FRAME_SIDE {
        return Err(over("frame height", height as f64, MAX_FRAME_SIDE as f64));
    }
    let pixels = width.saturating_mul(height);
    if pixels > MAX_FRAME_PIXELS {
        return Err(over(
            format!("pixels of a {width}x{height} frame"),
            pixels as f64,
            MAX_FRAME_PIXELS as f64,
        ));
    }
    Ok(())
}

/// Checks an event rate (Hz, per pixel) named `what` against [`MAX_EVENT_RATE_HZ`] (the sign and
/// NaN are [`crate::motion::DvsConfig::validate`]'s).
pub fn check_event_rate(what: &str, hz: f32) -> Result<()> {
    if hz > MAX_EVENT_RATE_HZ {
        return Err(over(what, hz as f64, MAX_EVENT_RATE_HZ as f64));
    }
    Ok(())
}

/// Checks a count named `what` against `limit`.
pub fn check_count(what: &str, n: usize, limit: usize) -> Result<()> {
    if n > limit {
        return Err(over(what, n as f64, limit as f64));
    }
    Ok(())
}

fn out_of_range(what: &str, value: f64, min: f64, max: f64) -> Result<()> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(Error::OutOfRange {
            what: what.into(),
            value,
            min,
            max,
        })
    }
}

/// Checks a frame rate named `what`: finite and in [`MIN_FPS`] ..= [`MAX_FPS`].
///
/// ```
/// use spiketrack::limits::check_fps;
/// assert!(check_fps("--fps", 30.0).is_ok());
/// let e = check_fps("Y4M frame rate", 1e-5).unwrap_err().to_string();
/// assert_eq!(e, "Y4M frame rate = 0.00001 is outside [0.1, 1000]");
/// assert!(check_fps("--fps", f64::NAN).is_err());
/// ```
pub fn check_fps(what: &str, fps: f64) -> Result<()> {
    out_of_range(what, fps, MIN_FPS, MAX_FPS)
}

/// Checks an angle in degrees named `what`: finite and within `±`[`MAX_ANGLE_DEG`].
///
/// ```
/// use spiketrack::limits::check_angle_deg;
/// assert!(check_angle_deg("forward_deg", -90.0).is_ok());
/// assert!(check_angle_deg("forward_deg", 360.0).is_ok());
/// let e = check_angle_deg("forward_deg", 1e308).unwrap_err().to_string();
/// assert_eq!(e, format!("forward_deg = {} is outside [-360, 360]", 1e308));
/// assert!(check_angle_deg("forward_deg", f64::INFINITY).is_err());
/// ```
pub fn check_angle_deg(what: &str, deg: f64) -> Result<()> {
    out_of_range(what, deg, -MAX_ANGLE_DEG, MAX_ANGLE_DEG)
}

/// [`check_angle_deg`] for an angle in radians (within `±2π`, compared in radians, so any angle
/// [`check_angle_deg`] takes passes here once converted); the message gives degrees.
///
/// ```
/// use spiketrack::limits::check_angle_rad;
/// assert!(check_angle_rad("bearing", 1.0).is_ok());
/// assert!(check_angle_rad("bearing", 360f64.to_radians()).is_ok());
/// assert!(check_angle_rad("bearing", (-360f64).to_radians()).is_ok());
/// let e = check_angle_rad("bearing", 7.0).unwrap_err().to_string();
/// assert!(e.starts_with("bearing (degrees) = 401.07"), "{e}");
/// assert!(check_angle_rad("bearing", f64::NAN).is_err());
/// assert!(check_angle_rad("bearing", f64::NEG_INFINITY).is_err());
/// ```
pub fn check_angle_rad(what: &str, rad: f64) -> Result<()> {
    let max = MAX_ANGLE_DEG.to_radians();
    if (-max..=max).contains(&rad) {
        return Ok(());
    }
    Err(Error::OutOfRange {
        what: format!("{what} (degrees)"),
        value: rad.to_degrees(),
        min: -MAX_ANGLE_DEG,
        max: MAX_ANGLE_DEG,
    })
}

/// Checks that a frame is large enough to start tracking on: both sides at least [`MIN_FRAME_SIDE`].
///
/// ```
/// use spiketrack::limits::check_frame_min;
/// assert!(check_frame_min(16, 16).is_ok());
/// let e = check_frame_min(1, 1).unwrap_err().to_string();
/// assert_eq!(e, "frame is 1x1: the tracker needs at least 16x16 pixels");
/// ```
pub fn check_frame_min(width: usize, height: usize) -> Result<()> {
    if width < MIN_FRAME_SIDE || height < MIN_FRAME_SIDE {
        return Err(Error::FrameTooSmall {
            width,
            height,
            min: MIN_FRAME_SIDE,
        });
    }
    Ok(())
}
