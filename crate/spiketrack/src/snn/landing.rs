//! Where a conv's input neurons land: for input row `y` the taps `u` with an output row `oy`
//! (`oy s = y + p - u d`, `0 <= oy < H_out`), the same for columns, and the taps per input pixel
//! (`taps_y(y) taps_x(x)`). The one home of AC counting: a spike at `(y, x)` costs
//! `taps_y(y) taps_x(x) C_out / groups` accumulates. The tables are built once per conv and input
//! size and kept in the conv ([`landing`]).

use crate::nn::Conv2d;
use std::borrow::Cow;

/// The landing tables of one conv on one `H x W` input.
#[derive(Debug, Clone, PartialEq)]
pub struct Landing {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// `(u, oy)` pairs of every row, row `y` at `ys[y_at[y]..y_at[y + 1]]`, `u` ascending.
    ys: Vec<(u32, u32)>,
    y_at: Vec<u32>,
    /// `(v, ox)` pairs of every column, the same way.
    xs: Vec<(u32, u32)>,
    x_at: Vec<u32>,
    /// Landing taps of each input pixel `y w + x`.
    taps: Vec<u32>,
}

/// The taps `u` (ascending) of input coordinate `y` that land on one of `n_out` outputs, with it.
fn land(
    y: usize,
    n_out: usize,
    k: usize,
    s: usize,
    p: usize,
    d: usize,
) -> impl Iterator<Item = (u32, u32)> {
    let s = s.max(1) as i64;
    (0..k).filter_map(move |u| {
        let t = y as i64 + p as i64 - (u * d) as i64;
        (t >= 0 && t % s == 0 && ((t / s) as usize) < n_out).then_some((u as u32, (t / s) as u32))
    })
}

/// A table of `n` coordinates in CSR form.
fn table(
    n: usize,
    n_out: usize,
    k: usize,
    s: usize,
    p: usize,
    d: usize,
) -> (Vec<(u32, u32)>, Vec<u32>) {
    let mut pairs = Vec::new();
    let mut at = Vec::with_capacity(n + 1);
    at.push(0);
    for y in 0..n {
        pairs.extend(land(y, n_out, k, s, p, d));
        at.push(pairs.len() as u32);
    }
    (pairs, at)
}

impl Landing {
    /// The tables of `conv` on an `h x w` input (empty ones when the output would be empty).
    pub fn new(conv: &Conv2d, h: usize, w: usize) -> Landing {
        let (oh, ow) = conv.out_size(h, w).unwrap_or((0, 0));
        let (_, _, kh, kw) = conv.weight.dim();
        let (s, p, d) = (conv.stride, conv.padding, conv.dilation);
        let (ys, y_at) = table(h, oh, kh, s, p, d);
        let (xs, x_at) = table(w, ow, kw, s, p, d);
        let mut taps = Vec::with_capacity(h * w);
        for y in 0..h {
            let ny = y_at[y + 1] - y_at[y];
            taps.extend((0..w).map(|x| ny * (x_at[x + 1] - x_at[x])));
        }
        Landing {
            h,
            w,
            ys,
            y_at,
            xs,
            x_at,
            taps,
        }
    }

    /// The `(u, oy)` of input row `y` (empty past the input).
    #[inline]
    pub fn rows(&self, y: usize) -> &[(u32, u32)] {
        match (self.y_at.get(y), self.y_at.get(y + 1)) {
            (Some(&a), Some(&b)) => self.ys.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// The `(v, ox)` of input column `x` (empty past the input).
    #[inline]
    pub fn cols(&self, x: usize) -> &[(u32, u32)] {
        match (self.x_at.get(x), self.x_at.get(x + 1)) {
            (Some(&a), Some(&b)) => self.xs.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Landing taps of input pixel `p = y w + x` (0 past the input).
    #[inline]
    pub fn taps(&self, p: usize) -> u64 {
        self.taps.get(p).copied().unwrap_or(0) as u64
    }

    /// Accumulates of `counts` spikes per input neuron (`[C, H, W]` flattened, `cog = C_out /
    /// groups` outputs per tap): `sum counts taps(p) cog`.
    pub fn acs_of_counts(&self, counts: &[u32], cog: usize) -> u64 {
        let hw = self.h * self.w;
        if hw == 0 {
            return 0;
        }
        let mut n = 0u64;
        for plane in counts.chunks(hw) {
            n += plane
                .iter()
                .zip(&self.taps)
                .map(|(&c, &t)| c as u64 * t as u64)
                .sum::<u64>();
        }
        n * cog as u64
    }
}

/// `conv`'s landing tables on an `h x w` input: kept in the conv for the first two sizes it meets
/// (a backbone conv sees the template's and the search crop's), built afresh for a third.
pub fn landing(conv: &Conv2d, h: usize, w: usize) -> Cow<'_, Landing> {
    for slot in &conv.landing {
        let l = slot.get_or_init(|| Landing::new(conv, h, w));
        if l.h == h && l.w == w {
            return Cow::Borrowed(l);
        }
    }
    Cow::Owned(Landing::new(conv, h, w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array4;

    /// The cached tables are the tables of each size, and a third size is built afresh.
    #[test]
    fn tables_are_kept_per_input_size() {
        let w = Array4::from_elem((2, 1, 3, 3), 1.0f32);
        let conv = Conv2d::new(w, None, 2, 1, 1, 2).unwrap();
        for (h, w) in [(5, 7), (8, 8), (5, 7), (3, 4), (8, 8)] {
            let l = landing(&conv, h, w);
            assert_eq!(*l, Landing::new(&conv, h, w));
            // brute force: taps of every pixel
            let (oh, ow) = conv.out_size(h, w).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let mut n = 0;
                    for u in 0..3i64 {
                        for v in 0..3i64 {
                            let (ty, tx) = (y as i64 + 1 - u, x as i64 + 1 - v);
                            n += (ty >= 0
                                && tx >= 0
                                && ty % 2 == 0
                                && tx % 2 == 0
                                && ((ty / 2) as usize) < oh
                                && ((tx / 2) as usize) < ow)
                                as u64;
                        }
                    }
                    assert_eq!(l.taps(y * w + x), n);
                }
            }
        }
    }
}
