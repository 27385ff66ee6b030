//! `spiketrack track`: one pass over a sequence, an image folder or a Y4M stream on stdin.
use crate::model;
use crate::source::{load_image, OwnedFrame, Sequence, Y4m};
use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use spiketrack::eval::text;
use spiketrack::motion::events::{self, ColumnOrder, Event, EventAccumulator};
use spiketrack::{BBox, Track, Tracker};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Options of `track`.
pub struct TrackArgs {
    pub input: String,
    pub model: Option<PathBuf>,
    pub mode: String,
    pub timesteps: Option<u32>,
    pub motion: model::MotionOpts,
    pub init: Option<BBox>,
    pub output: Option<PathBuf>,
    pub json: bool,
    pub events: Option<EventInput>,
    pub views: Option<PathBuf>,
    pub pursuit: spiketrack::control::PursuitConfig,
}

/// `--events`: a text event stream and the frame clock that splits it.
pub struct EventInput {
    path: PathBuf,
    order: ColumnOrder,
    fps: f64,
}

impl EventInput {
    /// Checks the options (the file is read when tracking starts).
    pub fn new(path: PathBuf, order: &str, fps: f64) -> Result<Self> {
        let order = match order {
            "txyp" => ColumnOrder::Txyp,
            "xytp" => ColumnOrder::Xytp,
            o => bail!("--event-order `{o}`: expected txyp or xytp"),
        };
        if !(fps.is_finite() && fps > 0.0) {
            bail!("--fps {fps} must be positive");
        }
        Ok(EventInput { path, order, fps })
    }

    fn read(&self) -> Result<Vec<Event>> {
        let text = std::fs::read_to_string(&self.path)
            .with_context(|| format!("cannot read events {}", self.path.display()))?;
        events::parse_text(&text, self.order).with_context(|| self.path.display().to_string())
    }
}

/// Frame `k`'s time under `fps`, in whole nanoseconds (as event files store times).
fn frame_time(k: usize, fps: f64) -> f64 {
    spiketrack::motion::dvs::quantise_ns(k as f64 / fps)
}

/// Writes the motion map and fusion masks of the last frame as PNGs.
fn save_views(dir: &Path, i: usize, t: &Tracker) -> Result<()> {
    let v = t.views();
    let save = |name: String, w: usize, h: usize, px: Vec<u8>, grey: bool| -> Result<()> {
        let p = dir.join(name);
        let ct = if grey {
            image::ExtendedColorType::L8
        } else {
            image::ExtendedColorType::Rgb8
        };
        image::save_buffer(&p, &px, w as u32, h as u32, ct)
            .with_context(|| format!("cannot write {}", p.display()))
    };
    if let Some(m) = &v.motion {
        save(
            format!("motion_{i:05}.png"),
            m.width,
            m.height,
            m.to_rgb(),
            false,
        )?;
    }
    let mask = if i == 0 {
        &v.template_mask
    } else {
        &v.search_mask
    };
    if let Some(m) = mask {
        let (h, w) = m.dim();
        save(
            format!("mask_{i:05}.png"),
            w,
            h,
            spiketrack::fusion::mask_to_grey(m),
            true,
        )?;
    }
    Ok(())
}

/// One line of `--json` output.
#[derive(Serialize)]
struct FrameReport<'a> {
    frame: usize,
    #[serde(rename = "box")]
    bbox: [f64; 4],
    /// `None` on the initialisation frame.
    score: Option<f32>,
    energy_j: f64,
    macs: u64,
    acs: u64,
    spikes: u64,
    /// Membrane updates (one add per IF neuron per step; in `energy_j` at the AC energy).
    membrane_updates: u64,
    ms: Stages,
    mode: &'a str,
    /// SNN simulation length (absent for the ANN).
    #[serde(skip_serializing_if = "Option::is_none")]
    timesteps: Option<u32>,
    /// The SNN schedule that made this frame's numbers: `time_stepped` or `layerwise`.
    #[serde(skip_serializing_if = "Option::is_none")]
    schedule: Option<&'static str>,
    /// The pursuit controller's velocity command for this frame (REP 103: m/s, rad/s).
    cmd: spiketrack::control::Twist,
    /// Bearing (rad, positive right) and distance (m) of the target, when usable.
    target: Option<spiketrack::control::TargetGeometry>,
}

#[derive(Serialize, Default)]
struct Stages {
    crop: f64,
    motion: f64,
    fusion: f64,
    network: f64,
    decode: f64,
    total: f64,
}

/// Parses `x,y,w,h`.
pub fn parse_box(s: &str) -> Result<BBox> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow!("--init `{s}` is not x,y,w,h"))?;
    match v[..] {
        [x, y, w, h] => Ok(BBox::new(x, y, w, h)),
        _ => bail!("--init `{s}` has {} values; expected x,y,w,h", v.len()),
    }
}

/// Refuses an initial box wider or taller than the first frame (`label` names the frame): the
/// tracker would start from a target it can never see whole. A box that only reaches past an
/// edge (a target entering the view) is fine.
pub fn check_init(b: &BBox, frame: &OwnedFrame, label: &str) -> Result<()> {
    if b.w > frame.width as f64 || b.h > frame.height as f64 {
        bail!(
            "{label}: the initial box {b} is larger than the {}x{} frame",
            frame.width,
            frame.height
        );
    }
    Ok(())
}

enum Frames {
    Files(Vec<PathBuf>),
    Stream(Box<Y4m<std::io::BufReader<std::io::Stdin>>>),
}

impl Frames {
    /// The next frame and a label for error messages.
    fn next(&mut self, i: usize) -> Result<Option<(OwnedFrame, String)>> {
        match self {
            Frames::Files(f) => match f.get(i) {
                None => Ok(None),
                Some(p) => Ok(Some((load_image(p)?, p.display().to_string()))),
            },
            Frames::Stream(y) => Ok(y
                .next_frame()?
                .map(|f| (f, format!("stdin frame {}", i + 1)))),
        }
    }
}

fn bbox_arr(b: &BBox) -> [f64; 4] {
    [b.x, b.y, b.w, b.h]
}

/// Runs `track`; results written before an error are kept (each line is flushed).
pub fn run(args: TrackArgs) -> Result<()> {
    let (mut frames, gt_init) = if args.input == "-" {
        let y = Y4m::new(std::io::BufReader::new(std::io::stdin())).context("stdin")?;
        (Frames::Stream(Box::new(y)), None)
    } else {
        let seq = Sequence::open(Path::new(&args.input))?;
        let init = seq
            .groundtruth
            .as_ref()
            .and_then(|g| g.first())
            .map(|r| r.bbox());
        (Frames::Files(seq.frames), init)
    };
    let init = args.init.or(gt_init).ok_or_else(|| {
        anyhow!(
            "{}: no ground truth to start from; pass --init x,y,w,h",
            args.input
        )
    })?;
    let mut tracker = model::build(
        args.model.as_deref(),
        &args.mode,
        args.timesteps,
        &args.motion,
    )?;
    let stream = match &args.events {
        Some(e) => {
            if !tracker.fusion_enabled() {
                bail!("--events needs a fusion model with fusion on");
            }
            Some((e.read()?, e.fps))
        }
        None => None,
    };
    let mut acc: Option<EventAccumulator> = None;
    let mut pursuit = spiketrack::control::Pursuit::new(args.pursuit.clone())?;
    if let Some(d) = &args.views {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut out = match &args.output {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    let stdout = std::io::stdout();
    let mode = tracker.mode();
    let mode_name = if mode == spiketrack::Mode::Ann {
        "ann"
    } else {
        "snn"
    };
    let mut i = 0;
    let started = std::time::Instant::now();
    while let Some((frame, label)) = frames.next(i)? {
        let view = frame.view().with_context(|| label.clone())?;
        // the event map of this frame's interval ((k-1)/fps, k/fps] (frame 0: everything up to 0)
        let map = match &stream {
            Some((ev, fps)) => {
                if acc.is_none() {
                    acc = Some(EventAccumulator::new(view.width(), view.height())?);
                }
                let t0 = if i == 0 {
                    f64::NEG_INFINITY
                } else {
                    frame_time(i - 1, *fps)
                };
                acc.as_mut().map(|a| a.map(ev, t0, frame_time(i, *fps)))
            }
            None => None,
        };
        let report = if i == 0 {
            check_init(&init, &frame, &label)?;
            let t = std::time::Instant::now();
            match &map {
                Some(m) => tracker.init_with_motion(&view, init, m),
                None => tracker.init(&view, init),
            }
            .with_context(|| format!("{label}: cannot start on {init}"))?;
            let ops = tracker.template_ops().cloned().unwrap_or_default();
            let e = spiketrack::Energy::from_ops(ops, &tracker.model().config.tracker.energy);
            FrameReport {
                frame: 0,
                bbox: bbox_arr(&init),
                score: None,
                energy_j: e.joules,
                macs: e.macs,
                acs: e.acs,
                spikes: e.spikes,
                membrane_updates: e.membrane_updates,
                ms: Stages {
                    total: t.elapsed().as_secs_f64() * 1e3,
                    ..Stages::default()
                },
                mode: mode_name,
                timesteps: timesteps_of(mode),
                schedule: mode.schedule().map(|s| s.name()),
                cmd: spiketrack::control::Twist::default(),
                target: None,
            }
        } else {
            let t: Track = match &map {
                Some(m) => tracker.track_with_motion(&view, m),
                None => tracker.track(&view),
            }
            .with_context(|| label.clone())?;
            let c = pursuit.update(Some((&t.bbox, t.score)), view.width(), view.height());
            frame_report(i, &t, mode, c)
        };
        if let Some(d) = &args.views {
            save_views(d, i, &tracker)?;
        }
        if let Some(o) = out.as_mut() {
            let [x, y, w, h] = report.bbox;
            writeln!(o, "{}", text::otb_line(&BBox::new(x, y, w, h)))
                .context("cannot write --output")?;
        }
        if args.json {
            let mut l = stdout.lock();
            serde_json::to_writer(&mut l, &report)?;
            writeln!(l)?;
        }
        i += 1;
    }
    if i == 0 {
        bail!("{}: no frames", args.input);
    }
    if let Some(a) = acc.as_ref().filter(|a| a.dropped > 0) {
        eprintln!(
            "warning: {} events lay outside the frame and were dropped",
            a.dropped
        );
    }
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{i} frames in {secs:.2} s ({:.1} fps, {})",
        i as f64 / secs,
        describe(&tracker)
    );
    Ok(())
}

fn frame_report(
    i: usize,
    t: &Track,
    mode: spiketrack::Mode,
    c: spiketrack::control::Command,
) -> FrameReport<'static> {
    FrameReport {
        frame: i,
        bbox: bbox_arr(&t.bbox),
        score: Some(t.score),
        energy_j: t.energy.joules,
        macs: t.energy.macs,
        acs: t.energy.acs,
        spikes: t.energy.spikes,
        membrane_updates: t.energy.membrane_updates,
        ms: Stages {
            crop: t.timings.crop_ms,
            motion: t.timings.motion_ms,
            fusion: t.timings.fusion_ms,
            network: t.timings.network_ms,
            decode: t.timings.decode_ms,
            total: t.timings.total_ms(),
        },
        mode: if mode == spiketrack::Mode::Ann {
            "ann"
        } else {
            "snn"
        },
        timesteps: timesteps_of(mode),
        schedule: mode.schedule().map(|s| s.name()),
        cmd: c.twist,
        target: c.target,
    }
}

fn timesteps_of(mode: spiketrack::Mode) -> Option<u32> {
    match mode {
        spiketrack::Mode::Ann => None,
        spiketrack::Mode::Snn { timesteps, .. } => Some(timesteps),
    }
}

/// `name (mode)` of a tracker, for messages.
pub fn describe(t: &Tracker) -> String {
    format!("{} ({})", t.model().config.name, t.mode().label())
}
