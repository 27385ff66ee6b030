//! Where frames come from: sequence folders (OTB and VOT layouts), plain image folders, and Y4M
//! streams. Every error names the file (and line or frame) it came from.
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::eval::{text, Region};
use spiketrack::limits::{self, MAX_FRAME_PIXELS, MAX_FRAME_SIDE};
use spiketrack::{Frame, PixelFormat};
use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};

/// A decoded frame that owns its pixels.
pub struct OwnedFrame {
    pub data: Vec<u8>,
    pub width: usize,
    pub height: usize,
    pub format: PixelFormat,
}

impl OwnedFrame {
    /// A core view of the pixels.
    pub fn view(&self) -> Result<Frame<'_>> {
        Ok(Frame::new(
            &self.data,
            self.width,
            self.height,
            self.format,
        )?)
    }
}

const IMAGE_EXT: [&str; 4] = ["jpg", "jpeg", "png", "bmp"];

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXT.contains(&e.to_ascii_lowercase().as_str()))
}

/// Image files of a folder, sorted by name.
pub fn images_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd =
        std::fs::read_dir(dir).with_context(|| format!("cannot read folder {}", dir.display()))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_image(p))
        .collect();
    v.sort();
    Ok(v)
}

/// Checks that a JPEG stream is complete: its segments parse from the start-of-image marker
/// through every scan's entropy-coded data to the end-of-image marker (bytes after it are ignored).
/// The `image` crate decodes a truncated JPEG without a word, filling the rest with grey.
fn check_jpeg_complete(b: &[u8]) -> std::result::Result<(), String> {
    let cut = || {
        Err(format!(
            "truncated JPEG: its {} bytes end before the end-of-image marker",
            b.len()
        ))
    };
    if !b.starts_with(&[0xFF, 0xD8]) {
        return Err("not a JPEG stream (no start-of-image marker)".into());
    }
    let mut i = 2;
    loop {
        match b.get(i) {
            None => return cut(),
            Some(0xFF) => {}
            Some(_) => return Err(format!("corrupt JPEG: no marker at byte {i}")),
        }
        while b.get(i) == Some(&0xFF) {
            i += 1; // fill bytes
        }
        let Some(&marker) = b.get(i) else {
            return cut();
        };
        i += 1;
        match marker {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue, // no length: TEM, RSTn
            _ => {}
        }
        let Some(len) = b
            .get(i..i + 2)
            .map(|l| u16::from_be_bytes([l[0], l[1]]) as usize)
        else {
            return cut();
        };
        if len < 2 {
            return Err(format!("corrupt JPEG: segment length {len} at byte {i}"));
        }
        i += len;
        if i > b.len() {
            return cut();
        }
        if marker == 0xDA {
            // a scan's entropy-coded data runs to the next marker other than stuffing and RSTn
            loop {
                let Some(k) = b[i..].iter().position(|&v| v == 0xFF) else {
                    return cut();
                };
                i += k;
                match b.get(i + 1) {
                    None => return cut(),
                    Some(0x00 | 0xD0..=0xD7) => i += 2,
                    Some(0xFF) => i += 1,
                    Some(_) => break,
                }
            }
        }
    }
}

/// Decodes an image file into a frame (grey images stay grey). The size is read from the header
/// and checked against the frame bounds Y4M has too ([`MAX_FRAME_SIDE`], [`MAX_FRAME_PIXELS`])
/// before any pixel is decoded; a truncated JPEG is an error.
pub fn load_image(path: &Path) -> Result<OwnedFrame> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let what = || format!("cannot decode frame {}", path.display());
    let reader = || image::ImageReader::new(std::io::Cursor::new(&bytes[..])).with_guessed_format();
    let header = reader().with_context(what)?;
    let format = header.format();
    let (w, h) = header.into_dimensions().with_context(what)?;
    limits::check_frame_size(w as usize, h as usize).with_context(what)?;
    if format == Some(image::ImageFormat::Jpeg) {
        check_jpeg_complete(&bytes).map_err(|e| anyhow!("{}: {e}", what()))?;
    }
    let mut decoder = reader().with_context(what)?;
    let mut bound = image::Limits::default();
    bound.max_image_width = Some(MAX_FRAME_SIDE as u32);
    bound.max_image_height = Some(MAX_FRAME_SIDE as u32);
    // the decoded buffer, up to 16-bit RGBA
    bound.max_alloc = Some(MAX_FRAME_PIXELS as u64 * 8);
    decoder.limits(bound);
    let img = decoder.decode().with_context(what)?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    let (data, format) = match img {
        image::DynamicImage::ImageLuma8(b) => (b.into_raw(), PixelFormat::Grey),
        image::DynamicImage::ImageRgba8(b) => (b.into_raw(), PixelFormat::Rgba),
        other => (other.to_rgb8().into_raw(), PixelFormat::Rgb),
    };
    Ok(OwnedFrame {
        data,
        width,
        height,
        format,
    })
}

/// A sequence on disk: frames and, when present, ground truth (one region per frame).
pub struct Sequence {
    pub name: String,
    pub frames: Vec<PathBuf>,
    pub groundtruth: Option<Vec<Region>>,
}

impl Sequence {
    /// Opens a sequence folder, detecting its layout. Ground truth must have one line per frame.
    pub fn open(dir: &Path) -> Result<Sequence> {
        if !dir.is_dir() {
            bail!("{} is not a folder", dir.display());
        }
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| dir.display().to_string());
        // OTB: NAME/img/*.jpg + groundtruth_rect.txt; VOT: NAME/*.jpg + groundtruth.txt.
        let (frames, gt_path) = if dir.join("img").is_dir() {
            let gt = ["groundtruth_rect.txt", "groundtruth.txt"]
                .iter()
                .map(|f| dir.join(f))
                .find(|p| p.is_file());
            (images_in(&dir.join("img"))?, gt)
        } else if dir.join("groundtruth.txt").is_file() {
            (images_in(dir)?, Some(dir.join("groundtruth.txt")))
        } else {
            (images_in(dir)?, None)
        };
        if frames.is_empty() {
            bail!("no frames (jpg/png/bmp) in {}", dir.display());
        }
        let groundtruth = match &gt_path {
            None => None,
            Some(p) => {
                let t = std::fs::read_to_string(p)
                    .with_context(|| format!("cannot read {}", p.display()))?;
                let gt =
                    text::parse_groundtruth(&t).map_err(|e| anyhow!("{}: {e}", p.display()))?;
                if gt.len() != frames.len() {
                    bail!(
                        "{}: {} ground-truth lines for {} frames",
                        p.display(),
                        gt.len(),
                        frames.len()
                    );
                }
                Some(gt)
            }
        };
        Ok(Sequence {
            name,
            frames,
            groundtruth,
        })
    }

    /// The ground truth, or an error naming the sequence.
    pub fn gt(&self) -> Result<&[Region]> {
        self.groundtruth
            .as_deref()
            .ok_or_else(|| anyhow!("sequence {} has no ground truth", self.name))
    }
}

/// The sequences of a dataset folder (its sub-folders that hold ground truth), sorted by name; a
/// folder that is itself a sequence gives just that one.
pub fn dataset(dir: &Path) -> Result<Vec<Sequence>> {
    if !dir.is_dir() {
        bail!("dataset folder {} does not exist", dir.display());
    }
    let is_sequence = dir.join("img").is_dir()
        || dir.join("groundtruth.txt").is_file()
        || dir.join("groundtruth_rect.txt").is_file();
    if is_sequence {
        let s = Sequence::open(dir)?;
        s.gt()?;
        return Ok(vec![s]);
    }
    let mut subdirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    let mut out = Vec::new();
    for d in subdirs {
        let s = Sequence::open(&d)?;
        if s.groundtruth.is_some() {
            out.push(s);
        }
    }
    if out.is_empty() {
        bail!("no sequences with ground truth under {}", dir.display());
    }
    Ok(out)
}

/// One `read`, retried on `Interrupted` and on `WouldBlock`: Node's WASI hands a piped stdin over
/// non-blocking, so a read before the writer has written fails with EAGAIN instead of waiting.
pub fn read_some(r: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match r.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(std::time::Duration::from_millis(1))
            }
            other => return other,
        }
    }
}

/// A reader whose reads wait instead of failing with `WouldBlock` ([`read_some`]): stdin under
/// Node's WASI.
pub struct Waiting<R>(pub R);

impl<R: Read> Read for Waiting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        read_some(&mut self.0, buf)
    }
}

/// A Y4M (YUV4MPEG2) stream: what `ffmpeg -i SRC -f yuv4mpegpipe -` writes.
pub struct Y4m<R> {
    reader: R,
    pub width: usize,
    pub height: usize,
    /// The header's frame rate (`F30000:1001`), if it gives a valid one.
    pub fps: Option<f64>,
    chroma: spiketrack::yuv::Chroma,
    range: spiketrack::yuv::YuvRange,
    frame: usize,
    buf: Vec<u8>,
}

const MAX_HEADER: usize = 4096;

fn read_line_limited<R: BufRead>(r: &mut R, what: &str) -> Result<Option<Vec<u8>>> {
    let mut line = Vec::new();
    let n = std::io::Read::take(&mut *r, MAX_HEADER as u64)
        .read_until(b'\n', &mut line)
        .with_context(|| format!("cannot read the {what}"))?;
    if n == 0 {
        return Ok(None);
    }
    if line.last() != Some(&b'\n') {
        bail!("{what} is not terminated by a newline within {MAX_HEADER} bytes");
    }
    line.pop();
    Ok(Some(line))
}

/// A Y4M header's `F` value `N:D` (integers) as frames per second: `None` for `0:0` (unknown);
/// an error for anything else that is not a rate within [`limits::check_fps`].
fn parse_rate(val: &[u8]) -> Result<Option<f64>> {
    let shown = String::from_utf8_lossy(val);
    let parse = |v: &[u8]| std::str::from_utf8(v).ok()?.parse::<u64>().ok();
    let Some((n, d)) = val
        .iter()
        .position(|&b| b == b':')
        .and_then(|i| Some((parse(&val[..i])?, parse(&val[i + 1..])?)))
    else {
        bail!("Y4M header: the frame rate `F{shown}` is not two whole numbers N:D");
    };
    if (n, d) == (0, 0) {
        return Ok(None);
    }
    if d == 0 {
        bail!("Y4M header: the frame rate `F{shown}` divides by zero");
    }
    let fps = n as f64 / d as f64;
    limits::check_fps(&format!("Y4M header: the frame rate F{shown} (fps)"), fps)?;
    Ok(Some(fps))
}

impl<R: BufRead> Y4m<R> {
    /// Reads and checks the stream header. The header is parsed as bytes (a tag is its first
    /// byte, whatever follows it), so no header, however odd, can panic; the frame rate must lie in
    /// [`limits::MIN_FPS`] ..= [`limits::MAX_FPS`] and the size in [`limits::MIN_FRAME_SIDE`] ..=
    /// [`MAX_FRAME_SIDE`] (`F0:0`, an unknown rate, leaves it to the caller).
    pub fn new(mut reader: R) -> Result<Y4m<R>> {
        use spiketrack::yuv::{Chroma, YuvRange};
        let line = read_line_limited(&mut reader, "Y4M header")?
            .ok_or_else(|| anyhow!("Y4M stream is empty"))?;
        let shown = || String::from_utf8_lossy(&line[..line.len().min(200)]).into_owned();
        let mut parts = line.split(|&b| b == b' ');
        if parts.next() != Some(b"YUV4MPEG2") {
            bail!("not a Y4M stream: the header does not start with `YUV4MPEG2`");
        }
        let (mut w, mut h, mut fps) = (None, None, None);
        let mut chroma = Chroma::C420;
        let mut range = YuvRange::Limited;
        let side = |v: &[u8]| {
            std::str::from_utf8(v)
                .ok()
                .and_then(|v| v.parse::<usize>().ok())
                .filter(|&v| v > 0)
        };
        for p in parts {
            let Some((&tag, val)) = p.split_first() else {
                continue; // two spaces in a row
            };
            if !tag.is_ascii_alphabetic() {
                // a tag is one ASCII letter: anything else is a damaged header, not a tag to skip
                bail!(
                    "Y4M header: `{}` is not a tag (one letter and its value): `{}`",
                    String::from_utf8_lossy(p),
                    shown()
                );
            }
            match tag {
                b'W' => w = side(val),
                b'H' => h = side(val),
                b'F' => fps = parse_rate(val)?,
                b'C' => {
                    chroma = match val {
                        b"420jpeg" | b"420paldv" | b"420mpeg2" | b"420" => Chroma::C420,
                        b"422" => Chroma::C422,
                        b"444" => Chroma::C444,
                        b"mono" => Chroma::Mono,
                        other => bail!(
                            "Y4M colour space `C{}` is not supported (8-bit 420, 422, 444 or mono)",
                            String::from_utf8_lossy(other)
                        ),
                    }
                }
                b'X' if val == b"COLORRANGE=FULL" => range = YuvRange::Full,
                _ => {}
            }
        }
        let (width, height) = match (w, h) {
            (Some(w), Some(h)) => (w, h),
            _ => bail!(
                "Y4M header lacks a valid W (width) or H (height): `{}`",
                shown()
            ),
        };
        limits::check_frame_size(width, height).map_err(|e| anyhow!("Y4M header: {e}"))?;
        limits::check_frame_min(width, height).map_err(|e| anyhow!("Y4M header: {e}"))?;
        Ok(Y4m {
            reader,
            width,
            height,
            fps,
            chroma,
            range,
            frame: 0,
            buf: Vec::new(),
        })
    }

    /// The next frame as RGB, `None` at a clean end of stream.
    pub fn next_frame(&mut self) -> Result<Option<OwnedFrame>> {
        let Some(line) = read_line_limited(&mut self.reader, "Y4M frame header")? else {
            return Ok(None);
        };
        self.frame += 1;
        if !line.starts_with(b"FRAME") {
            bail!(
                "Y4M frame {}: expected a `FRAME` header, found `{}`",
                self.frame,
                String::from_utf8_lossy(&line[..line.len().min(32)])
            );
        }
        let need = self.chroma.frame_len(self.width, self.height);
        self.buf.resize(need, 0);
        let mut got = 0;
        while got < need {
            match self.reader.read(&mut self.buf[got..]) {
                Ok(0) => bail!(
                    "Y4M frame {} is truncated: {got} of {need} bytes",
                    self.frame
                ),
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e).context(format!("cannot read Y4M frame {}", self.frame)),
            }
        }
        let mut rgb = Vec::new();
        spiketrack::yuv::planar_to_rgb(
            &self.buf,
            self.width,
            self.height,
            self.chroma,
            self.range,
            &mut rgb,
        )?;
        Ok(Some(OwnedFrame {
            data: rgb,
            width: self.width,
            height: self.height,
            format: PixelFormat::Rgb,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clip(header: &str, frames: usize, w: usize, h: usize) -> Vec<u8> {
        let mut v = format!("{header}\n").into_bytes();
        for _ in 0..frames {
            v.extend_from_slice(b"FRAME\n");
            v.extend(std::iter::repeat_n(
                128u8,
                w * h + 2 * w.div_ceil(2) * h.div_ceil(2),
            ));
        }
        v
    }

    #[test]
    fn reads_frames_until_the_end() {
        let data = clip("YUV4MPEG2 W17 H16 F30:1 Ip A1:1 C420jpeg", 2, 17, 16);
        let mut y = Y4m::new(&data[..]).unwrap();
        assert_eq!((y.width, y.height, y.fps), (17, 16, Some(30.0)));
        assert_eq!(y.next_frame().unwrap().unwrap().data.len(), 17 * 16 * 3);
        assert!(y.next_frame().unwrap().is_some());
        assert!(y.next_frame().unwrap().is_none());
    }

    #[test]
    fn truncated_jpegs_are_found_and_complete_ones_pass() {
        let px: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 7 % 251) as u8).collect();
        let mut jpg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpg, 90)
            .encode(&px, 64, 48, image::ExtendedColorType::Rgb8)
            .unwrap();
        assert!(check_jpeg_complete(&jpg).is_ok());
        let mut tail = jpg.clone();
        tail.extend_from_slice(b"trailing bytes after EOI");
        assert!(check_jpeg_complete(&tail).is_ok());
        for cut in [3, 20, jpg.len() / 2, jpg.len() - 2, jpg.len() - 1] {
            let e = check_jpeg_complete(&jpg[..cut]).unwrap_err();
            assert!(e.contains("truncated"), "{cut}: {e}");
        }
        assert!(check_jpeg_complete(b"\x89PNG").is_err());
    }

    #[test]
    fn bad_headers_and_truncation_are_named() {
        let e = |d: &[u8]| Y4m::new(d).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e(b"").contains("empty"));
        assert!(e(b"PNG\n").contains("YUV4MPEG2"));
        assert!(e(b"YUV4MPEG2 W10\n").contains("H (height)"));
        assert!(e(b"YUV4MPEG2 W10 H10 C420p10\n").contains("not supported"));
        assert!(e(&[b'Y'; 5000]).contains("newline"));
        assert!(
            e(b"YUV4MPEG2 W20000 H20000\n").contains("frame width = 20000 exceeds the limit 16384")
        );
        assert!(e(b"YUV4MPEG2 W16384 H16384\n").contains("exceeds the limit 67108864"));
        let mut data = clip("YUV4MPEG2 W16 H16", 1, 16, 16);
        data.truncate(data.len() - 3);
        let mut y = Y4m::new(&data[..]).unwrap();
        let err = y.next_frame().err().unwrap().to_string();
        assert!(err.contains("frame 1 is truncated: 381 of 384"), "{err}");
    }

    fn header_error(d: &[u8]) -> String {
        match Y4m::new(d) {
            Ok(_) => String::new(),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn any_header_bytes_give_an_error_or_a_stream_never_a_panic() {
        // a tag that starts with a multi-byte character (the old `str::split_at(1)` panicked),
        // split characters, invalid UTF-8 and control bytes
        for tail in [
            &b"\xc3\xa9x"[..],
            b"\xc3",
            b"\xe2\x82\xac",
            b"W\xc3\xa9",
            b"F\xff:1",
            b"C\xc3\xa9",
            b"X\xf0\x9f\x98\x80",
            b"\x00",
        ] {
            let mut h = b"YUV4MPEG2 W320 H240 ".to_vec();
            h.extend_from_slice(tail);
            h.push(b'\n');
            let _ = header_error(&h);
        }
        let e = header_error(b"YUV4MPEG2 W320 H240 \xc3\xa9x\n");
        assert!(e.contains("`\u{e9}x` is not a tag"), "{e}");
        // an unknown letter is skipped, as the format says
        let y = Y4m::new(&b"YUV4MPEG2 W320 H240 Qwhatever\n"[..]).unwrap();
        assert_eq!((y.width, y.height), (320, 240));
        // every single-byte tag with every kind of value, and each byte as a whole token
        for b in 0..=255u8 {
            for val in [&b""[..], b"1", b"\xc3\xa9", b"0:0", b"30:1"] {
                let mut h = b"YUV4MPEG2 W32 H32 ".to_vec();
                h.push(b);
                h.extend_from_slice(val);
                h.push(b'\n');
                let _ = header_error(&h);
            }
        }
    }

    #[test]
    fn frame_rates_and_sizes_are_bounded() {
        let e = header_error;
        let rate = |f: &str| {
            Y4m::new(format!("YUV4MPEG2 W32 H32 F{f}\n").as_bytes())
                .map(|y| y.fps)
                .map_err(|e| format!("{e:#}"))
        };
        assert_eq!(rate("30000:1001").unwrap(), Some(30000.0 / 1001.0));
        assert_eq!(rate("1:10").unwrap(), Some(0.1));
        assert_eq!(rate("1000:1").unwrap(), Some(1000.0));
        assert_eq!(rate("0:0").unwrap(), None);
        let slow = rate("1:100000").unwrap_err();
        assert!(
            slow.contains("F1:100000 (fps) = 0.00001 is outside [0.1, 1000]"),
            "{slow}"
        );
        assert!(rate("100001:100")
            .unwrap_err()
            .contains("outside [0.1, 1000]"));
        assert!(rate("0:1").unwrap_err().contains("outside"));
        assert!(rate("1:0").unwrap_err().contains("divides by zero"));
        for bad in ["30", "abc", "1e5:1", "-1:1", "30:", ":1"] {
            assert!(
                rate(bad).unwrap_err().contains("two whole numbers"),
                "{bad}"
            );
        }
        let tiny = e(b"YUV4MPEG2 W1 H1\n");
        assert!(
            tiny.contains("frame is 1x1: the tracker needs at least 16x16"),
            "{tiny}"
        );
        assert!(e(b"YUV4MPEG2 W640 H15\n").contains("16x16"));
    }
}
