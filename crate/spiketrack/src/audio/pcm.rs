//! PCM: interleaved multichannel samples, their formats, and WAV headers (parsed from bytes; reading
//! the file is the caller's business).
//!
//! Samples are scaled to `[-1, 1)`: an integer sample `s` of `b` bits becomes `s / 2^(b-1)`; 32-bit
//! floats are taken as they are. Interleaved means frame after frame, channel 0 first:
//! `[c0 c1 .. cN-1, c0 c1 .. cN-1, ...]`.
use crate::error::{Error, Result};

/// Sample encodings the listener reads (little-endian).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleFormat {
    /// Signed 16-bit integers (`S16_LE`).
    I16,
    /// Signed 24-bit integers packed in 3 bytes (`S24_3LE`).
    I24,
    /// Signed 32-bit integers (`S32_LE`).
    I32,
    /// IEEE 754 32-bit floats (`FLOAT_LE`).
    F32,
}

impl SampleFormat {
    /// Bytes per sample.
    pub fn bytes(self) -> usize {
        match self {
            SampleFormat::I16 => 2,
            SampleFormat::I24 => 3,
            SampleFormat::I32 | SampleFormat::F32 => 4,
        }
    }

    /// By the names `arecord -f` uses, case-insensitively (`s16_le`, `s16le`, `s24_3le`, `s32_le`,
    /// `float_le`, `f32le`).
    pub fn parse(name: &str) -> Result<SampleFormat> {
        match name.to_ascii_lowercase().replace('_', "").as_str() {
            "s16le" | "s16" | "i16" => Ok(SampleFormat::I16),
            "s243le" | "s24le" | "i24" => Ok(SampleFormat::I24),
            "s32le" | "s32" | "i32" => Ok(SampleFormat::I32),
            "floatle" | "f32le" | "f32" | "float" => Ok(SampleFormat::F32),
            _ => Err(Error::Audio(format!(
                "unknown sample format `{name}` (s16le, s24_3le, s32le, f32le)"
            ))),
        }
    }

    /// Decodes whole samples of `bytes` to `[-1, 1)` floats, appending to `out`; trailing bytes that
    /// do not make a whole sample are an error (nothing is appended then).
    ///
    /// ```
    /// use spiketrack::audio::SampleFormat;
    /// let mut v = Vec::new();
    /// SampleFormat::I16.decode(&[0x00, 0x40, 0x00, 0x80], &mut v).unwrap();
    /// assert_eq!(v, [0.5, -1.0]);
    /// ```
    pub fn decode(self, bytes: &[u8], out: &mut Vec<f32>) -> Result<()> {
        let b = self.bytes();
        if bytes.len() % b != 0 {
            return Err(Error::Audio(format!(
                "{} bytes is not a whole number of {b}-byte samples",
                bytes.len()
            )));
        }
        out.reserve(bytes.len() / b);
        match self {
            SampleFormat::I16 => out.extend(
                bytes
                    .chunks_exact(2)
                    .map(|c| i16::from_le_bytes([c[0], c[1]]) as f32 / 32768.0),
            ),
            SampleFormat::I24 => out.extend(
                bytes
                    .chunks_exact(3)
                    .map(|c| (i32::from_le_bytes([0, c[0], c[1], c[2]]) >> 8) as f32 / 8_388_608.0),
            ),
            SampleFormat::I32 => out.extend(
                bytes
                    .chunks_exact(4)
                    .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32 / 2_147_483_648.0),
            ),
            SampleFormat::F32 => out.extend(
                bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
            ),
        }
        Ok(())
    }
}

/// Sample rate and channel count of a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PcmSpec {
    /// Samples per second per channel.
    pub rate: u32,
    /// Channels (interleaved).
    pub channels: usize,
}

/// Lowest and highest sample rate the listener takes, Hz (telephone 8 kHz to studio 192 kHz).
pub const RATE_RANGE: (u32, u32) = (8_000, 192_000);

impl PcmSpec {
    /// Checks the rate against [`RATE_RANGE`] and 1..=16 channels.
    pub fn validate(&self) -> Result<()> {
        if !(RATE_RANGE.0..=RATE_RANGE.1).contains(&self.rate) {
            return Err(Error::Audio(format!(
                "sample rate {} Hz is outside {}..={} Hz",
                self.rate, RATE_RANGE.0, RATE_RANGE.1
            )));
        }
        if !(1..=super::array::MAX_MICS).contains(&self.channels) {
            return Err(Error::Audio(format!(
                "{} channels (1 to {} allowed)",
                self.channels,
                super::array::MAX_MICS
            )));
        }
        Ok(())
    }
}

/// What a WAV header says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WavInfo {
    /// Rate and channels.
    pub spec: PcmSpec,
    /// Sample encoding.
    pub format: SampleFormat,
    /// Byte offset of the first sample in the file.
    pub data_offset: usize,
    /// Bytes of samples the header announces; `None` when it says "unknown" (0 or `0xFFFFFFFF`, as
    /// streaming writers such as `arecord -t wav` to a pipe put there).
    pub data_len: Option<u64>,
}

/// Parses a RIFF/WAVE header from the first bytes of a file (at least up to the start of its `data`
/// chunk). Takes `WAVE_FORMAT_PCM` (16, 24, 32 bits), `WAVE_FORMAT_IEEE_FLOAT` (32 bits) and
/// `WAVE_FORMAT_EXTENSIBLE` with either subformat; anything else is an [`Error::Audio`] saying what
/// it is.
///
/// ```
/// use spiketrack::audio::{parse_wav_header, SampleFormat};
/// let mut h = b"RIFF\0\0\0\0WAVEfmt \x10\0\0\0\x01\0\x02\0\x80\x3e\0\0\0\xfa\0\0\x04\0\x10\0data\x08\0\0\0".to_vec();
/// let w = parse_wav_header(&h).unwrap();
/// assert_eq!((w.spec.rate, w.spec.channels, w.format), (16000, 2, SampleFormat::I16));
/// assert_eq!((w.data_offset, w.data_len), (44, Some(8)));
/// h[20] = 6; // A-law
/// assert!(parse_wav_header(&h).is_err());
/// ```
pub fn parse_wav_header(bytes: &[u8]) -> Result<WavInfo> {
    let bad = |m: String| Err(Error::Audio(m));
    if bytes.len() < 12 || &bytes[0..4] != b"RIFF" || &bytes[8..12] != b"WAVE" {
        return bad("not a WAV file (no RIFF/WAVE header)".into());
    }
    let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]);
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let mut fmt: Option<(u16, u16, u32, u16)> = None;
    let mut at = 12usize;
    loop {
        if at + 8 > bytes.len() {
            return bad(if fmt.is_none() {
                "WAV header ends before its `fmt ` chunk (truncated file?)".into()
            } else {
                "WAV header ends before its `data` chunk (truncated file?)".into()
            });
        }
        let id = &bytes[at..at + 4];
        let size = u32_at(at + 4);
        let body = at + 8;
        if id == b"fmt " {
            if body + 16 > bytes.len() {
                return bad("WAV header ends inside its `fmt ` chunk (truncated file?)".into());
            }
            if size < 16 {
                return bad(format!("WAV `fmt ` chunk of {size} bytes is too short"));
            }
            let mut tag = u16_at(body);
            let channels = u16_at(body + 2);
            let rate = u32_at(body + 4);
            let bits = u16_at(body + 14);
            if tag == 0xFFFE {
                if size < 40 || body + 26 > bytes.len() {
                    return bad("WAV_FORMAT_EXTENSIBLE header is too short".into());
                }
                tag = u16_at(body + 24); // the subformat GUID starts with the format tag
            }
            fmt = Some((tag, channels, rate, bits));
        } else if id == b"data" {
            let Some((tag, channels, rate, bits)) = fmt else {
                return bad("WAV `data` chunk before its `fmt ` chunk".into());
            };
            let format = match (tag, bits) {
                (1, 16) => SampleFormat::I16,
                (1, 24) => SampleFormat::I24,
                (1, 32) => SampleFormat::I32,
                (3, 32) => SampleFormat::F32,
                _ => {
                    let kind = match tag {
                        1 => "integer PCM",
                        3 => "float",
                        6 => "A-law",
                        7 => "mu-law",
                        2 => "ADPCM",
                        _ => "encoded",
                    };
                    return bad(format!(
                        "unsupported WAV sample format: {bits}-bit {kind} (format tag {tag}); \
                         16/24/32-bit integer PCM and 32-bit float are read"
                    ));
                }
            };
            let spec = PcmSpec {
                rate,
                channels: channels as usize,
            };
            spec.validate()?;
            let data_len = (size != 0 && size != u32::MAX).then_some(size as u64);
            if let Some(n) = data_len {
                if n % (format.bytes() * spec.channels) as u64 != 0 {
                    return bad(format!(
                        "WAV data chunk of {n} bytes is not a whole number of {}-channel frames",
                        spec.channels
                    ));
                }
            }
            return Ok(WavInfo {
                spec,
                format,
                data_offset: body,
                data_len,
            });
        }
        // chunks are padded to an even size
        at = body
            .checked_add(size as usize + (size as usize & 1))
            .ok_or_else(|| Error::Audio("WAV chunk size overflows".into()))?;
    }
}

/// A WAV header for `frames` sample frames of `spec` in `format` (the inverse of
/// [`parse_wav_header`]; integer formats use `WAVE_FORMAT_PCM`, float `WAVE_FORMAT_IEEE_FLOAT`).
pub fn wav_header(spec: PcmSpec, format: SampleFormat, frames: u64) -> Vec<u8> {
    let b = format.bytes() as u32;
    let data = (frames * (b as u64) * spec.channels as u64).min(u32::MAX as u64 - 36) as u32;
    let mut h = Vec::with_capacity(44);
    h.extend_from_slice(b"RIFF");
    h.extend_from_slice(&(36 + data).to_le_bytes());
    h.extend_from_slice(b"WAVEfmt ");
    h.extend_from_slice(&16u32.to_le_bytes());
    let tag: u16 = if format == SampleFormat::F32 { 3 } else { 1 };
    h.extend_from_slice(&tag.to_le_bytes());
    h.extend_from_slice(&(spec.channels as u16).to_le_bytes());
    h.extend_from_slice(&spec.rate.to_le_bytes());
    h.extend_from_slice(&(spec.rate * b * spec.channels as u32).to_le_bytes());
    h.extend_from_slice(&((b * spec.channels as u32) as u16).to_le_bytes());
    h.extend_from_slice(&((b * 8) as u16).to_le_bytes());
    h.extend_from_slice(b"data");
    h.extend_from_slice(&data.to_le_bytes());
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_decode_to_unit_scale() {
        let mut v = Vec::new();
        SampleFormat::I24
            .decode(&[0xff, 0xff, 0x7f, 0x00, 0x00, 0x80], &mut v)
            .unwrap();
        assert!((v[0] - 1.0).abs() < 1e-6 && v[1] == -1.0);
        v.clear();
        SampleFormat::I32
            .decode(&i32::MIN.to_le_bytes(), &mut v)
            .unwrap();
        assert_eq!(v, [-1.0]);
        v.clear();
        SampleFormat::F32
            .decode(&0.25f32.to_le_bytes(), &mut v)
            .unwrap();
        assert_eq!(v, [0.25]);
        assert!(SampleFormat::I16.decode(&[1, 2, 3], &mut v).is_err());
        assert_eq!(SampleFormat::parse("S16_LE").unwrap(), SampleFormat::I16);
        assert_eq!(SampleFormat::parse("FLOAT_LE").unwrap(), SampleFormat::F32);
        assert!(SampleFormat::parse("u8").is_err());
    }

    #[test]
    fn headers_round_trip_and_bad_ones_say_why() {
        for f in [
            SampleFormat::I16,
            SampleFormat::I24,
            SampleFormat::I32,
            SampleFormat::F32,
        ] {
            let spec = PcmSpec {
                rate: 48000,
                channels: 4,
            };
            let w = parse_wav_header(&wav_header(spec, f, 10)).unwrap();
            assert_eq!(w.spec, spec);
            assert_eq!(w.format, f);
            assert_eq!(w.data_len, Some(10 * 4 * f.bytes() as u64));
        }
        let spec = PcmSpec {
            rate: 16000,
            channels: 2,
        };
        let h = wav_header(spec, SampleFormat::I16, 3);
        let msg = |b: &[u8]| parse_wav_header(b).unwrap_err().to_string();
        assert!(msg(&h[..30]).contains("truncated"));
        assert!(msg(b"ID3\x03 not a wave file").contains("not a WAV"));
        let mut u8 = h.clone();
        u8[34] = 8;
        assert!(msg(&u8).contains("8-bit integer PCM"), "{}", msg(&u8));
        let mut odd = h.clone();
        odd[40] = 7;
        assert!(msg(&odd).contains("whole number"));
        let mut slow = h.clone();
        slow[24..28].copy_from_slice(&100u32.to_le_bytes());
        assert!(msg(&slow).contains("sample rate"));
        // a LIST chunk before data is skipped; an unknown length (streaming writers) is None
        let mut list = h[..36].to_vec();
        list.extend_from_slice(b"LIST\x03\0\0\0abc\0");
        list.extend_from_slice(b"data\xff\xff\xff\xff");
        let w = parse_wav_header(&list).unwrap();
        assert_eq!((w.data_offset, w.data_len), (56, None));
    }
}
