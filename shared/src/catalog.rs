//! The effect catalog (`shared/spec/effects.md` of the reference material) as one table:
//! for each effect its ID, unit, nominal value, the values the simulator accepts, how it
//! composes with a value already applied, what it changes in the truth, the residual
//! channels of `ground diagnose` it shows in, and the diagnosis's resolution, search range
//! and fitting strategy. The simulator ([`crate::sim::effects`]), the diagnosis
//! ([`crate::diagnose`]) and the CLI derive what they need from [`CATALOG`]; the IDs are a
//! stable public interface.

use serde::Serialize;

/// A residual channel of the diagnosis: where a difference between the model and the
/// measured flight shows (see [`crate::diagnose`] for how each is computed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Residual {
    /// GNSS velocity change north against the integrated accelerometer, m/s.
    GnssN,
    /// The same, east, m/s.
    GnssE,
    /// The same, down, m/s.
    GnssD,
    /// Pitot reading against the model's reading of the relative velocity, m/s.
    Pitot,
    /// Accelerometer x against the model's x specific force, m/s^2.
    AccX,
    /// Wind-triangle sideslip against the sideslip that makes the measured y force, deg.
    AccY,
    /// Wind-triangle AoA against the AoA that makes the measured z force, deg.
    AccZ,
}

/// The number of residual channels.
pub const N_RESIDUALS: usize = 7;

impl Residual {
    /// Every channel, in the order of the diagnosis's arrays.
    pub const ALL: [Residual; N_RESIDUALS] = [
        Residual::GnssN,
        Residual::GnssE,
        Residual::GnssD,
        Residual::Pitot,
        Residual::AccX,
        Residual::AccY,
        Residual::AccZ,
    ];

    /// The channel's name in reports and JSON.
    pub const fn name(self) -> &'static str {
        match self {
            Residual::GnssN => "gnss_n",
            Residual::GnssE => "gnss_e",
            Residual::GnssD => "gnss_d",
            Residual::Pitot => "pitot",
            Residual::AccX => "acc_x",
            Residual::AccY => "acc_y",
            Residual::AccZ => "acc_z",
        }
    }

    /// The unit of its residual.
    pub const fn unit(self) -> &'static str {
        match self {
            Residual::AccX => "m/s^2",
            Residual::AccY | Residual::AccZ => "deg",
            _ => "m/s",
        }
    }

    /// Its position in [`Residual::ALL`] (and in the diagnosis's per-channel arrays).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Whether it is one of the GNSS channels (they need no aircraft model and no wind).
    pub const fn is_gnss(self) -> bool {
        matches!(self, Residual::GnssN | Residual::GnssE | Residual::GnssD)
    }
}

/// Which part of the truth an effect changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EffectChannel {
    /// The pitot reading.
    Pitot,
    /// The GNSS velocity.
    Gnss,
    /// One accelerometer axis (0 = x, 1 = y, 2 = z).
    Accel(usize),
    /// One AHRS angle (0 = roll, 1 = pitch).
    Attitude(usize),
    /// One gyro axis.
    Gyro(usize),
    /// The lift force.
    Lift,
    /// The drag force.
    Drag,
    /// The side force.
    SideForce,
    /// Lift and drag (stall blending).
    LiftDrag,
    /// Propeller thrust.
    Thrust,
    /// The mass in the equations of motion.
    Mass,
    /// The pitot's health: a failure from its onset on (spec section "Sensor failures").
    PitotFailure,
}

/// How a new value of an effect composes with one already applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compose {
    /// Factors multiply.
    Multiply,
    /// Offsets, delays and added coefficients add.
    Add,
    /// One value replaces the other (an angle).
    Replace,
}

impl Compose {
    /// `old` followed by `new`.
    pub fn apply(self, old: f64, new: f64) -> f64 {
        match self {
            Compose::Multiply => old * new,
            Compose::Add => old + new,
            Compose::Replace => new,
        }
    }
}

/// The values the simulator accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Accepts {
    /// Any finite value.
    Any,
    /// A factor: > 0.
    Positive,
    /// Within `[lo, hi]`.
    Within(f64, f64),
    /// 0 (off) or 1 (on).
    Switch,
}

impl Accepts {
    /// Why `value` is refused, if it is.
    pub fn refuse(self, value: f64, unit: &str) -> Option<String> {
        if !value.is_finite() {
            return Some("value must be a finite number".into());
        }
        match self {
            Accepts::Any => None,
            Accepts::Positive => (value <= 0.0).then(|| "a scale factor must be > 0".into()),
            Accepts::Within(lo, hi) => (!(lo..=hi).contains(&value))
                .then(|| format!("must be between {lo} and {hi} {unit}")),
            Accepts::Switch => {
                (value != 0.0 && value != 1.0).then(|| "must be 0 (off) or 1 (on)".into())
            }
        }
    }
}

/// One effect of the catalog.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectSpec {
    /// Catalog ID.
    pub id: &'static str,
    /// Unit of the value.
    pub unit: &'static str,
    /// Value of the nominal model (no effect); see [`EffectSpec::from_aircraft`].
    pub nominal: f64,
    /// The nominal value is the aircraft file's (`stall_alpha0_rad`: its alpha_0);
    /// [`EffectSpec::nominal`] is then the one used without a file.
    pub from_aircraft: bool,
    /// The values the simulator accepts.
    pub accepts: Accepts,
    /// How it composes with a value already applied.
    pub compose: Compose,
    /// What it changes in the truth.
    pub changes: EffectChannel,
    /// The residual channels it shows in; empty: not a candidate of the diagnosis.
    pub shows_in: &'static [Residual],
    /// The diagnosis's resolution: the smallest departure from nominal it names.
    pub resolution: f64,
    /// Finite-difference step of the diagnosis's fit.
    pub fd_step: f64,
    /// Values the diagnosis searches.
    pub search: (f64, f64),
    /// Needs the aircraft model and the control inputs.
    pub aerodynamic: bool,
    /// Starting values the fit tries first, `(from, to, step)`, where the cost is not
    /// convex in the value.
    pub start_grid: Option<(f64, f64, f64)>,
    /// Fitted and judged on the GNSS channels alone, then held at that value.
    pub gnss_only: bool,
    /// What in a flight tells its signature from others' (empty: not catalogued).
    pub telltale: Telltale,
}

/// What makes an effect's signature its own: the flight condition along which it changes,
/// and how (the diagnosis names it when two effects explain a flight alike).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telltale {
    /// The flight condition, a field of `diagnose::Condition` (`airspeed_mps`, `alpha_deg`,
    /// `bank_deg`, `pitch_rate_dps`, `elevator_deg`, `throttle`).
    pub condition: Option<&'static str>,
    /// How the signature changes with it (said to the user).
    pub how: &'static str,
}

/// An accelerometer bias's telltale: an attitude bias tilts the specific force, whose size
/// is the load factor times g.
const ACCEL_BIAS_TELLTALE: &str =
    "constant, where an attitude bias grows with the load factor (steep turns)";
/// An attitude bias's telltale (see [`ACCEL_BIAS_TELLTALE`]).
const ATTITUDE_BIAS_TELLTALE: &str =
    "grows with the load factor (steep turns), where an accelerometer bias is constant";

/// `spec` with its telltale.
const fn telltale(mut spec: EffectSpec, condition: &'static str, how: &'static str) -> EffectSpec {
    spec.telltale = Telltale {
        condition: Some(condition),
        how,
    };
    spec
}

use Residual::{AccX, AccY, AccZ, GnssD, GnssE, GnssN, Pitot};

const AERO: &[Residual] = &[AccX, AccZ];

/// A sensor effect that adds: the common case.
const fn offset(
    id: &'static str,
    unit: &'static str,
    changes: EffectChannel,
    shows_in: &'static [Residual],
    resolution: f64,
    fd_step: f64,
    search: (f64, f64),
) -> EffectSpec {
    EffectSpec {
        id,
        unit,
        nominal: 0.0,
        from_aircraft: false,
        accepts: Accepts::Any,
        compose: Compose::Add,
        changes,
        shows_in,
        resolution,
        fd_step,
        search,
        aerodynamic: false,
        start_grid: None,
        gnss_only: false,
        telltale: Telltale {
            condition: None,
            how: "",
        },
    }
}

/// A factor on a model term (a sensor's factor overrides `aerodynamic`).
const fn factor(
    id: &'static str,
    changes: EffectChannel,
    shows_in: &'static [Residual],
    resolution: f64,
    search: (f64, f64),
) -> EffectSpec {
    EffectSpec {
        nominal: 1.0,
        accepts: Accepts::Positive,
        compose: Compose::Multiply,
        aerodynamic: true,
        ..offset(id, "factor", changes, shows_in, resolution, 1e-4, search)
    }
}

/// An added aerodynamic coefficient.
const fn coefficient(
    id: &'static str,
    changes: EffectChannel,
    shows_in: &'static [Residual],
    resolution: f64,
    fd_step: f64,
    search: (f64, f64),
) -> EffectSpec {
    EffectSpec {
        aerodynamic: true,
        ..offset(id, "1/rad", changes, shows_in, resolution, fd_step, search)
    }
}

/// A pitot failure: a state from an onset on, detected by the airspeed health monitor, not
/// named by the diagnosis (it shows in no residual channel of a constant-effect fit).
const fn failure(id: &'static str, unit: &'static str, accepts: Accepts) -> EffectSpec {
    EffectSpec {
        accepts,
        compose: Compose::Replace,
        ..offset(
            id,
            unit,
            EffectChannel::PitotFailure,
            &[],
            0.0,
            1e-4,
            (0.0, 0.0),
        )
    }
}

/// The pitot failures in the spec's order: a failure's position (1-based) is its code in
/// the truth column `true_pitot_state` (0: healthy).
pub const PITOT_FAILURE_IDS: [&str; 5] = [
    "pitot_stuck",
    "pitot_blockage",
    "pitot_icing_per_min",
    "pitot_water",
    "pitot_disconnect",
];

/// The catalog: the spec's effects (roll before pitch, the order the diagnosis has always
/// tried them in), then the project's additions, then the spec's pitot failures.
pub const CATALOG: [EffectSpec; 22] = [
    // a factor on a sensor, not on the model
    telltale(
        EffectSpec {
            aerodynamic: false,
            ..factor(
                "pitot_scale",
                EffectChannel::Pitot,
                &[Pitot, AccX, AccY, AccZ],
                0.01,
                (0.3, 3.0),
            )
        },
        "airspeed_mps",
        "the airspeed error grows in proportion to the airspeed",
    ),
    telltale(
        offset(
            "pitot_bias_pa",
            "Pa",
            EffectChannel::Pitot,
            &[Pitot, AccX, AccY, AccZ],
            3.0,
            0.05,
            (-500.0, 500.0),
        ),
        "airspeed_mps",
        "the airspeed error falls as 1 / airspeed",
    ),
    // a latency's cost is not convex (it slides the IMU record past the GNSS epochs); in
    // turbulence the air-data channels' time alignment is confounded with the gusts'
    // dynamics (gust-driven accelerations lag the gusts), which shows as an apparent
    // latency of tens of milliseconds on clean flights, while the GNSS channels need no
    // aircraft model and no wind; its step spans several IMU rows (row-to-row noise would
    // dominate a shorter difference)
    EffectSpec {
        accepts: Accepts::Within(0.0, 5.0),
        start_grid: Some((0.0, 0.5, 0.025)),
        gnss_only: true,
        ..offset(
            "gnss_latency_s",
            "s",
            EffectChannel::Gnss,
            &[GnssN, GnssE, GnssD, Pitot, AccX, AccY, AccZ],
            0.03,
            0.03,
            (0.0, 1.0),
        )
    },
    telltale(
        offset(
            "accel_bias_x",
            "m/s^2",
            EffectChannel::Accel(0),
            &[GnssN, GnssE, GnssD, AccX],
            0.05,
            1e-3,
            (-5.0, 5.0),
        ),
        "bank_deg",
        ACCEL_BIAS_TELLTALE,
    ),
    telltale(
        offset(
            "accel_bias_y",
            "m/s^2",
            EffectChannel::Accel(1),
            &[GnssN, GnssE, GnssD, AccY],
            0.05,
            1e-3,
            (-5.0, 5.0),
        ),
        "bank_deg",
        ACCEL_BIAS_TELLTALE,
    ),
    telltale(
        offset(
            "accel_bias_z",
            "m/s^2",
            EffectChannel::Accel(2),
            &[GnssN, GnssE, GnssD, AccZ],
            0.05,
            1e-3,
            (-5.0, 5.0),
        ),
        "bank_deg",
        ACCEL_BIAS_TELLTALE,
    ),
    telltale(
        offset(
            "roll_bias_rad",
            "rad",
            EffectChannel::Attitude(0),
            &[GnssN, GnssE, GnssD, AccY, AccZ],
            0.005,
            1e-4,
            (-0.5, 0.5),
        ),
        "bank_deg",
        ATTITUDE_BIAS_TELLTALE,
    ),
    telltale(
        offset(
            "pitch_bias_rad",
            "rad",
            EffectChannel::Attitude(1),
            &[GnssN, GnssE, GnssD, Pitot, AccX, AccZ],
            0.005,
            1e-4,
            (-0.5, 0.5),
        ),
        "bank_deg",
        ATTITUDE_BIAS_TELLTALE,
    ),
    telltale(
        coefficient(
            "cl_delta_e",
            EffectChannel::Lift,
            AERO,
            0.05,
            1e-3,
            (-5.0, 5.0),
        ),
        "elevator_deg",
        "in proportion to the elevator",
    ),
    telltale(
        coefficient("cl_q", EffectChannel::Lift, AERO, 1.0, 1e-2, (-50.0, 50.0)),
        "pitch_rate_dps",
        "in proportion to the pitch rate",
    ),
    // nor is a stall angle's (the branch of the lift curve an AoA is on changes with it)
    EffectSpec {
        unit: "rad",
        nominal: 0.4,
        from_aircraft: true,
        accepts: Accepts::Within(0.05, 1.2),
        compose: Compose::Replace,
        start_grid: Some((0.08, 0.40, 0.02)),
        ..coefficient(
            "stall_alpha0_rad",
            EffectChannel::LiftDrag,
            AERO,
            0.02,
            1e-3,
            (0.05, 1.0),
        )
    },
    telltale(
        factor("lift_scale", EffectChannel::Lift, AERO, 0.02, (0.3, 3.0)),
        "alpha_deg",
        "in proportion to the lift coefficient",
    ),
    telltale(
        factor("drag_scale", EffectChannel::Drag, AERO, 0.05, (0.2, 5.0)),
        "alpha_deg",
        "in proportion to the drag coefficient, which grows with the AoA squared",
    ),
    telltale(
        factor(
            "thrust_scale",
            EffectChannel::Thrust,
            &[AccX],
            0.03,
            (0.2, 5.0),
        ),
        "throttle",
        "in proportion to the thrust",
    ),
    factor(
        "mass_scale",
        EffectChannel::Mass,
        &[AccX, AccY, AccZ],
        0.02,
        (0.3, 3.0),
    ),
    coefficient(
        "cy_beta",
        EffectChannel::SideForce,
        &[AccY],
        0.05,
        1e-3,
        (-5.0, 5.0),
    ),
    // project addition: a constant z gyro offset, rad/s (the simulator's; not diagnosed)
    offset(
        "gyro_bias_z",
        "rad/s",
        EffectChannel::Gyro(2),
        &[],
        0.0,
        1e-4,
        (-0.1, 0.1),
    ),
    failure("pitot_stuck", "1 = on", Accepts::Switch),
    failure("pitot_blockage", "1 = on", Accepts::Switch),
    failure("pitot_icing_per_min", "1/min", Accepts::Within(0.0, 10.0)),
    failure("pitot_water", "1/s", Accepts::Within(0.0, 20.0)),
    failure("pitot_disconnect", "1 = on", Accepts::Switch),
];

/// Every effect ID, in catalog order.
pub const EFFECT_IDS: [&str; CATALOG.len()] = {
    let mut ids = [""; CATALOG.len()];
    let mut k = 0;
    while k < ids.len() {
        ids[k] = CATALOG[k].id;
        k += 1;
    }
    ids
};

/// The catalog entry of an ID.
pub fn effect(id: &str) -> Option<&'static EffectSpec> {
    CATALOG.iter().find(|e| e.id == id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_unique_and_every_diagnosed_effect_has_a_resolution_inside_its_search() {
        for (k, e) in CATALOG.iter().enumerate() {
            assert!(CATALOG[..k].iter().all(|o| o.id != e.id), "{} twice", e.id);
            assert_eq!(e.accepts.refuse(e.nominal, e.unit), None, "{}", e.id);
            if !e.shows_in.is_empty() {
                assert!(e.resolution > 0.0 && e.fd_step > 0.0, "{}", e.id);
                assert!(
                    e.search.0 <= e.nominal && e.nominal <= e.search.1,
                    "{}",
                    e.id
                );
                assert!(
                    e.accepts.refuse(e.search.0.max(1e-9), e.unit).is_none(),
                    "{}",
                    e.id
                );
            }
        }
        assert_eq!(EFFECT_IDS.len(), 22);
        for id in PITOT_FAILURE_IDS {
            let e = effect(id).unwrap();
            assert_eq!(e.changes, EffectChannel::PitotFailure, "{id}");
            assert!(e.shows_in.is_empty(), "{id} is not diagnosed");
        }
        assert_eq!(
            effect("pitot_stuck").unwrap().accepts.refuse(0.5, ""),
            Some("must be 0 (off) or 1 (on)".into())
        );
        assert_eq!(
            effect("pitot_scale").map(|e| e.compose),
            Some(Compose::Multiply)
        );
        assert!(effect("nope").is_none());
    }

    #[test]
    fn residual_names_and_indices_follow_the_table() {
        for (k, r) in Residual::ALL.iter().enumerate() {
            assert_eq!(r.index(), k);
        }
        let json = serde_json::to_string(&Residual::AccZ).unwrap();
        assert_eq!(json, format!("\"{}\"", Residual::AccZ.name()));
    }
}
