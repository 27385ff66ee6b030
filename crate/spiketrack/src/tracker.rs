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
//!
//! With a fusion model ([`crate::model::fusion`]) every frame also goes through the motion source
//! ([`crate::motion`]); the motion map is cropped with the RGB crop's window (padded with 0), fused,
//! and `x_fea` goes to the backbone. Motion and fusion MACs are part of each frame's energy (and of the
//! template's). The robot flow of the paper: [`Tracker::observe`] the first frame, `init` on the
//! second (its template already sees motion), `track` from the third. `init` without an observed
//! frame gets an empty motion map (the OTB/VOT protocols initialise on the first frame).
//! [`Tracker::set_fusion`]`(false)` runs the same model on RGB only (ablation).
//!
//! Stages: load ([`Tracker::new`]) -> calibrate ([`Tracker::calibrate`]: SNN thresholds from the
//! init frame, for a model that ships none; a no-op otherwise) -> run (`init`, then `track`).
//! `init` in SNN mode without thresholds is an error, never a silent calibration.

use crate::anchors::{self, Anchor};
use crate::decode::{self, change, sz};
use crate::energy::{Energy, OpCounts};
use crate::error::{Error, Result};
use crate::frame::{BBox, Frame};
use crate::model::{Part, SiamRpn, TemplateFeatures, TrackerConfig};
use crate::motion::{Motion, MotionMap};
use crate::snn::Mode;
use crate::subwindow::{get_subwindow, get_subwindow_map, pad_colour, round_half_even, Window};
use ndarray::{Array2, Array3};

/// Milliseconds spent per stage, measured with the clock the caller supplied (zeros without one).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Cropping and resizing.
    pub crop_ms: f64,
    /// The motion source: Algorithm 1, the DVS emulator or the event stream (0 without fusion).
    pub motion_ms: f64,
    /// The fusion module: its mask from the motion crop and `x_fea` (0 without fusion).
    pub fusion_ms: f64,
    /// Backbone, neck and head (`backbone_ms + head_ms`).
    pub network_ms: f64,
    /// Search branch: backbone and neck.
    pub backbone_ms: f64,
    /// RPN head: cross-correlation and the cls/loc convolutions.
    pub head_ms: f64,
    /// Decoding, penalties, window, update.
    pub decode_ms: f64,
}

impl Timings {
    /// The whole frame: crop, motion, fusion, network and decode.
    pub fn total_ms(&self) -> f64 {
        self.crop_ms + self.motion_ms + self.fusion_ms + self.network_ms + self.decode_ms
    }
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

/// A network input: the (fused) crop, its fusion mask, the fusion's ops and time.
struct Crop {
    x: Array3<f32>,
    mask: Option<Array2<f32>>,
    ops: OpCounts,
    fusion_ms: f64,
}

/// A source of wall-clock milliseconds for stage times (the core has no clock:
/// `std::time::Instant` panics on wasm32; not the SNN's step clock, [`crate::snn::clock`]).
pub type TimeSource = Box<dyn Fn() -> f64 + Send + Sync>;

/// A single-object tracker over a [`SiamRpn`].
pub struct Tracker {
    model: SiamRpn,
    mode: Mode,
    anchors: Vec<Anchor>,
    window: Vec<f64>,
    n_anchors: usize,
    state: Option<State>,
    clock: Option<TimeSource>,
    calibrated_at_init: bool,
    /// The motion source while fusion runs (`None`: RGB only).
    motion: Option<Motion>,
    views: Views,
}

/// The last motion map and fusion masks, for people (see [`Tracker::views`]).
#[derive(Debug, Clone, Default)]
pub struct Views {
    /// The whole-frame motion map of the last frame seen.
    pub motion: Option<MotionMap>,
    /// The fusion mask `x_DVS` (`N x N`, values in `(0, 2)`) of the last search crop.
    pub search_mask: Option<Array2<f32>>,
    /// The fusion mask of the template.
    pub template_mask: Option<Array2<f32>>,
}

impl std::fmt::Debug for Tracker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tracker")
            .field("mode", &self.mode)
            .field("config", &self.model.config.tracker)
            .finish_non_exhaustive()
    }
}

impl Tracker {
    /// A tracker running `model` in `mode` with the hyper-parameters of the model's config
    /// (`model.config.tracker`: the one configuration; change it there before building a tracker).
    pub fn new(model: SiamRpn, mode: Mode) -> Result<Self> {
        mode.validate()?;
        model.config.validate()?;
        let config = &model.config.tracker;
        let s = config.score_size();
        let anchors = anchors::generate(&config.anchor, s);
        let n_anchors = model.config.architecture.head.anchor_num();
        let window = anchors::cosine_window(s, n_anchors);
        let motion = match model.fusion() {
            Some(_) => Some(Motion::new(
                &model.config.motion.clone().unwrap_or_default(),
            )?),
            None => None,
        };
        Ok(Tracker {
            model,
            mode,
            anchors,
            window,
            n_anchors,
            state: None,
            clock: None,
            calibrated_at_init: false,
            motion,
            views: Views::default(),
        })
    }

    /// The tracker's hyper-parameters (the model's `tracker` section).
    pub fn config(&self) -> &TrackerConfig {
        &self.model.config.tracker
    }

    /// The energy constants every joule of this tracker is priced with.
    pub fn energy_model(&self) -> &crate::energy::EnergyModel {
        &self.model.config.tracker.energy
    }

    /// Sets the clock used for [`Timings`] (milliseconds, any origin).
    pub fn set_clock(&mut self, clock: TimeSource) {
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

    /// Whether [`Tracker::calibrate`] must run before `init`: SNN mode on a model that ships no
    /// thresholds.
    pub fn needs_calibration(&self) -> bool {
        matches!(self.mode, Mode::Snn { .. }) && self.model.thresholds.is_empty()
    }

    /// The calibration stage: when [`Tracker::needs_calibration`], data-based normalisation (the
    /// model's `snn.normalisation`) on the template and search crops `init(frame, bbox)` takes, with
    /// fusion fused with the motion map `init` will see (stepped on a copy of the motion source, so
    /// the source itself does not move). Returns whether it calibrated; `Ok(false)` otherwise.
    pub fn calibrate(&mut self, frame: &Frame<'_>, bbox: BBox) -> Result<bool> {
        if !self.needs_calibration() {
            return Ok(false);
        }
        crate::limits::check_frame_min(frame.width(), frame.height())?;
        bbox.validate(frame.width(), frame.height())?;
        let map = match self.motion.clone() {
            Some(mut m) => Some(step_or_restart(&mut m, frame)?.0),
            None => None,
        };
        self.calibrate_inner(frame, bbox, map.as_ref())?;
        Ok(true)
    }

    /// [`Tracker::calibrate`] for [`Tracker::init_with_motion`] (the motion map from outside).
    pub fn calibrate_with_motion(
        &mut self,
        frame: &Frame<'_>,
        bbox: BBox,
        map: &MotionMap,
    ) -> Result<bool> {
        if !self.needs_calibration() {
            return Ok(false);
        }
        crate::limits::check_frame_min(frame.width(), frame.height())?;
        bbox.validate(frame.width(), frame.height())?;
        self.check_external(frame, map)?;
        self.calibrate_inner(frame, bbox, Some(map))?;
        Ok(true)
    }

    fn calibrate_inner(
        &mut self,
        frame: &Frame<'_>,
        bbox: BBox,
        map: Option<&MotionMap>,
    ) -> Result<()> {
        let center = bbox.center();
        let pad = pad_colour(frame.channel_mean_bgr());
        let (s_z, s_x) = self.crop_sizes((bbox.w, bbox.h));
        let t = &self.model.config.tracker;
        let (exemplar, instance) = (t.exemplar_size, t.instance_size);
        let zwin = Window::new(center, round_half_even(s_z));
        let z = self.crop(frame, map, zwin, exemplar, pad)?.x;
        let xwin = Window::new(center, round_half_even(s_x));
        let x = self.crop(frame, map, xwin, instance, pad)?.x;
        let norm = self.model.config.snn.normalisation;
        self.model.thresholds = self.model.calibrate(&[(z, x)], norm)?;
        self.calibrated_at_init = true;
        Ok(())
    }

    /// `init`'s refusal to run an SNN without thresholds (the caller skipped the calibration stage).
    fn check_calibrated(&self) -> Result<()> {
        if self.needs_calibration() {
            return Err(Error::MissingThreshold(
                "(all sites: the model ships none; run Tracker::calibrate on the init frame first)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Operations of the template pass of the current target.
    pub fn template_ops(&self) -> Option<&OpCounts> {
        self.state.as_ref().map(|s| &s.template.ops)
    }

    /// Forgets the target (the next call must be `init`); the motion source keeps its last frame.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Whether frames go through motion and fusion.
    pub fn fusion_enabled(&self) -> bool {
        self.motion.is_some()
    }

    /// Switches fusion on (the model must have a fusion module) or off (RGB only, for ablation).
    /// Forgets the target and the motion state: the template depends on the setting.
    pub fn set_fusion(&mut self, on: bool) -> Result<()> {
        if on && self.model.fusion().is_none() {
            return Err(Error::Config(format!(
                "model `{}` has no fusion module",
                self.model.config.name
            )));
        }
        self.state = None;
        self.views = Views::default();
        self.motion = if on {
            Some(Motion::new(
                &self.model.config.motion.clone().unwrap_or_default(),
            )?)
        } else {
            None
        };
        Ok(())
    }

    /// The last motion map and fusion masks.
    pub fn views(&self) -> &Views {
        &self.views
    }

    /// Feeds `frame` to the motion source without tracking (frames before `init`, frames the VOT
    /// protocol skips) and returns the motion source's operations. Does nothing without fusion.
    pub fn observe(&mut self, frame: &Frame<'_>) -> Result<OpCounts> {
        match self.motion.as_mut() {
            Some(m) => {
                let (map, ops) = step_or_restart(m, frame)?;
                self.views.motion = Some(map);
                Ok(ops)
            }
            None => Ok(OpCounts::default()),
        }
    }

    /// The op counts of one search pass of this model as an ANN (every operation a MAC), for
    /// [`crate::energy::ann_equivalent_joules`]: dense op counts do not depend on the pixels, so
    /// zero crops of the configured sizes give them exactly. Motion and fusion are not included.
    pub fn ann_search_ops(&self) -> Result<OpCounts> {
        let t = self.config();
        let z = Array3::<f32>::zeros((3, t.exemplar_size, t.exemplar_size));
        let x = Array3::<f32>::zeros((3, t.instance_size, t.instance_size));
        let tz = self.model.template(&z, Mode::Ann)?;
        Ok(self.model.track(&tz, &x, Mode::Ann)?.ops)
    }

    /// The motion map of `frame` from the internal source (and its ops), `None` without fusion.
    fn next_motion(&mut self, frame: &Frame<'_>) -> Result<Option<(MotionMap, OpCounts)>> {
        match self.motion.as_mut() {
            Some(m) => m.step(frame).map(Some),
            None => Ok(None),
        }
    }

    fn check_external(&self, frame: &Frame<'_>, map: &MotionMap) -> Result<()> {
        if self.motion.is_none() {
            return Err(Error::Config(
                "a motion map was given but fusion is off (or the model has none)".into(),
            ));
        }
        if map.width != frame.width()
            || map.height != frame.height()
            || map.on.len() != map.width * map.height
        {
            return Err(Error::Shape {
                op: "motion map",
                detail: format!(
                    "map is {}x{} ({} bytes), frame is {}x{}",
                    map.width,
                    map.height,
                    map.on.len(),
                    frame.width(),
                    frame.height()
                ),
            });
        }
        Ok(())
    }

    /// The crop of `win` from `frame`, fused with the same window of `map` when fusion runs.
    fn crop(
        &self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        win: Window,
        model_sz: usize,
        pad: [u8; 3],
    ) -> Result<Crop> {
        let rgb = get_subwindow(frame, win, model_sz, pad);
        match (self.model.fusion(), map) {
            (Some(f), Some(m)) => {
                let t = self.now();
                let d = get_subwindow_map(&m.on_frame()?, win, model_sz);
                let (x, mask, ops) = f.apply(rgb, &d)?;
                Ok(Crop {
                    x,
                    mask: Some(mask),
                    ops,
                    fusion_ms: self.now() - t,
                })
            }
            _ => Ok(Crop {
                x: rgb,
                mask: None,
                ops: OpCounts::default(),
                fusion_ms: 0.0,
            }),
        }
    }

    /// The window of the next search crop.
    pub fn search_window(&self) -> Result<Window> {
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        let (_, s_x) = self.crop_sizes(st.size);
        Ok(Window::new(st.center, round_half_even(s_x)))
    }

    /// The window of the template crop for `bbox`.
    pub fn template_window(&self, bbox: &BBox) -> Window {
        let (s_z, _) = self.crop_sizes((bbox.w, bbox.h));
        Window::new(bbox.center(), round_half_even(s_z))
    }

    fn now(&self) -> f64 {
        self.clock.as_ref().map_or(0.0, |c| c())
    }

    fn crop_sizes(&self, size: (f64, f64)) -> (f64, f64) {
        let ctx = self.model.config.tracker.context_amount * (size.0 + size.1);
        let (w_z, h_z) = (size.0 + ctx, size.1 + ctx);
        let s_z = (w_z * h_z).sqrt();
        (
            s_z,
            s_z * self.model.config.tracker.instance_size as f64
                / self.model.config.tracker.exemplar_size as f64,
        )
    }

    /// The template crop pysot takes for `bbox` (exposed for tests and tools).
    pub fn template_crop(&self, frame: &Frame<'_>, bbox: &BBox) -> Array3<f32> {
        let (s_z, _) = self.crop_sizes((bbox.w, bbox.h));
        let pad = pad_colour(frame.channel_mean_bgr());
        get_subwindow(
            frame,
            Window::new(bbox.center(), round_half_even(s_z)),
            self.model.config.tracker.exemplar_size,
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
            self.model.config.tracker.instance_size,
            st.pad,
        ))
    }

    /// The search crop pysot's `track` takes from `frame` when the previous box was `bbox` (its
    /// centre, its size's context; the frame's mean colour as padding): calibration crops.
    pub fn search_crop_for(&self, frame: &Frame<'_>, bbox: &BBox) -> Array3<f32> {
        let (_, s_x) = self.crop_sizes((bbox.w, bbox.h));
        get_subwindow(
            frame,
            Window::new(bbox.center(), round_half_even(s_x)),
            self.model.config.tracker.instance_size,
            pad_colour(frame.channel_mean_bgr()),
        )
    }

    /// Starts tracking the target in `bbox` on `frame` (with fusion, the motion since the frame
    /// last seen, or an empty map when none was). Frames below [`crate::limits::MIN_FRAME_SIDE`] a
    /// side are refused ([`Error::FrameTooSmall`]), and so is an SNN without thresholds before
    /// [`Tracker::calibrate`] ([`Error::MissingThreshold`]).
    pub fn init(&mut self, frame: &Frame<'_>, bbox: BBox) -> Result<()> {
        crate::limits::check_frame_min(frame.width(), frame.height())?;
        bbox.validate(frame.width(), frame.height())?;
        self.check_calibrated()?;
        let (map, ops) = match self.motion.as_mut() {
            Some(m) => Some(step_or_restart(m, frame)?),
            None => None,
        }
        .unzip();
        let r = self.init_inner(frame, bbox, map.as_ref(), ops.unwrap_or_default());
        if map.is_some() {
            self.views.motion = map;
        }
        r
    }

    /// [`Tracker::init`] with a motion map from outside (an event camera) instead of the internal
    /// source; fusion must be on.
    pub fn init_with_motion(
        &mut self,
        frame: &Frame<'_>,
        bbox: BBox,
        map: &MotionMap,
    ) -> Result<()> {
        crate::limits::check_frame_min(frame.width(), frame.height())?;
        bbox.validate(frame.width(), frame.height())?;
        self.check_external(frame, map)?;
        self.check_calibrated()?;
        self.init_inner(frame, bbox, Some(map), OpCounts::default())?;
        self.views.motion = Some(map.clone());
        Ok(())
    }

    fn init_inner(
        &mut self,
        frame: &Frame<'_>,
        bbox: BBox,
        map: Option<&MotionMap>,
        motion_ops: OpCounts,
    ) -> Result<()> {
        let center = bbox.center();
        let size = (bbox.w, bbox.h);
        let pad = pad_colour(frame.channel_mean_bgr());
        let (s_z, _) = self.crop_sizes(size);
        let zwin = Window::new(center, round_half_even(s_z));
        let Crop {
            x: z,
            mask: zmask,
            ops: zops,
            ..
        } = self.crop(
            frame,
            map,
            zwin,
            self.model.config.tracker.exemplar_size,
            pad,
        )?;
        let mut template = self.model.template(&z, self.mode)?;
        let mut ops = motion_ops;
        ops.merge(zops);
        ops.merge(std::mem::take(&mut template.ops));
        template.ops = ops;
        self.views.template_mask = zmask;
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

    fn check_frame(&self, frame: &Frame<'_>) -> Result<()> {
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        if frame.width() != st.width || frame.height() != st.height {
            return Err(Error::FrameChanged {
                width: frame.width(),
                height: frame.height(),
                expected_width: st.width,
                expected_height: st.height,
            });
        }
        Ok(())
    }

    /// Tracks the target into `frame`.
    pub fn track(&mut self, frame: &Frame<'_>) -> Result<Track> {
        self.check_frame(frame)?;
        let t0 = self.now();
        let (map, ops) = self.next_motion(frame)?.unzip();
        let motion_ms = if map.is_some() { self.now() - t0 } else { 0.0 };
        let r = self.track_inner(frame, map.as_ref(), ops.unwrap_or_default(), t0, motion_ms);
        if map.is_some() {
            self.views.motion = map;
        }
        r
    }

    /// [`Tracker::track`] with a motion map from outside (an event camera); fusion must be on.
    pub fn track_with_motion(&mut self, frame: &Frame<'_>, map: &MotionMap) -> Result<Track> {
        self.check_frame(frame)?;
        self.check_external(frame, map)?;
        let t0 = self.now();
        let r = self.track_inner(frame, Some(map), OpCounts::default(), t0, 0.0)?;
        self.views.motion = Some(map.clone());
        Ok(r)
    }

    fn track_inner(
        &mut self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        motion_ops: OpCounts,
        t0: f64,
        motion_ms: f64,
    ) -> Result<Track> {
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        let (s_z, s_x) = self.crop_sizes(st.size);
        let scale_z = self.model.config.tracker.exemplar_size as f64 / s_z;
        let Crop {
            x,
            mask,
            ops: fusion_ops,
            fusion_ms,
        } = self.crop(
            frame,
            map,
            Window::new(st.center, round_half_even(s_x)),
            self.model.config.tracker.instance_size,
            st.pad,
        )?;
        let st = self.state.as_ref().ok_or(Error::NotInitialised)?;
        let t1 = self.now();
        // time per part, summed over the clock's steps: (part running, since when, backbone, head)
        let mut parts = (None, t1, 0.0, 0.0);
        let mut mark = |p: Option<Part>, now: f64| {
            match parts.0 {
                Some(Part::Backbone) => parts.2 += now - parts.1,
                Some(Part::Head) => parts.3 += now - parts.1,
                None => {}
            }
            parts.0 = p;
            parts.1 = now;
        };
        let out = self
            .model
            .track_with(&st.template, &x, self.mode, |p| mark(Some(p), self.now()))?;
        let t2 = self.now();
        mark(None, t2);
        let score = decode::scores(&out.cls, self.n_anchors)?;
        let pred = if self.model.config.architecture.head.anchor_free() {
            decode::point_boxes(&out.loc, self.model.config.tracker.anchor.stride)?
        } else {
            decode::boxes(&out.loc, &self.anchors, self.n_anchors)?
        };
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
        let (k, wi) = (
            self.model.config.tracker.penalty_k,
            self.model.config.tracker.window_influence,
        );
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
        let lr = penalty * sc as f64 * self.model.config.tracker.lr;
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
        let mut ops = motion_ops;
        ops.merge(fusion_ops);
        ops.merge(out.ops);
        let energy = Energy::from_ops(ops, &self.model.config.tracker.energy);
        self.views.search_mask = mask;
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
                crop_ms: t1 - t0 - motion_ms - fusion_ms,
                motion_ms,
                fusion_ms,
                network_ms: t2 - t1,
                backbone_ms: parts.2,
                head_ms: parts.3,
                decode_ms: t3 - t2,
            },
        })
    }
}

/// One step of `m` on `frame`; a frame of another size restarts the source first (a new stream).
fn step_or_restart(m: &mut Motion, frame: &Frame<'_>) -> Result<(MotionMap, OpCounts)> {
    match m.step(frame) {
        Err(Error::FrameChanged { .. }) => {
            m.reset();
            m.step(frame)
        }
        r => r,
    }
}
