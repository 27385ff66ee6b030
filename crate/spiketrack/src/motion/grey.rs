//! Grey conversion: OpenCV's `cvtColor(..., COLOR_BGR2GRAY)` for 8-bit images, bit-exactly.
//!
//! `Y = (9798 R + 19235 G + 3735 B + 2^14) >> 15`: ITU-R BT.601 luma weights `0.299, 0.587, 0.114`
//! in Q15 (OpenCV 5.1's fixed-point path; the weights sum to `2^15`, so white stays 255). A grey
//! frame is passed through; RGBA ignores alpha. Cost: 3 multiply-accumulates per pixel.

use crate::frame::{Frame, PixelFormat};

/// Q15 weights `(R, G, B)`.
pub const LUMA_Q15: [u32; 3] = [9798, 19235, 3735];

/// Multiply-accumulates per pixel of [`luma`] on a colour frame.
pub const MACS_PER_PIXEL: u64 = 3;

/// The grey image of `frame` (row-major, one byte per pixel).
pub fn luma(frame: &Frame<'_>) -> Vec<u8> {
    let y = |r: u8, g: u8, b: u8| -> u8 {
        ((LUMA_Q15[0] * r as u32 + LUMA_Q15[1] * g as u32 + LUMA_Q15[2] * b as u32 + (1 << 14))
            >> 15) as u8
    };
    let d = frame.data();
    match frame.format() {
        PixelFormat::Grey => d.to_vec(),
        PixelFormat::Rgb => d.chunks_exact(3).map(|p| y(p[0], p[1], p[2])).collect(),
        PixelFormat::Rgba => d.chunks_exact(4).map(|p| y(p[0], p[1], p[2])).collect(),
        PixelFormat::Bgr => d.chunks_exact(3).map(|p| y(p[2], p[1], p[0])).collect(),
    }
}

/// MACs [`luma`] spends on `frame` (0 for a grey frame).
pub fn luma_macs(frame: &Frame<'_>) -> u64 {
    match frame.format() {
        PixelFormat::Grey => 0,
        _ => MACS_PER_PIXEL * (frame.width() * frame.height()) as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_and_orders() {
        assert_eq!(LUMA_Q15.iter().sum::<u32>(), 1 << 15);
        let rgb = [255u8, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255];
        let f = Frame::new(&rgb, 4, 1, PixelFormat::Rgb).unwrap();
        // round(255 * 0.299) = 76, round(255 * 0.587) = 150, round(255 * 0.114) = 29.
        assert_eq!(luma(&f), [76, 150, 29, 255]);
        let bgr: Vec<u8> = rgb.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
        let f = Frame::new(&bgr, 4, 1, PixelFormat::Bgr).unwrap();
        assert_eq!(luma(&f), [76, 150, 29, 255]);
        let rgba: Vec<u8> = rgb.chunks(3).flat_map(|p| [p[0], p[1], p[2], 7]).collect();
        let f = Frame::new(&rgba, 4, 1, PixelFormat::Rgba).unwrap();
        assert_eq!(luma(&f), [76, 150, 29, 255]);
        assert_eq!(luma_macs(&f), 12);
        let g = [9u8, 8];
        let f = Frame::new(&g, 2, 1, PixelFormat::Grey).unwrap();
        assert_eq!((luma(&f), luma_macs(&f)), (vec![9, 8], 0));
    }
}
