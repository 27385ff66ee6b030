//! Regions and VOT's overlap: the pixel-raster IoU that the VOT toolkit uses to detect failures
//! and to score accuracy.
//!
//! VOT's overlap is not the continuous IoU of OTB. Both regions are rounded to whole pixels
//! (half to even), rasterised on the pixel grid of their common bounding box (clipped to the image
//! when bounds are given), and the overlap is `|A ∩ B| / |A ∪ B|` in pixels. A rectangle `[x, y, w, h]`
//! covers columns `x ..= x + w - 1`; a polygon is filled by scanlines. This module follows the
//! definition of `vot.region.raster` in vot-toolkit 0.9, including its edge cases (a union box
//! one pixel thin counts as overlap 1; a union box that leaves the image counts as 0), and is
//! cross-checked against it (`tests/metrics/crosscheck.py`).
use crate::BBox;

/// A region of a ground-truth or result file.
#[derive(Debug, Clone, PartialEq)]
pub enum Region {
    /// An axis-aligned rectangle in this crate's box convention.
    Rect(BBox),
    /// A polygon (VOT rotated boxes: 4 corners), as `(x, y)` vertices.
    Polygon(Vec<(f64, f64)>),
}

impl Region {
    /// The axis-aligned box this region stands for in OTB-style scoring: the rectangle itself, or
    /// pysot's `get_axis_aligned_bbox` of a 4-corner polygon (see [`BBox::from_vot_polygon`]); other
    /// polygons give their bounding box.
    ///
    /// ```
    /// use spiketrack::{eval::Region, BBox};
    /// let r = Region::Polygon(vec![(0.0, 0.0), (4.0, 0.0), (4.0, 2.0), (0.0, 2.0)]);
    /// assert_eq!(r.bbox(), BBox::new(0.0, 0.0, 5.0, 3.0));
    /// ```
    pub fn bbox(&self) -> BBox {
        match self {
            Region::Rect(b) => *b,
            Region::Polygon(p) if p.len() == 4 => {
                let q = [
                    p[0].0, p[0].1, p[1].0, p[1].1, p[2].0, p[2].1, p[3].0, p[3].1,
                ];
                BBox::from_vot_polygon(&q)
            }
            Region::Polygon(p) => {
                let (mut x0, mut y0, mut x1, mut y1) = (
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                );
                for &(x, y) in p {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                }
                BBox::new(x0, y0, x1 - x0, y1 - y0)
            }
        }
    }
}

/// Inclusive pixel bounds `(left, top, right, bottom)`.
type Bounds = (i64, i64, i64, i64);

/// A region rounded to the pixel grid, as the raster works on it.
enum Rounded {
    Empty,
    Rect { x: i64, y: i64, w: i64, h: i64 },
    Polygon(Vec<(i64, i64)>),
}

fn round(v: f64) -> i64 {
    // NaN maps to 0 and infinities saturate, as a cast does; NaN regions then overlap nothing.
    v.round_ties_even() as i64
}

impl Rounded {
    fn new(r: Option<&Region>) -> Rounded {
        match r {
            None => Rounded::Empty,
            Some(Region::Rect(b)) => Rounded::Rect {
                x: round(b.x),
                y: round(b.y),
                w: round(b.w),
                h: round(b.h),
            },
            Some(Region::Polygon(p)) if p.is_empty() => Rounded::Empty,
            Some(Region::Polygon(p)) => {
                Rounded::Polygon(p.iter().map(|&(x, y)| (round(x), round(y))).collect())
            }
        }
    }

    fn bounds(&self) -> Bounds {
        match self {
            Rounded::Empty => (0, 0, 0, 0),
            Rounded::Rect { x, y, w, h } => (*x, *y, x + w - 1, y + h - 1),
            Rounded::Polygon(p) => p.iter().fold(
                (i64::MAX, i64::MAX, i64::MIN, i64::MIN),
                |(l, t, r, b), &(x, y)| (l.min(x), t.min(y), r.max(x), b.max(y)),
            ),
        }
    }

    /// Rasterises into a `width x height` mask whose (0, 0) is pixel `(rb.0, rb.1)`.
    fn raster(&self, rb: Bounds, mask: &mut [bool], width: usize, height: usize) {
        match self {
            Rounded::Empty => {}
            Rounded::Rect { x, y, w, h } => {
                let (x2, y2) = (x + w - 1, y + h - 1);
                if *x > rb.2 || x2 < rb.0 || *y > rb.3 || y2 < rb.1 {
                    return;
                }
                let left = (x - rb.0).max(0);
                let top = (y - rb.1).max(0);
                let right = (x2 - rb.0).min(width as i64 - 1);
                let bottom = (y2 - rb.1).min(height as i64 - 1);
                for row in top..=bottom {
                    for col in left..=right {
                        mask[row as usize * width + col as usize] = true;
                    }
                }
            }
            Rounded::Polygon(p) => raster_polygon(p, rb, mask, width, height),
        }
    }
}

/// Scanline fill: on row `Y`, each edge that reaches the row gives a node at the (truncated) x
/// where it crosses; nodes are sorted and the spans between successive pairs are filled, both ends
/// included.
fn raster_polygon(p: &[(i64, i64)], rb: Bounds, mask: &mut [bool], width: usize, height: usize) {
    let pts: Vec<(f64, f64)> = p
        .iter()
        .map(|&(x, y)| ((x - rb.0) as f64, (y - rb.1) as f64))
        .collect();
    let n = pts.len();
    let mut nodes: Vec<i64> = Vec::with_capacity(n);
    for row in 0..height {
        let yy = row as f64;
        nodes.clear();
        let mut j = n - 1;
        for i in 0..n {
            let (pi, pj) = (pts[i], pts[j]);
            let crosses = (pi.1 <= yy && pj.1 > yy)
                || (pj.1 <= yy && pi.1 > yy)
                || (pi.1 < yy && pj.1 >= yy)
                || (pj.1 < yy && pi.1 >= yy)
                || (pi.1 == pj.1 && pi.1 == yy);
            if crosses {
                let r = pj.1 - pi.1;
                let k = pj.0 - pi.0;
                let x = if r != 0.0 {
                    pi.0 + (yy - pi.1) / r * k
                } else {
                    pi.0
                };
                nodes.push(x.trunc() as i64);
            }
            j = i;
        }
        nodes.sort_unstable();
        let w = width as i64;
        let mut i = 0;
        while i + 1 < nodes.len() {
            if nodes[i] >= w {
                break;
            }
            if nodes[i] == nodes[i + 1] && i + 2 < nodes.len() {
                i += 1;
                continue;
            }
            if nodes[i + 1] >= 0 {
                nodes[i] = nodes[i].max(0);
                nodes[i + 1] = nodes[i + 1].min(w - 1);
                for col in nodes[i]..=nodes[i + 1] {
                    mask[row * width + col as usize] = true;
                }
            }
            i += 2;
        }
    }
}

/// VOT's overlap of two regions (`None` is an empty region: an init, failure or skipped frame),
/// optionally clipped to an image of `bounds = (width, height)` pixels.
///
/// ```
/// use spiketrack::{eval::{vot_overlap, Region}, BBox};
/// let a = Region::Rect(BBox::new(0.0, 0.0, 4.0, 4.0));
/// let b = Region::Rect(BBox::new(2.0, 0.0, 4.0, 4.0));
/// // columns 0..=3 and 2..=5 share 2 of 6 columns
/// assert_eq!(vot_overlap(Some(&a), Some(&b), None), 1.0 / 3.0);
/// // clipped to a 4-pixel-wide image: 2 of 4
/// assert_eq!(vot_overlap(Some(&a), Some(&b), Some((4, 10))), 0.5);
/// ```
pub fn vot_overlap(a: Option<&Region>, b: Option<&Region>, bounds: Option<(usize, usize)>) -> f64 {
    let (ra, rb) = (Rounded::new(a), Rounded::new(b));
    let (ba, bb) = (ra.bounds(), rb.bounds());
    let union = (
        ba.0.min(bb.0),
        ba.1.min(bb.1),
        ba.2.max(bb.2),
        ba.3.max(bb.3),
    );
    if union.0 >= union.2 || union.1 >= union.3 {
        return 1.0;
    }
    let raster = match bounds {
        Some((w, h)) => (
            union.0.max(0),
            union.1.max(0),
            union.2.min(w as i64 - 1),
            union.3.min(h as i64 - 1),
        ),
        None => union,
    };
    if raster.0 >= raster.2 || raster.1 >= raster.3 {
        return 0.0;
    }
    let width = (raster.2 - raster.0 + 1) as usize;
    let height = (raster.3 - raster.1 + 1) as usize;
    // Regions far outside any image (a diverged tracker) must not allocate without bound.
    let Some(n) = width.checked_mul(height).filter(|&n| n <= 1 << 28) else {
        return 0.0;
    };
    let mut ma = vec![false; n];
    let mut mb = vec![false; n];
    ra.raster(raster, &mut ma, width, height);
    rb.raster(raster, &mut mb, width, height);
    let (mut inter, mut uni) = (0usize, 0usize);
    for (&p, &q) in ma.iter().zip(&mb) {
        uni += usize::from(p || q);
        inter += usize::from(p && q);
    }
    if uni > 0 {
        inter as f64 / uni as f64
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x: f64, y: f64, w: f64, h: f64) -> Region {
        Region::Rect(BBox::new(x, y, w, h))
    }

    #[test]
    fn identical_rects_overlap_fully_and_disjoint_not_at_all() {
        let a = rect(3.0, 4.0, 10.0, 5.0);
        assert_eq!(vot_overlap(Some(&a), Some(&a), None), 1.0);
        assert_eq!(
            vot_overlap(Some(&a), Some(&rect(30.0, 4.0, 10.0, 5.0)), None),
            0.0
        );
    }

    #[test]
    fn empty_region_overlaps_nothing() {
        let a = rect(3.0, 4.0, 10.0, 5.0);
        assert_eq!(vot_overlap(None, Some(&a), Some((100, 100))), 0.0);
    }

    #[test]
    fn axis_aligned_polygon_equals_its_rect_raster() {
        // A polygon with corners at pixel centres 0 and 3 covers columns 0..=3, like rect w = 4.
        let p = Region::Polygon(vec![(0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0)]);
        assert_eq!(
            vot_overlap(Some(&p), Some(&rect(0.0, 0.0, 4.0, 4.0)), None),
            1.0
        );
    }

    #[test]
    fn thin_union_counts_as_full_overlap() {
        // vot-toolkit's rule: a union box with zero extent along an axis gives 1.
        let a = rect(0.0, 0.0, 1.0, 5.0);
        assert_eq!(
            vot_overlap(Some(&a), Some(&rect(0.0, 9.0, 1.0, 5.0)), None),
            1.0
        );
    }

    #[test]
    fn far_away_regions_do_not_allocate() {
        let a = rect(-1e12, -1e12, 2e12, 2e12);
        assert_eq!(
            vot_overlap(Some(&a), Some(&rect(0.0, 0.0, 4.0, 4.0)), None),
            0.0
        );
    }
}
