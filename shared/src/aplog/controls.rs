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

    /// Whether a pulse width can be this servo's output: within its range (give or take
    /// 50 us); 0 (an output not driven) or anything else is no reading.
    fn valid(&self, pwm: f64) -> bool {
        pwm > 0.0 && pwm >= self.min - 50.0 && pwm <= self.max + 50.0
    }

    /// An angle output's demand, -1 to 1, from its pulse width (None: not a valid one).
    pub fn angle(&self, pwm: f64) -> Option<f64> {
        if !self.valid(pwm) {
            return None;
        }
        let v = if pwm >= self.trim {
            (pwm - self.trim) / (self.max - self.trim).max(1.0)
        } else {
            (pwm - self.trim) / (self.trim - self.min).max(1.0)
        };
        let v = v.clamp(-1.0, 1.0);
        Some(if self.reversed { -v } else { v })
    }

    /// A range output's (throttle's) demand, 0 to 1, from its pulse width (None: not a
    /// valid one).
    pub fn range(&self, pwm: f64) -> Option<f64> {
        if !self.valid(pwm) {
            return None;
        }
        let v = ((pwm - self.min) / (self.max - self.min)).clamp(0.0, 1.0);
        Some(if self.reversed { 1.0 - v } else { v })
    }
}

/// The servo channels (1-based) of the aileron, elevator, throttle and (if any) rudder, with
/// their parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoMap {
    aileron: (usize, Servo),
    elevator: (usize, Servo),
    throttle: (usize, Servo),
    rudder: Option<(usize, Servo)>,
}

impl ServoMap {
    /// From the `SERVOn_` parameters (channels 1 to 32); an error says why not: a channel
    /// missing, a mixed surface.
    pub fn from_params(params: &BTreeMap<String, f64>) -> Result<Self, String> {
        let servos: Vec<(usize, Servo)> = (1..=32)
            .filter_map(|n| Some((n, Servo::from_params(params, n)?)))
            .collect();
        let mixed = servos
            .iter()
            .find_map(|(n, s)| Some((n, s, MIXED.iter().find(|m| m.0 == s.function)?.1)));
        if let Some((n, s, kind)) = mixed {
            return Err(format!(
                "servo {n} is a {kind} (SERVO{n}_FUNCTION {}): mixed surfaces are not unmixed",
                s.function
            ));
        }
        let find = |f: u32| servos.iter().find(|(_, s)| s.function == f).copied();
        let need = |f: u32, what: &str| {
            find(f).ok_or_else(|| format!("no {what} servo (SERVOn_FUNCTION {f} with its range)"))
        };
        Ok(Self {
            aileron: need(AILERON, "aileron")?,
            elevator: need(ELEVATOR, "elevator")?,
            throttle: need(THROTTLE, "throttle")?,
            rudder: find(RUDDER),
        })
    }

    /// The channels it reads, 1-based.
    pub fn channels(&self) -> Vec<usize> {
        let mut c = vec![self.aileron.0, self.elevator.0, self.throttle.0];
        c.extend(self.rudder.map(|r| r.0));
        c
    }

    /// Demands (roll, pitch, yaw: -1 to 1, positive right wing down, nose up, nose right)
    /// and throttle (0 to 1) from the pulse widths `pwm(channel)`, µs; None if one is
    /// missing.
    pub fn demands(&self, pwm: impl Fn(usize) -> Option<f64>) -> Option<([f64; 3], f64)> {
        let angle = |c: (usize, Servo)| pwm(c.0).and_then(|p| c.1.angle(p));
        let yaw = match self.rudder {
            Some(r) => angle(r)?,
            None => 0.0,
        };
        let thr = pwm(self.throttle.0).and_then(|p| self.throttle.1.range(p))?;
        Some(([angle(self.aileron)?, angle(self.elevator)?, yaw], thr))
    }
}

/// Demands and throttle ([`ServoMap::demands`]) of every `RCOU` sample; an error says why
/// not (see [`ServoMap::from_params`], or a channel the log lacks).
pub fn servo_demands(
    params: &BTreeMap<String, f64>,
    rcou: &Series,
) -> Result<(Samples<3>, Samples<1>), String> {
    let map = ServoMap::from_params(params)?;
    let cols: Vec<(usize, &[f64])> = map
        .channels()
        .into_iter()
        .map(|n| {
            let c = rcou.field(&format!("C{n}"));
            c.map(|c| (n, c)).ok_or(format!("RCOU has no channel C{n}"))
        })
        .collect::<Result<_, _>>()?;
    let mut demands = Samples::<3>::with_capacity(rcou.len());
    let mut throttle = Samples::<1>::with_capacity(rcou.len());
    for (i, &t) in rcou.t_us.iter().enumerate() {
        let pwm = |n: usize| {
            cols.iter()
                .find(|c| c.0 == n)
                .and_then(|c| c.1.get(i).copied())
        };
        let (d, thr) = map.demands(pwm).unwrap_or(([f64::NAN; 3], f64::NAN));
        demands.push((t, d));
        throttle.push((t, [thr]));
    }
    Ok((demands, throttle))
}
