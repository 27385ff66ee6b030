//! `spiketrack track`: one pass over a sequence, an image folder or a Y4M stream on stdin.
use crate::model;
use crate::source::{load_image, OwnedFrame, Sequence, Waiting, Y4m};
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::eval::text;
use spiketrack::motion::events::{self, ColumnOrder, Event, EventAccumulator};
use spiketrack::session::{PhaseName, Session, SessionConfig};
use spiketrack::{BBox, Frame, Tracker};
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
    /// The frame (0-based) the initial box belongs to; frames before it only feed the motion source.
    pub init_frame: usize,
    pub output: Option<PathBuf>,
    pub json: bool,
    pub events: Option<EventInput>,
    pub views: Option<PathBuf>,
    /// `--overlay DIR`: every frame as a PNG with the tracked box drawn.
    pub overlay: Option<PathBuf>,
    pub pursuit: spiketrack::control::PursuitConfig,
    /// The frame clock: frame k is at k / fps seconds (records' `t_s`, `--events` intervals).
    pub fps: f64,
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
        spiketrack::limits::check_fps("--fps", fps)?;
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
fn save_views(dir: &Path, i: usize, phase: PhaseName, t: &Tracker) -> Result<()> {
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
    let mask = match phase {
        PhaseName::Initialising => &v.template_mask,
        PhaseName::Tracking | PhaseName::Holding | PhaseName::Lost => &v.search_mask,
        _ => &None,
    };
    if let Some(m) = mask {
        let (h, w) = m.dim();
        save(
            format!("mask_{i:05}.png"),
            w,
            h,
            spiketrack::model::fusion::mask_to_grey(m),
            true,
        )?;
    }
    Ok(())
}

/// The colour of the tracked box in `--overlay` pictures (RGB).
const OVERLAY_COLOUR: [u8; 3] = [0, 255, 0];

/// Draws the outline of `bbox` (`[x, y, w, h]`, 0-based, top-left, pixels) 2 px wide inside its
/// edges into an RGB buffer of `width x height`: columns `round(x) ..= round(x + w) - 1`, rows
/// likewise, clipped to the frame; a box with a value that is not finite draws nothing.
pub fn draw_box(rgb: &mut [u8], width: usize, height: usize, bbox: [f64; 4], colour: [u8; 3]) {
    if !bbox.iter().all(|v| v.is_finite()) {
        return;
    }
    // `as i64` saturates, so a huge box still gives bounded loops after the clip below
    let x0 = bbox[0].round() as i64;
    let y0 = bbox[1].round() as i64;
    let x1 = ((bbox[0] + bbox[2]).round() as i64).saturating_sub(1);
    let y1 = ((bbox[1] + bbox[3]).round() as i64).saturating_sub(1);
    let (w, h) = (width as i64, height as i64);
    let mut put = |x: i64, y: i64| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            let k = (y as usize * width + x as usize) * 3;
            rgb[k..k + 3].copy_from_slice(&colour);
        }
    };
    for t in 0..2 {
        for x in x0.max(0)..=x1.min(w - 1) {
            put(x, y0.saturating_add(t));
            put(x, y1.saturating_sub(t));
        }
        for y in y0.max(0)..=y1.min(h - 1) {
            put(x0.saturating_add(t), y);
            put(x1.saturating_sub(t), y);
        }
    }
}

/// Writes frame `i` as `overlay_<i>.png` in `dir`, with `bbox` drawn when the frame has one.
fn save_overlay(dir: &Path, i: usize, frame: &Frame, bbox: Option<[f64; 4]>) -> Result<()> {
    let (w, h) = (frame.width(), frame.height());
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let [b, g, r] = frame.bgr(x, y);
            rgb.extend_from_slice(&[r, g, b]);
        }
    }
    if let Some(b) = bbox {
        draw_box(&mut rgb, w, h, b, OVERLAY_COLOUR);
    }
    let p = dir.join(format!("overlay_{i:05}.png"));
    image::save_buffer(&p, &rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
        .with_context(|| format!("cannot write {}", p.display()))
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
    Stream(Box<Y4m<std::io::BufReader<Waiting<std::io::Stdin>>>>),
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

/// Runs `track`; results written before an error are kept (each line is flushed).
pub fn run(args: TrackArgs) -> Result<()> {
    spiketrack::limits::check_fps("--fps", args.fps)?;
    let (mut frames, gt) = if args.input == "-" {
        let y = Y4m::new(std::io::BufReader::new(Waiting(std::io::stdin()))).context("stdin")?;
        (Frames::Stream(Box::new(y)), None)
    } else {
        let seq = Sequence::open(Path::new(&args.input))?;
        (Frames::Files(seq.frames), seq.groundtruth)
    };
    let k0 = args.init_frame;
    let init = match args.init {
        Some(b) => b,
        None => gt
            .as_ref()
            .and_then(|g| g.get(k0))
            .map(|r| r.bbox())
            .ok_or_else(|| {
                anyhow!(
                    "{}: no ground truth for frame {} to start from; pass --init x,y,w,h",
                    args.input,
                    k0 + 1
                )
            })?,
    };
    let tracker = model::build(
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
    let cfg = SessionConfig {
        pursuit: args.pursuit.clone(),
        ..SessionConfig::default()
    };
    let mut session = Session::new(tracker, cfg)?;
    let started = std::time::Instant::now();
    session.set_clock(std::sync::Arc::new(move || {
        started.elapsed().as_secs_f64() * 1e3
    }));
    let mut acc: Option<EventAccumulator> = None;
    for d in [&args.views, &args.overlay].into_iter().flatten() {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut out = match &args.output {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    let stdout = std::io::stdout();
    let mut i = 0;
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
        if i == k0 {
            check_init(&init, &frame, &label)?;
            session.select(init)?;
        }
        let t_s = i as f64 / args.fps;
        let rec = session
            .frame_with_motion(&view, map.as_ref(), t_s)
            .with_context(|| {
                if i == k0 {
                    format!("{label}: cannot start on {init}")
                } else {
                    label.clone()
                }
            })?;
        if let Some(d) = &args.views {
            save_views(d, i, rec.phase, session.tracker())?;
        }
        if let Some(d) = &args.overlay {
            save_overlay(d, i, &view, rec.bbox)?;
        }
        if let (Some(o), Some([x, y, w, h])) = (out.as_mut(), rec.bbox) {
            writeln!(o, "{}", text::otb_line(&BBox::new(x, y, w, h)))
                .context("cannot write --output")?;
        }
        if args.json {
            let mut l = stdout.lock();
            serde_json::to_writer(&mut l, &rec)?;
            writeln!(l)?;
        }
        i += 1;
    }
    if i == 0 {
        bail!("{}: no frames", args.input);
    }
    if i <= k0 {
        bail!(
            "{}: {i} frames, fewer than --init-frame {} + 1",
            args.input,
            k0
        );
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
        describe(session.tracker())
    );
    Ok(())
}

/// `name (mode)` of a tracker, for messages.
pub fn describe(t: &Tracker) -> String {
    format!("{} ({})", t.model().config.name, t.mode().label())
}

#[cfg(test)]
mod tests {
    use super::draw_box;

    /// The pixels of a 6x5 RGB buffer that are `c`, as a picture (`#` = `c`).
    fn picture(rgb: &[u8], w: usize, c: [u8; 3]) -> Vec<String> {
        rgb.chunks(w * 3)
            .map(|row| {
                row.chunks(3)
                    .map(|p| if p == c { '#' } else { '.' })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn draws_a_two_pixel_outline_inside_the_box_clipped_to_the_frame() {
        let c = [0, 255, 0];
        let mut rgb = vec![0u8; 6 * 5 * 3];
        draw_box(&mut rgb, 6, 5, [1.0, 0.0, 5.0, 5.0], c);
        assert_eq!(
            picture(&rgb, 6, c),
            [".#####", ".#####", ".##.##", ".#####", ".#####"]
        );
        // past the right and bottom edges: only what lies inside is drawn
        let mut rgb = vec![0u8; 6 * 5 * 3];
        draw_box(&mut rgb, 6, 5, [3.0, 2.0, 10.0, 10.0], c);
        assert_eq!(
            picture(&rgb, 6, c),
            ["......", "......", "...###", "...###", "...##."]
        );
        // not finite or huge: nothing, or the frame's border, and no panic
        let mut rgb = vec![0u8; 6 * 5 * 3];
        draw_box(&mut rgb, 6, 5, [f64::NAN, 0.0, 1.0, 1.0], c);
        assert!(rgb.iter().all(|&v| v == 0));
        draw_box(&mut rgb, 6, 5, [-1e300, -1e300, 1e301, 1e301], c);
        draw_box(&mut rgb, 6, 5, [-1e300, -1e300, 0.0, 0.0], c);
        draw_box(&mut rgb, 6, 5, [1e300, 1e300, 1.0, 1.0], c);
        assert!(picture(&rgb, 6, c).iter().all(|r| !r.contains('#')));
    }
}
