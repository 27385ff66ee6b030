//! The benchmarks' text formats: ground truth and result files, parsed from and written to
//! strings (the callers do the file I/O and add the file name to errors).
//!
//! * Ground truth: one region per line, 4 values `x,y,w,h` (OTB; separated by commas, tabs or
//!   spaces, decimals allowed; `NaN` marks a frame without a target) or 8 values (VOT corners, not
//!   all on one line); any other count is an error.
//! * OTB results: `x,y,w,h` per frame, the first line being the initial box.
//! * VOT results (`<seq>_001.txt`): `1` (init), `2` (failure), `0` (unknown) or a region.
use super::region::Region;
use super::vot::Entry;
use crate::{BBox, Error, Result};

fn values(line: &str, lineno: usize) -> Result<Vec<f64>> {
    line.split([',', '\t', ' ', ';'])
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>().map_err(|_| Error::Parse {
                line: lineno,
                message: format!("`{t}` is not a number"),
            })
        })
        .collect()
}

/// Lines with content, numbered from 1; trailing empty lines are ignored, empty lines before
/// content are an error (they would shift every later frame).
fn lines(text: &str) -> Result<Vec<(usize, &str)>> {
    let all: Vec<&str> = text.lines().map(str::trim).collect();
    let last = all.iter().rposition(|l| !l.is_empty()).map_or(0, |i| i + 1);
    all[..last]
        .iter()
        .enumerate()
        .map(|(i, l)| {
            if l.is_empty() {
                Err(Error::Parse {
                    line: i + 1,
                    message: "empty line".into(),
                })
            } else {
                Ok((i + 1, *l))
            }
        })
        .collect()
}

fn region(v: &[f64], lineno: usize) -> Result<Region> {
    match v.len() {
        4 => Ok(Region::Rect(BBox::new(v[0], v[1], v[2], v[3]))),
        n if n >= 6 && n % 2 == 0 => Ok(Region::Polygon(
            v.chunks_exact(2).map(|p| (p[0], p[1])).collect(),
        )),
        n => Err(Error::Parse {
            line: lineno,
            message: format!("{n} values; expected 4 (x,y,w,h) or 8 (polygon corners)"),
        }),
    }
}

/// A ground-truth region: exactly 4 values (a rectangle) or 8 (VOT's 4-corner polygon with a
/// non-zero area; NaN corners, a frame without a target, are kept like NaN rectangles).
fn gt_region(v: &[f64], lineno: usize) -> Result<Region> {
    let bad = |message: String| Error::Parse {
        line: lineno,
        message,
    };
    match v.len() {
        4 => Ok(Region::Rect(BBox::new(v[0], v[1], v[2], v[3]))),
        8 => {
            let p: Vec<(f64, f64)> = v.chunks_exact(2).map(|p| (p[0], p[1])).collect();
            // twice the signed area (shoelace); zero for collinear corners or a single point
            let area2: f64 = (0..4)
                .map(|i| {
                    let (a, b) = (p[i], p[(i + 1) % 4]);
                    a.0 * b.1 - b.0 * a.1
                })
                .sum();
            // relative to the polygon's extent (rounding leaves ~1e-16 of collinear float corners)
            let extent = |k: usize| {
                let c = v.iter().skip(k).step_by(2);
                c.clone().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
                    - c.fold(f64::INFINITY, |a, &b| a.min(b))
            };
            let side = extent(0).max(extent(1)).max(1.0);
            if area2.abs() <= 1e-9 * side * side {
                return Err(bad(format!(
                    "degenerate polygon {}: zero area (collinear or coinciding corners)",
                    v.iter()
                        .map(|x| x.to_string())
                        .collect::<Vec<_>>()
                        .join(",")
                )));
            }
            Ok(Region::Polygon(p))
        }
        n => Err(bad(format!(
            "{n} values; expected 4 (x,y,w,h) or 8 (polygon corners x1,y1,...,x4,y4)"
        ))),
    }
}

/// Parses a ground-truth file.
///
/// ```
/// use spiketrack::{eval::{text::parse_groundtruth, Region}, BBox};
/// let gt = parse_groundtruth("1,2,3,4\n5\t6\t7\t8\n").unwrap();
/// assert_eq!(gt[1], Region::Rect(BBox::new(5.0, 6.0, 7.0, 8.0)));
/// assert!(parse_groundtruth("1,2,3\n").is_err());
/// assert!(parse_groundtruth("1,2,3,4,5,6,7,8,9,10\n").is_err());
/// assert!(parse_groundtruth("0,0,1,1,2,2,3,3\n").is_err());
/// ```
pub fn parse_groundtruth(text: &str) -> Result<Vec<Region>> {
    lines(text)?
        .into_iter()
        .map(|(n, l)| gt_region(&values(l, n)?, n))
        .collect()
}

/// Parses an OTB result file (4 values per line).
pub fn parse_otb_results(text: &str) -> Result<Vec<BBox>> {
    lines(text)?
        .into_iter()
        .map(|(n, l)| {
            let v = values(l, n)?;
            match v[..] {
                [x, y, w, h] => Ok(BBox::new(x, y, w, h)),
                _ => Err(Error::Parse {
                    line: n,
                    message: format!("{} values; expected x,y,w,h", v.len()),
                }),
            }
        })
        .collect()
}

/// Parses a VOT result file.
///
/// ```
/// use spiketrack::eval::{text::parse_vot_results, vot::Entry};
/// let e = parse_vot_results("1\n1.5,2,3,4\n2\n0\n").unwrap();
/// assert_eq!((&e[0], &e[2], &e[3]), (&Entry::Init, &Entry::Failure, &Entry::Unknown));
/// ```
pub fn parse_vot_results(text: &str) -> Result<Vec<Entry>> {
    lines(text)?
        .into_iter()
        .map(|(n, l)| {
            let v = values(l, n)?;
            match v[..] {
                [1.0] => Ok(Entry::Init),
                [2.0] => Ok(Entry::Failure),
                [0.0] => Ok(Entry::Unknown),
                [c] => Err(Error::Parse {
                    line: n,
                    message: format!("code {c}; expected 0, 1 or 2"),
                }),
                _ => Ok(Entry::Region(region(&v, n)?)),
            }
        })
        .collect()
}

/// One OTB result line `x,y,w,h` (no newline), each value as its shortest exact decimal.
///
/// ```
/// use spiketrack::{eval::text::otb_line, BBox};
/// assert_eq!(otb_line(&BBox::new(1.0, 2.5, 3.0, 4.0)), "1,2.5,3,4");
/// ```
pub fn otb_line(b: &BBox) -> String {
    format!("{},{},{},{}", b.x, b.y, b.w, b.h)
}

/// Writes OTB results: one [`otb_line`] per frame.
pub fn format_otb(boxes: &[BBox]) -> String {
    boxes.iter().map(|b| otb_line(b) + "\n").collect()
}

/// Writes VOT results.
pub fn format_vot(entries: &[Entry]) -> String {
    entries
        .iter()
        .map(|e| {
            let s = match e {
                Entry::Init => "1".to_string(),
                Entry::Failure => "2".to_string(),
                Entry::Unknown => "0".to_string(),
                Entry::Region(Region::Rect(b)) => otb_line(b),
                Entry::Region(Region::Polygon(p)) => p
                    .iter()
                    .map(|(x, y)| format!("{x},{y}"))
                    .collect::<Vec<_>>()
                    .join(","),
            };
            s + "\n"
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let b = vec![
            BBox::new(0.1, 2.0, 3.25, 1e-3),
            BBox::new(-4.0, 5.0, 6.0, 7.0),
        ];
        assert_eq!(parse_otb_results(&format_otb(&b)).unwrap(), b);
        let e = vec![
            Entry::Init,
            Entry::Region(Region::Rect(b[0])),
            Entry::Failure,
            Entry::Unknown,
            Entry::Region(Region::Polygon(vec![
                (1.0, 2.0),
                (3.0, 4.0),
                (5.0, 6.0),
                (7.5, 8.0),
            ])),
        ];
        assert_eq!(parse_vot_results(&format_vot(&e)).unwrap(), e);
    }

    #[test]
    fn errors_name_the_line() {
        let err = parse_groundtruth("1,2,3,4\n1,2,x,4\n").unwrap_err();
        assert!(matches!(err, Error::Parse { line: 2, .. }), "{err}");
        let err = parse_otb_results("1,2,3,4\n\n1,2,3,4\n").unwrap_err();
        assert!(matches!(err, Error::Parse { line: 2, .. }), "{err}");
        assert!(matches!(
            parse_vot_results("7\n"),
            Err(Error::Parse { line: 1, .. })
        ));
    }

    #[test]
    fn ground_truth_takes_4_or_8_values_and_a_real_polygon() {
        let rect = "69,48,26,39";
        for (text, line) in [
            (format!("{rect}\n69,48,26,39,70,50,26,39,71,50\n"), 2),
            (format!("{rect},1,2,3,4,5,6,7,8\n"), 1),
            (format!("{rect}\n{rect}\n1,2,3,4,5,6\n"), 3),
            ("0,0,10,10,20,20,30,30\n".into(), 1),
            ("5,5,5,5,5,5,5,5\n".into(), 1),
            ("0,0,10,0,10,0,0,0\n".into(), 1),
        ] {
            match parse_groundtruth(&text) {
                Err(Error::Parse { line: l, message }) => assert_eq!(l, line, "{text}: {message}"),
                other => panic!("{text}: {other:?}"),
            }
        }
        let gt = parse_groundtruth("0,0,4,0,4,2,0,2\nNaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN\n").unwrap();
        assert_eq!(gt[0].bbox(), BBox::new(0.0, 0.0, 5.0, 3.0));
        // results keep reading any polygon (trackers may write them)
        assert!(parse_vot_results("1\n0,0,4,0,4,2\n").is_ok());
    }

    #[test]
    fn nan_ground_truth_is_kept_and_trailing_blank_lines_ignored() {
        let gt = parse_groundtruth("NaN,NaN,NaN,NaN\r\n1 2 3 4\n\n\n").unwrap();
        assert_eq!(gt.len(), 2);
        assert!(gt[0].bbox().x.is_nan());
    }
}
