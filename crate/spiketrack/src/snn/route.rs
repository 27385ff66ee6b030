//! Routing: channel concatenation, channel selection (ShuffleNet's split and shuffle) and nearest
//! upsampling, defined once for every kind of [`Signal`].
//!
//! A route moves values without computing anything: output neuron `(k, y, x)` shows what source
//! neuron `(ch, y / up, x / up)` of part `p` shows, where `(p, ch) = channels[k]`. On spikes that is
//! an axon that branches: each spike of a source neuron arrives unchanged (same step, same value
//! `scale[ch]`, ON or OFF) at every output neuron routed from it, so the next layer's event-driven
//! accumulation counts the fan-out the routed map gives it (for a nearest x2 upsample: the four
//! positions' taps). No neuron, no operation and no energy is added by the route itself. On analog
//! values and per-step currents it is the same gather of values; a route over parts of different
//! kinds (spikes and a current) hands on the values as a current ([`Signal::Flow`] on the clock,
//! [`Signal::Analog`] layerwise), which a conv then counts as MACs.

use crate::error::{Error, Result};
use crate::snn::signal::Signal;
use crate::snn::step::{join, Layout};
use crate::snn::synapse::{StepMap, StepSpikes};
use crate::snn::train::{OnOffPair, SpikeTrain};
use ndarray::Array3;

/// Where each output channel comes from, and the upsampling factor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    /// `(part, channel)` of each output channel.
    pub channels: Vec<(usize, usize)>,
    /// Nearest upsampling factor (1: none).
    pub up: usize,
}

impl Route {
    /// Concatenation of parts of `sizes` channels, in order (`torch.cat(dim=1)`).
    ///
    /// ```
    /// use spiketrack::snn::route::Route;
    /// assert_eq!(Route::concat(&[1, 2]).channels, vec![(0, 0), (1, 0), (1, 1)]);
    /// ```
    pub fn concat(sizes: &[usize]) -> Route {
        Route {
            channels: sizes
                .iter()
                .enumerate()
                .flat_map(|(p, &n)| (0..n).map(move |c| (p, c)))
                .collect(),
            up: 1,
        }
    }

    /// The channels `list` of one part, in that order.
    pub fn select(list: impl IntoIterator<Item = usize>) -> Route {
        Route {
            channels: list.into_iter().map(|c| (0, c)).collect(),
            up: 1,
        }
    }

    /// Nearest upsampling of one `c`-channel part by `factor`.
    pub fn upsample(c: usize, factor: usize) -> Route {
        Route {
            channels: (0..c).map(|k| (0, k)).collect(),
            up: factor,
        }
    }

    /// Output `(C, H, W)` for parts of `dims`, checked.
    fn out_dim(&self, dims: &[(usize, usize, usize)]) -> Result<(usize, usize, usize)> {
        let bad = |detail: String| Error::Shape {
            op: "route",
            detail,
        };
        let &(_, h, w) = dims.first().ok_or_else(|| bad("no input".into()))?;
        if dims.iter().any(|d| (d.1, d.2) != (h, w)) {
            return Err(bad(format!("parts of different sizes {dims:?}")));
        }
        if self.up == 0 {
            return Err(bad("upsampling by 0".into()));
        }
        for &(p, c) in &self.channels {
            if dims.get(p).is_none_or(|d| c >= d.0) {
                return Err(bad(format!("channel {c} of part {p} from {dims:?}")));
            }
        }
        Ok((self.channels.len(), h * self.up, w * self.up))
    }

    /// The flat `[C, H, W]` source index (in its part) of each output neuron, in `[C, H, W]` order.
    fn sources(&self, h: usize, w: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
        let (oh, ow, up) = (h * self.up, w * self.up, self.up);
        self.channels.iter().flat_map(move |&(p, c)| {
            (0..oh).flat_map(move |y| (0..ow).map(move |x| (p, (c * h + y / up) * w + x / up)))
        })
    }

    /// Routes analog `[C, H, W]` tensors: each output channel's plane copied from its source's
    /// (row by row, each value repeated `up` times across and each row `up` times down, when
    /// upsampling).
    pub fn analog(&self, parts: &[&Array3<f32>]) -> Result<Array3<f32>> {
        let dims: Vec<_> = parts.iter().map(|a| a.dim()).collect();
        let (c, oh, ow) = self.out_dim(&dims)?;
        let std: Vec<_> = parts.iter().map(|a| a.as_standard_layout()).collect();
        let (h, w, up) = (dims[0].1, dims[0].2, self.up);
        let mut data = Vec::with_capacity(c * oh * ow);
        for &(p, ch) in &self.channels {
            let plane = std
                .get(p)
                .and_then(|a| a.as_slice())
                .and_then(|v| v.get(ch * h * w..(ch + 1) * h * w))
                .ok_or_else(|| Error::Shape {
                    op: "route",
                    detail: format!("channel {ch} of part {p}"),
                })?;
            if up == 1 {
                data.extend_from_slice(plane);
                continue;
            }
            for row in plane.chunks_exact(w.max(1)) {
                let start = data.len();
                data.extend(row.iter().flat_map(|&v| std::iter::repeat_n(v, up)));
                for _ in 1..up {
                    data.extend_from_within(start..start + ow);
                }
            }
        }
        Array3::from_shape_vec((c, oh, ow), data).map_err(|e| Error::Shape {
            op: "route",
            detail: e.to_string(),
        })
    }

    /// Routes one step's spikes: the output keeps part 0's layout, its indices ascending (events
    /// merged pixel by pixel where the route allows it, [`Route::merged`], else every output
    /// neuron visited in the layout's order, [`Route::visited`]: no list is sorted).
    pub fn step(&self, parts: &[&StepSpikes]) -> Result<StepSpikes> {
        let dims: Vec<_> = parts.iter().map(|s| s.dim()).collect();
        let (c, oh, ow) = self.out_dim(&dims)?;
        let (h, w) = (dims[0].1, dims[0].2);
        let scale: Vec<f32> = self
            .channels
            .iter()
            .map(|&(p, ch)| parts[p].scale.get(ch).copied().unwrap_or(0.0))
            .collect();
        let layout = parts[0].layout;
        let (on, off) = self
            .merged(parts, c, h * w)
            .unwrap_or_else(|| self.visited(parts, (c, oh, ow), (h, w)));
        Ok(StepSpikes {
            c,
            h: oh,
            w: ow,
            layout,
            on,
            off,
            scale,
            counts: None,
        })
    }

    /// [`Route::step`]'s lists by visiting every output neuron `(c, oh, ow)` of parts of `(h, w)`
    /// pixels in the output's layout order (pixel-major for `[H, W, C]`), with each part's spike
    /// counts in its own layout (a spike's index is its slot).
    fn visited(
        &self,
        parts: &[&StepSpikes],
        (c, oh, ow): (usize, usize, usize),
        (h, w): (usize, usize),
    ) -> (Vec<u32>, Vec<u32>) {
        // per part: each neuron's ON and OFF spikes this step (a burst neuron sends at most
        // `t + 1 <= limits::MAX_TIMESTEPS` in a step)
        let fired: Vec<Vec<[u16; 2]>> = parts
            .iter()
            .map(|s| {
                let mut f = vec![[0u16; 2]; s.c * s.h * s.w];
                for (list, sign) in [(&s.on, 0usize), (&s.off, 1)] {
                    for &i in list.iter() {
                        if let Some(v) = f.get_mut(i as usize) {
                            v[sign] = v[sign].saturating_add(1);
                        }
                    }
                }
                f
            })
            .collect();
        let (hw, ohw, up) = (h * w, oh * ow, self.up);
        let (mut on, mut off) = (Vec::new(), Vec::new());
        let mut emit = |j: usize, [n_on, n_off]: [u16; 2]| {
            on.extend(std::iter::repeat_n(j as u32, n_on as usize));
            off.extend(std::iter::repeat_n(j as u32, n_off as usize));
        };
        // output neuron (k, px) shows source neuron (ch, src(px)) of part p, (p, ch) = channels[k]
        let src = |px: usize| (px / ow.max(1) / up) * w + (px % ow.max(1)) / up;
        let at = |p: usize, ch: usize, px: usize| {
            let s = parts.get(p)?;
            fired.get(p)?.get(join(s.layout, px, ch, s.c, hw)).copied()
        };
        match parts.first().map_or(Layout::Hwc, |s| s.layout) {
            Layout::Chw => {
                for (k, &(p, ch)) in self.channels.iter().enumerate() {
                    for px in 0..ohw {
                        match at(p, ch, src(px)) {
                            Some([0, 0]) | None => {}
                            Some(n) => emit(k * ohw + px, n),
                        }
                    }
                }
            }
            Layout::Hwc => {
                for px in 0..ohw {
                    let from = src(px);
                    for (k, &(p, ch)) in self.channels.iter().enumerate() {
                        match at(p, ch, from) {
                            Some([0, 0]) | None => {}
                            Some(n) => emit(px * c + k, n),
                        }
                    }
                }
            }
        }
        (on, off)
    }

    /// [`Route::step`] by merging the parts' event lists pixel by pixel, where that gives the
    /// output's order: every part `[H, W, C]`, no upsampling, and the routed `(part, channel)`s
    /// strictly ascending (a concatenation, ShuffleNet's even / odd split), so that at each pixel
    /// the output channels come in the order of the parts' own events (ascending: a
    /// [`StepSpikes`] list is). `None` elsewhere, and for a list whose events leave pixel order
    /// or the map. Visits each event once and each pixel once per part (no per-neuron pass).
    fn merged(&self, parts: &[&StepSpikes], c: usize, hw: usize) -> Option<(Vec<u32>, Vec<u32>)> {
        let ascending = self.channels.windows(2).all(|w| w[0] < w[1]);
        if self.up != 1 || !ascending || parts.iter().any(|s| s.layout != Layout::Hwc) {
            return None;
        }
        // per part: each source channel's output channel (u32::MAX: not routed)
        let mut to: Vec<Vec<u32>> = parts.iter().map(|s| vec![u32::MAX; s.c]).collect();
        for (k, &(p, ch)) in self.channels.iter().enumerate() {
            *to.get_mut(p)?.get_mut(ch)? = k as u32;
        }
        let merge = |list: fn(&StepSpikes) -> &[u32]| {
            let mut out = Vec::with_capacity(parts.iter().map(|s| list(s).len()).sum());
            let mut at = vec![0usize; parts.len()];
            for px in 0..hw {
                let base = (px * c) as u32;
                for ((s, map), i) in parts.iter().zip(&to).zip(at.iter_mut()) {
                    let (events, end) = (list(s), ((px + 1) * s.c) as u32);
                    while let Some(&e) = events.get(*i).filter(|&&e| e < end) {
                        // an index below this pixel: a list out of order, left to the dense path
                        let k = *map.get((e as usize).checked_sub(px * s.c)?)?;
                        if k != u32::MAX {
                            out.push(base + k);
                        }
                        *i += 1;
                    }
                }
            }
            // every event visited (none past the map's last pixel)
            parts
                .iter()
                .zip(&at)
                .all(|(s, &i)| i == list(s).len())
                .then_some(out)
        };
        Some((merge(|s| &s.on)?, merge(|s| &s.off)?))
    }

    /// Routes one step's currents (as `[C, H, W]`).
    pub fn flow(&self, parts: &[&StepMap]) -> Result<StepMap> {
        let chw: Vec<Array3<f32>> = parts.iter().map(|m| m.to_chw()).collect();
        let refs: Vec<&Array3<f32>> = chw.iter().collect();
        Ok(StepMap::from_chw(&self.analog(&refs)?))
    }

    /// Routes spike trains over all `T` steps (layerwise).
    pub fn trains(&self, parts: &[&SpikeTrain]) -> Result<SpikeTrain> {
        let dims: Vec<_> = parts.iter().map(|s| (s.c, s.h, s.w)).collect();
        let (c, oh, ow) = self.out_dim(&dims)?;
        let t = parts[0].t;
        if parts.iter().any(|s| s.t != t) {
            return Err(Error::Shape {
                op: "route",
                detail: "spike trains of different lengths".into(),
            });
        }
        let scale = self
            .channels
            .iter()
            .map(|&(p, ch)| parts[p].scale.get(ch).copied().unwrap_or(0.0))
            .collect();
        let mut out = SpikeTrain::silent(t, c, oh, ow, scale);
        let (h, w) = (dims[0].1, dims[0].2);
        for (o, (p, i)) in self.sources(h, w).enumerate() {
            let src = parts[p];
            if src.counts().get(i).copied().unwrap_or(0) == 0 {
                continue;
            }
            for step in 0..t {
                if src.fired(step, i) {
                    out.set(step, o, true);
                }
            }
        }
        Ok(out)
    }

    /// Routes signals of any kind (see the module doc for mixed kinds).
    pub fn signal(&self, parts: &[&Signal]) -> Result<Signal> {
        if let Some(steps) = parts
            .iter()
            .map(|s| match s {
                Signal::Step(x) => Some(x),
                _ => None,
            })
            .collect::<Option<Vec<_>>>()
        {
            return self.step(&steps).map(Signal::Step);
        }
        if let Some(trains) = parts
            .iter()
            .map(|s| match s {
                Signal::Spikes(x) => Some(x),
                _ => None,
            })
            .collect::<Option<Vec<_>>>()
        {
            return self.trains(&trains).map(Signal::Spikes);
        }
        if let Some(pairs) = parts
            .iter()
            .map(|s| match s {
                Signal::OnOff(x) => Some(x),
                _ => None,
            })
            .collect::<Option<Vec<_>>>()
        {
            let on: Vec<_> = pairs.iter().map(|p| &p.on).collect();
            let off: Vec<_> = pairs.iter().map(|p| &p.off).collect();
            return Ok(Signal::OnOff(Box::new(OnOffPair::new(
                self.trains(&on)?,
                self.trains(&off)?,
            )?)));
        }
        let on_clock = parts
            .iter()
            .any(|s| matches!(s, Signal::Step(_) | Signal::Flow(_)));
        if on_clock {
            let maps: Vec<StepMap> = parts
                .iter()
                .map(|s| match s {
                    Signal::Flow(f) => f.clone(),
                    Signal::Step(x) => x.value(x.layout),
                    other => StepMap::from_chw(&other.value()),
                })
                .collect();
            let refs: Vec<&StepMap> = maps.iter().collect();
            return self.flow(&refs).map(Signal::Flow);
        }
        let values: Vec<Array3<f32>> = parts.iter().map(|s| s.value()).collect();
        let refs: Vec<&Array3<f32>> = values.iter().collect();
        self.analog(&refs).map(Signal::Analog)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spikes(layout: Layout) -> StepSpikes {
        // 2 channels, 1x2: ON at (c0, x1) twice (a burst) and (c1, x0), OFF at (c1, x1)
        let idx = |c: usize, x: usize| join(layout, x, c, 2, 2) as u32;
        let mut on = vec![idx(0, 1), idx(1, 0), idx(0, 1)];
        on.sort_unstable();
        StepSpikes {
            c: 2,
            h: 1,
            w: 2,
            layout,
            on,
            off: vec![idx(1, 1)],
            scale: vec![0.5, 2.0],
            counts: None,
        }
    }

    /// Routing analog values gives the gather of its definition (output neuron `(k, y, x)` shows
    /// source `(ch, y / up, x / up)` of part `p`, [`Route::sources`]) for concatenations of parts
    /// of different sizes, selections with repeats, upsampling by 2 and 3 and a part that is not
    /// in standard layout.
    #[test]
    fn analog_routes_are_the_gather_of_their_sources() {
        let a = Array3::from_shape_fn((3, 4, 5), |(c, y, x)| (c * 100 + y * 10 + x) as f32);
        let b = Array3::from_shape_fn((2, 4, 5), |(c, y, x)| -((c * 100 + y * 10 + x) as f32));
        let t = Array3::from_shape_fn((2, 5, 4), |(c, x, y)| (7 * c + 3 * x + y) as f32 * 0.5);
        let t = t.permuted_axes([0, 2, 1]); // [2, 4, 5], not standard layout
        for (route, parts) in [
            (Route::concat(&[3, 2]), vec![&a, &b]),
            (Route::concat(&[2, 3]), vec![&t, &a]),
            (Route::select([2, 0, 2, 1]), vec![&a]),
            (Route::upsample(3, 2), vec![&a]),
            (Route::upsample(2, 3), vec![&t]),
        ] {
            let got = route.analog(&parts).unwrap();
            let flat: Vec<Vec<f32>> = parts.iter().map(|p| p.iter().copied().collect()).collect();
            let want: Vec<f32> = route.sources(4, 5).map(|(p, i)| flat[p][i]).collect();
            assert_eq!(got.iter().copied().collect::<Vec<_>>(), want, "{route:?}");
            assert_eq!(
                got.dim(),
                (route.channels.len(), 4 * route.up, 5 * route.up)
            );
        }
    }

    /// Routing spikes and routing their values agree, in both layouts, for concat, selection and
    /// upsampling; a burst arrives whole.
    #[test]
    fn spikes_route_like_their_values() {
        for layout in [Layout::Chw, Layout::Hwc] {
            let s = spikes(layout);
            let v = s.value(Layout::Chw).to_chw();
            for route in [
                Route::concat(&[2, 2]),
                Route::select([1, 0, 1]),
                Route::upsample(2, 2),
            ] {
                let parts: Vec<&StepSpikes> =
                    vec![&s; route.channels.iter().map(|c| c.0 + 1).max().unwrap()];
                let r = route.step(&parts).unwrap();
                assert!(
                    r.on.windows(2).all(|w| w[0] <= w[1]),
                    "{layout:?} {route:?}"
                );
                assert!(
                    r.off.windows(2).all(|w| w[0] <= w[1]),
                    "{layout:?} {route:?}"
                );
                let vals: Vec<&Array3<f32>> = vec![&v; parts.len()];
                assert_eq!(r.value(Layout::Chw).to_chw(), route.analog(&vals).unwrap());
                assert_eq!(r.count() as usize, {
                    let per: usize = route
                        .channels
                        .iter()
                        .map(|_| 2) // channel 0: a burst of two; channel 1: one ON, one OFF
                        .sum();
                    per * route.up * route.up
                });
            }
        }
    }

    /// Merging the event lists gives the lists of visiting every output neuron, for
    /// concatenations and ShuffleNet's even / odd split of random bursty spikes; a route or a
    /// layout it does not apply to is left to the visit.
    #[test]
    fn merged_events_are_the_visited_ones() {
        let mut seed = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let (h, w) = (3, 5);
        let mut part = |c: usize| {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for i in 0..(c * h * w) as u32 {
                match next() % 6 {
                    0 => on.push(i),
                    1 => on.extend([i, i]),
                    2 => off.push(i),
                    _ => {}
                }
            }
            StepSpikes {
                c,
                h,
                w,
                layout: Layout::Hwc,
                on,
                off,
                scale: (0..c).map(|k| 0.25 + k as f32).collect(),
                counts: None,
            }
        };
        let (a, b, x) = (part(3), part(4), part(6));
        for (route, parts) in [
            (Route::concat(&[3, 4]), vec![&a, &b]),
            (Route::select((0..6).step_by(2)), vec![&x]),
            (Route::select((1..6).step_by(2)), vec![&x]),
            (Route::select([0, 2, 5]), vec![&x]),
        ] {
            let c = route.channels.len();
            let merged = route.merged(&parts, c, h * w).unwrap();
            assert_eq!(
                merged,
                route.visited(&parts, (c, h, w), (h, w)),
                "{route:?}"
            );
            assert!(!merged.0.is_empty() && !merged.1.is_empty());
        }
        assert!(Route::select([1, 0]).merged(&[&x], 2, h * w).is_none());
        assert!(Route::upsample(6, 2).merged(&[&x], 6, h * w).is_none());
        let mut chw = x.clone();
        chw.layout = Layout::Chw;
        assert!(Route::select([0, 1]).merged(&[&chw], 2, h * w).is_none());
        let mut shuffled = x.clone();
        shuffled.on.reverse();
        assert!(Route::select([0, 1])
            .merged(&[&shuffled], 2, h * w)
            .is_none());
    }

    #[test]
    fn trains_route_like_their_rates() {
        let mut t = SpikeTrain::silent(4, 2, 1, 2, vec![1.0, 3.0]);
        t.set(0, 1, true);
        t.set(2, 1, true);
        t.set(3, 2, true);
        let r = Route::upsample(2, 2);
        let up = r.trains(&[&t]).unwrap();
        assert_eq!(up.rate(), r.analog(&[&t.rate()]).unwrap());
        assert!(up.fired(2, 2) && up.fired(2, 7) && !up.fired(1, 2));
        let sel = Route::select([1]).trains(&[&t]).unwrap();
        assert_eq!(sel.count(), 1);
    }

    #[test]
    fn bad_routes_are_errors() {
        let a = Array3::<f32>::zeros((2, 2, 2));
        let b = Array3::<f32>::zeros((2, 3, 2));
        assert!(Route::concat(&[2, 2]).analog(&[&a, &b]).is_err());
        assert!(Route::select([2]).analog(&[&a]).is_err());
        assert!(Route::upsample(2, 0).analog(&[&a]).is_err());
    }
}
