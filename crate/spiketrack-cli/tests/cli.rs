//! End-to-end tests of the `spiketrack` binary on the committed fixture frames (10 real OTB_Man
//! frames) and the tiny fixture model: every bad input exits non-zero with a message naming the
//! file and line or frame, and results computed before an error are kept. `MAN_GT` is the first
//! 10 lines of OTB_Man's groundtruth_rect.txt (OTB-100).
mod common;

use common::{bin, command, output, repo, runtimes, Runtime};
use spiketrack::model::weights::Weights;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const MAN_GT: [&str; 10] = [
    "69,48,26,39",
    "70,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
    "71,50,26,39",
];

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../spiketrack/tests/fixtures")
}

fn model() -> String {
    fixtures()
        .join("alex_tiny/model.safetensors")
        .display()
        .to_string()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("spiketrack-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// An OTB-layout sequence of the fixture frames, with `gt` lines.
fn otb_sequence(name: &str, gt: &[&str]) -> PathBuf {
    let d = tmp(name).join("OTB_Man");
    std::fs::create_dir_all(d.join("img")).unwrap();
    for i in 1..=10 {
        let f = format!("{i:04}.png");
        std::fs::copy(
            fixtures().join("frames/OTB_Man").join(&f),
            d.join("img").join(&f),
        )
        .unwrap();
    }
    std::fs::write(d.join("groundtruth_rect.txt"), gt.join("\n") + "\n").unwrap();
    d
}

fn run<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

/// `track INPUT --model <fixture> --mode ann --output OUT`, then `extra`.
fn track_ann(input: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "track",
        input,
        "--model",
        &model(),
        "--mode",
        "ann",
        "--output",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    v.push(out.display().to_string());
    v.extend(extra.iter().map(|a| a.to_string()));
    v
}

fn run_stdin<S: AsRef<std::ffi::OsStr>>(args: &[S], input: &[u8]) -> Output {
    let mut c = Command::new(bin());
    c.args(args);
    output(c, Some(input))
}

fn fails_with(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected failure, stderr: {err}");
    assert!(err.contains(needle), "stderr lacks `{needle}`: {err}");
}

fn boxes(p: &Path) -> Vec<[f64; 4]> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect()
}

#[test]
fn tracks_an_otb_folder_and_writes_otb_results_and_json() {
    let seq = otb_sequence("ok", &MAN_GT);
    let out = seq.parent().unwrap().join("res.txt");
    let o = run(&track_ann(seq.to_str().unwrap(), &out, &["--json"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = boxes(&out);
    assert_eq!(b.len(), 10);
    assert_eq!(b[0], [69.0, 48.0, 26.0, 39.0], "first line is the init box");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 10);
    assert!(lines[3]["macs"].as_u64().unwrap() > 0);
    assert!(lines[3]["energy_j"].as_f64().unwrap() > 0.0);
    assert!(lines[3]["score"].as_f64().is_some());
    assert_eq!(lines[3]["box"][0].as_f64().unwrap(), b[3][0]);
    // the pursuit controller's command: the init frame commands nothing; a tracked box 26 px wide
    // at x ~ 70 of a 241 px wide image lies left of centre, so the robot turns counter-clockwise
    assert_eq!(lines[0]["cmd"]["linear_x"], 0.0);
    let bearing = lines[3]["target"]["bearing_rad"].as_f64().unwrap();
    let w = lines[3]["cmd"]["angular_z"].as_f64().unwrap();
    assert!(bearing < 0.0 && w > 0.0, "{bearing} {w}");
    assert!(lines[3]["target"]["distance_m"].as_f64().unwrap() > 0.0);
    fails_with(
        &run(&track_ann(seq.to_str().unwrap(), &out, &["--hfov", "200"])),
        "pursuit settings",
    );
    // the session's records: phases, frame clock, the ANN-equivalent energy of tracked frames
    assert_eq!(lines[0]["phase"], "initialising");
    assert!(lines[0]["score"].is_null() && lines[0]["ann_energy_j"].is_null());
    assert!(lines[3]["phase"] == "tracking" || lines[3]["phase"] == "holding");
    assert!((lines[3]["t_s"].as_f64().unwrap() - 0.1).abs() < 1e-12);
    assert!(lines[3]["ann_energy_j"].as_f64().unwrap() > 0.0);
    assert_eq!(lines[3]["detections"].as_array().unwrap().len(), 0);
}

/// The README's quick start: `--overlay` writes every frame with the tracked box drawn, and
/// changes neither the result file nor the JSON lines.
#[test]
fn overlay_writes_every_frame_with_its_box_and_changes_no_result() {
    let frames = fixtures().join("frames/OTB_Man");
    let d = tmp("overlay");
    let (plain, drawn) = (d.join("plain.txt"), d.join("drawn.txt"));
    let init = ["--init", "69,48,26,39", "--json"];
    let a = run(&track_ann(frames.to_str().unwrap(), &plain, &init));
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let dir = d.join("out");
    let mut args = track_ann(frames.to_str().unwrap(), &drawn, &init);
    args.extend(["--overlay".to_string(), dir.display().to_string()]);
    let b = run(&args);
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    assert_eq!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&drawn).unwrap()
    );
    let records = |o: &Output| -> Vec<serde_json::Value> {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("ms"); // stage times differ run to run
                v
            })
            .collect()
    };
    assert_eq!(records(&a), records(&b));
    let result = boxes(&drawn);
    for (i, bx) in result.iter().enumerate() {
        let p = dir.join(format!("overlay_{i:05}.png"));
        let img = image::open(&p).unwrap().to_rgb8();
        let frame = image::open(frames.join(format!("{:04}.png", i + 1)))
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), frame.dimensions(), "{}", p.display());
        // the box's top-left corner and the pixel 2 px inside it: the outline and the frame
        let (x, y) = (bx[0].round() as u32, bx[1].round() as u32);
        assert_eq!(img.get_pixel(x, y).0, [0, 255, 0], "{}", p.display());
        assert_eq!(img.get_pixel(x + 1, y + 1).0, [0, 255, 0]);
        assert_eq!(img.get_pixel(x + 2, y + 2), frame.get_pixel(x + 2, y + 2));
        assert_eq!(img.get_pixel(0, 0), frame.get_pixel(0, 0));
    }
    assert_eq!(result.len(), 10);
    assert!(!dir.join("overlay_00010.png").exists());
    // a folder that cannot be made is an error naming it
    let file = d.join("a_file");
    std::fs::write(&file, "").unwrap();
    let mut args = track_ann(frames.to_str().unwrap(), &drawn, &init);
    args.extend([
        "--overlay".to_string(),
        file.join("x").display().to_string(),
    ]);
    fails_with(&run(&args), "cannot create");
}

#[test]
fn init_frame_starts_on_a_later_frame_like_the_paper_manual_mode() {
    let seq = otb_sequence("later", &MAN_GT);
    let out = seq.parent().unwrap().join("res.txt");
    let o = run(&track_ann(
        seq.to_str().unwrap(),
        &out,
        &["--json", "--init-frame", "1"],
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 10);
    // frame 1 feeds the motion source, frame 2 gives the template (its ground truth), 3 tracks
    assert_eq!(lines[0]["phase"], "idle");
    assert!(lines[0]["box"].is_null());
    assert_eq!(lines[1]["phase"], "initialising");
    let gt2: Vec<f64> = MAN_GT[1].split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(
        lines[1]["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect::<Vec<_>>(),
        gt2
    );
    assert!(lines[2]["score"].as_f64().is_some());
    // the result file has a line per frame with a box: from the init frame on
    assert_eq!(boxes(&out).len(), 9);
    fails_with(
        &run(&track_ann(
            seq.to_str().unwrap(),
            &out,
            &["--init-frame", "10"],
        )),
        "no ground truth for frame 11",
    );
}

#[test]
fn results_before_an_unreadable_frame_are_kept() {
    let seq = otb_sequence("corrupt", &MAN_GT);
    std::fs::write(seq.join("img/0004.png"), b"not a png").unwrap();
    let out = seq.parent().unwrap().join("res.txt");
    let o = run(&track_ann(seq.to_str().unwrap(), &out, &[]));
    fails_with(&o, "0004.png");
    assert_eq!(
        boxes(&out).len(),
        3,
        "frames 1-3 were written before the error"
    );
}

#[test]
fn ground_truth_problems_name_file_and_line() {
    let short = otb_sequence("short", &MAN_GT[..7]);
    fails_with(
        &run(&["track", short.to_str().unwrap(), "--model", &model()]),
        "7 ground-truth lines for 10 frames",
    );
    let mut bad = MAN_GT.to_vec();
    bad[4] = "71,50,x,39";
    let malformed = otb_sequence("malformed", &bad);
    let o = run(&["eval", malformed.to_str().unwrap(), "--model", &model()]);
    fails_with(&o, "groundtruth_rect.txt: line 5: `x` is not a number");
}

#[test]
fn missing_folders_empty_folders_and_bad_flags() {
    fails_with(
        &run(&["track", "/no/such/folder", "--model", &model()]),
        "/no/such/folder is not a folder",
    );
    let empty = tmp("empty");
    fails_with(
        &run(&["track", empty.to_str().unwrap(), "--model", &model()]),
        "no frames",
    );
    let seq = otb_sequence("flags", &MAN_GT);
    let s = seq.to_str().unwrap();
    let m = model();
    let cases: [(&[&str], &str); 8] = [
        (
            &["track", s, "--model", &m, "--mode", "fast"],
            "unknown --mode `fast`",
        ),
        (
            &["track", s, "--model", &m, "--timesteps", "0"],
            "--timesteps must be at least 1",
        ),
        (
            &["track", s, "--model", &m, "--init", "1,2,3"],
            "expected x,y,w,h",
        ),
        (
            &["track", s, "--model", &m, "--init", "500,500,10,10"],
            "outside",
        ),
        (
            &["eval", s, "--model", &m, "--protocol", "got"],
            "unknown --protocol `got`",
        ),
        (
            &["eval", s, "--model", &m, "--shard", "3/2"],
            "--shard `3/2`",
        ),
        (
            &["track", s, "--model", "/no/model.safetensors"],
            "/no/model.json",
        ),
        (
            &["bench", s, "--model", &m, "--frames", "1"],
            "--frames must be at least 2",
        ),
    ];
    for (args, needle) in cases {
        fails_with(&run(args), needle);
    }
    let corrupt = tmp("corrupt-model");
    std::fs::copy(
        fixtures().join("alex_tiny/model.json"),
        corrupt.join("m.json"),
    )
    .unwrap();
    std::fs::write(corrupt.join("m.safetensors"), b"\x10\0\0\0\0\0\0\0{}").unwrap();
    fails_with(
        &run(&[
            "track",
            s,
            "--model",
            corrupt.join("m.safetensors").to_str().unwrap(),
        ]),
        "m.safetensors",
    );
}

/// Grey frames as a full-range 4:2:0 Y4M stream with neutral chroma: every pixel decodes to
/// R = G = B = Y exactly, so tracking must match the grey PNGs bit for bit. (Colour accuracy of the
/// YUV conversion is tested in the core, `spiketrack::yuv`.)
fn y4m_grey(frames: &[image::GrayImage]) -> Vec<u8> {
    let (w, h) = frames[0].dimensions();
    let mut out =
        format!("YUV4MPEG2 W{w} H{h} F30:1 Ip A1:1 C420jpeg XCOLORRANGE=FULL\n").into_bytes();
    let chroma = (w.div_ceil(2) * h.div_ceil(2)) as usize;
    for f in frames {
        out.extend_from_slice(b"FRAME\n");
        out.extend_from_slice(f.as_raw());
        out.extend(std::iter::repeat_n(128u8, 2 * chroma));
    }
    out
}

#[test]
fn y4m_on_stdin_tracks_exactly_like_the_same_frames_on_disk() {
    let grey: Vec<image::GrayImage> = (1..=10)
        .map(|i| {
            image::open(fixtures().join(format!("frames/OTB_Man/{i:04}.png")))
                .unwrap()
                .to_luma8()
        })
        .collect();
    let seq = otb_sequence("y4m-png", &MAN_GT);
    for (i, g) in grey.iter().enumerate() {
        g.save(seq.join("img").join(format!("{:04}.png", i + 1)))
            .unwrap();
    }
    let stream = y4m_grey(&grey);
    let dir = seq.parent().unwrap();
    let out = dir.join("y4m.txt");
    let stdin_args = track_ann("-", &out, &["--init", MAN_GT[0]]);
    let o = run_stdin(&stdin_args, &stream);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let png_out = dir.join("png.txt");
    let o = run(&track_ann(seq.to_str().unwrap(), &png_out, &[]));
    assert!(o.status.success());
    assert_eq!(boxes(&out), boxes(&png_out));
    // A truncated stream: the frames before it are kept and the error names the frame.
    let cut = &stream[..stream.len() - 100];
    let o = run_stdin(&stdin_args, cut);
    fails_with(&o, "Y4M frame 10 is truncated");
    assert_eq!(boxes(&out).len(), 9);
    fails_with(
        &run_stdin(
            &["track", "-", "--model", &model(), "--init", "1,1,5,5"],
            b"GIF89a\n",
        ),
        "YUV4MPEG2",
    );
}

#[test]
fn eval_writes_results_tables_plots_and_scores_them_again() {
    let seq = otb_sequence("eval", &MAN_GT);
    let report = seq.parent().unwrap().join("report");
    let r = report.to_str().unwrap();
    for proto in ["otb", "vot"] {
        let o = run(&[
            "eval",
            seq.to_str().unwrap(),
            "--protocol",
            proto,
            "--model",
            &model(),
            "--mode",
            "ann",
            "--report",
            r,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let md = std::fs::read_to_string(report.join(proto).join("summary.md")).unwrap();
        assert!(md.contains("| OTB_Man | 10 |"), "{md}");
    }
    for svg in ["otb/success.svg", "otb/precision.svg", "vot/eao.svg"] {
        let s = std::fs::read_to_string(report.join(svg)).unwrap();
        assert!(s.starts_with("<svg") && s.contains("spiketrack"), "{svg}");
    }
    assert_eq!(boxes(&report.join("otb/spiketrack/OTB_Man.txt")).len(), 10);
    assert!(report
        .join("vot/spiketrack/baseline/OTB_Man/OTB_Man_001.txt")
        .is_file());
    // Scoring the written files gives the same numbers as the run that wrote them.
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("otb/summary.json")).unwrap())
            .unwrap();
    let dir = format!("again={}", report.join("otb/spiketrack").display());
    let again_report = seq.parent().unwrap().join("again");
    let o = run(&[
        "eval",
        seq.to_str().unwrap(),
        "--tracker",
        &dir,
        "--report",
        again_report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let second: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(again_report.join("otb/summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        first[0]["otb_mean"]["success"],
        second[0]["otb_mean"]["success"]
    );
    // the paper's robot accuracy: every frame has a target and a box, so TP + FP = 10, FN = 0,
    // and TP / 10 is the fraction of frames at IoU >= 0.5 of the written boxes
    let robot = &first[0]["sequences"][0]["robot"];
    let (tp, fp) = (robot["tp"].as_u64().unwrap(), robot["fp"].as_u64().unwrap());
    assert_eq!(
        (tp + fp, robot["fn_"].as_u64().unwrap()),
        (10, 0),
        "{robot}"
    );
    let gt: Vec<[f64; 4]> = MAN_GT
        .iter()
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect();
    let written = boxes(&report.join("otb/spiketrack/OTB_Man.txt"));
    let iou = |a: &[f64; 4], b: &[f64; 4]| {
        let iw = ((a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0])).max(0.0);
        let ih = ((a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1])).max(0.0);
        iw * ih / (a[2] * a[3] + b[2] * b[3] - iw * ih)
    };
    let hits = written
        .iter()
        .zip(&gt)
        .filter(|(p, g)| iou(p, g) >= 0.5)
        .count() as u64;
    assert_eq!(tp, hits);
    assert_eq!(second[0]["robot_total"], first[0]["robot_total"]);
    let md = std::fs::read_to_string(report.join("otb/summary.md")).unwrap();
    assert!(md.contains("robot accuracy TP / (TP + FP + FN)"), "{md}");
    let o = run(&[
        "eval",
        seq.to_str().unwrap(),
        "--tracker",
        "ghost=/no/results",
    ]);
    fails_with(&o, "/no/results does not exist");
}

fn fusion_model() -> String {
    fixtures()
        .join("alex_fusion/model.safetensors")
        .display()
        .to_string()
}

#[test]
fn fusion_options_and_event_files_fail_clearly_and_keep_results() {
    let seq = otb_sequence("fusion", &MAN_GT);
    let s = seq.display().to_string();
    let d = tmp("fusion-out");
    let out = d.join("out.txt");
    let fm = fusion_model();
    let base = |extra: &[&str]| {
        let mut v = vec!["track", &s, "--model", &fm, "--mode", "ann"];
        v.extend_from_slice(extra);
        v.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    // options a model without fusion cannot take
    fails_with(
        &run(&track_ann(&s, &out, &["--motion", "dvs"])),
        "has no fusion module",
    );
    let ev = d.join("ev.txt");
    std::fs::write(&ev, "0.01 1 1 1\n").unwrap();
    let evs = ev.display().to_string();
    fails_with(
        &run(&track_ann(&s, &out, &["--events", &evs])),
        "needs a fusion model",
    );
    // bad --motion specs
    fails_with(
        &run(&base(&["--motion", "sobel"])),
        "expected mfe[:THRESHOLD]",
    );
    fails_with(&run(&base(&["--motion", "mfe:x"])), "is not a number");
    fails_with(&run(&base(&["--motion", "dvs:-1"])), "out of range");
    fails_with(
        &run(&base(&["--events", &evs, "--event-order", "yxtp"])),
        "--event-order",
    );
    fails_with(&run(&base(&["--events", &evs, "--fps", "0"])), "--fps");
    // a malformed event file names its line; a missing one its path
    std::fs::write(&ev, "0.01 1 1 1\n0.02 1 1\n").unwrap();
    fails_with(&run(&base(&["--events", &evs])), "line 2");
    fails_with(
        &run(&base(&["--events", "/nonexistent/ev.txt"])),
        "/nonexistent/ev.txt",
    );
    // events outside the sensor are dropped with a warning; tracking completes
    std::fs::write(&ev, "0.01 1 1 1\n0.02 5000 1 1\n").unwrap();
    let o = run(&base(&[
        "--events",
        &evs,
        "--output",
        &out.display().to_string(),
    ]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 events lay outside"));
    assert_eq!(boxes(&out).len(), 10);
    // an unreadable frame mid-sequence keeps the fused results before it
    std::fs::write(seq.join("img/0006.png"), b"not a png").unwrap();
    let o = run(&base(&["--output", &out.display().to_string()]));
    fails_with(&o, "0006.png");
    assert_eq!(boxes(&out).len(), 5);
}

#[test]
fn motion_and_events_subcommands() {
    let seq = otb_sequence("motion", &MAN_GT);
    let s = seq.display().to_string();
    let o = run(&["motion", &s, "--sources", "mfe:10,dvs:0.3", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cells: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cells = cells.as_array().unwrap();
    assert_eq!(cells.len(), 2);
    assert_eq!(cells[0]["frames"], 10);
    fails_with(&run(&["motion", &s, "--sources", "mfe:-3"]), "mfe:-3");
    let d = tmp("events");
    let ev = d.join("ev.txt").display().to_string();
    let o = run(&["events", &s, "-o", &ev, "--shot-noise-hz", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&ev).unwrap();
    let times: Vec<f64> = text
        .lines()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(times.len() > 100 && times.windows(2).all(|w| w[0] <= w[1]));
    assert!(times[0] > 0.0 && *times.last().unwrap() <= 9.0 / 30.0 + 1e-9);
}

/// With no `--model` the binary runs the embedded default model (models/default.*), in SNN mode at
/// its shipped T, and stays on the walking man of the fixture frames.
#[test]
fn default_model_is_embedded_and_tracks() {
    let seq = otb_sequence("default", &MAN_GT);
    let out = seq.parent().unwrap().join("boxes.txt");
    let o = run(&[
        "track",
        seq.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(summary.contains("spiketrack_nano"), "{summary}");
    let boxes: Vec<Vec<f64>> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(boxes.len(), 10);
    for (b, gt) in boxes.iter().zip(MAN_GT) {
        let g: Vec<f64> = gt.split(',').map(|v| v.parse().unwrap()).collect();
        let (cx, cy) = (b[0] + b[2] / 2.0, b[1] + b[3] / 2.0);
        let (gx, gy) = (g[0] + g[2] / 2.0, g[1] + g[3] / 2.0);
        assert!(
            (cx - gx).abs() < 10.0 && (cy - gy).abs() < 10.0,
            "{b:?} vs {g:?}"
        );
    }
}

// Bounds on counts, sizes and rates, and inputs that used to be accepted without a word. The
// bounds (12-15) are checked natively and, when SPIKETRACK_WASM names the wasm32-wasip1 build
// (tests/cli/run.sh sets it), under node:wasi and wasmtime too; natively the child's peak RSS is
// measured (GNU time) and bounded where memory is the point.

/// GNU time, which measures a child's peak RSS. (wait4 on our own child would not do: a child
/// spawned from this process inherits its peak RSS, the test harness's, through exec.)
const GNU_TIME: &str = "/usr/bin/time";

/// Runs `args` under `rt` with `input` on stdin: the output and, natively with GNU time, the
/// child's peak RSS in MiB.
fn run_on(rt: Runtime, args: &[&str], input: &[u8]) -> (Output, Option<f64>) {
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let measured = rt == Runtime::Native && Path::new(GNU_TIME).is_file();
    let rss_file = std::env::temp_dir().join(format!(
        "spiketrack-cli-{}-rss-{}",
        std::process::id(),
        CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let mut c = if measured {
        let mut c = Command::new(GNU_TIME);
        c.arg("-f").arg("%M").arg("-o").arg(&rss_file).arg(bin());
        c
    } else {
        command(rt)
    };
    c.args(args);
    // the binary may stop reading early (a bad header): `output` ignores a broken pipe
    let o = output(c, Some(input));
    let rss = measured.then(|| {
        // the last line is `%M` (KiB); a line before it reports a non-zero exit or a signal
        let t = std::fs::read_to_string(&rss_file).unwrap_or_default();
        let _ = std::fs::remove_file(&rss_file);
        t.lines()
            .last()
            .and_then(|l| l.trim().parse::<f64>().ok())
            .map(|k| k / 1024.0)
    });
    (o, rss.flatten())
}

/// Exit 1 with `needle` in the message: no abort, no panic, no trap.
fn fails_cleanly(rt: Runtime, o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{rt:?}: expected exit 1: {err}");
    assert!(
        err.contains(needle),
        "{rt:?}: stderr lacks `{needle}`: {err}"
    );
    for bad in [
        "panicked",
        "memory allocation",
        "capacity overflow",
        "RuntimeError",
    ] {
        assert!(!err.contains(bad), "{rt:?}: `{bad}` in {err}");
    }
}

/// Natively, a peak RSS under `mib` (what the check is about; WASI runtimes add their own).
fn rss_below(rt: Runtime, rss: Option<f64>, mib: f64, what: &str) {
    match (rt, rss) {
        (Runtime::Native, Some(r)) => {
            eprintln!("{what}: peak RSS {r:.1} MiB (bound {mib} MiB)");
            assert!(r < mib, "{what}: peak RSS {r:.1} MiB, expected < {mib} MiB");
        }
        (Runtime::Native, None) => eprintln!("{what}: peak RSS not measured (no {GNU_TIME})"),
        _ => {}
    }
}

/// A copy of the model pair at `base` (a path without extension) as `dir/name.*`, its JSON
/// changed by `edit`; returns the .safetensors path.
fn model_variant(
    dir: &Path,
    name: &str,
    base: &Path,
    edit: impl FnOnce(&mut serde_json::Value),
) -> String {
    let json = std::fs::read_to_string(base.with_extension("json")).unwrap();
    let mut c: serde_json::Value = serde_json::from_str(&json).unwrap();
    edit(&mut c);
    let st = dir.join(format!("{name}.safetensors"));
    std::fs::write(
        st.with_extension("json"),
        serde_json::to_string(&c).unwrap(),
    )
    .unwrap();
    std::fs::copy(base.with_extension("safetensors"), &st).unwrap();
    st.display().to_string()
}

fn default_model_base() -> PathBuf {
    repo().join("models/default")
}

/// Issue 12: a count from a flag or a model file is checked against its bound before anything
/// is allocated for it (T = 1e9 aborted natively after 15.7 GB, and panicked under WASI).
#[test]
fn absurd_counts_are_refused_before_allocating() {
    let seq = otb_sequence("counts", &MAN_GT);
    let s = seq.to_str().unwrap();
    let m = model();
    let dir = tmp("counts-models");
    let tiny = fixtures().join("alex_tiny/model");
    let big_t = model_variant(&dir, "big_t", &tiny, |c| {
        c["snn"]["timesteps"] = 1_000_000_000u64.into()
    });
    let big_base = model_variant(&dir, "big_base", &tiny, |c| {
        c["tracker"]["base_size"] = 1_000_000_000u64.into()
    });
    let big_convs = model_variant(&dir, "big_convs", &default_model_base(), |c| {
        c["architecture"]["head"]["num_convs"] = 1_000_000_000u64.into()
    });
    let flag = "--timesteps 1000000000: SNN timesteps = 1000000000 exceeds the limit 1024";
    let bench = ["bench", s, "--model", &m, "--frames", "2", "--warmup", "0"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["track", s, "--model", &m, "--timesteps", "1000000000"],
            flag,
        ),
        (
            vec!["eval", s, "--model", &m, "--timesteps", "1000000000"],
            flag,
        ),
        (
            [&bench[..], &["--reps", "1", "--timesteps", "4,1000000000"]].concat(),
            flag,
        ),
        (
            [&bench[..], &["--reps", "1000000000"]].concat(),
            "--reps 1000000000 exceeds the limit 1000",
        ),
        (
            vec!["track", s, "--model", &big_t],
            "big_t.json: snn.timesteps = 1000000000 exceeds the limit 1024",
        ),
        (
            vec!["track", s, "--model", &big_convs],
            "big_convs.json: architecture.head.num_convs = 1000000000 exceeds the limit 64",
        ),
        (
            vec!["track", s, "--model", &big_base, "--mode", "ann"],
            "big_base.json: tracker.base_size = 1000000000 exceeds the limit 512",
        ),
    ];
    for rt in runtimes() {
        for (args, needle) in &cases {
            let (o, rss) = run_on(rt, args, b"");
            fails_cleanly(rt, &o, needle);
            rss_below(rt, rss, 100.0, needle);
        }
    }
}

/// Issue 13: `events` bounds the leak and shot-noise rates and the events of one frame, and
/// writes each frame's events as they come (1e4 Hz of leak took 566 MB for 4 frames before; 1e5
/// aborted natively and panicked under WASI).
#[test]
fn event_rates_and_events_per_frame_are_bounded() {
    let seq = otb_sequence("rates", &MAN_GT);
    let s = seq.to_str().unwrap();
    let d = tmp("rates-out");
    for rt in runtimes() {
        let ev = d.join(format!("{rt:?}.txt")).display().to_string();
        let cases: [(&[&str], &[&str], f64); 5] = [
            (
                &["--leak-hz", "10000"],
                &["--leak-hz = 10000 exceeds the limit 100"],
                100.0,
            ),
            (
                &["--leak-hz", "100000"],
                &["--leak-hz = 100000 exceeds the limit 100"],
                100.0,
            ),
            (
                &["--shot-noise-hz", "1000"],
                &["--shot-noise-hz = 1000 exceeds the limit 100"],
                100.0,
            ),
            // within the rate bound but at the slowest frame rate, 0.1 fps: 1e3 leak events per
            // pixel and frame, 4.7e7 in the second frame; collecting stops at the 2^22 bound
            // (64 MiB of events)
            (
                &["--leak-hz", "100", "--fps", "0.1"],
                &[
                    "0002.png: DVS events in one frame interval = ",
                    "exceeds the limit 4194304",
                ],
                160.0,
            ),
            // slower than that is refused by name (harden2 item 12: frame rates are bounded)
            (
                &["--leak-hz", "100", "--fps", "0.01"],
                &["--fps = 0.01 is outside [0.1, 1000]"],
                100.0,
            ),
        ];
        for (extra, needles, mib) in cases {
            let args = [&["events", s, "-o", &ev][..], extra].concat();
            let (o, rss) = run_on(rt, &args, b"");
            for needle in needles {
                fails_cleanly(rt, &o, needle);
            }
            rss_below(rt, rss, mib, needles[0]);
        }
    }
    // the highest rates allowed, at 30 fps: about 3 + 3 events per pixel and frame, streamed
    let ev = d.join("ok.txt");
    let args = [
        "events",
        s,
        "-o",
        ev.to_str().unwrap(),
        "--leak-hz",
        "100",
        "--shot-noise-hz",
        "100",
    ];
    let (o, rss) = run_on(Runtime::Native, &args, b"");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&ev).unwrap();
    let times: Vec<f64> = text
        .lines()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(times.len() > 1_500_000, "{}", times.len());
    assert!(times.windows(2).all(|w| w[0] <= w[1]));
    // written frame by frame: the peak holds one frame's events, not the file's 43 MB
    rss_below(Runtime::Native, rss, 60.0, "events at the highest rates");
}

/// A VOT-layout sequence (frames beside `groundtruth.txt`) of the fixture frames.
fn vot_sequence(name: &str, gt: &[String]) -> PathBuf {
    let d = tmp(name).join("vot_man");
    std::fs::create_dir_all(&d).unwrap();
    for i in 1..=10 {
        let f = format!("{i:04}.png");
        std::fs::copy(fixtures().join("frames/OTB_Man").join(&f), d.join(&f)).unwrap();
    }
    std::fs::write(d.join("groundtruth.txt"), gt.join("\n") + "\n").unwrap();
    d
}

/// `x,y,w,h` as VOT's 8-value corner polygon.
fn corners(rect: &str) -> String {
    let v: Vec<f64> = rect.split(',').map(|t| t.parse().unwrap()).collect();
    let (x, y, w, h) = (v[0], v[1], v[2], v[3]);
    format!("{x},{y},{},{y},{},{},{x},{}", x + w, x + w, y + h, y + h)
}

/// Issue 14: a ground-truth line has 4 values (x,y,w,h) or 8 (VOT's corners), else the file and
/// line are named; a polygon without area is an error too (10 values were read as a polygon).
#[test]
fn ground_truth_lines_take_4_or_8_values_and_polygons_with_area() {
    let row = |n: usize| {
        (0..n)
            .map(|i| (40 + i % 30).to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut seqs = Vec::new();
    for (line, n) in [(1, 10), (3, 12), (5, 100)] {
        let mut gt: Vec<String> = MAN_GT.iter().map(|s| s.to_string()).collect();
        gt[line - 1] = if n == 10 {
            // the line: two boxes run together
            "69,48,26,39,70,50,26,39,71,50".into()
        } else {
            row(n)
        };
        let gt: Vec<&str> = gt.iter().map(|s| s.as_str()).collect();
        let d = otb_sequence(&format!("gt{n}"), &gt);
        let needle =
            format!("groundtruth_rect.txt: line {line}: {n} values; expected 4 (x,y,w,h) or 8");
        seqs.push((d, needle));
    }
    let polys: Vec<String> = MAN_GT.iter().map(|r| corners(r)).collect();
    let good = vot_sequence("gt-vot", &polys);
    for (line, bad) in [
        (1, "69,48,69,48,69,48,69,48"),
        (2, "70,50,80,60,90,70,100,80"),
    ] {
        let mut p = polys.clone();
        p[line - 1] = bad.into();
        let d = vot_sequence(&format!("gt-degenerate-{line}"), &p);
        seqs.push((
            d,
            format!("groundtruth.txt: line {line}: degenerate polygon {bad}: zero area"),
        ));
    }
    let m = model();
    for rt in runtimes() {
        for (d, needle) in &seqs {
            let s = d.to_str().unwrap();
            let (o, _) = run_on(rt, &["track", s, "--model", &m, "--mode", "ann"], b"");
            fails_cleanly(rt, &o, needle);
        }
        // 8-value polygons of the same boxes start from the same place (pysot's axis-aligned box)
        let out = good.parent().unwrap().join(format!("{rt:?}.txt"));
        let args = track_ann(good.to_str().unwrap(), &out, &[]);
        let args: Vec<&str> = args.iter().map(|a| a.as_str()).collect();
        let (o, _) = run_on(rt, &args, b"");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let b = boxes(&out);
        assert_eq!(b.len(), 10);
        let c = (b[0][0] + b[0][2] / 2.0, b[0][1] + b[0][3] / 2.0);
        assert!(
            (c.0 - 82.0).abs() < 1.0 && (c.1 - 67.5).abs() < 1.0,
            "{:?}",
            b[0]
        );
    }
}

/// A valid `w x h` 1-bit grey PNG written row by row (a few hundred KB for 20000x20000; decoded,
/// 400 MB of grey).
fn big_png(path: &Path, w: u32, h: u32) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut e = png::Encoder::new(f, w, h);
    e.set_color(png::ColorType::Grayscale);
    e.set_depth(png::BitDepth::One);
    e.set_compression(png::Compression::Fast);
    let mut s = e.write_header().unwrap().into_stream_writer().unwrap();
    let row = vec![0u8; w.div_ceil(8) as usize];
    for _ in 0..h {
        s.write_all(&row).unwrap();
    }
    s.finish().unwrap();
}

/// Issue 15: an image's size is read from its header and refused past the bound Y4M has too,
/// before any pixel is decoded (a 20000x20000 PNG took 1.96 GB natively, 2.8 GB under WASI).
#[test]
fn frame_sizes_are_checked_from_the_header_before_decoding() {
    let seq = otb_sequence("huge", &MAN_GT);
    big_png(&seq.join("img/0001.png"), 20000, 20000);
    let s = seq.to_str().unwrap();
    let m = model();
    let y4m = b"YUV4MPEG2 W20000 H20000 F30:1 C420jpeg\nFRAME\n";
    for rt in runtimes() {
        let (o, rss) = run_on(rt, &["track", s, "--model", &m, "--mode", "ann"], b"");
        fails_cleanly(
            rt,
            &o,
            "0001.png: frame width = 20000 exceeds the limit 16384",
        );
        rss_below(rt, rss, 100.0, "20000x20000 PNG");
        // the same bound as a Y4M stream's
        let args = ["track", "-", "--model", &m, "--init", "1,1,5,5"];
        let (o, _) = run_on(rt, &args, y4m);
        fails_cleanly(
            rt,
            &o,
            "Y4M header: frame width = 20000 exceeds the limit 16384",
        );
    }
}

/// The fixture frames as JPEGs (quality 90) in an OTB layout.
fn jpeg_sequence(name: &str) -> PathBuf {
    let d = tmp(name).join("OTB_Man");
    std::fs::create_dir_all(d.join("img")).unwrap();
    for i in 1..=10 {
        let img = image::open(fixtures().join(format!("frames/OTB_Man/{i:04}.png")))
            .unwrap()
            .to_rgb8();
        let mut jpg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 90)
            .encode_image(&img)
            .unwrap();
        std::fs::write(d.join("img").join(format!("{i:04}.jpg")), jpg).unwrap();
    }
    std::fs::write(d.join("groundtruth_rect.txt"), MAN_GT.join("\n") + "\n").unwrap();
    d
}

/// Issue 16: a truncated JPEG is an error (it decoded with grey in place of the missing rows);
/// the frames before it keep their results.
#[test]
fn a_truncated_jpeg_is_an_error() {
    let seq = jpeg_sequence("jpeg");
    let out = seq.parent().unwrap().join("res.txt");
    let o = run(&track_ann(seq.to_str().unwrap(), &out, &[]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(boxes(&out).len(), 10);
    let f = seq.join("img/0004.jpg");
    let jpg = std::fs::read(&f).unwrap();
    for keep in [jpg.len() / 2, jpg.len() - 2] {
        std::fs::write(&f, &jpg[..keep]).unwrap();
        let o = run(&track_ann(seq.to_str().unwrap(), &out, &[]));
        fails_cleanly(Runtime::Native, &o, "0004.jpg: truncated JPEG");
        assert_eq!(boxes(&out).len(), 3, "frames 1-3 are kept");
    }
}

/// The default model with its first threshold tensor's first value set to `v`.
fn default_model_with_threshold(dir: &Path, name: &str, v: f32) -> (String, String) {
    let st = model_variant(dir, name, &default_model_base(), |_| {});
    let mut b = std::fs::read(&st).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    let (tensor, info) = header
        .as_object()
        .unwrap()
        .iter()
        .find(|(k, _)| k.starts_with("snn.threshold."))
        .unwrap();
    assert_eq!(info["dtype"], "F32");
    let at = 8 + n + info["data_offsets"][0].as_u64().unwrap() as usize;
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
    std::fs::write(&st, b).unwrap();
    (st, tensor.clone())
}

/// Issue 16: SNN thresholds <= 0 and `qcfs_levels` 0 in a model are errors naming the tensor or
/// field (they loaded and ran before).
#[test]
fn thresholds_and_qcfs_levels_are_checked() {
    let seq = otb_sequence("thresholds", &MAN_GT);
    let s = seq.to_str().unwrap();
    let dir = tmp("threshold-models");
    for (name, v) in [("zero", 0.0), ("negative", -1.0)] {
        let (st, tensor) = default_model_with_threshold(&dir, name, v);
        let o = run(&["track", s, "--model", &st]);
        fails_cleanly(
            Runtime::Native,
            &o,
            &format!("{name}.safetensors: tensor `{tensor}` holds threshold {v} at index 0; SNN thresholds must be > 0"),
        );
    }
    let q0 = model_variant(&dir, "qcfs0", &default_model_base(), |c| {
        c["snn"]["qcfs_levels"] = 0.into()
    });
    fails_cleanly(
        Runtime::Native,
        &run(&["track", s, "--model", &q0, "--mode", "ann"]),
        "qcfs0.json: invalid model config: snn.qcfs_levels = 0 must be >= 1",
    );
    // issue item 13: a count past its bound (it loaded before)
    let qmax = model_variant(&dir, "qcfsmax", &default_model_base(), |c| {
        c["snn"]["qcfs_levels"] = u32::MAX.into()
    });
    fails_cleanly(
        Runtime::Native,
        &run(&["track", s, "--model", &qmax, "--mode", "ann"]),
        "qcfsmax.json: snn.qcfs_levels = 4294967295 exceeds the limit 1024",
    );
}

/// Issue item 11: a Y4M header tag that starts with a multi-byte character used to panic (exit
/// 101, `str::split_at(1)`); the header is read as bytes now, and any odd tag is an error naming it,
/// in every runtime.
#[test]
fn damaged_y4m_headers_are_errors_not_panics() {
    for rt in runtimes() {
        for (header, needle) in [
            (
                &b"YUV4MPEG2 W320 H240 \xc3\xa9x"[..],
                "`\u{e9}x` is not a tag",
            ),
            (b"YUV4MPEG2 W320 H240 \xe2\x82\xac", "is not a tag"),
            (b"YUV4MPEG2 W320 H240 \xff", "is not a tag"),
            (b"YUV4MPEG2 W\xc3\xa9 H240", "lacks a valid W (width)"),
            (
                b"YUV4MPEG2 W320 H240 F\xc3\xa9:1",
                "is not two whole numbers N:D",
            ),
            (b"YUV4MPEG2 W320 H240 C\xc3\xa9", "is not supported"),
        ] {
            let mut input = header.to_vec();
            input.extend_from_slice(b"\nFRAME\n");
            let o = run_on(
                rt,
                &["track", "-", "--mode", "ann", "--init", "1,1,5,5"],
                &input,
            )
            .0;
            fails_cleanly(rt, &o, needle);
            fails_cleanly(rt, &o, "stdin: ");
        }
    }
}

/// Issue item 13: a sequence of 1x1 images used to "track" a 10x10 box at a high score (the
/// tracker's minimum box on a frame with nothing in it). Frames below 16x16 are errors naming the
/// input now, in every runtime; 16x16 is tracked.
#[test]
fn frames_smaller_than_the_tracker_takes_are_errors() {
    let out = tmp("tiny-out").join("out.txt");
    for rt in runtimes() {
        let o = run_on(
            rt,
            &["track", "-", "--mode", "ann", "--init", "0,0,1,1"],
            b"YUV4MPEG2 W1 H1 C444\nFRAME\n\x80\x80\x80FRAME\n\x80\x80\x80",
        )
        .0;
        fails_cleanly(
            rt,
            &o,
            "frame is 1x1: the tracker needs at least 16x16 pixels",
        );
    }
    // image folders: the tracker refuses the frame, naming it
    let d = tmp("tiny-seq");
    for i in 1..=3 {
        image::RgbImage::from_pixel(1, 1, image::Rgb([128, 128, 128]))
            .save(d.join(format!("{i:04}.png")))
            .unwrap();
    }
    let o = run(&track_ann(
        d.to_str().unwrap(),
        &out,
        &["--init", "0,0,1,1"],
    ));
    fails_with(&o, "frame is 1x1: the tracker needs at least 16x16 pixels");
    fails_with(&o, "0001.png");
    // the smallest frame it takes is tracked
    let d = tmp("small-seq");
    for i in 1..=3 {
        image::RgbImage::from_fn(16, 16, |x, y| {
            image::Rgb([(x * 16) as u8, (y * 16) as u8, 90])
        })
        .save(d.join(format!("{i:04}.png")))
        .unwrap();
    }
    let o = run(&track_ann(
        d.to_str().unwrap(),
        &out,
        &["--init", "4,4,8,8"],
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Issue 16: a negative event time names its line; an initial box larger than the frame and
/// `--tracker =DIR` (no name) are errors (all three ran to exit 0 before).
#[test]
fn negative_event_times_oversized_init_boxes_and_unnamed_trackers_are_errors() {
    let seq = otb_sequence("silent", &MAN_GT);
    let s = seq.to_str().unwrap();
    let d = tmp("silent-out");
    let ev = d.join("ev.txt");
    std::fs::write(&ev, "# t x y p\n-0.5 2 2 1\n0.0 1 1 1\n0.01 3 3 1\n").unwrap();
    let fm = fusion_model();
    let o = run(&[
        "track",
        s,
        "--model",
        &fm,
        "--mode",
        "ann",
        "--events",
        ev.to_str().unwrap(),
    ]);
    fails_cleanly(
        Runtime::Native,
        &o,
        "ev.txt: line 2: timestamp -0.5 is negative",
    );
    let m = model();
    let out = d.join("out.txt");
    let o = run(&track_ann(s, &out, &["--init", "0,0,300,100"]));
    fails_cleanly(
        Runtime::Native,
        &o,
        "0001.png: the initial box [0, 0, 300, 100] is larger than the 241x193 frame",
    );
    let o = run(&[
        "bench",
        s,
        "--model",
        &m,
        "--frames",
        "2",
        "--reps",
        "1",
        "--init",
        "0,0,100,200",
    ]);
    fails_cleanly(Runtime::Native, &o, "larger than the 241x193 frame");
    // a box that only reaches past an edge (a target entering the view) still starts
    let o = run(&track_ann(s, &out, &["--init", "200,150,60,60"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // results to score: the ground truth itself
    let results = d.join("results");
    std::fs::create_dir_all(&results).unwrap();
    std::fs::write(results.join("OTB_Man.txt"), MAN_GT.join("\n") + "\n").unwrap();
    let r = results.display().to_string();
    let report = d.join("report").display().to_string();
    let ok = run(&[
        "eval",
        s,
        "--tracker",
        &format!("gt={r}"),
        "--report",
        &report,
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    for (spec, needle) in [
        (format!("={r}"), "the NAME before `=` is empty"),
        (format!(" ={r}"), "the NAME before `=` is empty"),
        ("gt=".to_string(), "the RESULTS_DIR after `=` is empty"),
    ] {
        let o = run(&[
            "eval",
            s,
            "--tracker",
            "spiketrack",
            "--model",
            &m,
            "--tracker",
            &spec,
            "--report",
            &report,
        ]);
        fails_cleanly(Runtime::Native, &o, needle);
        // refused before our tracker ran over the dataset
        assert!(
            !String::from_utf8_lossy(&o.stderr).contains("OTB_Man: "),
            "{spec}"
        );
    }
}

/// `detect` with the embedded detector on the author's sample (the fixture is sample_3.jpg as the
/// 352x352 network input, `models/reference/make_fastestdet_fixture.py`): the two people at about
/// 0.9 in the ANN, one JSON line with the op counts, the SNN's fields; bad inputs exit 1 naming
/// them. Natively and, with SPIKETRACK_WASM, under node:wasi and wasmtime.
#[test]
fn detect_finds_people_and_fails_cleanly() {
    let img = fixtures().join("fastestdet/sample_3_input.png");
    let img = img.to_str().unwrap();
    let dir = tmp("detect");
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    std::fs::copy(
        repo().join("models/detector/fastestdet.json"),
        dir.join("bad.json"),
    )
    .unwrap();
    for rt in runtimes() {
        let (o, _) = run_on(rt, &["detect", img, "--mode", "ann", "--json"], b"");
        assert!(
            o.status.success(),
            "{rt:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let line: serde_json::Value =
            serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
        assert_eq!(
            (line["width"].as_u64(), line["height"].as_u64()),
            (Some(352), Some(352))
        );
        assert_eq!(line["mode"], "ann");
        assert!(line["macs"].as_u64().unwrap() > 100_000_000);
        let people: Vec<&serde_json::Value> = line["detections"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| d["class"] == "person")
            .collect();
        assert!(people.len() >= 2, "{rt:?}: {line}");
        for p in &people[..2] {
            let s = p["score"].as_f64().unwrap();
            assert!((s - 0.9).abs() < 0.02, "{rt:?}: {p}");
            assert_eq!(p["box"].as_array().unwrap().len(), 4);
        }
        let (o, _) = run_on(
            rt,
            &[
                "detect",
                img,
                "--timesteps",
                "2",
                "--class",
                "person",
                "--json",
            ],
            b"",
        );
        assert!(
            o.status.success(),
            "{rt:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let line: serde_json::Value =
            serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
        assert_eq!(
            (line["mode"].as_str(), line["timesteps"].as_u64()),
            (Some("snn"), Some(2))
        );
        assert_eq!(line["schedule"], "time_stepped");
        assert!(
            line["acs"].as_u64().unwrap() > 0 && line["membrane_updates"].as_u64().unwrap() > 0
        );
        let (o, _) = run_on(rt, &["detect", "/nonexistent/x.jpg"], b"");
        fails_cleanly(rt, &o, "/nonexistent/x.jpg");
        let (o, _) = run_on(rt, &["detect", img, "--class", "unicorn"], b"");
        fails_cleanly(rt, &o, "unicorn");
        let (o, _) = run_on(rt, &["detect", img, "--model", bad.to_str().unwrap()], b"");
        fails_cleanly(rt, &o, "corrupt weights");
        let (o, _) = run_on(rt, &["detect", img, "--timesteps", "0"], b"");
        fails_cleanly(rt, &o, "timesteps");
    }
}

/// The tensor names of a safetensors file (its JSON header).
fn tensor_names(p: &Path) -> Vec<String> {
    let b = std::fs::read(p).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let h: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    h.as_object()
        .unwrap()
        .keys()
        .filter(|k| *k != "__metadata__")
        .cloned()
        .collect()
}

#[test]
fn detector_threshold_calibration_writes_a_detector_that_runs_and_refuses_bad_percentiles() {
    // one image; thresholds at the channel-wise 99th percentile, at the maximum (100), and at
    // twice the maximum (--headroom 2)
    let img = fixtures().join("fastestdet/sample_3_input.png");
    let img = img.to_str().unwrap();
    let dir = tmp("detect-calibrate");
    let mut files = Vec::new();
    for (pct, headroom) in [("99", "1"), ("100", "1"), ("100", "2")] {
        let out = dir.join(format!("det_{pct}_{headroom}.safetensors"));
        std::fs::copy(
            repo().join("models/detector/fastestdet.json"),
            out.with_extension("json"),
        )
        .unwrap();
        let o = run(&[
            "detect",
            img,
            "--calibrate",
            out.to_str().unwrap(),
            "--percentile",
            pct,
            "--headroom",
            headroom,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert!(err.contains("calibrated 68 sites on 1 images"), "{err}");
        // the core's own reader: the snn.threshold.<site> tensors, by site
        let th = Weights::from_safetensors(&std::fs::read(&out).unwrap())
            .unwrap()
            .take_thresholds()
            .0;
        assert_eq!(th.len(), 68);
        files.push((out, th));
    }
    // per channel, a percentile is at most the maximum, and below it somewhere
    let (mut below, mut total) = (0usize, 0usize);
    for (name, p99) in &files[0].1 {
        let max = &files[1].1[name];
        assert_eq!(p99.len(), max.len(), "{name}");
        for (a, b) in p99.iter().zip(max) {
            assert!(
                a.is_finite() && *a > 0.0 && a <= b,
                "{name}: {a} against {b}"
            );
            below += usize::from(a < b);
            total += 1;
        }
    }
    assert!(
        below * 2 > total,
        "{below} of {total} channels below the maximum"
    );
    // --headroom 2: the maximum twice over, but a silent channel's threshold stays
    for (name, max) in &files[1].1 {
        for (a, b) in files[2].1[name].iter().zip(max) {
            let want = if *b >= 1e6 { *b } else { 2.0 * b };
            assert_eq!(*a, want, "{name}");
        }
    }
    let out = dir.join("bad_headroom.safetensors");
    for bad in ["--headroom=0", "--headroom=-1", "--headroom=inf"] {
        let o = run(&["detect", img, "--calibrate", out.to_str().unwrap(), bad]);
        fails_with(&o, "headroom");
        assert!(!out.exists(), "{bad} wrote {}", out.display());
    }
    let o = run(&["detect", img, "--headroom", "2"]);
    fails_with(&o, "--calibrate");
    // the written detector runs in the time-stepped mode
    let o = run(&[
        "detect",
        img,
        "--model",
        files[0].0.to_str().unwrap(),
        "--timesteps",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.join("bad.safetensors");
    for pct in ["0", "100.5", "-3"] {
        let flag = format!("--percentile={pct}");
        let o = run(&["detect", img, "--calibrate", out.to_str().unwrap(), &flag]);
        fails_with(&o, "--percentile");
        assert!(!out.exists(), "--percentile {pct} wrote {}", out.display());
    }
}

#[test]
fn bias_calibration_writes_models_that_run_and_refuses_bad_requests() {
    // the tracker: the fixture preset (no thresholds: it gets them from the same pairs) on the
    // fixture sequence, T = 4, 2 pairs (frames 3 and 6 against frame 0)
    let seq = otb_sequence("calibrate", &MAN_GT);
    let dir = tmp("calibrate-out");
    let out = dir.join("cal");
    let o = run(&[
        "calibrate",
        seq.to_str().unwrap(),
        "--model",
        &model(),
        "--timesteps",
        "4",
        "--every",
        "3",
        "--pairs",
        "2",
        "-o",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("bias-calibrated") && err.contains("on 2 pairs"),
        "{err}"
    );
    let names = tensor_names(&out.with_extension("safetensors"));
    let biases = names.iter().filter(|n| n.starts_with("snn.bias.")).count();
    let thresholds = names
        .iter()
        .filter(|n| n.starts_with("snn.threshold."))
        .count();
    assert!(
        biases > 0 && biases == thresholds,
        "{biases} biases, {thresholds} thresholds"
    );
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
            .unwrap();
    let prov = &cfg["provenance"]["bias_calibration"];
    assert_eq!(prov["pairs"], serde_json::json!(["OTB_Man:3", "OTB_Man:6"]));
    assert!(
        prov["report"]["error_after"].as_f64().unwrap()
            < prov["report"]["error_before"].as_f64().unwrap()
    );
    let res = dir.join("res.txt");
    let o = run(&[
        "track",
        seq.to_str().unwrap(),
        "--model",
        out.with_extension("safetensors").to_str().unwrap(),
        "--timesteps",
        "4",
        "--output",
        res.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(boxes(&res).len(), 10);
    let base = ["calibrate", seq.to_str().unwrap(), "--model"];
    let o = run(&[&base[..], &[&model(), "--pairs", "0", "-o", "x"]].concat());
    fails_with(&o, "--pairs");
    let o = run(&[&base[..], &[&fusion_model(), "-o", "x"]].concat());
    fails_with(&o, "fusion");
    let o = run(&[&base[..], &[&model(), "--every", "20", "-o", "x"]].concat());
    fails_with(&o, "shorter than --every 20");
    let bare = tmp("calibrate-bare");
    std::fs::copy(
        fixtures().join("frames/OTB_Man/0001.png"),
        bare.join("0001.png"),
    )
    .unwrap();
    let o = run(&[
        "calibrate",
        bare.to_str().unwrap(),
        "--model",
        &model(),
        "-o",
        "x",
    ]);
    fails_with(&o, "ground truth");

    // the detector: one image at T = 2, written beside a copy of its JSON, then run from it
    let img = fixtures().join("fastestdet/sample_3_input.png");
    let img = img.to_str().unwrap();
    let det = dir.join("det.safetensors");
    std::fs::copy(
        repo().join("models/detector/fastestdet.json"),
        det.with_extension("json"),
    )
    .unwrap();
    let o = run(&[
        "detect",
        img,
        "--timesteps",
        "2",
        "--calibrate-bias",
        det.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("bias-calibrated 68 sites on 1 images"),
        "{err}"
    );
    let names = tensor_names(&det);
    assert_eq!(
        names.iter().filter(|n| n.starts_with("snn.bias.")).count(),
        68
    );
    let o = run(&[
        "detect",
        img,
        "--model",
        det.to_str().unwrap(),
        "--timesteps",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&[
        "detect",
        img,
        "--mode",
        "ann",
        "--calibrate-bias",
        det.to_str().unwrap(),
    ]);
    fails_with(&o, "time-stepped");
    let o = run(&[
        "detect",
        img,
        "--schedule",
        "layerwise",
        "--calibrate-bias",
        det.to_str().unwrap(),
    ]);
    fails_with(&o, "time-stepped");
}

/// `--threads`: the default model's time-stepped boxes and per-frame op counts are the same with 1
/// and 2 threads natively, under WASI only one thread is accepted, and 0 or too many are refused.
#[test]
fn threads_change_no_box_and_bad_counts_are_refused() {
    let seq = otb_sequence("threads", &MAN_GT);
    let mut got = Vec::new();
    for n in ["1", "2"] {
        let out = seq.parent().unwrap().join(format!("res{n}.txt"));
        let o = run(&[
            "--threads",
            n,
            "track",
            seq.to_str().unwrap(),
            "--timesteps",
            "4",
            "--json",
            "--output",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // the records without their timings
        let counts: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| {
                let mut r: serde_json::Value = serde_json::from_str(l).unwrap();
                r.as_object_mut().unwrap().remove("ms");
                r
            })
            .collect();
        assert_eq!(counts.len(), 10);
        got.push((std::fs::read_to_string(&out).unwrap(), counts));
    }
    assert_eq!(got[0], got[1]);
    fails_with(
        &run(&["--threads", "0", "track", "x"]),
        "--threads 0: must be 1 to 256",
    );
    fails_with(&run(&["track", "x", "--threads", "257"]), "--threads 257");
    for rt in runtimes().into_iter().filter(|&r| r != Runtime::Native) {
        let mut c = command(rt);
        c.args(["--threads", "2", "track", "x"]);
        let o = output(c, None);
        fails_with(&o, "has no threads");
    }
}
