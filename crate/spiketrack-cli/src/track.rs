//! `spiketrack track`: one pass over a sequence, an image folder or a Y4M stream on stdin.
use crate::model;
use crate::source::{load_image, OwnedFrame, Sequence, Y4m};
use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use spiketrack::eval::text;
use spiketrack::{BBox, Track, Tracker};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Options of `track`.
pub struct TrackArgs {
    pub input: String,
    pub model: Option<PathBuf>,
    pub mode: String,
    pub timesteps: Option<u32>,
    pub init: Option<BBox>,
    pub output: Option<PathBuf>,
    pub json: bool,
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
    ms: Stages,
    mode: &'a str,
}

#[derive(Serialize, Default)]
struct Stages {
    crop: f64,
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
    let net = model::load(args.model.as_deref())?;
    let mode = model::mode(&args.mode, args.timesteps, &net)?;
    let mut tracker = model::tracker(net, mode)?;
    let mut out = match &args.output {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    let stdout = std::io::stdout();
    let mode_name = args.mode.as_str();
    let mut i = 0;
    let started = std::time::Instant::now();
    while let Some((frame, label)) = frames.next(i)? {
        let view = frame.view().with_context(|| label.clone())?;
        let report = if i == 0 {
            let t = std::time::Instant::now();
            tracker
                .init(&view, init)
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
                ms: Stages {
                    total: t.elapsed().as_secs_f64() * 1e3,
                    ..Stages::default()
                },
                mode: mode_name,
            }
        } else {
            let t: Track = tracker.track(&view).with_context(|| label.clone())?;
            frame_report(i, &t, mode_name)
        };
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
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{i} frames in {secs:.2} s ({:.1} fps, {})",
        i as f64 / secs,
        describe(&tracker)
    );
    Ok(())
}

fn frame_report<'a>(i: usize, t: &Track, mode: &'a str) -> FrameReport<'a> {
    FrameReport {
        frame: i,
        bbox: bbox_arr(&t.bbox),
        score: Some(t.score),
        energy_j: t.energy.joules,
        macs: t.energy.macs,
        acs: t.energy.acs,
        spikes: t.energy.spikes,
        ms: Stages {
            crop: t.timings.crop_ms,
            network: t.timings.network_ms,
            decode: t.timings.decode_ms,
            total: t.timings.crop_ms + t.timings.network_ms + t.timings.decode_ms,
        },
        mode,
    }
}

/// `name (mode)` of a tracker, for messages.
pub fn describe(t: &Tracker) -> String {
    format!("{} {:?}", t.model().config.name, t.mode())
}
