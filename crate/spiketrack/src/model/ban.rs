//! NanoTrack v2's anchor-free head (`DepthwiseBAN` with pixel-wise correlation), after SiamBAN.
//!
//! For each branch `b` in {cls, reg} (template features `z` `[C, hz, wz]`, search features `x`
//! `[C, H, W]`):
//!
//! * `k = BN(conv1x1(z))`, `s = BN(conv1x1(x))` (no activation);
//! * pixel-wise correlation `p[i, y, x] = sum_c k[c, i] s[c, y, x]` over the `n = hz wz` template
//!   cells `i` (a 1x1 convolution of `s` whose `n` filters are the template's cells);
//! * channel attention `a = p * sigmoid(fc2(relu(fc1(mean_yx p))))` (CAModule, reduction 1);
//! * a tower of `num_convs` blocks `ReLU6(BN(pw1x1(dw3x3(.))))` (channels `n -> hidden -> hidden`);
//! * `cls = conv1x1(tower)` (2 channels: background, target), `reg = exp(conv1x1(tower))` (4
//!   channels: distances `l, t, r, b` from each point to the box sides, in search-crop pixels).
//!
//! In SNN mode the tower's ReLU6 sites are IF neurons. With `on_off` the linear values fire as ON/OFF
//! pairs ([`Runner::pair`]): `k` and `s` (at `conv_kernel.0`, `conv_search.0`) and each depthwise
//! output (at the depthwise conv's name), so the correlation and the pointwise convs take spikes.
//!
//! Per step of the time-stepped schedule ([`crate::snn::clock`]): the template's `k` is the
//! conv_kernel pair's spikes read out over the template pass (`count V_thr / T`), fixed synapses
//! afterwards; the correlation `p[t]` is the accumulation of the search pair's spikes of step `t` into
//! those synapses (ACs); the attention gate of step `t` is computed from the mean of `mean_yx p` over
//! steps `0..=t` (causal), and `a[t] = gate[t] * p[t]` (MACs; with burst neurons the change of the
//! gated cumulative input, `gate[t] P[t] - gate[t-1] P[t-1]`, so the pass ends at the ANN's gated
//! value: [`Runner::channel_gate`]); the first depthwise conv of each tower
//! takes that current (MACs); the predictions are read out as the mean of their currents over the
//! steps. Layerwise, the depthwise conv of a block integrates its input spikes and hands on the
//! rate-decoded value, and the correlation and attention multiply analog values (MACs).

use crate::error::{Error, Result};
use crate::model::Weights;
use crate::nn::Conv2d;
use crate::snn::{Act, Runner, Signal};
use ndarray::{Array3, Array4};

/// The template side of one branch as a 1x1 convolution: filter `i` is cell `i` of `k`.
pub fn pixelwise_kernel(k: &Array3<f32>) -> Result<Conv2d> {
    let (c, h, w) = k.dim();
    let n = h * w;
    let wt = Array4::from_shape_fn((n, c, 1, 1), |(i, ch, _, _)| k[[ch, i / w, i % w]]);
    Conv2d::new(wt, None, 1, 0, 1, 1)
}

/// Pixel-wise cross-correlation of search features `x` `[C, H, W]` with template features `z`
/// `[C, hz, wz]`: `[hz wz, H, W]`.
///
/// ```
/// use ndarray::Array3;
/// use spiketrack::model::ban::xcorr_pixelwise;
/// let z = Array3::from_shape_vec((2, 1, 2), vec![1.0, 0.0, 0.0, 1.0]).unwrap();
/// let x = Array3::from_shape_vec((2, 1, 1), vec![3.0, 5.0]).unwrap();
/// assert_eq!(xcorr_pixelwise(&x, &z).unwrap().into_raw_vec_and_offset().0, vec![3.0, 5.0]);
/// ```
pub fn xcorr_pixelwise(x: &Array3<f32>, z: &Array3<f32>) -> Result<Array3<f32>> {
    if x.dim().0 != z.dim().0 {
        return Err(Error::Shape {
            op: "pixelwise xcorr",
            detail: format!("search {:?} vs template {:?}", x.dim(), z.dim()),
        });
    }
    pixelwise_kernel(z)?.forward(x)
}

/// CAModule: `x * sigmoid(fc2(relu(fc1(mean(x)))))`, per channel.
#[derive(Debug)]
struct ChannelAttention {
    fc1: Conv2d,
    fc2: Conv2d,
}

impl ChannelAttention {
    /// The attention at `site` on `x` (an analog value, or one step's current on the clock, whose gate
    /// comes from the running mean over the steps so far: [`Runner::running_mean`]). Its MACs: fc1,
    /// fc2 and the `C H W` gain products (and the mean's adds), counted per call.
    fn apply(&self, site: &str, x: Signal, r: &mut Runner<'_>) -> Result<Signal> {
        let (c, h, w) = x.dim();
        let macs = self.fc1.macs(1, 1) + self.fc2.macs(1, 1) + 2 * (c * h * w) as u64;
        if let Signal::Flow(f) = x {
            let f = r.channel_gate(site, f, |m| self.gate(m))?;
            r.count_macs(site, macs);
            return Ok(Signal::Flow(f));
        }
        let mut y = x.into_value();
        let hw = (h * w).max(1) as f32;
        let means: Vec<f32> = (0..c)
            .map(|k| y.index_axis(ndarray::Axis(0), k).sum() / hw)
            .collect();
        let gate = self.gate(&r.running_mean(site, means)?)?;
        for (mut plane, &g) in y.outer_iter_mut().zip(&gate) {
            plane.mapv_inplace(|v| v * g);
        }
        r.count_macs(site, macs);
        Ok(Signal::Analog(y))
    }

    /// `sigmoid(fc2(relu(fc1(m))))` for the per-channel means `m`.
    fn gate(&self, m: &[f32]) -> Result<Vec<f32>> {
        let c = m.len();
        if c != self.fc1.in_channels() {
            return Err(Error::Shape {
                op: "channel attention",
                detail: format!(
                    "{c} correlation channels (template cells) for an attention over {}",
                    self.fc1.in_channels()
                ),
            });
        }
        let mean = Array3::from_shape_vec((c, 1, 1), m.to_vec()).map_err(|e| Error::Shape {
            op: "channel attention",
            detail: e.to_string(),
        })?;
        let mut g = self.fc1.forward(&mean)?;
        g.mapv_inplace(|v| v.max(0.0));
        let g = self.fc2.forward(&g)?;
        Ok(g.iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect())
    }
}

/// One tower block: depthwise 3x3, pointwise 1x1 + BN, ReLU6.
#[derive(Debug)]
struct TowerBlock {
    dw: Conv2d,
    pw: Conv2d,
    site: String,
    dw_name: String,
}

/// One branch (cls or reg): correlation, attention, tower, prediction.
#[derive(Debug)]
struct Branch {
    name: String,
    conv_kernel: Conv2d,
    conv_search: Conv2d,
    attention: ChannelAttention,
    tower: Vec<TowerBlock>,
    pred: Conv2d,
    pred_name: String,
    on_off: bool,
}

/// The template kernels of both branches (built once per target).
#[derive(Debug, Clone)]
pub struct BanKernels {
    cls: Conv2d,
    reg: Conv2d,
}

/// NanoTrack v2's head.
#[derive(Debug)]
pub struct BanHead {
    cls: Branch,
    reg: Branch,
}

impl BanHead {
    /// Loads `ban_head.*`: `in_channels` backbone channels, `cells` template cells
    /// (`hz wz`, 64 for an 8x8 template), `hidden` tower width, `num_convs` tower blocks; `on_off`:
    /// ON/OFF pairs at the linear values.
    pub fn load(
        in_channels: usize,
        cells: usize,
        hidden: usize,
        num_convs: usize,
        on_off: bool,
        w: &mut Weights,
    ) -> Result<Self> {
        if num_convs == 0 {
            return Err(Error::Config(
                "pixelwise_ban: num_convs must be >= 1".into(),
            ));
        }
        let branch = |corr: &str, tower: &str, pred: &str, out: usize, w: &mut Weights| {
            let c = format!("ban_head.{corr}");
            let t = format!("ban_head.{tower}");
            let conv_kernel = w.conv_bn(
                &format!("{c}.conv_kernel.0"),
                &format!("{c}.conv_kernel.1"),
                in_channels,
                in_channels,
                1,
                1,
                0,
                1,
                1,
                true,
            )?;
            let conv_search = w.conv_bn(
                &format!("{c}.conv_search.0"),
                &format!("{c}.conv_search.1"),
                in_channels,
                in_channels,
                1,
                1,
                0,
                1,
                1,
                true,
            )?;
            let attention = ChannelAttention {
                fc1: w.conv(
                    &format!("{c}.CA_layer.fc1"),
                    cells,
                    cells,
                    1,
                    1,
                    0,
                    1,
                    1,
                    true,
                )?,
                fc2: w.conv(
                    &format!("{c}.CA_layer.fc2"),
                    cells,
                    cells,
                    1,
                    1,
                    0,
                    1,
                    1,
                    true,
                )?,
            };
            let mut blocks = Vec::with_capacity(num_convs);
            let mut cin = cells;
            for i in 0..num_convs {
                let dw_name = format!("{t}.{}", 4 * i);
                let site = format!("{t}.{}", 4 * i + 1);
                let dw = w.conv(&dw_name, cin, cin, 3, 1, 1, 1, cin, false)?;
                let pw = w.conv_bn(
                    &site,
                    &format!("{t}.{}", 4 * i + 2),
                    cin,
                    hidden,
                    1,
                    1,
                    0,
                    1,
                    1,
                    false,
                )?;
                blocks.push(TowerBlock {
                    dw,
                    pw,
                    site,
                    dw_name,
                });
                cin = hidden;
            }
            let pred_name = format!("ban_head.{pred}.0");
            let pred = w.conv(&pred_name, hidden, out, 1, 1, 0, 1, 1, true)?;
            Ok::<_, Error>(Branch {
                name: c,
                conv_kernel,
                conv_search,
                attention,
                tower: blocks,
                pred,
                pred_name,
                on_off,
            })
        };
        Ok(BanHead {
            cls: branch("corr_pw_cls", "cls_pw_tower", "cls_pred", 2, w)?,
            reg: branch("corr_pw_reg", "bbox_pw_tower", "bbox_pred", 4, w)?,
        })
    }

    /// The template kernels from the template features `z`.
    pub fn kernels(&self, z: &Signal, r: &mut Runner<'_>) -> Result<BanKernels> {
        Ok(BanKernels {
            cls: self.cls.kernel(z, r)?,
            reg: self.reg.kernel(z, r)?,
        })
    }

    /// `(cls [2, H, W], reg [4, H, W])` for search features `x`.
    pub fn forward(
        &self,
        k: &BanKernels,
        x: &Signal,
        r: &mut Runner<'_>,
    ) -> Result<(Array3<f32>, Array3<f32>)> {
        let cls = self.cls.forward(&k.cls, x, r)?;
        let mut reg = self.reg.forward(&k.reg, x, r)?;
        reg.mapv_inplace(f32::exp);
        Ok((cls, reg))
    }
}

impl Branch {
    /// `y` as it leaves `site`: an ON/OFF pair when the head has them, else itself.
    fn pair(&self, site: &str, y: Signal, r: &mut Runner<'_>) -> Result<Signal> {
        if self.on_off {
            r.pair(site, y)
        } else {
            Ok(y)
        }
    }

    fn kernel(&self, z: &Signal, r: &mut Runner<'_>) -> Result<Conv2d> {
        let n = format!("{}.conv_kernel.0", self.name);
        let k = r.linear(&n, z, &self.conv_kernel)?;
        let k = self.pair(&n, k, r)?;
        pixelwise_kernel(&r.readout(&n, k)?)
    }

    fn forward(&self, kernel: &Conv2d, x: &Signal, r: &mut Runner<'_>) -> Result<Array3<f32>> {
        let n = &self.name;
        let site = format!("{n}.conv_search.0");
        let s = r.linear(&site, x, &self.conv_search)?;
        let s = self.pair(&site, s, r)?;
        let p = r.linear(&format!("{n}.xcorr"), &s, kernel)?;
        let mut y = self.attention.apply(&format!("{n}.CA_layer"), p, r)?;
        // the block's depthwise output, when the block before handed it on
        let mut handed: Option<Signal> = None;
        for (i, b) in self.tower.iter().enumerate() {
            let d = match handed.take() {
                Some(d) => d,
                None => r.linear(&b.dw_name, &y, &b.dw)?,
            };
            let d = self.pair(&b.dw_name, d, r)?;
            let c = r.integrate(&b.site, &d, &b.pw)?;
            match self.tower.get(i + 1) {
                // a block's ReLU6 spikes reach only the next block's depthwise conv
                Some(next) => {
                    let d = r.fire_depthwise(&b.site, c, Act::Relu6, (&next.dw_name, &next.dw))?;
                    handed = Some(d.into_linear()?);
                }
                None => y = r.fire(&b.site, c, Act::Relu6)?,
            }
        }
        let out = r.linear(&self.pred_name, &y, &self.pred)?;
        r.readout(&self.pred_name, out)
    }
}
