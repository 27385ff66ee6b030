//! Microphone array geometry: positions in metres, presets, a JSON format for any other array.
//!
//! Coordinates: the array's own frame, x and y in its plane (z, when given, is kept but the listener
//! searches directions in the plane only). **Azimuth is in degrees, counter-clockwise from the
//! array's +x axis** (seen from above, z up), the REP 103 sense of rotation. `forward_deg` is the
//! azimuth the robot (or laptop user) calls straight ahead, so the bearing to turn by is
//! `azimuth - forward_deg`, counter-clockwise positive.
//!
//! Far field: a plane wave from azimuth `theta` (unit vector `u = (cos theta, sin theta)`) reaches
//! microphone `p` at `-p . u / c` relative to the origin, so the time difference of arrival of
//! microphone `i` relative to `j` is `tau_ij = (p_j - p_i) . u / c`, and `|tau_ij| <= |p_i - p_j| / c`.
//!
//! Presets ([`MicArray::preset`]):
//! * `stereo`: 2 microphones 0.1 m apart on the x axis, channel 0 (left) at x = -0.05, channel 1
//!   (right) at +0.05; forward is +y (90 degrees). A linear array hears only the angle to its axis:
//!   it gives azimuths in the half-plane [0, 180] degrees (front), a source behind is mirrored to
//!   the front.
//! * `respeaker4`: the ReSpeaker 4-mic square (ODAS's geometry), microphones 0..3 at (+0.0405, 0),
//!   (0, +0.0405), (-0.0405, 0), (0, -0.0405) m; forward +x (0 degrees).
//! * `respeaker6`: the ReSpeaker 6-mic circle, radius 0.0463 m, microphone 0 on +x, the others
//!   counter-clockwise every 60 degrees; forward +x.
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Most microphones an array may have (each pair costs a cross-correlation per frame).
pub const MAX_MICS: usize = 16;

/// A microphone array.
///
/// ```
/// use spiketrack::audio::MicArray;
/// let a = MicArray::preset("respeaker4").unwrap();
/// assert_eq!(a.mics.len(), 4);
/// assert!((a.max_delay_s(343.0) - 0.081 / 343.0).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MicArray {
    /// A name for messages.
    #[serde(default = "unnamed")]
    pub name: String,
    /// Microphone positions `[x, y, z]`, metres, in channel order (JSON takes `[x, y]` or `[x, y, z]`).
    #[serde(deserialize_with = "positions")]
    pub mics: Vec<[f64; 3]>,
    /// Azimuth of straight ahead, degrees (see the module doc).
    #[serde(default)]
    pub forward_deg: f64,
}

fn unnamed() -> String {
    "custom".into()
}

fn positions<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<[f64; 3]>, D::Error> {
    let v: Vec<Vec<f64>> = Vec::deserialize(d)?;
    v.into_iter()
        .map(|p| match p[..] {
            [x, y] => Ok([x, y, 0.0]),
            [x, y, z] => Ok([x, y, z]),
            _ => Err(serde::de::Error::custom(format!(
                "a microphone position is [x, y] or [x, y, z] metres, got {} values",
                p.len()
            ))),
        })
        .collect()
}

/// The preset names [`MicArray::preset`] knows.
pub const PRESETS: [&str; 3] = ["stereo", "respeaker4", "respeaker6"];

impl MicArray {
    /// An array from positions (checked like a JSON file).
    pub fn new(name: &str, mics: Vec<[f64; 3]>, forward_deg: f64) -> Result<MicArray> {
        let a = MicArray {
            name: name.into(),
            mics,
            forward_deg,
        };
        a.validate()?;
        Ok(a)
    }

    /// A preset by name (`stereo`, `respeaker4`, `respeaker6`; see the module doc).
    pub fn preset(name: &str) -> Result<MicArray> {
        let (mics, fwd) = match name {
            "stereo" => (vec![[-0.05, 0.0, 0.0], [0.05, 0.0, 0.0]], 90.0),
            "respeaker4" => (
                vec![
                    [0.0405, 0.0, 0.0],
                    [0.0, 0.0405, 0.0],
                    [-0.0405, 0.0, 0.0],
                    [0.0, -0.0405, 0.0],
                ],
                0.0,
            ),
            "respeaker6" => (
                (0..6)
                    .map(|i| {
                        let a = (60.0 * i as f64).to_radians();
                        [0.0463 * a.cos(), 0.0463 * a.sin(), 0.0]
                    })
                    .collect(),
                0.0,
            ),
            _ => {
                return Err(Error::MicArray(format!(
                    "unknown preset `{name}` (known: {}; or a JSON file)",
                    PRESETS.join(", ")
                )))
            }
        };
        MicArray::new(name, mics, fwd)
    }

    /// An array from its JSON text: `{"name": "...", "mics": [[x, y], ...], "forward_deg": 0}`
    /// (metres, degrees; `name` and `forward_deg` optional).
    ///
    /// ```
    /// use spiketrack::audio::MicArray;
    /// let a = MicArray::from_json(r#"{"mics": [[0, 0], [0.2, 0, 0.1]]}"#).unwrap();
    /// assert_eq!(a.mics[1], [0.2, 0.0, 0.1]);
    /// assert!(MicArray::from_json(r#"{"mics": [[0, 0]]}"#).is_err());
    /// ```
    pub fn from_json(text: &str) -> Result<MicArray> {
        let a: MicArray = serde_json::from_str(text).map_err(|e| Error::MicArray(e.to_string()))?;
        a.validate()?;
        Ok(a)
    }

    /// A preset name or, failing that, JSON text.
    pub fn preset_or_json(spec: &str) -> Result<MicArray> {
        if spec.trim_start().starts_with('{') {
            MicArray::from_json(spec)
        } else {
            MicArray::preset(spec)
        }
    }

    /// Checks 2..=[`MAX_MICS`] microphones, finite positions, no two closer than 1 mm, at most 2 m
    /// apart, a finite forward azimuth.
    pub fn validate(&self) -> Result<()> {
        let n = self.mics.len();
        if !(2..=MAX_MICS).contains(&n) {
            return Err(Error::MicArray(format!(
                "`{}` has {n} microphones; 2 to {MAX_MICS} are needed",
                self.name
            )));
        }
        if self.mics.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::MicArray(format!(
                "`{}` has a non-finite position",
                self.name
            )));
        }
        crate::limits::check_angle_deg(
            &format!("microphone array `{}`: forward_deg", self.name),
            self.forward_deg,
        )?;
        for (i, j) in self.pairs() {
            let d = self.distance(i, j);
            if !(0.001..=2.0).contains(&d) {
                return Err(Error::MicArray(format!(
                    "`{}`: microphones {i} and {j} are {d} m apart (1 mm to 2 m allowed)",
                    self.name
                )));
            }
        }
        Ok(())
    }

    /// Every pair `(i, j)` with `i < j`, in order.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        let n = self.mics.len();
        (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect()
    }

    /// Distance between microphones `i` and `j`, metres.
    pub fn distance(&self, i: usize, j: usize) -> f64 {
        let (a, b) = (self.mics[i], self.mics[j]);
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    /// The largest delay between any two microphones, `max |p_i - p_j| / c`, seconds.
    pub fn max_delay_s(&self, speed_of_sound: f64) -> f64 {
        self.pairs()
            .into_iter()
            .map(|(i, j)| self.distance(i, j))
            .fold(0.0, f64::max)
            / speed_of_sound
    }

    /// The far-field delay of microphone `i` relative to `j` for a source at `azimuth_deg` in the
    /// plane: `tau_ij = (p_j - p_i) . (cos theta, sin theta) / c`, seconds.
    ///
    /// ```
    /// use spiketrack::audio::MicArray;
    /// let a = MicArray::preset("stereo").unwrap();
    /// // a source on the right (+x) reaches the right microphone (1) first: mic 0 lags
    /// assert!((a.delay_s(0, 1, 0.0, 343.0) - 0.1 / 343.0).abs() < 1e-15);
    /// ```
    pub fn delay_s(&self, i: usize, j: usize, azimuth_deg: f64, speed_of_sound: f64) -> f64 {
        let t = azimuth_deg.to_radians();
        let (pi, pj) = (self.mics[i], self.mics[j]);
        ((pj[0] - pi[0]) * t.cos() + (pj[1] - pi[1]) * t.sin()) / speed_of_sound
    }

    /// For an array whose microphones lie on one line in the plane: the azimuth of that line's
    /// direction from the first to the last microphone, degrees in `[-180, 180)`; `None` otherwise.
    /// Such an array cannot tell a source from its mirror image across the line.
    pub fn linear_axis_deg(&self) -> Option<f64> {
        let p0 = self.mics[0];
        let far = self
            .mics
            .iter()
            .copied()
            .max_by(|a, b| {
                let da = (a[0] - p0[0]).hypot(a[1] - p0[1]);
                let db = (b[0] - p0[0]).hypot(b[1] - p0[1]);
                da.total_cmp(&db)
            })
            .unwrap_or(p0);
        let (ux, uy) = (far[0] - p0[0], far[1] - p0[1]);
        let len = ux.hypot(uy);
        if len < 1e-6 {
            return None;
        }
        let collinear = self
            .mics
            .iter()
            .all(|p| ((p[0] - p0[0]) * uy - (p[1] - p0[1]) * ux).abs() / len < 1e-4);
        collinear.then(|| wrap_deg(uy.atan2(ux).to_degrees()))
    }

    /// The bearing to turn by for a source at `azimuth_deg`: `azimuth - forward_deg`, wrapped to
    /// `[-180, 180)`, counter-clockwise positive (REP 103 yaw).
    ///
    /// ```
    /// use spiketrack::audio::MicArray;
    /// let a = MicArray::preset("stereo").unwrap();
    /// assert_eq!(a.bearing_deg(180.0), 90.0); // on the left: turn left a quarter
    /// ```
    pub fn bearing_deg(&self, azimuth_deg: f64) -> f64 {
        wrap_deg(azimuth_deg - self.forward_deg)
    }
}

/// An angle in degrees wrapped to `[-180, 180)`.
///
/// ```
/// assert_eq!(spiketrack::audio::array::wrap_deg(270.0), -90.0);
/// ```
pub fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_documented_geometry() {
        let s = MicArray::preset("stereo").unwrap();
        assert_eq!(s.distance(0, 1), 0.1);
        assert_eq!(s.linear_axis_deg(), Some(0.0));
        let r4 = MicArray::preset("respeaker4").unwrap();
        assert_eq!(r4.mics[1], [0.0, 0.0405, 0.0]);
        assert_eq!(r4.pairs().len(), 6);
        assert!(r4.linear_axis_deg().is_none());
        let r6 = MicArray::preset("respeaker6").unwrap();
        assert_eq!(r6.pairs().len(), 15);
        for (k, p) in r6.mics.iter().enumerate() {
            assert!((p[0].hypot(p[1]) - 0.0463).abs() < 1e-12);
            let az = p[1].atan2(p[0]).to_degrees();
            assert!(
                (wrap_deg(az - 60.0 * k as f64)).abs() < 1e-9,
                "mic {k} at {az}"
            );
        }
        assert!((r6.max_delay_s(343.0) - 0.0926 / 343.0).abs() < 1e-12);
        assert!(
            matches!(MicArray::preset("kinect"), Err(Error::MicArray(m)) if m.contains("kinect"))
        );
    }

    #[test]
    fn delays_follow_the_far_field_model() {
        let a = MicArray::preset("respeaker4").unwrap();
        // source on +x reaches mic 0 first: mic 2 (at -x) lags mic 0 by 0.081 / c
        assert!((a.delay_s(2, 0, 0.0, 343.0) - 0.081 / 343.0).abs() < 1e-15);
        // broadside to the 0-2 pair: no delay
        assert!(a.delay_s(0, 2, 90.0, 343.0).abs() < 1e-15);
        for az in [-170.0, -30.0, 0.0, 45.0, 133.0] {
            for (i, j) in a.pairs() {
                assert!(a.delay_s(i, j, az, 343.0).abs() <= a.distance(i, j) / 343.0 + 1e-15);
                assert!((a.delay_s(i, j, az, 343.0) + a.delay_s(j, i, az, 343.0)).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn bad_geometry_is_refused() {
        for j in [
            r#"{"mics": [[0, 0], [0, 0]]}"#,
            r#"{"mics": [[0, 0], [5, 0]]}"#,
            r#"{"mics": [[0, 0], [0.1]]}"#,
            r#"{"mics": [[0, 0], [0.1, 0]], "extra": 1}"#,
            r#"{"mics": []}"#,
            "not json",
        ] {
            assert!(
                matches!(MicArray::from_json(j), Err(Error::MicArray(_))),
                "{j}"
            );
        }
        let many: Vec<_> = (0..17).map(|i| [0.01 * i as f64, 0.0, 0.0]).collect();
        assert!(MicArray::new("many", many, 0.0).is_err());
        let lin = MicArray::from_json(r#"{"mics": [[0, 0], [0.05, 0.05], [0.1, 0.1]]}"#).unwrap();
        assert!((lin.linear_axis_deg().unwrap() - 45.0).abs() < 1e-9);
    }
}
