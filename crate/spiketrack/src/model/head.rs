//! The configured head: pysot's RPN heads (`model::rpn`, anchors) or NanoTrack v2's anchor-free
//! BAN head (`model::ban`, points).

use crate::error::{Error, Result};
use crate::model::ban::{BanHead, BanKernels};
use crate::model::rpn::{RpnHead, RpnKernels};
use crate::model::{HeadConfig, Weights};
use crate::snn::{Runner, Signal};
use ndarray::Array3;

/// A loaded head.
#[derive(Debug)]
pub enum Head {
    /// One or several `DepthwiseRPN`s.
    Rpn(RpnHead),
    /// NanoTrack v2's `DepthwiseBAN`.
    Ban(Box<BanHead>),
}

/// The template kernels of a head (built once per target).
#[derive(Debug, Clone)]
pub enum HeadKernels {
    /// Of every RPN.
    Rpn(Vec<RpnKernels>),
    /// Of the BAN head.
    Ban(Box<BanKernels>),
}

impl Head {
    /// Loads the head of `cfg` (`rpn_head.*` or `ban_head.*`).
    pub fn load(cfg: &HeadConfig, w: &mut Weights) -> Result<Self> {
        match cfg {
            HeadConfig::PixelwiseBan {
                in_channels,
                cells,
                hidden,
                num_convs,
                on_off,
            } => Ok(Head::Ban(Box::new(BanHead::load(
                *in_channels,
                *cells,
                *hidden,
                *num_convs,
                *on_off,
                w,
            )?))),
            _ => Ok(Head::Rpn(RpnHead::load(cfg, w)?)),
        }
    }

    /// Template kernels from the template features.
    pub fn kernels(&self, zf: &[Signal], r: &mut Runner<'_>) -> Result<HeadKernels> {
        match self {
            Head::Rpn(h) => Ok(HeadKernels::Rpn(h.kernels(zf, r)?)),
            Head::Ban(h) => Ok(HeadKernels::Ban(Box::new(h.kernels(one(zf)?, r)?))),
        }
    }

    /// `(cls, loc)` maps of the search features.
    pub fn forward(
        &self,
        k: &HeadKernels,
        xf: &[Signal],
        r: &mut Runner<'_>,
    ) -> Result<(Array3<f32>, Array3<f32>)> {
        match (self, k) {
            (Head::Rpn(h), HeadKernels::Rpn(k)) => h.forward(k, xf, r),
            (Head::Ban(h), HeadKernels::Ban(k)) => h.forward(k, one(xf)?, r),
            _ => Err(Error::Config(
                "template kernels of another head kind".into(),
            )),
        }
    }
}

fn one(f: &[Signal]) -> Result<&Signal> {
    match f {
        [s] => Ok(s),
        _ => Err(Error::Shape {
            op: "ban head",
            detail: format!("{} features for a single-feature head", f.len()),
        }),
    }
}
