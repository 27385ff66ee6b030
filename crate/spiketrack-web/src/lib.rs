//! wasm-bindgen bindings of the spiketrack core: types and errors only, every computation is the
//! core's. A [`WebSession`] wraps the core's `Session` (the one per-frame loop): it takes model bytes,
//! RGBA frames (a canvas `ImageData`'s buffer), boxes, wakes and odometry, and returns the core's
//! per-frame record as a JS object (`serde-wasm-bindgen`, no hand-mirrored fields). Every failure is
//! a JS `Error` with the core's message; nothing on the per-frame path panics.
pub mod audio;

use serde::Serialize;
use spiketrack::control::PursuitConfig;
use spiketrack::model::SnnConfig;
use spiketrack::session::{FrameRecord, Session, SessionConfig};
use spiketrack::snn::Schedule;
use spiketrack::{BBox, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};
use wasm_bindgen::prelude::*;

#[wasm_bindgen]
extern "C" {
    /// `performance.now()`: milliseconds with sub-millisecond resolution, in a window, a worker and
    /// Node alike (`Date.now()` counts whole milliseconds, too coarse for per-stage times).
    #[wasm_bindgen(js_namespace = performance, js_name = now)]
    fn performance_now() -> f64;
}

fn js<E: std::fmt::Display>(e: E) -> JsError {
    JsError::new(&e.to_string())
}

/// The robot session for a page or a Node script: frames in (RGBA bytes), one record out per frame
/// (the core's [`FrameRecord`], as a plain JS object through `serde-wasm-bindgen`: `box`, `score`,
/// `phase`, `energy_j`, `ann_energy_j`, `macs`, `acs`, `membrane_updates`, `spikes`, `ms`, `cmd`,
/// `target`, `detections`, ...; see the core's docs), and beside it, for the page's charts, the
/// search pass's firing rates ([`WebSession::firing_rates`]) and the fusion views
/// ([`WebSession::motion_map`], [`WebSession::mask_map`]) as small typed arrays.
#[wasm_bindgen]
pub struct WebSession {
    inner: Session,
    /// The last frame's search pass: firing sites (layer names) and their spikes per neuron and
    /// step, in execution order (empty when that frame ran no search pass).
    sites: Vec<String>,
    rates: Vec<f32>,
}

/// The default model (`models/default.{json,safetensors}`), embedded at build time.
const DEFAULT_JSON: &str = include_str!("../../../models/default.json");
const DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");
/// The person detector (`models/detector/fastestdet.*`, see its MODEL_CARD.md), embedded.
const DETECTOR_JSON: &str = include_str!("../../../models/detector/fastestdet.json");
const DETECTOR_WEIGHTS: &[u8] = include_bytes!("../../../models/detector/fastestdet.safetensors");

fn frame(rgba: &[u8], width: u32, height: u32) -> Result<Frame<'_>, JsError> {
    Frame::new(rgba, width as usize, height as usize, PixelFormat::Rgba).map_err(js)
}

/// `ann`, `snn` or `snn:SCHEDULE` with `timesteps` (0 = the default) over `snn`'s T and schedule
/// (a tracker's or a detector's).
fn parse_mode(spec: &str, timesteps: u32, snn: &SnnConfig) -> Result<Mode, JsError> {
    let t = if timesteps == 0 {
        snn.timesteps
    } else {
        timesteps
    };
    let (kind, schedule) = match spec.split_once(':') {
        Some((k, s)) => (k, Schedule::parse(s).map_err(js)?),
        None => (spec, snn.schedule),
    };
    match kind {
        "ann" => Ok(Mode::Ann),
        "snn" => Ok(Mode::snn_on(t, schedule)),
        other => Err(JsError::new(&format!(
            "mode `{other}`: expected snn, snn:time_stepped, snn:layerwise or ann"
        ))),
    }
}

fn record(r: &FrameRecord) -> Result<JsValue, JsError> {
    r.serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(|e| JsError::new(&format!("cannot hand over the frame record: {e}")))
}

#[wasm_bindgen]
impl WebSession {
    /// A session from a model's JSON and safetensors bytes; `mode` is `"snn"`, `"snn:layerwise"`,
    /// `"snn:time_stepped"` or `"ann"`, `timesteps` 0 = the model's T.
    #[wasm_bindgen(constructor)]
    pub fn new(
        model_json: &str,
        weights: &[u8],
        mode: &str,
        timesteps: u32,
    ) -> Result<WebSession, JsError> {
        let cfg = ModelConfig::from_json(model_json).map_err(js)?;
        let mode = parse_mode(mode, timesteps, &cfg.snn)?;
        let model = SiamRpn::load(cfg, weights).map_err(js)?;
        let tracker = Tracker::new(model, mode).map_err(js)?;
        let mut inner = Session::new(tracker, SessionConfig::default()).map_err(js)?;
        inner.set_clock(std::sync::Arc::new(performance_now));
        Ok(WebSession {
            inner,
            sites: Vec::new(),
            rates: Vec::new(),
        })
    }

    /// A session over the embedded default model (see models/MODEL_CARD.md).
    pub fn default_model(mode: &str, timesteps: u32) -> Result<WebSession, JsError> {
        WebSession::new(DEFAULT_JSON, DEFAULT_WEIGHTS, mode, timesteps)
    }

    /// The model's name.
    #[wasm_bindgen(getter)]
    pub fn model_name(&self) -> String {
        self.inner.tracker().model().config.name.clone()
    }

    /// The mode, `"ann"` or `"snn"`.
    #[wasm_bindgen(getter)]
    pub fn mode(&self) -> String {
        match self.inner.tracker().mode() {
            Mode::Ann => "ann".into(),
            Mode::Snn { .. } => "snn".into(),
        }
    }

    /// SNN simulation length (0 in ANN mode).
    #[wasm_bindgen(getter)]
    pub fn timesteps(&self) -> u32 {
        match self.inner.tracker().mode() {
            Mode::Ann => 0,
            Mode::Snn { timesteps, .. } => timesteps,
        }
    }

    /// The SNN's schedule, `"time_stepped"` or `"layerwise"` (`""` in ANN mode): which schedule
    /// made every number this session reports.
    #[wasm_bindgen(getter)]
    pub fn schedule(&self) -> String {
        self.inner
            .tracker()
            .mode()
            .schedule()
            .map_or(String::new(), |s| s.name().to_string())
    }

    /// Whether the model has the fusion module and it is on.
    #[wasm_bindgen(getter)]
    pub fn fusion(&self) -> bool {
        self.inner.tracker().fusion_enabled()
    }

    /// The phase: `idle`, `listening`, `turning`, `detecting`, `initialising`, `tracking`,
    /// `holding` or `lost`.
    #[wasm_bindgen(getter)]
    pub fn phase(&self) -> String {
        self.inner.phase().name().to_string()
    }

    /// Switches fusion on or off (ablation); forgets the target.
    pub fn enable_fusion(&mut self, on: bool) -> Result<(), JsError> {
        self.inner.tracker_mut().set_fusion(on).map_err(js)
    }

    /// Camera and target settings of the velocity command.
    pub fn set_pursuit(
        &mut self,
        hfov_deg: f64,
        target_height_m: f64,
        stop_distance_m: f64,
    ) -> Result<(), JsError> {
        let p = PursuitConfig {
            hfov_deg,
            target_height_m,
            stop_distance_m,
            ..self.inner.config().pursuit.clone()
        };
        self.inner.set_pursuit(p).map_err(js)
    }

    /// The box `(x, y, w, h)` for the next frame: its template comes from the next frame, tracking
    /// starts on the one after.
    pub fn select(&mut self, x: f64, y: f64, w: f64, h: f64) -> Result<(), JsError> {
        self.inner.select(BBox::new(x, y, w, h)).map_err(js)
    }

    /// Waits for wakes from now on (drops any target).
    pub fn listen(&mut self) {
        self.inner.listen();
    }

    /// A sound to turn to, radians counter-clockwise from straight ahead (a wake from the audio
    /// worker); taken only while listening.
    pub fn wake(&mut self, bearing_rad: f64) -> Result<bool, JsError> {
        self.inner.wake(bearing_rad).map_err(js)
    }

    /// The latest odometry yaw, radians (NaN: none or stale).
    pub fn odometry(&mut self, yaw_rad: f64) {
        self.inner.odometry(Some(yaw_rad).filter(|y| y.is_finite()));
    }

    /// The turn command between frames, `{linear_x, angular_z}`, or `null` when not turning.
    pub fn tick(&mut self, t_s: f64) -> Result<JsValue, JsError> {
        match self.inner.tick(t_s) {
            Some(t) => t
                .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
                .map_err(|e| JsError::new(&e.to_string())),
            None => Ok(JsValue::NULL),
        }
    }

    /// Runs one frame at time `t_s` (seconds) and returns its record. An error (a frame of another
    /// size while tracking, a bad buffer) drops the target; the session stays usable.
    pub fn frame(
        &mut self,
        rgba: &[u8],
        width: u32,
        height: u32,
        t_s: f64,
    ) -> Result<JsValue, JsError> {
        self.sites.clear();
        self.rates.clear();
        let f = match frame(rgba, width, height) {
            Ok(f) => f,
            Err(e) => {
                // as the core does for its own errors: no target after a failed frame
                self.inner.reset();
                return Err(e);
            }
        };
        let r = self.inner.frame(&f, t_s).map_err(js)?;
        // a tracked frame's ops are its search pass (initialising and detecting frames have no
        // score); an ANN's layers count neurons too, that never spike
        if r.score.is_some() && r.mode == "snn" {
            for (name, rate) in r.ops.firing_rates().filter(|(_, r)| r.is_finite()) {
                self.sites.push(name.to_string());
                self.rates.push(rate as f32);
            }
        }
        record(&r)
    }

    /// The firing sites of the last frame's search pass, in execution order: the layer names of
    /// [`WebSession::firing_rates`] (empty after a frame without a search pass, and in ANN mode).
    pub fn firing_sites(&self) -> Vec<String> {
        self.sites.clone()
    }

    /// Spikes per neuron and step of each firing site of the last frame's search pass (a
    /// `Float32Array` in the order of [`WebSession::firing_sites`]; a non-finite rate is left out
    /// with its name).
    pub fn firing_rates(&self) -> Vec<f32> {
        self.rates.clone()
    }

    /// Adds the person detector for automatic selection (after a wake) and re-detection of a lost
    /// target: a detector's JSON and safetensors bytes, or the embedded FastestDet when both are
    /// empty; `mode` as for the tracker (`"ann"`, `"snn"`, `"snn:layerwise"`; by default the
    /// detector's T and schedule, `timesteps` 0 = its T).
    pub fn use_detector(
        &mut self,
        json: &str,
        weights: &[u8],
        mode: &str,
        timesteps: u32,
    ) -> Result<(), JsError> {
        let (json, weights) = if json.is_empty() && weights.is_empty() {
            (DETECTOR_JSON, DETECTOR_WEIGHTS)
        } else {
            (json, weights)
        };
        let cfg = spiketrack::detect::DetectorConfig::from_json(json).map_err(js)?;
        let m = parse_mode(mode, timesteps, &cfg.snn)?;
        let d = spiketrack::detect::Detector::load(cfg, weights, m).map_err(js)?;
        self.inner.set_detector(Box::new(d)).map_err(js)
    }

    /// Whether a detector is attached.
    #[wasm_bindgen(getter)]
    pub fn detector(&self) -> bool {
        self.inner.has_detector()
    }

    /// Forgets the target; the velocity command returns to zero.
    pub fn reset(&mut self) {
        self.inner.reset();
    }

    /// Back to idle: no target, not listening.
    pub fn stop(&mut self) {
        self.inner.stop();
    }

    /// The last whole-frame motion map, small, for the page: `cols x rows` bytes, row-major, 255
    /// where a cell saw ON activity, 128 where only OFF, 0 elsewhere (the core's
    /// `MotionMap::thumbnail`; `cols` and `rows` are clamped to the frame's size). Empty without a
    /// map (a model without fusion, or fusion off).
    pub fn motion_map(&self, cols: u32, rows: u32) -> Vec<u8> {
        self.inner
            .tracker()
            .views()
            .motion
            .as_ref()
            .map_or_else(Vec::new, |m| m.thumbnail(cols as usize, rows as usize).2)
    }

    /// The last search fusion mask `x_DVS` (`mask_size x mask_size` values in `(0, 2)`, row-major, a
    /// `Float32Array`), or an empty array. Floats, not grey bytes: a trained mask stays within a
    /// few thousandths of 1, which 8 bits at 127.5 per unit would show as one flat grey.
    pub fn mask_values(&self) -> Vec<f32> {
        self.inner
            .tracker()
            .views()
            .search_mask
            .as_ref()
            .map_or_else(Vec::new, |m| m.iter().copied().collect())
    }

    /// Side of the fusion mask (0 without fusion).
    #[wasm_bindgen(getter)]
    pub fn mask_size(&self) -> u32 {
        self.inner
            .tracker()
            .model()
            .fusion()
            .map_or(0, |f| f.size() as u32)
    }
}
