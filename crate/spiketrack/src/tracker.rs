//! The tracker: pysot's `SiamRPNTracker.init` / `track` exactly, in ANN or SNN mode.
//!
//! init: `centre = (x + (w-1)/2, y + (h-1)/2)`, `w_z = w + 0.5 (w + h)`, `h_z = h + 0.5 (w + h)`,
//! `s_z = round(sqrt(w_z h_z))`; the template is the `s_z` crop resized to 127.
//! track: `s_z = sqrt(w_z h_z)`, `scale_z = 127 / s_z`, `s_x = s_z * 255 / 127`; the search crop is
//! `round(s_x)` resized to 255. Scores and boxes are decoded per anchor; then
//! `penalty = exp(-(r_c s_c - 1) k)` with `s_c = change(sz(w, h) / sz(w_t scale_z, h_t scale_z))`,
//! `r_c = change((w_t / h_t) / (w / h))`; `pscore = penalty score (1 - WI) + window WI`; best = argmax;
//! `lr = penalty score LR`; the size moves by `lr`, the centre jumps; the state is clipped to the frame
//! (centre in `[0, W] x [0, H]`, size in `[10, W] x [10, H]`). The returned score is the raw score.

use crate::anchors::{self, Anchor};
use crate::decode::{self, change, sz};
use crate::energy::{Energy, OpCounts};
use crate::error::{Error, Result};
use crate::frame::{BBox, Frame};
use crate::model::{SiamRpn, TemplateFeatures, TrackerConfig};
use crate::snn::Mode;
use crate::subwindow::{get_subwindow, pad_colour, round_half_even, Window};
use ndarray::Array3;

/// Milliseconds spent per stage, measured with the clock the caller supplied (zeros without one).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Cropping and resizing.
    pub crop_ms: f64,
    /// Backbone, neck and head (`backbone_ms + head_ms`).
    pub network_ms: f64,
    /// Search branch: backbone and neck.
    pub backbone_ms: f64,
    /// RPN head: cross-correlation and the cls/loc convolutions.
    pub head_ms: f64,
    /// Decoding, penalties, window, update.
    pub decode_ms: f64,
}

/// The result of one tracked frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Track {
    /// The box, `[x, y, w, h]` (0-based, top-left).
    pub bbox: BBox,
    /// Raw foreground probability of the chosen anchor.
    pub score: f32,
    /// Index of the chosen anchor (anchor-major).
    pub best_index: usize,
    /// Operation counts and joules of this frame's search pass.
    pub energy: Energy,
    /// Stage timings.
    pub timings: Timings,
}

#[derive(Debug, Clone)]
struct State {
    center: (f64, f64),
    size: (f64, f64),
    pad: [u8; 3],
    template: TemplateFeatures,
    width: usize,
    height: usize,
}

/// A source of milliseconds (the core has no clock: `std::time::Instant` panics on wasm32).
pub type Clock = Box<dyn Fn() -> f64 + Send + Sync>;

/// A single-object tracker over a [`SiamRpn`].
pub struct Tracker {
    model: SiamRpn,
    config: TrackerConfig,
    mode: Mode,
    anchors: Vec<Anchor>,
    window: Vec<f64>,
    n_anchors: usize,
    state: Option<State>,
    clock: Option<Clock>,
    calibrated_at_init: bool,
}

impl std::fmt::Debug for Tracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("mode", &self.mode)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Tracker {
    /// A tracker running `model` with hyper-parameters `config` in `mode`.
    pub fn new(model: SiamRpn, config: TrackerConfig, mode: Mode) -> Result<Self> {
        mode.validate()?;
        let mut mc = model.config.clone();
        mc.tracker = config.clone();
        mc.validate()?;
        let s = config.score_size();
        let anchors = anchors::generate(&config.anchor, s);
        let n_anchors = config.anchor.ratios.len() * config.anchor.scales.len();
        let window = anchors::cosine_window(s, n_anchors);
        Ok(Tracker {
            model,
            config,
            mode,
            anchors,
            window,
            n_anchors,
            state: None,
            clock: None,
            calibrated_at_init: false,
        })
    }

    /// A tracker with the hyper-parameters shipped in the model's config.
    pub fn with_model_config(model: SiamRpn, mode: Mode) -> Result<Self> {
        let c = model.config.tracker.clone();
        Tracker::new(model, c, mode)
    }

    /// Sets the clock used for [`Timings`] (milliseconds, any origin).
    pub fn set_clock(&mut self, clock: Clock) {
        self.clock = Some(clock);
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The model.
    pub fn model(&self) -> &SiamRpn {
        &self.model
    }

    /// Whether SNN thresholds were calibrated on the init frame (the model shipped none).
    pub fn calibrated_at_init(&self) -> bool {
        self.calibrated_at_init
    }

    /// Operations of the template pass of the current target.
    pub fn template_ops(&self) -> Option<&OpCounts> {
        self.state.as_ref().map(|s| &s.template.ops)
    }

    /// Forgets the target (the next call must be `init`).
    pub fn reset(&mut self) {
        self.state = None;
    }

    fn now(&self) -> f64 {
        self.clock.as_ref().map_or(0.0, |c| c())
    }

    fn crop_sizes(&self, size: (f64, f64)) -> (f64, f64) {
        let ctx = self.config.context_amount * (size.0 + size.1);
        let (w_z, h_z) = (size.0 + ctx, size.1 + ctx);
        let s_z = (w_z * h_z).sqrt();
        (
            s_z,
            s_z * self.config.instance_size as f64 / self.config.exemplar_size as f64,
        )
    }

    /// The template crop pysot takes for `bbox` (exposed for tests and tools).
    pub fn template_crop(&self, frame: &Frame<'_>, bbox: &BBox) -> Array3<f32> {
        let (s_z, _) = self.crop_sizes((bbox.w, bbox.h));
        let pad = pad_colour(frame.channel_mean_bgr());
        get_subwindow(
            frame,
            Window::new(bbox.center(), round_half_even(s_z)),
            self.config.exemplar_size,
            pad,
        )
    }

    /// The search crop the next `track` call will take from `frame` (exposed for tests and tools).
    pub fn search_crop(&self, frame: &Frame<'_>) -> Result<Array3<f32>> {
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        let (_, s_x) = self.crop_sizes(st.size);
        Ok(get_subwindow(
            frame,
            Window::new(st.center, round_half_even(s_x)),
            self.config.instance_size,
            st.pad,
        ))
    }

    /// Starts tracking the target in `bbox` on `frame`.
    pub fn init(&mut self, frame: &Frame<'_>, bbox: BBox) -> Result<()> {
        bbox.validate(frame.width(), frame.height())?;
        let center = bbox.center();
        let size = (bbox.w, bbox.h);
        let pad = pad_colour(frame.channel_mean_bgr());
        let (s_z, s_x) = self.crop_sizes(size);
        let z = get_subwindow(
            frame,
            Window::new(center, round_half_even(s_z)),
            self.config.exemplar_size,
            pad,
        );
        if matches!(self.mode, Mode::Snn { .. }) && self.model.thresholds.is_empty() {
            // No shipped thresholds: data-based normalisation on the init frame's own crops.
            let x = get_subwindow(
                frame,
                Window::new(center, round_half_even(s_x)),
                self.config.instance_size,
                pad,
            );
            let norm = self.model.config.snn.normalisation;
            self.model.thresholds = self.model.calibrate(&[(z.clone(), x)], norm)?;
            self.calibrated_at_init = true;
        }
        let template = self.model.template(&z, self.mode)?;
        self.state = Some(State {
            center,
            size,
            pad,
            template,
            width: frame.width(),
            height: frame.height(),
        });
        Ok(())
    }

    /// Tracks the target into `frame`.
    pub fn track(&mut self, frame: &Frame<'_>) -> Result<Track> {
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        if frame.width() != st.width || frame.height() != st.height {
            return Err(Error::FrameChanged {
                width: frame.width(),
                height: frame.height(),
                expected_width: st.width,
                expected_height: st.height,
            });
        }
        let t0 = self.now();
        let (s_z, s_x) = self.crop_sizes(st.size);
        let scale_z = self.config.exemplar_size as f64 / s_z;
        let x = get_subwindow(
            frame,
            Window::new(st.center, round_half_even(s_x)),
            self.config.instance_size,
            st.pad,
        );
        let t1 = self.now();
        let mut t_mid = t1;
        let out = self
            .model
            .track_with(&st.template, &x, self.mode, || t_mid = self.now())?;
        let t2 = self.now();
        let score = decode::scores(&out.cls, self.n_anchors)?;
        let pred = decode::boxes(&out.loc, &self.anchors, self.n_anchors)?;
        if score.len() != self.window.len() {
            return Err(Error::Shape {
                op: "track",
                detail: format!(
                    "score map of {} for a window of {}",
                    score.len(),
                    self.window.len()
                ),
            });
        }
        let target = sz(st.size.0 * scale_z, st.size.1 * scale_z);
        let ratio = st.size.0 / st.size.1;
        let (k, wi) = (self.config.penalty_k, self.config.window_influence);
        let mut best = (f64::NEG_INFINITY, 0usize, 0.0f64);
        for (i, (p, &s)) in pred.iter().zip(&score).enumerate() {
            let (w, h) = (p[2] as f64, p[3] as f64);
            let s_c = change(sz(w, h) / target);
            let r_c = change(ratio / (w / h));
            let penalty = (-(r_c * s_c - 1.0) * k).exp();
            let ps = penalty * s as f64 * (1.0 - wi) + self.window[i] * wi;
            if ps > best.0 {
                best = (ps, i, penalty);
            }
        }
        let (_, bi, penalty) = best;
        let p = pred[bi];
        let sc = score[bi];
        let bbox = [
            p[0] as f64 / scale_z,
            p[1] as f64 / scale_z,
            p[2] as f64 / scale_z,
            p[3] as f64 / scale_z,
        ];
        let lr = penalty * sc as f64 * self.config.lr;
        let (fw, fh) = (st.width as f64, st.height as f64);
        let mut cx = bbox[0] + st.center.0;
        let mut cy = bbox[1] + st.center.1;
        let mut width = st.size.0 * (1.0 - lr) + bbox[2] * lr;
        let mut height = st.size.1 * (1.0 - lr) + bbox[3] * lr;
        let finite = [cx, cy, width, height].iter().all(|v| v.is_finite());
        if !finite {
            // Degenerate network output (overflowing exp): keep the previous state.
            (cx, cy, width, height) = (st.center.0, st.center.1, st.size.0, st.size.1);
        }
        cx = cx.clamp(0.0, fw);
        cy = cy.clamp(0.0, fh);
        width = width.min(fw).max(10.0);
        height = height.min(fh).max(10.0);
        let energy = Energy::from_ops(out.ops, &self.config.energy);
        if let Some(st) = self.state.as_mut() {
            st.center = (cx, cy);
            st.size = (width, height);
        }
        let t3 = self.now();
        Ok(Track {
            bbox: BBox::new(cx - width / 2.0, cy - height / 2.0, width, height),
            score: if finite { sc } else { 0.0 },
            best_index: bi,
            energy,
            timings: Timings {
                crop_ms: t1 - t0,
                network_ms: t2 - t1,
                backbone_ms: t_mid - t1,
                head_ms: t2 - t_mid,
                decode_ms: t3 - t2,
            },
        })
    }
}
