//! wasm-bindgen bindings of the core's listener and turn phase for the page's audio worker: every
//! number is the core's (`spiketrack::audio`, `spiketrack::control::Turn`). Per block a typed
//! [`ListenUpdate`] comes back (no JSON per block); bad input is a JS `Error` with the core's message.
//! The logic sits in plain methods returning the core's `Result`, so host `cargo test` covers it; the
//! `#[wasm_bindgen]` methods only convert errors.
use spiketrack::audio::{Heard, ListenConfig, Listener, MicArray, PcmSpec};
use spiketrack::control::{Turn, TurnConfig, TurnStatus};
use wasm_bindgen::prelude::*;

fn js(e: spiketrack::Error) -> JsError {
    JsError::new(&e.to_string())
}

/// What the listener heard in one pushed block: the last analysis frame's level and direction, and
/// the wake if one was decided in it (`wake` true; its fields are NaN otherwise).
#[wasm_bindgen]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ListenUpdate {
    /// Analysis frames completed by this block.
    pub frames: u32,
    /// End of the last frame, seconds since the first sample.
    pub t_s: f64,
    /// Its speech-band level, dB re full scale (NaN with no frame).
    pub level_db: f32,
    /// The noise floor, dB.
    pub floor_db: f32,
    /// Any frame of the block voiced.
    pub voiced: bool,
    /// The last frame's direction, degrees counter-clockwise from the array's +x axis.
    pub azimuth_deg: f64,
    /// Its steered response at the peak.
    pub coherence: f32,
    /// A wake was decided in this block.
    pub wake: bool,
    /// The wake's azimuth, degrees.
    pub wake_azimuth_deg: f64,
    /// The bearing to turn by for it, degrees counter-clockwise (`azimuth - forward`).
    pub wake_bearing_deg: f64,
    /// Its confidence, `[0, 1]`.
    pub wake_confidence: f32,
    /// Its event's start, seconds.
    pub wake_start_s: f64,
    /// Its event's end, seconds.
    pub wake_end_s: f64,
}

impl ListenUpdate {
    fn empty() -> ListenUpdate {
        ListenUpdate {
            frames: 0,
            t_s: f64::NAN,
            level_db: f32::NAN,
            floor_db: f32::NAN,
            voiced: false,
            azimuth_deg: f64::NAN,
            coherence: f32::NAN,
            wake: false,
            wake_azimuth_deg: f64::NAN,
            wake_bearing_deg: f64::NAN,
            wake_confidence: f32::NAN,
            wake_start_s: f64::NAN,
            wake_end_s: f64::NAN,
        }
    }
}

/// The listener for a page or a Node script: interleaved `Float32Array` blocks in.
#[wasm_bindgen]
pub struct WebListener {
    inner: Listener,
}

impl WebListener {
    /// A listener for `array` (a preset name or geometry JSON) at `rate` Hz with `channels`.
    pub fn create(array: &str, rate: u32, channels: usize) -> spiketrack::Result<WebListener> {
        let a = MicArray::preset_or_json(array)?;
        let spec = PcmSpec { rate, channels };
        Ok(WebListener {
            inner: Listener::new(a, spec, ListenConfig::default())?,
        })
    }

    /// One block, folded into a [`ListenUpdate`].
    pub fn push_block(&mut self, interleaved: &[f32]) -> spiketrack::Result<ListenUpdate> {
        let mut u = ListenUpdate::empty();
        for h in self.inner.push_f32(interleaved)? {
            match h {
                Heard::Frame(f) => {
                    u.frames += 1;
                    u.t_s = f.t_s;
                    u.level_db = f.level_db;
                    u.floor_db = f.floor_db;
                    u.voiced |= f.voiced;
                    u.azimuth_deg = f.azimuth_deg;
                    u.coherence = f.coherence;
                }
                Heard::Piece(_) => {}
                Heard::Wake(w) => {
                    u.wake = true;
                    u.wake_azimuth_deg = w.azimuth_deg;
                    u.wake_bearing_deg = self.inner.array().bearing_deg(w.azimuth_deg);
                    u.wake_confidence = w.confidence;
                    u.wake_start_s = w.start_s;
                    u.wake_end_s = w.end_s;
                }
            }
        }
        Ok(u)
    }
}

#[wasm_bindgen]
impl WebListener {
    /// A listener for `array` (`stereo`, `respeaker4`, `respeaker6`, or geometry JSON
    /// `{"mics": [[x, y], ...], "forward_deg": 90}`) on a stream of `rate` Hz and `channels`.
    #[wasm_bindgen(constructor)]
    pub fn new(array: &str, rate: u32, channels: usize) -> Result<WebListener, JsError> {
        WebListener::create(array, rate, channels).map_err(js)
    }

    /// Takes interleaved samples (full scale 1), any whole number of frames.
    pub fn push(&mut self, interleaved: &[f32]) -> Result<ListenUpdate, JsError> {
        self.push_block(interleaved).map_err(js)
    }

    /// The array's name.
    #[wasm_bindgen(getter)]
    pub fn array_name(&self) -> String {
        self.inner.array().name.clone()
    }

    /// Its microphones (= channels).
    #[wasm_bindgen(getter)]
    pub fn channels(&self) -> usize {
        self.inner.spec().channels
    }

    /// The azimuth of straight ahead, degrees.
    #[wasm_bindgen(getter)]
    pub fn forward_deg(&self) -> f64 {
        self.inner.array().forward_deg
    }

    /// Whether the array is linear (it hears the front half-plane only).
    #[wasm_bindgen(getter)]
    pub fn linear(&self) -> bool {
        self.inner.array().linear_axis_deg().is_some()
    }
}

/// One update of a [`WebTurn`].
#[wasm_bindgen]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnUpdate {
    /// Turning rate to send, rad/s counter-clockwise (linear 0).
    pub angular_z: f64,
    /// Yaw still to go, radians (NaN without odometry).
    pub error_rad: f64,
    /// Facing the goal: stop and hand over.
    pub done: bool,
    /// Out of time: stop.
    pub timed_out: bool,
}

/// The turn-to-bearing phase for the page: odometry yaw in, a turning rate out.
#[wasm_bindgen]
pub struct WebTurn {
    inner: Turn,
}

impl WebTurn {
    /// A turn by `bearing_rad` from `yaw_rad`, at most `max_angular` rad/s (the gateway's limit).
    pub fn create(yaw_rad: f64, bearing_rad: f64, max_angular: f64) -> spiketrack::Result<WebTurn> {
        let cfg = TurnConfig {
            max_angular,
            ..TurnConfig::default()
        };
        Ok(WebTurn {
            inner: Turn::new(cfg, yaw_rad, bearing_rad)?,
        })
    }

    /// The next command; a NaN yaw means no odometry.
    pub fn step(&mut self, yaw_rad: f64, t_s: f64) -> TurnUpdate {
        let c = self
            .inner
            .update(Some(yaw_rad).filter(|y| y.is_finite()), t_s);
        TurnUpdate {
            angular_z: c.twist.angular_z,
            error_rad: c.error_rad,
            done: c.status == TurnStatus::Done,
            timed_out: c.status == TurnStatus::TimedOut,
        }
    }
}

#[wasm_bindgen]
impl WebTurn {
    /// A turn by `bearing_rad` (counter-clockwise) from the odometry's `yaw_rad`.
    #[wasm_bindgen(constructor)]
    pub fn new(yaw_rad: f64, bearing_rad: f64, max_angular: f64) -> Result<WebTurn, JsError> {
        WebTurn::create(yaw_rad, bearing_rad, max_angular).map_err(js)
    }

    /// The command at `t_s` seconds (any origin) from the odometry yaw (NaN: none).
    pub fn update(&mut self, yaw_rad: f64, t_s: f64) -> TurnUpdate {
        self.step(yaw_rad, t_s)
    }

    /// The goal yaw, radians.
    #[wasm_bindgen(getter)]
    pub fn goal_rad(&self) -> f64 {
        self.inner.goal()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stereo_stream_wakes_with_the_cores_numbers() {
        // a 1 kHz-band burst arriving at the left microphone 3 samples earlier (from the left side),
        // after a second of sensor noise (the listener does not wake before it has learnt the noise
        // field, about half a second: fail closed at start-up)
        let rate = 48000u32;
        let mut x = Vec::new();
        let mut seed = 1u64;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        let sig = |t: f64| -> f32 {
            if !(1.0..1.8).contains(&t) {
                return 0.0;
            }
            (0..20)
                .map(|k| {
                    (2.0 * std::f64::consts::PI * (400.0 + 150.0 * k as f64) * t + k as f64).sin()
                })
                .sum::<f64>() as f32
                * 0.02
        };
        for i in 0..(5 * rate / 2) as usize {
            let t = i as f64 / rate as f64;
            x.push(sig(t) + 0.002 * noise());
            x.push(sig(t - 3.0 / rate as f64) + 0.002 * noise());
        }
        let mut l = WebListener::create("stereo", rate, 2).unwrap();
        let mut wakes = Vec::new();
        for b in x.chunks(2 * 128) {
            let u = l.push_block(b).unwrap();
            if u.wake {
                wakes.push(u);
            }
        }
        assert_eq!(wakes.len(), 1);
        // 3 samples at 48 kHz over 0.1 m: cos(theta) = -343 * 3 / 48000 / 0.1, theta = 102 degrees
        let want = (-343.0 * 3.0 / 48000.0 / 0.1f64).acos().to_degrees();
        assert!((wakes[0].wake_azimuth_deg - want).abs() < 3.0, "{wakes:?}");
        assert!((wakes[0].wake_bearing_deg - (want - 90.0)).abs() < 3.0);
        assert!(WebListener::create("respeaker4", 48000, 2).is_err());
        assert!(WebListener::create("{\"mics\": [[0, 0]]}", 48000, 1).is_err());
        assert!(l.push_block(&[0.0; 3]).is_err());
    }

    #[test]
    fn the_turn_binding_reaches_the_goal() {
        let mut t = WebTurn::create(0.5, -1.0, 1.0).unwrap();
        let (mut yaw, mut time) = (0.5, 0.0);
        let mut u = t.step(yaw, time);
        while !u.done && time < 20.0 {
            yaw += u.angular_z * 0.05;
            time += 0.05;
            u = t.step(yaw, time);
        }
        assert!(u.done && (yaw + 0.5).abs() < 0.06, "{yaw}");
        let mut t = WebTurn::create(0.0, 1.0, 1.0).unwrap();
        assert_eq!(t.step(f64::NAN, 0.0).angular_z, 0.0);
        assert!(WebTurn::create(f64::NAN, 1.0, 1.0).is_err());
    }
}
