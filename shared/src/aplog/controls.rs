//! ArduPilot's servo outputs back to the autopilot's normalised demands: a channel's pulse
//! width with its `SERVOn_` parameters (function, range, trim, reversal), the inverse of
//! ArduPilot's `SRV_Channel::pwm_from_angle` and `pwm_from_range`.

use super::rows::Samples;
use super::Series;
use std::collections::BTreeMap;

/// ArduPilot servo functions mapped (`SERVOn_FUNCTION`).
const AILERON: u32 = 4;
const ELEVATOR: u32 = 19;
const RUDDER: u32 = 21;
const THROTTLE: u32 = 70;
/// Functions that mix several axes on one surface (flaperons, elevons, V-tail): not mapped.
const MIXED: [(u32, &str); 6] = [
    (24, "flaperon"),
    (25, "flaperon"),
    (77, "elevon"),
    (78, "elevon"),
    (79, "V-tail"),
    (80, "V-tail"),
];

/// One servo channel's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Servo {
    /// `SERVOn_FUNCTION`.
    pub function: u32,
    /// `SERVOn_MIN`, `_MAX`, `_TRIM`: pulse widths, µs.
    pub min: f64,
    /// See `min`.
    pub max: f64,
    /// See `min`.
    pub trim: f64,
    /// `SERVOn_REVERSED`.
    pub reversed: bool,
}

impl Servo {
    /// Channel `n` (1-based) from the log's parameters: None when one is missing or the
    /// range is not `min <= trim <= max` with `min < max`.
    pub fn from_params(params: &BTreeMap<String, f64>, n: usize) -> Option<Self> {
        let p = |what: &str| params.get(&format!("SERVO{n}_{what}")).copied();
        let s = Self {
            function: p("FUNCTION").filter(|f| *f >= 0.0 && f.fract() == 0.0)? as u32,
            min: p("MIN")?,
            max: p("MAX")?,
            trim: p("TRIM")?,
            reversed: p("REVERSED")? != 0.0,
        };
        (s.min < s.max && s.min <= s.trim && s.trim <= s.max).then_some(s)
    }

    /// An angle output's demand, -1 to 1, from its pulse width.
    pub fn angle(&self, pwm: f64) -> f64 {
        let v = if pwm >= self.trim {
            (pwm - self.trim) / (self.max - self.trim).max(1.0)
        } else {
            (pwm - self.trim) / (self.trim - self.min).max(1.0)
        };
        if self.reversed {
            -v
        } else {
            v
        }
    }

    /// A range output's (throttle's) demand, 0 to 1, from its pulse width.
    pub fn range(&self, pwm: f64) -> f64 {
        let v = (pwm - self.min) / (self.max - self.min);
        if self.reversed {
            1.0 - v
        } else {
            v
        }
    }
}

/// Demands (roll, pitch, yaw: -1 to 1, positive right wing down, nose up, nose right) and
/// throttle (0 to 1) from the `RCOU` servo outputs and the `SERVOn_` parameters. An error
/// says why not: a channel missing, a mixed surface.
pub fn servo_demands(
    params: &BTreeMap<String, f64>,
    rcou: &Series,
) -> Result<(Samples<3>, Samples<1>), String> {
    let servos: Vec<(usize, Servo)> = (1..=32)
        .filter_map(|n| Some((n, Servo::from_params(params, n)?)))
        .collect();
    if let Some((n, s)) = servos
        .iter()
        .find(|(_, s)| MIXED.iter().any(|m| m.0 == s.function))
    {
        let kind = MIXED.iter().find(|m| m.0 == s.function).map_or("", |m| m.1);
        return Err(format!(
            "servo {n} is a {kind} (SERVO{n}_FUNCTION {}): mixed surfaces are not unmixed",
            s.function
        ));
    }
    let channel = |f: u32| -> Option<(&[f64], Servo)> {
        let (n, s) = servos.iter().find(|(_, s)| s.function == f)?;
        Some((rcou.field(&format!("C{n}"))?, *s))
    };
    let need = |f: u32, what: &str| {
        channel(f).ok_or_else(|| {
            format!("no {what} servo (SERVOn_FUNCTION {f} with its range and an RCOU channel)")
        })
    };
    let (ail, ele, thr) = (
        need(AILERON, "aileron")?,
        need(ELEVATOR, "elevator")?,
        need(THROTTLE, "throttle")?,
    );
    let rud = channel(RUDDER);
    let mut demands = Samples::<3>::with_capacity(rcou.len());
    let mut throttle = Samples::<1>::with_capacity(rcou.len());
    for (i, &t) in rcou.t_us.iter().enumerate() {
        let at = |c: (&[f64], Servo), range: bool| {
            c.0.get(i).map_or(
                f64::NAN,
                |&p| if range { c.1.range(p) } else { c.1.angle(p) },
            )
        };
        let yaw = rud.map_or(0.0, |r| at(r, false));
        demands.push((t, [at(ail, false), at(ele, false), yaw]));
        throttle.push((t, [at(thr, true)]));
    }
    Ok((demands, throttle))
}
