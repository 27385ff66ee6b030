//! `spiketrack listen` end to end on the committed pyroomacoustics clips
//! (`crate/spiketrack/tests/fixtures/audio`, written by `tests/audio/generate.py --fixtures`): a WAV
//! file, the same samples as raw PCM and as a WAV stream on stdin give the same lines; every bad
//! input exits 1 with a message naming the input. Natively, and under node:wasi and wasmtime when
//! `SPIKETRACK_WASM` names the wasm32-wasip1 build (tests/cli/run.sh sets it), with identical output.
mod common;

use common::{command, output, repo, runtimes, Runtime};
use std::path::PathBuf;
use std::process::Output;

fn clip(name: &str) -> PathBuf {
    repo()
        .join("crate/spiketrack/tests/fixtures/audio")
        .join(name)
}

fn run(rt: Runtime, args: &[&str], stdin: Option<&[u8]>) -> Output {
    let mut c = command(rt);
    c.arg("listen").args(args);
    output(c, stdin)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("spiketrack-listen-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn a_wav_file_prints_one_wake_and_block_lines() {
    let wav = clip("respeaker4_white.wav");
    let w = wav.to_str().unwrap();
    let mut outputs = Vec::new();
    for rt in runtimes() {
        let o = run(rt, &[w, "--array", "respeaker4", "--json"], None);
        assert!(o.status.success(), "{rt:?}: {}", text(&o.stderr));
        let lines: Vec<serde_json::Value> = text(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let wakes: Vec<_> = lines.iter().filter(|l| l["event"] == "wake").collect();
        assert_eq!(wakes.len(), 1, "{rt:?}");
        let wk = wakes[0];
        for k in [
            "azimuth_deg",
            "bearing_deg",
            "confidence",
            "start_s",
            "end_s",
            "decided_s",
        ] {
            assert!(wk[k].is_number(), "{k}: {wk}");
        }
        // the true azimuth is in meta.json (87.3 degrees)
        assert!(
            (wk["azimuth_deg"].as_f64().unwrap() - 87.3).abs() < 5.0,
            "{wk}"
        );
        let blocks = lines.iter().filter(|l| l["event"] == "block").count();
        // 16 ms hops over the 1.76 s clip, the first frame ending at 32 ms
        assert_eq!(blocks, (1.76f64 / 0.016) as usize - 1, "{rt:?}");
        assert!(text(&o.stderr).contains("1 wake"));
        outputs.push(o.stdout);
    }
    // native, node:wasi and wasmtime print the same bytes
    assert!(outputs.windows(2).all(|p| p[0] == p[1]));
    // without --json: one human line
    let o = run(Runtime::Native, &[w, "--array", "respeaker4"], None);
    let t = text(&o.stdout);
    assert!(
        t.starts_with("wake ") && t.contains("azimuth") && t.lines().count() == 1,
        "{t}"
    );
}

#[test]
fn raw_pcm_and_wav_on_stdin_hear_what_the_file_hears() {
    let wav = clip("respeaker6_fan.wav");
    let bytes = std::fs::read(&wav).unwrap();
    let info = spiketrack::audio::parse_wav_header(&bytes).unwrap();
    let raw = &bytes[info.data_offset..];
    let w = wav.to_str().unwrap();
    let json = ["--array", "respeaker6", "--json", "--wakes-only"];
    for rt in runtimes() {
        let file = run(rt, &[&[w][..], &json[..]].concat(), None);
        assert!(file.status.success(), "{}", text(&file.stderr));
        assert!(text(&file.stdout).contains("\"event\":\"wake\""));
        let piped = run(
            rt,
            &[&["-", "--rate", "16000", "--channels", "6"][..], &json[..]].concat(),
            Some(raw),
        );
        assert!(piped.status.success(), "{rt:?}: {}", text(&piped.stderr));
        assert_eq!(text(&file.stdout), text(&piped.stdout), "{rt:?}");
        let as_wav = run(rt, &[&["-"][..], &json[..]].concat(), Some(&bytes));
        assert_eq!(text(&file.stdout), text(&as_wav.stdout), "{rt:?}");
        // f32 samples of the same stream
        let f32s: Vec<u8> = raw
            .chunks_exact(2)
            .flat_map(|c| (i16::from_le_bytes([c[0], c[1]]) as f32 / 32768.0).to_le_bytes())
            .collect();
        let float = run(
            rt,
            &[&["-", "--format", "f32le"][..], &json[..]].concat(),
            Some(&f32s),
        );
        assert_eq!(text(&file.stdout), text(&float.stdout), "{rt:?}");
    }
    // an array from a JSON file with the preset's geometry gives the same wake
    let geo = tmp("r6.json");
    let mics: Vec<String> = (0..6)
        .map(|i| {
            let a = (60.0 * i as f64).to_radians();
            format!("[{}, {}]", 0.0463 * a.cos(), 0.0463 * a.sin())
        })
        .collect();
    std::fs::write(&geo, format!("{{\"mics\": [{}]}}", mics.join(", "))).unwrap();
    let a = run(
        Runtime::Native,
        &[w, "--array", "respeaker6", "--json", "--wakes-only"],
        None,
    );
    let b = run(
        Runtime::Native,
        &[
            w,
            "--array",
            geo.to_str().unwrap(),
            "--json",
            "--wakes-only",
        ],
        None,
    );
    assert_eq!(text(&a.stdout), text(&b.stdout));
}

#[test]
fn bad_inputs_exit_1_naming_the_input() {
    let wav = clip("respeaker4_babble.wav");
    let bytes = std::fs::read(&wav).unwrap();
    let w = wav.to_str().unwrap();
    let truncated = tmp("truncated.wav");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3 + 1]).unwrap();
    let eight = tmp("eight.wav");
    let mut e = bytes.clone();
    e[34] = 8; // bits per sample
    std::fs::write(&eight, &e).unwrap();
    let alaw = tmp("alaw.wav");
    let mut e = bytes.clone();
    e[20] = 6;
    std::fs::write(&alaw, &e).unwrap();
    let notwav = tmp("notes.txt");
    std::fs::write(&notwav, "these are not samples\n").unwrap();
    let badgeo = tmp("bad.json");
    std::fs::write(&badgeo, r#"{"mics": [[0, 0], [0, 0]]}"#).unwrap();
    let p = |b: &PathBuf| b.to_str().unwrap().to_string();
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![p(&truncated), "--array".into(), "respeaker4".into()],
            vec!["truncated.wav", "truncated", "announces"],
        ),
        (
            vec![w.into(), "--array".into(), "respeaker6".into()],
            vec!["respeaker4_babble.wav", "4 channels", "6 microphones"],
        ),
        (
            vec![w.into(), "--array".into(), "stereo".into()],
            vec!["respeaker4_babble.wav", "4 channels", "2 microphones"],
        ),
        (
            vec![p(&eight), "--array".into(), "respeaker4".into()],
            vec!["eight.wav", "8-bit integer PCM"],
        ),
        (
            vec![p(&alaw), "--array".into(), "respeaker4".into()],
            vec!["alaw.wav", "A-law"],
        ),
        (
            vec![p(&notwav), "--array".into(), "respeaker4".into()],
            vec!["notes.txt", "not a WAV"],
        ),
        (
            vec![w.into(), "--array".into(), "kinect".into()],
            vec!["kinect", "neither a preset"],
        ),
        (
            vec![w.into(), "--array".into(), p(&badgeo)],
            vec!["bad.json", "apart"],
        ),
        (
            vec![
                w.into(),
                "--array".into(),
                "respeaker4".into(),
                "--rate".into(),
                "48000".into(),
            ],
            vec!["respeaker4_babble.wav", "16000 Hz"],
        ),
        (
            vec![
                "/no/such/file.wav".into(),
                "--array".into(),
                "respeaker4".into(),
            ],
            vec!["/no/such/file.wav", "cannot open"],
        ),
    ];
    for rt in runtimes() {
        for (args, want) in &cases {
            let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
            let o = run(rt, &a, None);
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{rt:?} {args:?}: {err}");
            for w in want {
                assert!(err.contains(w), "{rt:?} {args:?}: `{w}` not in {err}");
            }
            assert!(!err.contains("panicked"), "{err}");
        }
        // raw PCM on stdin that ends inside a sample frame: what came before is heard, then exit 1
        let info = spiketrack::audio::parse_wav_header(&bytes).unwrap();
        let raw = &bytes[info.data_offset..bytes.len() - 3];
        let o = run(rt, &["-", "--array", "respeaker4", "--json"], Some(raw));
        assert_eq!(o.status.code(), Some(1), "{rt:?}");
        assert!(
            text(&o.stderr).contains("stdin: truncated"),
            "{}",
            text(&o.stderr)
        );
        assert!(text(&o.stdout).lines().count() > 50);
        // a channel count that does not match the array
        let o = run(
            rt,
            &["-", "--array", "respeaker4", "--channels", "2"],
            Some(raw),
        );
        assert_eq!(o.status.code(), Some(1));
        assert!(text(&o.stderr).contains("stdin"), "{}", text(&o.stderr));
    }
}

/// An array file with the respeaker4 preset's microphones and `forward_deg` as given.
fn geometry(fwd: &str) -> String {
    let p = tmp(&format!("fwd-{fwd}.json"));
    std::fs::write(
        &p,
        format!(
            r#"{{"mics": [[0.0405, 0], [0, 0.0405], [-0.0405, 0], [0, -0.0405]], "forward_deg": {fwd}}}"#
        ),
    )
    .unwrap();
    p.to_str().unwrap().to_string()
}

/// The first wake line's field `key`.
fn first_wake(o: &Output, key: &str) -> f64 {
    let l = text(&o.stdout);
    let line = l
        .lines()
        .next()
        .unwrap_or_else(|| panic!("no wake: {}", text(&o.stderr)));
    let wake: serde_json::Value = serde_json::from_str(line).unwrap();
    wake[key].as_f64().unwrap()
}

/// Issue item 13: an array file with `forward_deg: 1e308` used to turn the wake at 83.2 degrees
/// into a bearing of -116 (the angle wrapped); angles beyond a full turn are errors naming the file
/// now, and a full turn either way is the same array as the preset.
#[test]
fn forward_angles_beyond_a_turn_are_errors() {
    let wav = clip("respeaker4_white.wav");
    let w = wav.to_str().unwrap();
    for rt in runtimes() {
        let base = run(
            rt,
            &[w, "--array", "respeaker4", "--json", "--wakes-only"],
            None,
        );
        assert!(base.status.success(), "{}", text(&base.stderr));
        for fwd in ["360", "-360"] {
            let o = run(
                rt,
                &[w, "--array", &geometry(fwd), "--json", "--wakes-only"],
                None,
            );
            assert!(o.status.success(), "{rt:?} {fwd}: {}", text(&o.stderr));
            let (b, b0) = (
                first_wake(&o, "bearing_deg"),
                first_wake(&base, "bearing_deg"),
            );
            assert!((b - b0).abs() < 1e-9, "{rt:?} {fwd}: {b} against {b0}");
        }
        for fwd in ["1e308", "361", "-1000", "-360.5"] {
            let g = geometry(fwd);
            let o = run(rt, &[w, "--array", &g], None);
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{rt:?} {fwd}: {err}");
            assert!(err.contains(&format!("fwd-{fwd}.json")), "{err}");
            assert!(
                err.contains("forward_deg = ") && err.contains("is outside [-360, 360]"),
                "{rt:?} {fwd}: {err}"
            );
            assert!(o.stdout.is_empty(), "{rt:?} {fwd}: {}", text(&o.stdout));
        }
    }
}

/// Issue item 13: NaN or infinite float samples used to be heard as silence (0 wakes, exit 0, no
/// word); each is an error now naming the input, the sample frame and the channel, and what came
/// before it is still heard (the utterance it ended is printed before the error).
#[test]
fn non_finite_samples_are_errors_after_what_came_before() {
    let wav = clip("respeaker4_white.wav");
    let bytes = std::fs::read(&wav).unwrap();
    let info = spiketrack::audio::parse_wav_header(&bytes).unwrap();
    let floats = |bad: Option<(usize, f32)>| -> Vec<u8> {
        let mut v: Vec<f32> = bytes[info.data_offset..]
            .chunks_exact(2)
            .map(|b| i16::from_le_bytes([b[0], b[1]]) as f32 / 32768.0)
            .collect();
        if let Some((i, x)) = bad {
            v[i] = x;
        }
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    };
    let args = [
        "-",
        "--array",
        "respeaker4",
        "--format",
        "f32le",
        "--json",
        "--wakes-only",
    ];
    for rt in runtimes() {
        // the float samples themselves hear the wake
        let base = run(rt, &args, Some(&floats(None)));
        assert!(base.status.success(), "{rt:?}: {}", text(&base.stderr));
        for (bad, shown) in [
            (f32::NAN, "NaN"),
            (f32::INFINITY, "inf"),
            (f32::NEG_INFINITY, "-inf"),
        ] {
            // early, before any wake: nothing heard, the error
            let o = run(rt, &args, Some(&floats(Some((4 * 1000 + 2, bad)))));
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{rt:?} {shown}: {err}");
            assert!(
                err.contains(&format!(
                    "stdin: audio sample frame 1000, channel 2 is {shown}: samples must be finite"
                )),
                "{rt:?}: {err}"
            );
            assert!(o.stdout.is_empty(), "{rt:?}: {}", text(&o.stdout));
        }
        // after the speech ended, before its wake is decided (one utterance gap later): the
        // stream's error closes the open utterance, so the wake is still printed, with the same
        // direction and interval, then the error
        let ended = (first_wake(&base, "end_s") * 16000.0).round() as usize;
        let at = ended + 3200; // 0.2 s: past the VAD hangover (96 ms), within the utterance gap
        assert!(
            4 * at < (bytes.len() - info.data_offset) / 2,
            "the clip changed: the speech ends at frame {ended}"
        );
        let o = run(rt, &args, Some(&floats(Some((4 * at, f32::NAN)))));
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{rt:?}: {err}");
        assert!(
            err.contains(&format!("stdin: audio sample frame {at}, channel 0 is NaN")),
            "{rt:?}: {err}"
        );
        assert_eq!(
            text(&o.stdout).lines().count(),
            1,
            "{rt:?}: {}",
            text(&o.stdout)
        );
        for key in ["azimuth_deg", "start_s", "end_s"] {
            assert_eq!(
                first_wake(&o, key),
                first_wake(&base, key),
                "{rt:?}: the wake is kept ({key})"
            );
        }
        assert!(err.contains("1 wake"), "{rt:?}: {err}");
    }
}
