//! wasm-bindgen bindings of the spiketrack core: types and errors only, every computation is the
//! core's. A [`WebTracker`] takes model bytes, RGBA frames (a canvas `ImageData`'s buffer) and boxes,
//! and returns a small typed [`TrackResult`] per frame: box, score, energy, op counts, stage times and
//! the pursuit controller's velocity command. Every failure is a JS `Error` with the core's message;
//! nothing on the per-frame path panics.
pub mod audio;

use spiketrack::control::{Pursuit, PursuitConfig};
use spiketrack::energy::OpCounts;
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

/// One tracked frame.
#[wasm_bindgen]
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackResult {
    /// Box left edge, pixels.
    pub x: f64,
    /// Box top edge, pixels.
    pub y: f64,
    /// Box width.
    pub w: f64,
    /// Box height.
    pub h: f64,
    /// Raw foreground probability of the chosen anchor.
    pub score: f32,
    /// Energy of this frame, joules.
    pub energy_j: f64,
    /// Energy the same network spends on this frame as an ANN (every operation a MAC), joules:
    /// `ann_energy_j / energy_j` is the SNN's saving (1 in ANN mode; below 1 where the SNN spends more).
    pub ann_energy_j: f64,
    /// Multiply-accumulates (as a JS number).
    pub macs: f64,
    /// Spike-driven accumulates.
    pub acs: f64,
    /// Membrane updates (one add per neuron per step of the time-stepped clock), counted in
    /// `energy_j` at the AC price.
    pub membrane_updates: f64,
    /// Spikes.
    pub spikes: f64,
    /// Crop time, ms.
    pub crop_ms: f64,
    /// Motion source time (Algorithm 1), ms.
    pub motion_ms: f64,
    /// Fusion module time, ms.
    pub fusion_ms: f64,
    /// Network time, ms.
    pub network_ms: f64,
    /// Decode time, ms.
    pub decode_ms: f64,
    /// Pursuit command: forward speed, m/s.
    pub linear_x: f64,
    /// Pursuit command: counter-clockwise turn rate, rad/s.
    pub angular_z: f64,
    /// Target bearing, rad, positive right (NaN without a usable target).
    pub bearing_rad: f64,
    /// Target distance, m (NaN without a usable target).
    pub distance_m: f64,
}

/// The tracker for a page or a Node script.
#[wasm_bindgen]
pub struct WebTracker {
    inner: Tracker,
    pursuit: Pursuit,
    /// Joules of the network's search pass in ANN mode (content-independent: dense op counts).
    ann_network_j: f64,
}

/// The default model (`models/default.{json,safetensors}`), embedded at build time.
const DEFAULT_JSON: &str = include_str!("../../../models/default.json");
const DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");

/// Joules of one ANN search pass of `model`: its dense op counts do not depend on the pixels, so
/// zero crops of the configured sizes give them exactly.
fn ann_network_joules(model: &SiamRpn) -> Result<f64, JsError> {
    let t = &model.config.tracker;
    let z = ndarray::Array3::<f32>::zeros((3, t.exemplar_size, t.exemplar_size));
    let x = ndarray::Array3::<f32>::zeros((3, t.instance_size, t.instance_size));
    let tz = model.template(&z, Mode::Ann).map_err(js)?;
    let out = model.track(&tz, &x, Mode::Ann).map_err(js)?;
    Ok(t.energy.joules(&out.ops))
}

fn frame(rgba: &[u8], width: u32, height: u32) -> Result<Frame<'_>, JsError> {
    Frame::new(rgba, width as usize, height as usize, PixelFormat::Rgba).map_err(js)
}

#[wasm_bindgen]
impl WebTracker {
    /// A tracker from a model's JSON and safetensors bytes; `mode` is `"snn"` or `"ann"`,
    /// `timesteps` 0 = the model's T.
    #[wasm_bindgen(constructor)]
    pub fn new(
        model_json: &str,
        weights: &[u8],
        mode: &str,
        timesteps: u32,
    ) -> Result<WebTracker, JsError> {
        let cfg = ModelConfig::from_json(model_json).map_err(js)?;
        let t = if timesteps == 0 {
            cfg.snn.timesteps
        } else {
            timesteps
        };
        let (kind, schedule) = match mode.split_once(':') {
            Some((k, s)) => (k, Schedule::parse(s).map_err(js)?),
            None => (mode, cfg.snn.schedule),
        };
        let mode = match kind {
            "ann" => Mode::Ann,
            "snn" => Mode::snn_on(t, schedule),
            other => {
                return Err(JsError::new(&format!(
                    "mode `{other}`: expected snn, snn:time_stepped, snn:layerwise or ann"
                )))
            }
        };
        let model = SiamRpn::load(cfg, weights).map_err(js)?;
        let ann_network_j = ann_network_joules(&model)?;
        let mut inner = Tracker::with_model_config(model, mode).map_err(js)?;
        inner.set_clock(Box::new(performance_now));
        Ok(WebTracker {
            inner,
            pursuit: Pursuit::new(PursuitConfig::default()).map_err(js)?,
            ann_network_j,
        })
    }

    /// A tracker over the embedded default model (see models/MODEL_CARD.md).
    pub fn default_model(mode: &str, timesteps: u32) -> Result<WebTracker, JsError> {
        WebTracker::new(DEFAULT_JSON, DEFAULT_WEIGHTS, mode, timesteps)
    }

    /// The model's name.
    #[wasm_bindgen(getter)]
    pub fn model_name(&self) -> String {
        self.inner.model().config.name.clone()
    }

    /// The mode, `"ann"` or `"snn"`.
    #[wasm_bindgen(getter)]
    pub fn mode(&self) -> String {
        match self.inner.mode() {
            Mode::Ann => "ann".into(),
            Mode::Snn { .. } => "snn".into(),
        }
    }

    /// SNN simulation length (0 in ANN mode).
    #[wasm_bindgen(getter)]
    pub fn timesteps(&self) -> u32 {
        match self.inner.mode() {
            Mode::Ann => 0,
            Mode::Snn { timesteps, .. } => timesteps,
        }
    }

    /// The SNN's schedule, `"time_stepped"` or `"layerwise"` (`""` in ANN mode): which schedule
    /// made every number this tracker reports.
    #[wasm_bindgen(getter)]
    pub fn schedule(&self) -> String {
        self.inner
            .mode()
            .schedule()
            .map_or(String::new(), |s| s.name().to_string())
    }

    /// Whether the model has the fusion module and it is on.
    #[wasm_bindgen(getter)]
    pub fn fusion(&self) -> bool {
        self.inner.fusion_enabled()
    }

    /// Switches fusion on or off (ablation); forgets the target.
    pub fn enable_fusion(&mut self, on: bool) -> Result<(), JsError> {
        self.inner.set_fusion(on).map_err(js)
    }

    /// Camera and target settings of the velocity command.
    pub fn set_pursuit(
        &mut self,
        hfov_deg: f64,
        target_height_m: f64,
        stop_distance_m: f64,
    ) -> Result<(), JsError> {
        self.pursuit = Pursuit::new(PursuitConfig {
            hfov_deg,
            target_height_m,
            stop_distance_m,
            ..PursuitConfig::default()
        })
        .map_err(js)?;
        Ok(())
    }

    /// Feeds a frame to the motion source without tracking (the frame before the selection).
    pub fn observe(&mut self, rgba: &[u8], width: u32, height: u32) -> Result<(), JsError> {
        self.inner.observe(&frame(rgba, width, height)?).map_err(js)
    }

    /// Starts tracking the box `(x, y, w, h)` on this frame.
    #[allow(clippy::too_many_arguments)]
    pub fn init(
        &mut self,
        rgba: &[u8],
        width: u32,
        height: u32,
        x: f64,
        y: f64,
        w: f64,
        h: f64,
    ) -> Result<(), JsError> {
        self.pursuit.stop();
        self.inner
            .init(&frame(rgba, width, height)?, BBox::new(x, y, w, h))
            .map_err(js)
    }

    /// Tracks the target into this frame.
    pub fn track(&mut self, rgba: &[u8], width: u32, height: u32) -> Result<TrackResult, JsError> {
        let t = self.inner.track(&frame(rgba, width, height)?).map_err(js)?;
        let c = self
            .pursuit
            .update(Some((&t.bbox, t.score)), width as usize, height as usize);
        // motion source and fusion run on analog pixels in both modes: their energy is shared
        let em = &self.inner.model().config.tracker.energy;
        let shared = OpCounts {
            layers: t
                .energy
                .ops
                .layers
                .iter()
                .filter(|l| l.name.starts_with("motion") || l.name.starts_with("fusion"))
                .cloned()
                .collect(),
        };
        let pre = em.joules(&shared);
        Ok(TrackResult {
            x: t.bbox.x,
            y: t.bbox.y,
            w: t.bbox.w,
            h: t.bbox.h,
            score: t.score,
            energy_j: t.energy.joules,
            ann_energy_j: pre + self.ann_network_j,
            macs: t.energy.macs as f64,
            acs: t.energy.acs as f64,
            membrane_updates: t.energy.membrane_updates as f64,
            spikes: t.energy.spikes as f64,
            crop_ms: t.timings.crop_ms,
            motion_ms: t.timings.motion_ms,
            fusion_ms: t.timings.fusion_ms,
            network_ms: t.timings.network_ms,
            decode_ms: t.timings.decode_ms,
            linear_x: c.twist.linear_x,
            angular_z: c.twist.angular_z,
            bearing_rad: c.target.map_or(f64::NAN, |g| g.bearing_rad),
            distance_m: c.target.map_or(f64::NAN, |g| g.distance_m),
        })
    }

    /// Forgets the target; the velocity command returns to zero.
    pub fn reset(&mut self) {
        self.inner.reset();
        self.pursuit.stop();
    }

    /// The last whole-frame motion map as RGBA bytes (ON white, OFF red), or an empty array.
    pub fn motion_rgba(&self) -> Vec<u8> {
        self.inner
            .views()
            .motion
            .as_ref()
            .map_or_else(Vec::new, |m| {
                m.to_rgb()
                    .chunks_exact(3)
                    .flat_map(|p| [p[0], p[1], p[2], 255])
                    .collect()
            })
    }

    /// The last search fusion mask as RGBA grey bytes (`size x size`), or an empty array.
    pub fn mask_rgba(&self) -> Vec<u8> {
        self.inner
            .views()
            .search_mask
            .as_ref()
            .map_or_else(Vec::new, |m| {
                spiketrack::fusion::mask_to_grey(m)
                    .into_iter()
                    .flat_map(|g| [g, g, g, 255])
                    .collect()
            })
    }

    /// Side of the fusion mask (0 without fusion).
    #[wasm_bindgen(getter)]
    pub fn mask_size(&self) -> u32 {
        self.inner.model().fusion().map_or(0, |f| f.size() as u32)
    }
}
