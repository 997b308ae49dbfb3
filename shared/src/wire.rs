//! The wire encoding of the messages onboard publishes: compact, versioned, little-endian
//! binary. This module is the only place that encodes or decodes them.
//!
//! Every message starts with two bytes: the schema version ([`WIRE_VERSION`]) and the
//! message kind ([`MessageKind`]). A decoder rejects an unknown version, a wrong kind, a
//! short message and trailing bytes, each with its own [`WireError`].
//!
//! **Raw sensor frame** (kind 1), 51 to 83 bytes:
//! `version u8, kind u8, flags u8 (1 GNSS, 2 pitot, 4 controls), t_s f64,
//! acc f32 x3, gyro f32 x3, roll/pitch/yaw f32 x3, alt_m f32, [gnss vn/ve/vd f32 x3],
//! [pitot f32], [aileron, elevator, rudder, throttle f32 x4]`. Sensor values travel as f32:
//! onboard runs its estimators on the frame *after* this quantisation
//! ([`quantize_frame`]), so a ground station that decodes the frame and re-runs the
//! estimators computes bit-identical estimates.
//!
//! **Estimate** (kind 2), 193 to 271 bytes, all values f64 (so that a cross-check compares
//! exact numbers): `version, kind, estimator id u8, health u8, flags u8 (1 c_l0, 2 c_lalpha,
//! 4 gamma, 8 c_ybeta, 16 sources, 32 pitot health), epoch u32, epoch_start_t_s, t_s,
//! wind_steady (value, sigma) x3, wind_turb (value, sigma) x3, airspeed (v, s), alpha (v, s),
//! alpha_kinematic, beta (v, s), [c_l0 (v, s)], [c_lalpha], [gamma], [c_ybeta],
//! rejected counts u32 x4, [sources u8 x4: alpha, beta, airspeed, wind],
//! [pitot health: state u8, reason u8, failed_at_s f64]`. A source's code is its position
//! in [`Source::ALL`]; the pitot's state and reason are their codes in [`HealthState::ALL`]
//! and [`FailReason::ALL`] (reason 0: none), `failed_at_s` NaN when never failed.
//! Innovations and observer conditions are not carried.
//!
//! **Versions.** 2 added the sources of the recommended estimate (flag 16), 3 the pitot's
//! health (flag 32) and the source `frozen_wind`. The decoder reads versions 1 to 3: an
//! older estimate is a newer one without those parts, and frames are the same in all.

use crate::estimators::recommended::{Source, Sources};
use crate::estimators::{
    Coefficients, Estimate, Health, RejectCounts, SensorFrame, Uncertain, ESTIMATOR_NAMES,
};
use crate::health::monitor::{FailReason, HealthState, PitotVerdict};
use crate::sim::aero::Controls;
use nalgebra::Vector3;

/// Schema version of every message.
pub const WIRE_VERSION: u8 = 3;

/// The oldest schema version the decoders still read.
pub const OLDEST_WIRE_VERSION: u8 = 1;

/// The Zenoh encoding (MIME type) of raw frames.
pub const ENCODING_FRAME: &str = "application/x-airdata-frame;v=3";
/// The Zenoh encoding of estimates.
pub const ENCODING_ESTIMATE: &str = "application/x-airdata-estimate;v=3";

/// Kinds of messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum MessageKind {
    /// A raw sensor frame.
    Frame = 1,
    /// An estimator output.
    Estimate = 2,
}

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer bytes than the layout needs.
    #[error("message truncated: {needed} bytes needed, {got} present")]
    Truncated {
        /// Bytes the layout needs.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// A schema version this decoder does not know.
    #[error("unknown schema version {0} (this decoder reads versions {OLDEST_WIRE_VERSION} to {WIRE_VERSION})")]
    UnknownVersion(u8),
    /// Another kind of message than expected.
    #[error("message kind {found} where kind {expected} was expected")]
    WrongKind {
        /// Expected kind.
        expected: u8,
        /// Found kind.
        found: u8,
    },
    /// Bytes after the end of the message.
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    /// A field with an impossible value (unknown estimator id, health, flag bits).
    #[error("invalid field {field}: {value}")]
    InvalidField {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: u64,
    },
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f64) {
        self.0.extend_from_slice(&(v as f32).to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn unc(&mut self, u: &Uncertain) {
        self.f64(u.value);
        self.f64(u.sigma);
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        let end = self.pos + N;
        let bytes = self.buf.get(self.pos..end).ok_or(WireError::Truncated {
            needed: end,
            got: self.buf.len(),
        })?;
        self.pos = end;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take::<1>()?[0])
    }
    fn u32(&mut self) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn f32(&mut self) -> Result<f64, WireError> {
        Ok(f32::from_le_bytes(self.take()?) as f64)
    }
    fn f64(&mut self) -> Result<f64, WireError> {
        Ok(f64::from_le_bytes(self.take()?))
    }
    fn unc(&mut self) -> Result<Uncertain, WireError> {
        Ok(Uncertain {
            value: self.f64()?,
            sigma: self.f64()?,
        })
    }
    /// Reads the version and kind; returns the version.
    fn header(&mut self, kind: MessageKind) -> Result<u8, WireError> {
        let v = self.u8()?;
        if !(OLDEST_WIRE_VERSION..=WIRE_VERSION).contains(&v) {
            return Err(WireError::UnknownVersion(v));
        }
        let k = self.u8()?;
        if k != kind as u8 {
            return Err(WireError::WrongKind {
                expected: kind as u8,
                found: k,
            });
        }
        Ok(v)
    }
    fn finish(&self) -> Result<(), WireError> {
        match self.buf.len() - self.pos {
            0 => Ok(()),
            n => Err(WireError::TrailingBytes(n)),
        }
    }
}

/// Estimate flag: the sources follow the rejected counts.
const F_SOURCES: u8 = 16;
/// Estimate flag: the pitot's health follows the sources.
const F_PITOT_HEALTH: u8 = 32;

const F_GNSS: u8 = 1;
const F_PITOT: u8 = 2;
const F_CONTROLS: u8 = 4;

/// Encodes a raw sensor frame (the air density is not carried).
pub fn encode_frame(f: &SensorFrame) -> Vec<u8> {
    let mut w = Writer(Vec::with_capacity(83));
    w.u8(WIRE_VERSION);
    w.u8(MessageKind::Frame as u8);
    let flags = (if f.gnss_vel_ned_mps.is_some() {
        F_GNSS
    } else {
        0
    }) | (if f.pitot_mps.is_some() { F_PITOT } else { 0 })
        | (if f.controls.is_some() { F_CONTROLS } else { 0 });
    w.u8(flags);
    w.f64(f.t_s);
    for v in f.acc_body_mps2.iter().chain(f.gyro_body_radps.iter()) {
        w.f32(*v);
    }
    for v in f.euler_rad {
        w.f32(v);
    }
    w.f32(f.alt_m);
    if let Some(g) = f.gnss_vel_ned_mps {
        for v in g.iter() {
            w.f32(*v);
        }
    }
    if let Some(p) = f.pitot_mps {
        w.f32(p);
    }
    if let Some(c) = f.controls {
        for v in [c.aileron_rad, c.elevator_rad, c.rudder_rad, c.throttle] {
            w.f32(v);
        }
    }
    w.0
}

/// Decodes a raw sensor frame.
pub fn decode_frame(buf: &[u8]) -> Result<SensorFrame, WireError> {
    let mut r = Reader { buf, pos: 0 };
    r.header(MessageKind::Frame)?;
    let flags = r.u8()?;
    if flags & !(F_GNSS | F_PITOT | F_CONTROLS) != 0 {
        return Err(WireError::InvalidField {
            field: "flags",
            value: flags as u64,
        });
    }
    let t_s = r.f64()?;
    let acc = Vector3::new(r.f32()?, r.f32()?, r.f32()?);
    let gyro = Vector3::new(r.f32()?, r.f32()?, r.f32()?);
    let euler = [r.f32()?, r.f32()?, r.f32()?];
    let alt = r.f32()?;
    let gnss = if flags & F_GNSS != 0 {
        Some(Vector3::new(r.f32()?, r.f32()?, r.f32()?))
    } else {
        None
    };
    let pitot = if flags & F_PITOT != 0 {
        Some(r.f32()?)
    } else {
        None
    };
    let controls = if flags & F_CONTROLS != 0 {
        Some(Controls {
            aileron_rad: r.f32()?,
            elevator_rad: r.f32()?,
            rudder_rad: r.f32()?,
            throttle: r.f32()?,
        })
    } else {
        None
    };
    r.finish()?;
    Ok(SensorFrame {
        t_s,
        acc_body_mps2: acc,
        gyro_body_radps: gyro,
        euler_rad: euler,
        alt_m: alt,
        gnss_vel_ned_mps: gnss,
        pitot_mps: pitot,
        controls,
        rho_kgm3: None,
    })
}

/// The frame as a receiver of its encoding sees it (sensor values rounded to f32).
pub fn quantize_frame(f: &SensorFrame) -> SensorFrame {
    let q = |v: f64| v as f32 as f64;
    SensorFrame {
        t_s: f.t_s,
        acc_body_mps2: f.acc_body_mps2.map(q),
        gyro_body_radps: f.gyro_body_radps.map(q),
        euler_rad: f.euler_rad.map(q),
        alt_m: q(f.alt_m),
        gnss_vel_ned_mps: f.gnss_vel_ned_mps.map(|g| g.map(q)),
        pitot_mps: f.pitot_mps.map(q),
        controls: f.controls.map(|c| Controls {
            aileron_rad: q(c.aileron_rad),
            elevator_rad: q(c.elevator_rad),
            rudder_rad: q(c.rudder_rad),
            throttle: q(c.throttle),
        }),
        rho_kgm3: None,
    }
}

fn health_code(h: Health) -> u8 {
    match h {
        Health::Initializing => 0,
        Health::Converged => 1,
        Health::LowExcitation => 2,
        Health::Coasting => 3,
        Health::Diverged => 4,
        Health::InputRejected => 5,
        Health::StabilityUnproven => 6,
    }
}

fn health_from(code: u8) -> Result<Health, WireError> {
    Ok(match code {
        0 => Health::Initializing,
        1 => Health::Converged,
        2 => Health::LowExcitation,
        3 => Health::Coasting,
        4 => Health::Diverged,
        5 => Health::InputRejected,
        6 => Health::StabilityUnproven,
        c => {
            return Err(WireError::InvalidField {
                field: "health",
                value: c as u64,
            })
        }
    })
}

/// The wire id of an estimator name.
pub fn estimator_id(name: &str) -> Option<u8> {
    ESTIMATOR_NAMES
        .iter()
        .position(|n| *n == name)
        .map(|i| i as u8)
}

/// Encodes an estimate of the named estimator (`None` for an unknown name).
pub fn encode_estimate(estimator: &str, e: &Estimate) -> Option<Vec<u8>> {
    let id = estimator_id(estimator)?;
    let mut w = Writer(Vec::with_capacity(271));
    w.u8(WIRE_VERSION);
    w.u8(MessageKind::Estimate as u8);
    w.u8(id);
    w.u8(health_code(e.health));
    let c = &e.coefficients;
    let present = [c.c_l0, c.c_lalpha, c.gamma, c.c_ybeta];
    let flags = present
        .iter()
        .enumerate()
        .fold(0u8, |f, (i, p)| f | ((p.is_some() as u8) << i));
    let parts = [
        (e.sources.is_some(), F_SOURCES),
        (e.pitot.is_some(), F_PITOT_HEALTH),
    ];
    w.u8(parts
        .iter()
        .fold(flags, |f, (on, bit)| if *on { f | bit } else { f }));
    w.u32(e.epoch);
    w.f64(e.epoch_start_t_s);
    w.f64(e.t_s);
    for u in e
        .wind_steady_ned_mps
        .iter()
        .chain(e.wind_turb_ned_mps.iter())
    {
        w.unc(u);
    }
    w.unc(&e.airspeed_mps);
    w.unc(&e.alpha_rad);
    w.f64(e.alpha_kinematic_rad);
    w.unc(&e.beta_rad);
    for u in present.iter().flatten() {
        w.unc(u);
    }
    let r = &e.rejected;
    for n in [r.non_finite, r.out_of_range, r.time_backwards, r.gated] {
        w.u32(n.min(u32::MAX as u64) as u32);
    }
    if let Some(s) = e.sources {
        for q in [s.alpha, s.beta, s.airspeed, s.wind] {
            w.u8(q.code());
        }
    }
    if let Some(p) = e.pitot {
        w.u8(p.state.code());
        w.u8(p.reason.map_or(0, FailReason::code));
        w.f64(p.failed_at_s.unwrap_or(f64::NAN));
    }
    Some(w.0)
}

/// Decodes an estimate; returns the estimator's name and the estimate.
pub fn decode_estimate(buf: &[u8]) -> Result<(&'static str, Estimate), WireError> {
    let mut r = Reader { buf, pos: 0 };
    let version = r.header(MessageKind::Estimate)?;
    let id = r.u8()?;
    let name = *ESTIMATOR_NAMES
        .get(id as usize)
        .ok_or(WireError::InvalidField {
            field: "estimator",
            value: id as u64,
        })?;
    let health = health_from(r.u8()?)?;
    let flags = r.u8()?;
    let known = match version {
        1 => 0x0f,
        2 => 0x1f,
        _ => 0x3f,
    };
    if flags & !known != 0 {
        return Err(WireError::InvalidField {
            field: "flags",
            value: flags as u64,
        });
    }
    let epoch = r.u32()?;
    let epoch_start_t_s = r.f64()?;
    let t_s = r.f64()?;
    let mut e = Estimate::empty(t_s, epoch);
    e.epoch_start_t_s = epoch_start_t_s;
    e.health = health;
    for i in 0..3 {
        e.wind_steady_ned_mps[i] = r.unc()?;
    }
    for i in 0..3 {
        e.wind_turb_ned_mps[i] = r.unc()?;
    }
    e.airspeed_mps = r.unc()?;
    e.alpha_rad = r.unc()?;
    e.alpha_kinematic_rad = r.f64()?;
    e.beta_rad = r.unc()?;
    let mut coef = [None; 4];
    for (i, c) in coef.iter_mut().enumerate() {
        if flags & (1 << i) != 0 {
            *c = Some(r.unc()?);
        }
    }
    e.coefficients = Coefficients {
        c_l0: coef[0],
        c_lalpha: coef[1],
        gamma: coef[2],
        c_ybeta: coef[3],
    };
    e.rejected = RejectCounts {
        non_finite: r.u32()? as u64,
        out_of_range: r.u32()? as u64,
        time_backwards: r.u32()? as u64,
        gated: r.u32()? as u64,
    };
    if flags & F_SOURCES != 0 {
        let mut q = [Source::None; 4];
        for s in q.iter_mut() {
            let code = r.u8()?;
            *s = Source::from_code(code).ok_or(WireError::InvalidField {
                field: "source",
                value: code as u64,
            })?;
        }
        let [alpha, beta, airspeed, wind] = q;
        e.sources = Some(Sources {
            alpha,
            beta,
            airspeed,
            wind,
        });
    }
    if flags & F_PITOT_HEALTH != 0 {
        e.pitot = Some(pitot_verdict(&mut r)?);
    }
    r.finish()?;
    Ok((name, e))
}

fn pitot_verdict(r: &mut Reader) -> Result<PitotVerdict, WireError> {
    let code = r.u8()?;
    let state = HealthState::from_code(code).ok_or(WireError::InvalidField {
        field: "pitot_state",
        value: code as u64,
    })?;
    let code = r.u8()?;
    let reason = match code {
        0 => None,
        c => Some(FailReason::from_code(c).ok_or(WireError::InvalidField {
            field: "pitot_reason",
            value: c as u64,
        })?),
    };
    let t = r.f64()?;
    let failed_at_s = match t {
        t if t.is_nan() => None,
        t if t.is_finite() => Some(t),
        _ => {
            return Err(WireError::InvalidField {
                field: "pitot_failed_at_s",
                value: t.to_bits(),
            })
        }
    };
    Ok(PitotVerdict {
        state,
        reason,
        failed_at_s,
    })
}

/// What of an estimate the wire carries: the estimate with innovations and observer
/// conditions removed (to compare a decoded estimate with one computed locally).
pub fn wire_view(e: &Estimate) -> Estimate {
    let mut v = *e;
    v.innovations = [None; 4];
    v.conditions = None;
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimator_ids_are_fixed() {
        // a name's position is its id on the wire: appending is compatible, reordering is not
        assert_eq!(
            crate::estimators::ESTIMATOR_NAMES,
            [
                "johansen2015",
                "wenz2016",
                "wenz2016_lateral",
                "borup2016",
                "borup2016_accel",
                "px4_wind",
                "recommended",
            ]
        );
    }

    fn frame(full: bool) -> SensorFrame {
        SensorFrame {
            t_s: 12.345678901234,
            acc_body_mps2: Vector3::new(0.1, -0.2, -9.81),
            gyro_body_radps: Vector3::new(0.01, 0.02, -0.03),
            euler_rad: [0.1, 0.05, -2.0],
            alt_m: 150.2,
            gnss_vel_ned_mps: full.then(|| Vector3::new(10.0, -12.0, 0.3)),
            pitot_mps: full.then_some(18.2),
            controls: full.then_some(Controls {
                aileron_rad: 0.01,
                elevator_rad: -0.05,
                rudder_rad: 0.0,
                throttle: 0.6,
            }),
            rho_kgm3: None,
        }
    }

    #[test]
    fn frame_round_trip_equals_quantized_frame_and_fits_100_bytes() {
        for full in [false, true] {
            let f = frame(full);
            let bytes = encode_frame(&f);
            assert!(bytes.len() < 100, "{}", bytes.len());
            assert_eq!(bytes.len(), if full { 83 } else { 51 });
            let back = decode_frame(&bytes).unwrap();
            assert_eq!(back, quantize_frame(&f));
            assert_eq!(back.t_s, f.t_s, "time is exact");
            // quantising twice changes nothing
            assert_eq!(quantize_frame(&back), back);
        }
    }

    #[test]
    fn estimate_round_trip_is_exact() {
        let mut e = Estimate::empty(99.5, 3);
        e.health = Health::LowExcitation;
        e.wind_steady_ned_mps[1] = Uncertain {
            value: -6.0123456789,
            sigma: 0.1,
        };
        e.alpha_rad = Uncertain {
            value: 0.0349,
            sigma: 0.002,
        };
        e.coefficients.gamma = Some(Uncertain {
            value: 1.01,
            sigma: 1e-4,
        });
        e.coefficients.c_ybeta = Some(Uncertain {
            value: -0.2,
            sigma: 0.01,
        });
        e.rejected.gated = 7;
        let bytes = encode_estimate("wenz2016_lateral", &e).unwrap();
        assert_eq!(bytes.len(), 193 + 2 * 16);
        let (name, back) = decode_estimate(&bytes).unwrap();
        assert_eq!(name, "wenz2016_lateral");
        assert_eq!(back, wire_view(&e));
        assert!(encode_estimate("nope", &e).is_none());
    }

    fn with_sources() -> Estimate {
        let mut e = Estimate::empty(12.0, 1);
        e.sources = Some(Sources {
            alpha: Source::LiftModel,
            beta: Source::Kinematic,
            airspeed: Source::PitotCalibrated,
            wind: Source::PitotGnssFilter,
        });
        e
    }

    #[test]
    fn sources_round_trip_and_every_code_is_its_source() {
        for s in Source::ALL {
            assert_eq!(Source::from_code(s.code()), Some(s), "{s:?}");
        }
        assert_eq!(Source::from_code(Source::ALL.len() as u8), None);
        let e = with_sources();
        let bytes = encode_estimate("recommended", &e).unwrap();
        assert_eq!(bytes.len(), 193 + 4);
        assert_eq!(bytes[4], F_SOURCES);
        let (_, back) = decode_estimate(&bytes).unwrap();
        assert_eq!(back.sources, e.sources);
        assert_eq!(back, wire_view(&e));
    }

    #[test]
    fn version_1_estimates_are_read_without_sources_and_cannot_carry_them() {
        let mut v1 = encode_estimate("wenz2016", &Estimate::empty(3.0, 0)).unwrap();
        v1[0] = 1;
        let (_, back) = decode_estimate(&v1).unwrap();
        assert_eq!(back, Estimate::empty(3.0, 0));
        let mut v1_sources = encode_estimate("recommended", &with_sources()).unwrap();
        v1_sources[0] = 1;
        assert_eq!(
            decode_estimate(&v1_sources),
            Err(WireError::InvalidField {
                field: "flags",
                value: F_SOURCES as u64
            })
        );
        let mut bad_source = encode_estimate("recommended", &with_sources()).unwrap();
        let last = bad_source.len() - 1;
        bad_source[last] = 99;
        assert_eq!(
            decode_estimate(&bad_source),
            Err(WireError::InvalidField {
                field: "source",
                value: 99
            })
        );
        let short = encode_estimate("recommended", &with_sources()).unwrap();
        assert!(matches!(
            decode_estimate(&short[..short.len() - 2]),
            Err(WireError::Truncated { .. })
        ));
    }

    fn with_pitot(failed_at_s: Option<f64>) -> Estimate {
        let mut e = with_sources();
        e.pitot = Some(PitotVerdict {
            state: HealthState::Failed,
            reason: Some(FailReason::Drift),
            failed_at_s,
        });
        e
    }

    #[test]
    fn the_pitot_health_round_trips_and_older_versions_cannot_carry_it() {
        for failed_at_s in [Some(121.25), None] {
            let e = with_pitot(failed_at_s);
            let bytes = encode_estimate("recommended", &e).unwrap();
            assert_eq!(bytes.len(), 193 + 4 + 10);
            assert_eq!(bytes[4], F_SOURCES | F_PITOT_HEALTH);
            assert_eq!(decode_estimate(&bytes).unwrap().1, wire_view(&e));
            let mut v2 = bytes.clone();
            v2[0] = 2;
            assert!(matches!(
                decode_estimate(&v2),
                Err(WireError::InvalidField { field: "flags", .. })
            ));
        }
        let good = encode_estimate("recommended", &with_pitot(None)).unwrap();
        let n = good.len();
        let corrupt = |at: usize, bytes: &[u8]| {
            let mut b = good.clone();
            b[at..at + bytes.len()].copy_from_slice(bytes);
            decode_estimate(&b)
        };
        let field = |r: Result<_, WireError>| match r {
            Err(WireError::InvalidField { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(field(corrupt(n - 10, &[4])), "pitot_state");
        assert_eq!(field(corrupt(n - 9, &[8])), "pitot_reason");
        let inf = f64::INFINITY.to_le_bytes();
        assert_eq!(field(corrupt(n - 8, &inf)), "pitot_failed_at_s");
        // a version-2 message (no pitot health) still reads
        let mut v2 = encode_estimate("recommended", &with_sources()).unwrap();
        v2[0] = 2;
        assert_eq!(decode_estimate(&v2).unwrap().1.pitot, None);
    }

    #[test]
    fn decoder_rejects_bad_messages_with_clear_errors() {
        let good = encode_frame(&frame(true));
        let mut newer = good.clone();
        newer[0] = WIRE_VERSION + 1;
        assert_eq!(
            decode_frame(&newer),
            Err(WireError::UnknownVersion(WIRE_VERSION + 1))
        );
        let mut v0 = good.clone();
        v0[0] = 0;
        assert_eq!(decode_frame(&v0), Err(WireError::UnknownVersion(0)));
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(decode_frame(&trailing), Err(WireError::TrailingBytes(1)));
        assert!(matches!(
            decode_frame(&good[..40]),
            Err(WireError::Truncated { .. })
        ));
        assert!(matches!(
            decode_frame(&[]),
            Err(WireError::Truncated { .. })
        ));
        let mut flags = good.clone();
        flags[2] = 0x80;
        assert!(matches!(
            decode_frame(&flags),
            Err(WireError::InvalidField { field: "flags", .. })
        ));
        let est = encode_estimate("wenz2016", &Estimate::empty(0.0, 0)).unwrap();
        assert!(matches!(
            decode_frame(&est),
            Err(WireError::WrongKind {
                expected: 1,
                found: 2
            })
        ));
        let mut bad_id = est.clone();
        bad_id[2] = 200;
        assert!(matches!(
            decode_estimate(&bad_id),
            Err(WireError::InvalidField {
                field: "estimator",
                ..
            })
        ));
        let mut bad_health = est.clone();
        bad_health[3] = 99;
        assert!(matches!(
            decode_estimate(&bad_health),
            Err(WireError::InvalidField {
                field: "health",
                ..
            })
        ));
    }

    #[test]
    fn random_garbage_never_panics() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20_000 {
            let n = rng.random_range(0..300);
            let mut buf: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            if n > 1 && rng.random_bool(0.5) {
                buf[0] = WIRE_VERSION;
                buf[1] = rng.random_range(1..=2);
            }
            let _ = decode_frame(&buf);
            let _ = decode_estimate(&buf);
        }
    }
}
