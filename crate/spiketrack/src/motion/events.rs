//! Real event-camera input: event streams and their accumulation into per-frame motion maps.
//!
//! Text format: one event per line, `t x y p` (seconds, column, row, polarity 1/0 or 1/-1), the
//! layout of the RPG event-camera datasets' `events.txt` (Mueggler et al., IJRR 2017) and of ESIM's
//! output; [`ColumnOrder::Xytp`] reads `x y t p` files. Blank lines and lines starting with `#` are
//! skipped. Times must not be negative nor decrease.
//!
//! Accumulation: the events with `t0 < t <= t1` (after the previous frame, up to this one) set 255 in the map's ON plane (positive polarity)
//! or OFF plane (negative) at `(x, y)`: the same map [`super::Mfe`] makes from frames.

use super::MotionMap;
use crate::error::{Error, Result};

/// One event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Time in seconds.
    pub t: f64,
    /// Column.
    pub x: u16,
    /// Row.
    pub y: u16,
    /// Positive (brightening) polarity.
    pub on: bool,
}

/// Column order of a text event file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColumnOrder {
    /// `t x y p` (RPG datasets, ESIM).
    #[default]
    Txyp,
    /// `x y t p`.
    Xytp,
}

/// Parses a text event stream. Errors name the 1-based line.
pub fn parse_text(text: &str, order: ColumnOrder) -> Result<Vec<Event>> {
    let mut out = Vec::new();
    let mut last_t = f64::NEG_INFINITY;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |m: String| Error::Parse {
            line: i + 1,
            message: m,
        };
        let f: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        if f.len() != 4 {
            return Err(bad(format!(
                "expected 4 fields (t x y p), found {}",
                f.len()
            )));
        }
        let (ts, xs, ys) = match order {
            ColumnOrder::Txyp => (f[0], f[1], f[2]),
            ColumnOrder::Xytp => (f[2], f[0], f[1]),
        };
        let t: f64 = ts
            .parse()
            .map_err(|_| bad(format!("timestamp `{ts}` is not a number")))?;
        if !t.is_finite() {
            return Err(bad(format!("timestamp `{ts}` is not finite")));
        }
        if t < 0.0 {
            return Err(bad(format!("timestamp {t} is negative (times start at 0)")));
        }
        if t < last_t {
            return Err(bad(format!("timestamp {t} goes back from {last_t}")));
        }
        last_t = t;
        let coord = |s: &str, what: &str| -> Result<u16> {
            s.parse::<u16>()
                .map_err(|_| bad(format!("{what} `{s}` is not a pixel index (0..65535)")))
        };
        let x = coord(xs, "x")?;
        let y = coord(ys, "y")?;
        let on = match f[3] {
            "1" | "+1" => true,
            "0" | "-1" => false,
            p => return Err(bad(format!("polarity `{p}` is not 1, 0 or -1"))),
        };
        out.push(Event { t, x, y, on });
    }
    Ok(out)
}

/// One line of the text format, without its newline: `t x y p` (polarity 1/0; times with
/// nanosecond digits). A writer can stream events with `writeln!(w, "{e}")`.
impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.9} {} {} {}", self.t, self.x, self.y, self.on as u8)
    }
}

/// Writes events in the `t x y p` text format (one [`Event`] display per line).
pub fn to_text(events: &[Event]) -> String {
    let mut s = String::with_capacity(events.len() * 24);
    for e in events {
        s.push_str(&format!("{e}\n"));
    }
    s
}

/// Accumulates a time-ordered event stream into one [`MotionMap`] per frame interval.
#[derive(Debug, Clone)]
pub struct EventAccumulator {
    width: usize,
    height: usize,
    /// Index of the first event not consumed yet.
    next: usize,
    /// Events outside the sensor, dropped (counted so callers can report them).
    pub dropped: u64,
}

impl EventAccumulator {
    /// An accumulator for a `width x height` sensor.
    pub fn new(width: usize, height: usize) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::EmptyFrame { width, height });
        }
        Ok(EventAccumulator {
            width,
            height,
            next: 0,
            dropped: 0,
        })
    }

    /// The map of the events in `(t0, t1]` from `events` (which must be the same, time-ordered
    /// stream on every call; intervals must move forward). Events at or before `t0` are skipped.
    pub fn map(&mut self, events: &[Event], t0: f64, t1: f64) -> MotionMap {
        let mut m = MotionMap::empty(self.width, self.height);
        let mut i = self.next.min(events.len());
        while i < events.len() && events[i].t <= t0 {
            i += 1;
        }
        while i < events.len() && events[i].t <= t1 {
            let e = events[i];
            let (x, y) = (e.x as usize, e.y as usize);
            if x < self.width && y < self.height {
                let k = y * self.width + x;
                if e.on {
                    m.on[k] = 255;
                } else {
                    m.off[k] = 255;
                }
            } else {
                self.dropped += 1;
            }
            i += 1;
        }
        self.next = i;
        m
    }

    /// Starts again from the beginning of the stream.
    pub fn rewind(&mut self) {
        self.next = 0;
        self.dropped = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_both_orders_and_names_bad_lines() {
        let e = parse_text(
            "# t x y p\n0.5 3 4 1\n\n0.75,1,2,0\n0.75 0 0 -1\n",
            ColumnOrder::Txyp,
        )
        .unwrap();
        assert_eq!(
            e,
            [
                Event {
                    t: 0.5,
                    x: 3,
                    y: 4,
                    on: true
                },
                Event {
                    t: 0.75,
                    x: 1,
                    y: 2,
                    on: false
                },
                Event {
                    t: 0.75,
                    x: 0,
                    y: 0,
                    on: false
                },
            ]
        );
        let e = parse_text("3 4 0.5 1", ColumnOrder::Xytp).unwrap();
        assert_eq!(
            e[0],
            Event {
                t: 0.5,
                x: 3,
                y: 4,
                on: true
            }
        );
        for (text, line) in [
            ("0.1 1 1 1\n0.2 1 1", 2),
            ("0.1 1 1 2", 1),
            ("x 1 1 1", 1),
            ("0.1 -1 1 1", 1),
            ("0.1 1 70000 1", 1),
            ("0.2 1 1 1\n0.1 1 1 1", 2),
            ("inf 1 1 1", 1),
            ("0.1 1 1 1\n-0.5 1 1 1", 2),
            ("-1e-9 1 1 1", 1),
        ] {
            match parse_text(text, ColumnOrder::Txyp) {
                Err(Error::Parse { line: l, .. }) => assert_eq!(l, line, "{text}"),
                other => panic!("{text}: {other:?}"),
            }
        }
    }

    proptest::proptest! {
        /// Any time-ordered stream with nanosecond times survives the text format exactly.
        #[test]
        fn text_round_trip_is_exact(
            raw in proptest::collection::vec((0u64..10_000_000_000, any_u16(), any_u16(), proptest::bool::ANY), 0..50)
        ) {
            let mut raw = raw;
            raw.sort_by_key(|r| r.0);
            let ev: Vec<Event> = raw
                .iter()
                .map(|&(ns, x, y, on)| Event { t: ns as f64 / 1e9, x, y, on })
                .collect();
            let back = parse_text(&to_text(&ev), ColumnOrder::Txyp).unwrap();
            proptest::prop_assert_eq!(back, ev);
        }
    }

    fn any_u16() -> impl proptest::strategy::Strategy<Value = u16> {
        proptest::num::u16::ANY
    }

    #[test]
    fn text_round_trip() {
        let ev = vec![
            Event {
                t: 0.0333333333,
                x: 10,
                y: 20,
                on: true,
            },
            Event {
                t: 1.5,
                x: 0,
                y: 65535,
                on: false,
            },
        ];
        let back = parse_text(&to_text(&ev), ColumnOrder::Txyp).unwrap();
        assert_eq!(back.len(), 2);
        assert!((back[0].t - ev[0].t).abs() < 1e-9);
        assert_eq!((back[1].x, back[1].y, back[1].on), (0, 65535, false));
    }

    #[test]
    fn accumulates_per_interval_and_drops_outside() {
        let ev = parse_text(
            "0.1 0 0 1\n0.4 1 0 0\n0.5 1 1 1\n0.9 5 5 1\n1.2 0 1 1",
            ColumnOrder::Txyp,
        )
        .unwrap();
        let mut acc = EventAccumulator::new(2, 2).unwrap();
        // (0, 0.5] holds the event at exactly 0.5
        let m = acc.map(&ev, 0.0, 0.5);
        assert_eq!(
            (m.on.clone(), m.off.clone()),
            (vec![255, 0, 0, 255], vec![0, 255, 0, 0])
        );
        let m = acc.map(&ev, 0.5, 1.0);
        assert_eq!(m, MotionMap::empty(2, 2));
        assert_eq!(acc.dropped, 1);
        // a gap: the event at 1.2 is after (1.0, 1.1]
        assert_eq!(acc.map(&ev, 1.0, 1.1), MotionMap::empty(2, 2));
        assert_eq!(acc.map(&ev, 1.1, 2.0).on, [0, 0, 255, 0]);
        acc.rewind();
        assert_eq!(acc.map(&ev, 0.45, 0.6).on, [0, 0, 0, 255]);
        assert!(EventAccumulator::new(0, 3).is_err());
    }
}
