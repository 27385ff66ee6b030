//! `spiketrack listen`: wake events (speech, its direction) from a microphone array's recording, a
//! multichannel WAV file or raw PCM on stdin (`arecord -D hw:1 -c 4 -r 16000 -f S16_LE | spiketrack
//! listen - --array respeaker4`). Every number comes from the core's `audio::Listener`; this file
//! reads bytes, checks them against the array and prints.
use crate::source::read_some;
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::audio::{
    parse_wav_header, Heard, ListenConfig, Listener, MicArray, PcmSpec, Piece, SampleFormat, Wake,
};
use std::io::{Read, Write};
use std::path::PathBuf;

/// How raw PCM is laid out (`listen`, `robot`); a WAV header says its own and must agree.
#[derive(clap::Args)]
pub struct PcmArgs {
    /// Sample rate of raw PCM, Hz (a WAV header says its own; given with a WAV it must agree).
    #[arg(long)]
    pub rate: Option<u32>,
    /// Channels of raw PCM (default: the array's microphones; with a WAV it must agree).
    #[arg(long)]
    pub channels: Option<usize>,
    /// Sample format of raw PCM: s16le, s24_3le, s32le or f32le.
    #[arg(long, default_value = "s16le")]
    pub format: String,
}

#[derive(clap::Args)]
pub struct ListenArgs {
    /// A WAV file (16/24/32-bit PCM or 32-bit float, one channel per microphone), or `-` for stdin
    /// (raw PCM, or a WAV stream when it starts with a RIFF header).
    input: String,
    /// The microphone array: a preset (stereo, respeaker4, respeaker6) or a JSON file
    /// `{"mics": [[x, y], ...], "forward_deg": 0}` (metres, channel order).
    #[arg(long)]
    array: String,
    #[command(flatten)]
    pcm: PcmArgs,
    /// Read INPUT as raw PCM even when it is a file.
    #[arg(long)]
    raw: bool,
    /// One JSON line per wake and per analysis frame (16 ms) on stdout.
    #[arg(long)]
    json: bool,
    /// With --json: wake lines only.
    #[arg(long)]
    wakes_only: bool,
    /// With --json: also one line per piece (a detector event; an utterance's words split by
    /// pauses are several pieces and one wake), `{"event":"piece",...}`, even with --wakes-only.
    #[arg(long)]
    pieces: bool,
    /// Listener settings as JSON (`audio::ListenConfig`: frame_s, hop_s, band_hz, vad {...}, srp {...});
    /// unset fields keep their defaults.
    #[arg(long)]
    config: Option<String>,
}

/// Where the bytes come from, named for messages.
struct Input {
    name: String,
    reader: Box<dyn Read>,
}

fn read_full(r: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match read_some(r, &mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// Largest WAV header read before giving up (chunks before `data`: LIST, bext, ...).
const MAX_HEADER: usize = 1 << 20;

/// A microphone array's stream: a WAV file, or raw PCM / a WAV stream on stdin, decoded to
/// interleaved float samples block by block (shared by `listen` and `robot`).
pub struct AudioStream {
    input: Input,
    /// Rate and channels.
    pub spec: PcmSpec,
    format: SampleFormat,
    remaining: Option<u64>,
    pending: Vec<u8>,
    buf: Vec<u8>,
    eof: bool,
    /// Sample frames decoded so far.
    pub frames: u64,
}

impl AudioStream {
    /// Opens `input` (a WAV file, or `-` for stdin) and reads its header (a WAV) or takes the raw
    /// settings (`raw`: raw PCM even from a file); `mics` is the array's channel count (the raw
    /// default).
    pub fn open(input: &str, raw: bool, o: &PcmArgs, mics: usize) -> Result<AudioStream> {
        let path = input;
        let mut input = if path == "-" {
            Input {
                name: "stdin".into(),
                reader: Box::new(std::io::stdin().lock()),
            }
        } else {
            let p = PathBuf::from(path);
            let f =
                std::fs::File::open(&p).with_context(|| format!("{}: cannot open", p.display()))?;
            Input {
                name: p.display().to_string(),
                reader: Box::new(std::io::BufReader::with_capacity(1 << 16, f)),
            }
        };
        let name = input.name.clone();
        // the first bytes decide: a RIFF header or raw samples
        let mut head = vec![0u8; 12];
        let got =
            read_full(&mut input.reader, &mut head).with_context(|| format!("{name}: read"))?;
        head.truncate(got);
        let is_wav = !raw && head.starts_with(b"RIFF");
        let (spec, format, remaining, pending) = if is_wav {
            let (info, rest) = read_wav_header(&mut input, head)?;
            if let Some(r) = o.rate.filter(|&r| r != info.spec.rate) {
                bail!(
                    "{name}: the WAV is at {} Hz, not --rate {r}",
                    info.spec.rate
                );
            }
            if let Some(c) = o.channels.filter(|&c| c != info.spec.channels) {
                bail!(
                    "{name}: the WAV has {} channels, not --channels {c}",
                    info.spec.channels
                );
            }
            (info.spec, info.format, info.data_len, rest)
        } else {
            if path != "-" && !raw {
                bail!(
                    "{name}: not a WAV file (no RIFF/WAVE header); for raw PCM add --raw (or pipe it to `-`)"
                );
            }
            let spec = PcmSpec {
                rate: o.rate.unwrap_or(16000),
                channels: o.channels.unwrap_or(mics),
            };
            let format =
                SampleFormat::parse(&o.format).with_context(|| format!("{name}: --format"))?;
            (spec, format, None, head)
        };
        spec.validate().with_context(|| name.clone())?;
        Ok(AudioStream {
            input,
            spec,
            format,
            remaining,
            pending,
            buf: Vec::new(),
            eof: false,
            frames: 0,
        })
    }

    /// The input's name, for messages.
    pub fn name(&self) -> &str {
        &self.input.name
    }

    /// Reads up to `max_frames` sample frames (blocking until they arrive or the stream ends) into
    /// `out` as interleaved floats; returns the frames read (0 at the end). A stream that ends
    /// inside a sample frame or short of its WAV header's length is an error.
    pub fn read(&mut self, max_frames: usize, out: &mut Vec<f32>) -> Result<usize> {
        let name = self.input.name.clone();
        let frame_bytes = self.format.bytes() * self.spec.channels;
        let block = frame_bytes * max_frames.max(1);
        let want = self.remaining.map_or(block, |r| (r as usize).min(block));
        if self.buf.len() < block {
            self.buf.resize(block, 0);
        }
        while self.pending.len() < want && !self.eof {
            let n = read_some(
                &mut self.input.reader,
                &mut self.buf[..want - self.pending.len()],
            )
            .with_context(|| format!("{name}: read"))?;
            match n {
                0 => self.eof = true,
                k => self.pending.extend_from_slice(&self.buf[..k]),
            }
        }
        let take = self.pending.len().min(want) / frame_bytes * frame_bytes;
        out.clear();
        if take == 0 {
            if let Some(r) = self.remaining.filter(|&r| r > 0) {
                let have = self.frames * frame_bytes as u64;
                bail!(
                    "{name}: truncated: the WAV header announces {} bytes of samples, the file holds {have}{}",
                    have + r,
                    if self.pending.is_empty() {
                        String::new()
                    } else {
                        format!(" and {} bytes of a partial frame", self.pending.len())
                    }
                );
            }
            if !self.pending.is_empty() {
                bail!(
                    "{name}: truncated: {} trailing bytes are not a whole {}-channel sample frame",
                    self.pending.len(),
                    self.spec.channels
                );
            }
            return Ok(0);
        }
        self.format.decode(&self.pending[..take], out)?;
        self.pending.drain(..take);
        if let Some(r) = self.remaining.as_mut() {
            *r -= take as u64;
        }
        let n = take / frame_bytes;
        self.frames += n as u64;
        Ok(n)
    }
}

/// `block` (interleaved, `channels` samples a frame) split before the sample frame that holds its
/// first NaN or infinite sample: the frames before it, to be taken first so that what they give is
/// not lost, and the rest, which the listener refuses ([`spiketrack::Error::NonFiniteSample`]).
pub fn finite_prefix(block: &[f32], channels: usize) -> (&[f32], &[f32]) {
    match block.iter().position(|s| !s.is_finite()) {
        Some(i) => block.split_at(i - i % channels.max(1)),
        None => (block, &[]),
    }
}

pub fn run(a: ListenArgs) -> Result<()> {
    let array = load_array(&a.array)?;
    let cfg: ListenConfig = match &a.config {
        Some(j) => serde_json::from_str(j).context("--config")?,
        None => ListenConfig::default(),
    };
    let mut input = AudioStream::open(&a.input, a.raw, &a.pcm, array.mics.len())?;
    let name = input.name().to_string();
    let spec = input.spec;
    let mut listener = Listener::new(array.clone(), spec, cfg)
        .with_context(|| format!("{name}: --array {}", a.array))?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut wakes = 0usize;
    let mut samples = Vec::new();
    let result = 'read: loop {
        match input.read(4096, &mut samples) {
            Ok(0) => break Ok(()),
            Ok(_) => {}
            Err(e) => break Err(e),
        }
        // the frames before a NaN or infinite sample are heard (and printed) before its error
        let (good, bad) = finite_prefix(&samples, spec.channels);
        for part in [good, bad].into_iter().filter(|p| !p.is_empty()) {
            let heard = match listener.push_f32(part).with_context(|| name.clone()) {
                Ok(h) => h,
                Err(e) => break 'read Err(e),
            };
            for h in heard {
                match h {
                Heard::Frame(f) if a.json && !a.wakes_only => writeln!(
                    out,
                    "{{\"event\":\"block\",\"t_s\":{:.3},\"level_db\":{:.2},\"floor_db\":{:.2},\"voiced\":{},\"azimuth_deg\":{:.1},\"coherence\":{:.3}}}",
                    f.t_s, f.level_db, f.floor_db, f.voiced, f.azimuth_deg, f.coherence
                )?,
                Heard::Frame(_) => {}
                Heard::Piece(p) if a.json && a.pieces => print_piece(&mut out, &p, &array)?,
                Heard::Piece(_) => {}
                Heard::Wake(w) => {
                    wakes += 1;
                    print_wake(&mut out, &w, &array, a.json)?;
                    out.flush()?;
                }
            }
            }
        }
    };
    // the end of the stream (or a refused sample: what came before it is not lost) closes the open
    // utterance
    for h in listener.finish() {
        if let Heard::Wake(w) = h {
            wakes += 1;
            print_wake(&mut out, &w, &array, a.json)?;
        }
    }
    out.flush()?;
    eprintln!(
        "listened to {:.2} s of {}-channel audio at {} Hz ({}): {wakes} wake{}",
        input.frames as f64 / spec.rate as f64,
        spec.channels,
        spec.rate,
        array.name,
        if wakes == 1 { "" } else { "s" }
    );
    result
}

fn print_wake(out: &mut impl Write, w: &Wake, array: &MicArray, json: bool) -> Result<()> {
    let bearing = array.bearing_deg(w.azimuth_deg);
    if json {
        writeln!(
            out,
            "{{\"event\":\"wake\",\"azimuth_deg\":{:.1},\"bearing_deg\":{:.1},\"confidence\":{:.3},\"start_s\":{:.3},\"end_s\":{:.3},\"decided_s\":{:.3},\"frames\":{},\"pieces\":{},\"noise_share\":{:.3}}}",
            w.azimuth_deg, bearing, w.confidence, w.start_s, w.end_s, w.decided_s, w.frames, w.pieces, w.noise_share
        )?;
    } else {
        writeln!(
            out,
            "wake {:.3}-{:.3} s: azimuth {:.1} deg (turn {:+.1} deg), confidence {:.3}",
            w.start_s, w.end_s, w.azimuth_deg, bearing, w.confidence
        )?;
    }
    Ok(())
}

fn print_piece(out: &mut impl Write, p: &Piece, array: &MicArray) -> Result<()> {
    writeln!(
        out,
        "{{\"event\":\"piece\",\"azimuth_deg\":{:.1},\"bearing_deg\":{:.1},\"confidence\":{:.3},\"start_s\":{:.3},\"end_s\":{:.3},\"decided_s\":{:.3},\"frames\":{},\"speech\":{},\"noise_share\":{:.3},\"line_share\":{:.3},\"refractory\":{},\"noise_azimuth_deg\":{},\"noise_contrast\":{:.3}}}",
        p.azimuth_deg,
        array.bearing_deg(p.azimuth_deg),
        p.confidence,
        p.start_s,
        p.end_s,
        p.decided_s,
        p.frames,
        p.speech,
        p.noise_share,
        p.line_share,
        p.refractory,
        p.noise_azimuth_deg
            .map_or("null".into(), |a| format!("{a:.1}")),
        p.noise_contrast
    )?;
    Ok(())
}

/// A preset name, or a JSON file's path.
pub fn load_array(spec: &str) -> Result<MicArray> {
    if spiketrack::audio::array::PRESETS.contains(&spec) {
        return Ok(MicArray::preset(spec)?);
    }
    let p = PathBuf::from(spec);
    if !p.exists() {
        bail!(
            "--array {spec}: neither a preset ({}) nor a file",
            spiketrack::audio::array::PRESETS.join(", ")
        );
    }
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
    let mut a = MicArray::from_json(&text).with_context(|| format!("{}", p.display()))?;
    if a.name == "custom" {
        a.name = p.display().to_string();
    }
    Ok(a)
}

/// Reads until the WAV header parses (or [`MAX_HEADER`] bytes or the end); returns it and the bytes
/// after it that were read.
fn read_wav_header(
    input: &mut Input,
    mut head: Vec<u8>,
) -> Result<(spiketrack::audio::WavInfo, Vec<u8>)> {
    let mut chunk = vec![0u8; 4096];
    loop {
        match parse_wav_header(&head) {
            Ok(info) => {
                let rest = head.split_off(info.data_offset.min(head.len()));
                // a header that claims its data starts beyond what was read: read up to there
                let mut skip = info.data_offset.saturating_sub(head.len());
                while skip > 0 {
                    let n = read_some(&mut input.reader, &mut chunk[..skip.min(4096)])?;
                    if n == 0 {
                        bail!("{}: truncated inside the WAV header", input.name);
                    }
                    skip -= n;
                }
                return Ok((info, rest));
            }
            Err(e) => {
                if head.len() >= MAX_HEADER || (head.len() >= 12 && &head[8..12] != b"WAVE") {
                    return Err(anyhow!(e).context(input.name.clone()));
                }
                let n = read_full(&mut input.reader, &mut chunk)?;
                if n == 0 {
                    return Err(anyhow!(e).context(input.name.clone()));
                }
                head.extend_from_slice(&chunk[..n]);
            }
        }
    }
}
