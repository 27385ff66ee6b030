//! One step of the global clock as values: a per-step map ([`StepMap`], a current or a value) and
//! the spikes one population emitted ([`StepSpikes`]), in either [`Layout`]; the index helpers and
//! the elementwise adds they share with the synapses.

use crate::error::{Error, Result};
use ndarray::Array3;

/// How a per-step map is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `[H, W, C]`, channel fastest: index `(y w + x) c + ch` (event-driven currents).
    Hwc,
    /// `[C, H, W]`: index `ch h w + y w + x` (dense convs: the input layer, depthwise convs).
    Chw,
}

/// A per-step map of a layer (a current, or a value), in either [`Layout`].
#[derive(Debug, Clone, PartialEq)]
pub struct StepMap {
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// The order of `data`.
    pub layout: Layout,
    /// The values.
    pub data: Vec<f32>,
}

/// The transpose of a row-major `[rows, cols]` matrix.
fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0f32; a.len()];
    if rows == 0 || cols == 0 || a.len() != rows * cols {
        return t;
    }
    for (r, row) in a.chunks_exact(cols).enumerate() {
        for (k, &v) in row.iter().enumerate() {
            t[k * rows + r] = v;
        }
    }
    t
}

/// `(pixel, channel)` of index `i` in a `c`-channel map of `hw` pixels.
#[inline(always)]
pub(crate) fn split(layout: Layout, i: usize, c: usize, hw: usize) -> (usize, usize) {
    match layout {
        Layout::Hwc => (i / c, i % c),
        Layout::Chw => (i % hw, i / hw),
    }
}

/// Index of `(pixel, channel)` in a `c`-channel map of `hw` pixels.
#[inline(always)]
pub(crate) fn join(layout: Layout, p: usize, ch: usize, c: usize, hw: usize) -> usize {
    match layout {
        Layout::Hwc => p * c + ch,
        Layout::Chw => ch * hw + p,
    }
}

/// Calls `f(i, pixel, channel)` for each index of the ascending list `list` (a `c`-channel map of
/// `hw` pixels in `layout`), dividing only when the index leaves the run of the previous one.
#[inline(always)]
pub(crate) fn for_each_split(
    list: &[u32],
    layout: Layout,
    c: usize,
    hw: usize,
    mut f: impl FnMut(usize, usize, usize),
) {
    let (c, hw) = (c.max(1), hw.max(1));
    let run = match layout {
        Layout::Hwc => c,
        Layout::Chw => hw,
    };
    let (mut start, mut end, mut q) = (0usize, 0usize, 0usize);
    for &i in list {
        let i = i as usize;
        if i >= end || i < start {
            q = i / run;
            start = q * run;
            end = start + run;
        }
        let r = i - start;
        match layout {
            Layout::Hwc => f(i, q, r),
            Layout::Chw => f(i, r, q),
        }
    }
}

/// Calls `f(q, run)` for each run of the ascending `list` whose indices `i` share `q = i / len`
/// (one division per run, not per index).
#[inline(always)]
pub(crate) fn for_each_run(list: &[u32], len: usize, mut f: impl FnMut(usize, &[u32])) {
    let len = len.max(1);
    let mut list = list;
    while let Some(&first) = list.first() {
        let q = first as usize / len;
        let end = (q + 1) * len;
        let k = list.iter().take_while(|&&i| (i as usize) < end).count();
        f(q, &list[..k]);
        list = &list[k..];
    }
}

impl StepMap {
    /// Zeros.
    pub fn zeros(c: usize, h: usize, w: usize, layout: Layout) -> StepMap {
        StepMap {
            c,
            h,
            w,
            layout,
            data: vec![0.0; c * h * w],
        }
    }

    /// A `[C, H, W]` array as a map (no reordering).
    pub fn from_chw(a: &Array3<f32>) -> StepMap {
        let (c, h, w) = a.dim();
        StepMap {
            c,
            h,
            w,
            layout: Layout::Chw,
            data: a.iter().copied().collect(),
        }
    }

    /// As a `[C, H, W]` array.
    ///
    /// ```
    /// use ndarray::Array3;
    /// use spiketrack::snn::synapse::{Layout, StepMap};
    /// let a = Array3::from_shape_vec((2, 1, 2), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    /// let m = StepMap::from_chw(&a).into_layout(Layout::Hwc);
    /// assert_eq!(m.data, vec![1.0, 3.0, 2.0, 4.0]);
    /// assert_eq!(m.to_chw(), a);
    /// ```
    pub fn to_chw(&self) -> Array3<f32> {
        let data = match self.layout {
            Layout::Chw => self.data.clone(),
            Layout::Hwc => transpose(&self.data, self.h * self.w, self.c),
        };
        Array3::from_shape_vec((self.c, self.h, self.w), data)
            .unwrap_or_else(|_| Array3::zeros((0, 0, 0)))
    }

    /// The same map in `layout`.
    pub fn into_layout(self, layout: Layout) -> StepMap {
        let (hw, c) = (self.h * self.w, self.c);
        let data = match (self.layout, layout) {
            (a, b) if a == b => return self,
            (Layout::Hwc, _) => transpose(&self.data, hw, c),
            (Layout::Chw, _) => transpose(&self.data, c, hw),
        };
        StepMap {
            layout,
            data,
            ..self
        }
    }

    /// `(C, H, W)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        (self.c, self.h, self.w)
    }

    /// The channel of element `i`.
    #[inline]
    pub fn channel(&self, i: usize) -> usize {
        split(self.layout, i, self.c.max(1), (self.h * self.w).max(1)).1
    }

    /// `self += other` (same shape; either layout).
    pub fn add_assign(&mut self, other: &StepMap) -> Result<()> {
        if self.dim() != other.dim() {
            return Err(Error::Shape {
                op: "current add",
                detail: format!("{:?} + {:?}", self.dim(), other.dim()),
            });
        }
        if self.layout == other.layout {
            add_into(&mut self.data, &other.data);
        } else {
            let (c, hw) = (self.c.max(1), (self.h * self.w).max(1));
            for (i, &v) in other.data.iter().enumerate() {
                let (p, ch) = split(other.layout, i, c, hw);
                self.data[join(self.layout, p, ch, c, hw)] += v;
            }
        }
        Ok(())
    }

    /// Multiplies channel `c` by `gain[c]`.
    pub fn scale_channels(&mut self, gain: &[f32]) {
        let (c, hw) = (self.c.max(1), (self.h * self.w).max(1));
        match self.layout {
            Layout::Hwc => {
                for px in self.data.chunks_exact_mut(c) {
                    for (v, g) in px.iter_mut().zip(gain) {
                        *v *= g;
                    }
                }
            }
            Layout::Chw => {
                for (plane, g) in self.data.chunks_exact_mut(hw).zip(gain) {
                    plane.iter_mut().for_each(|v| *v *= g);
                }
            }
        }
    }

    /// The spatial mean of each channel.
    pub fn channel_means(&self) -> Vec<f32> {
        self.to_chw()
            .outer_iter()
            .map(|p| p.sum() / (self.h * self.w).max(1) as f32)
            .collect()
    }
}

/// The spikes one population emitted in one step of the global clock.
///
/// A spike of channel `c` carries `scale[c]` (its neuron's threshold: threshold balancing); `on` and
/// `off` hold the indices (in `layout`, ascending) of the neurons that fired; `off` holds the spikes of
/// the OFF population of an ON/OFF pair, which carry `-scale[c]`.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSpikes {
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// The order of the indices.
    pub layout: Layout,
    /// Neurons that fired `+scale` this step.
    pub on: Vec<u32>,
    /// Neurons that fired `-scale` this step (an ON/OFF pair's OFF population; empty otherwise).
    pub off: Vec<u32>,
    /// The value one spike of each channel carries.
    pub scale: Vec<f32>,
    /// Each neuron's net events this step (`+k` for `k` copies in `on`, `-k` in `off`), in
    /// `layout`, where the population knows them (burst neurons: [`crate::snn::neuron::Burst`]);
    /// `None` elsewhere. When present beside the lists it holds exactly their events (a neuron's
    /// copies are all ON or all OFF), so a consumer may read either; a depthwise conv builds its
    /// value map from it (`snn::depthwise`). A step handed on by its counts alone has empty lists
    /// (`Runner::fire_depthwise`): only a depthwise conv takes it, any other conv refuses it
    /// ([`crate::snn::synapse::accumulate`]).
    pub counts: Option<Vec<i32>>,
}

thread_local! {
    /// The storage of spent spike lists (a list of a busy step is large, and a fresh one is paged in
    /// as it fills): [`spike_list`] hands it out again.
    static SPENT: std::cell::RefCell<Vec<Vec<u32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Spent lists kept per thread.
const SPENT_LISTS: usize = 16;

/// An empty spike list, with the storage of a spent one when there is one.
pub(crate) fn spike_list() -> Vec<u32> {
    SPENT
        .with(|s| s.try_borrow_mut().ok().and_then(|mut s| s.pop()))
        .unwrap_or_default()
}

thread_local! {
    /// The storage of spent count maps ([`StepSpikes::counts`]): [`count_list`] hands it out again.
    static SPENT_COUNTS: std::cell::RefCell<Vec<Vec<i32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// An empty count map, with the storage of a spent one when there is one.
pub(crate) fn count_list() -> Vec<i32> {
    SPENT_COUNTS
        .with(|s| s.try_borrow_mut().ok().and_then(|mut s| s.pop()))
        .unwrap_or_default()
}

/// Keeps `v`'s storage in `pool` (up to [`SPENT_LISTS`]).
fn keep<T>(pool: &'static std::thread::LocalKey<std::cell::RefCell<Vec<Vec<T>>>>, mut v: Vec<T>) {
    if v.capacity() == 0 {
        return;
    }
    v.clear();
    pool.with(|s| {
        if let Ok(mut s) = s.try_borrow_mut() {
            if s.len() < SPENT_LISTS {
                s.push(v);
            }
        }
    });
}

impl Drop for StepSpikes {
    /// Keeps the storage of its lists and counts for the next step's (`spike_list`,
    /// `count_list`).
    fn drop(&mut self) {
        for list in [&mut self.on, &mut self.off] {
            keep(&SPENT, std::mem::take(list));
        }
        if let Some(k) = self.counts.take() {
            keep(&SPENT_COUNTS, k);
        }
    }
}

impl StepSpikes {
    /// `(C, H, W)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        (self.c, self.h, self.w)
    }

    /// Spikes this step (both populations).
    pub fn count(&self) -> u64 {
        (self.on.len() + self.off.len()) as u64
    }

    /// The value of this step in `layout`: `scale[c]` where an ON spike is, `-scale[c]` at an OFF
    /// spike, else 0.
    pub fn value(&self, layout: Layout) -> StepMap {
        if self.layout == Layout::Hwc && layout == Layout::Chw {
            return self.value_hwc_as_chw();
        }
        let mut v = StepMap::zeros(self.c, self.h, self.w, layout);
        self.add_to(&mut v);
        v
    }

    /// [`StepSpikes::value`] of `[H, W, C]` spikes in `[C, H, W]` (a depthwise conv's input), the same
    /// adds onto zeros in the same order: a tile of pixels is summed in its own `[H, W, C]` order,
    /// then each channel's run of the tile is copied into its plane. (Adding a spike at a time into
    /// the `[C, H, W]` map writes to a different plane at every spike and missed the cache on
    /// nearly every add.)
    fn value_hwc_as_chw(&self) -> StepMap {
        const TILE: usize = 16;
        let (c, hw) = (self.c, self.h * self.w);
        let mut out = StepMap::zeros(c, self.h, self.w, Layout::Chw);
        if c == 0 || hw == 0 {
            return out;
        }
        let mut tile = vec![0f32; TILE * c];
        let (mut on, mut off) = (self.on.as_slice(), self.off.as_slice());
        for p0 in (0..hw).step_by(TILE) {
            let np = TILE.min(hw - p0);
            let (base, end) = (p0 * c, (p0 + np) * c);
            tile.fill(0.0);
            for (list, sign) in [(&mut on, 1.0f32), (&mut off, -1.0)] {
                // the tile's spikes: a run of the ascending list
                let k = list.iter().take_while(|&&i| (i as usize) < end).count();
                for_each_split(&list[..k], Layout::Hwc, c, hw, |i, _, ch| {
                    if let (Some(o), Some(&v)) = (tile.get_mut(i - base), self.scale.get(ch)) {
                        *o += sign * v;
                    }
                });
                *list = &list[k..];
            }
            for (plane, ch) in out.data.chunks_exact_mut(hw).zip(0..c) {
                for (d, px) in plane[p0..p0 + np].iter_mut().zip(tile.chunks_exact(c)) {
                    *d = px[ch];
                }
            }
        }
        out
    }

    /// `out += value()` (`out` of the same shape, any layout).
    pub fn add_to(&self, out: &mut StepMap) {
        let (c, hw) = (self.c.max(1), (self.h * self.w).max(1));
        let same = out.layout == self.layout;
        let (layout, data, scale) = (out.layout, &mut out.data, &self.scale);
        for (list, sign) in [(&self.on, 1.0f32), (&self.off, -1.0)] {
            for_each_split(list, self.layout, c, hw, |i, p, ch| {
                let j = if same { i } else { join(layout, p, ch, c, hw) };
                if let (Some(o), Some(&v)) = (data.get_mut(j), scale.get(ch)) {
                    *o += sign * v;
                }
            });
        }
    }

    /// Only the spikes inside the window `[y0, y0 + hh) x [x0, x0 + ww)`, re-indexed to it (the
    /// paper's synaptic inhibition for pysot's centre crop: neurons outside never transmit).
    pub fn inhibit_outside(&self, y0: usize, x0: usize, hh: usize, ww: usize) -> StepSpikes {
        let (c, w, hw) = (self.c.max(1), self.w.max(1), (self.h * self.w).max(1));
        let keep = |v: &[u32]| -> Vec<u32> {
            let mut out: Vec<u32> = v
                .iter()
                .filter_map(|&i| {
                    let (p, ch) = split(self.layout, i as usize, c, hw);
                    let (y, x) = (p / w, p % w);
                    (y >= y0 && y < y0 + hh && x >= x0 && x < x0 + ww)
                        .then(|| join(self.layout, (y - y0) * ww + (x - x0), ch, c, hh * ww) as u32)
                })
                .collect();
            out.sort_unstable();
            out
        };
        StepSpikes {
            c: self.c,
            h: hh,
            w: ww,
            layout: self.layout,
            on: keep(&self.on),
            off: keep(&self.off),
            scale: self.scale.clone(),
            counts: None,
        }
    }
}

/// `dst += src`, elementwise (the same adds in the same order on every target).
#[inline]
pub fn add_into(dst: &mut [f32], src: &[f32]) {
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        lanes_wasm::<false>(dst, src);
    }
    #[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
    {
        for (a, &b) in dst.iter_mut().zip(src) {
            *a += b;
        }
    }
}

/// `dst -= src`, elementwise.
#[inline]
pub fn sub_into(dst: &mut [f32], src: &[f32]) {
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        lanes_wasm::<true>(dst, src);
    }
    #[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
    {
        for (a, &b) in dst.iter_mut().zip(src) {
            *a -= b;
        }
    }
}

/// [`add_into`] / [`sub_into`] with `f32x4` intrinsics (LLVM leaves short slice loops scalar in the
/// wasm-bindgen build; see `nn::gemm`).
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[inline(always)]
fn lanes_wasm<const SUB: bool>(dst: &mut [f32], src: &[f32]) {
    use core::arch::wasm32::{f32x4_add, f32x4_sub, v128, v128_load, v128_store};
    let n = dst.len().min(src.len());
    let n4 = n / 4 * 4;
    let mut i = 0;
    while i < n4 {
        // SAFETY: `i + 4 <= n` for both slices; wasm allows unaligned loads and stores.
        unsafe {
            let a = v128_load(dst.as_ptr().add(i) as *const v128);
            let b = v128_load(src.as_ptr().add(i) as *const v128);
            let r = if SUB {
                f32x4_sub(a, b)
            } else {
                f32x4_add(a, b)
            };
            v128_store(dst.as_mut_ptr().add(i) as *mut v128, r);
        }
        i += 4;
    }
    for j in i..n {
        if SUB {
            dst[j] -= src[j];
        } else {
            dst[j] += src[j];
        }
    }
}
