//! A flight's time series, buffered in columns and sent to Rerun as one chunk per entity
//! (`RecordingStream::send_columns`) instead of one row per sample.
//!
//! Row-wise logging cost about half of a loaded ground's CPU (session 15's profile of
//! `fleet load`): every sample became a row in the SDK's batcher, which sorted and
//! concatenated them per entity at every flush. Here a sample is a few pushes onto vectors
//! under an entity path built once per flight; the chunks bypass the batcher and go
//! straight to the file (and live) sinks. Text lines, static names and the blueprint still
//! go row-wise: they are rare.
//!
//! A series is sent when its oldest sample has waited the flush tick (checked at every
//! sample and by the station's 1 s tick), when it holds [`MAX_ROWS`] samples, and when the
//! flight closes, so a crash still loses at most about one flush tick (times this flight's
//! share of it, at most 1.25).
//!
//! Rerun's cost is per chunk more than per sample (session 18's profile of `fleet load`
//! with 200 vehicles: the SDK's file writer, encoding each chunk's Arrow schema and
//! compressing it, took 38 % of the ground's time, the recorder thread another 14 %), and
//! a flight sends about 60 chunks per tick. So the tick grows with the number of flights
//! recorded at once ([`flush_tick`]: 1 s up to 50 flights, 4 s at 200, at most
//! [`MAX_FLUSH_TICK`]), and each flight waits its own share of it ([`phase`]), so that
//! flights started together do not all flush at the same instant.

use rerun::log::TimeColumn;
use rerun::{EntityPath, RecordingStream};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Samples buffered per series before it is sent whatever their age.
pub(super) const MAX_ROWS: usize = 4096;

/// Flights recorded at once per second of flush tick: with more, the tick grows in
/// proportion.
pub const FLIGHTS_PER_TICK_S: usize = 50;

/// The longest flush tick however many flights are recorded (a flight waits up to 1.25 of
/// it, [`phase`]: a crash of the ground can lose up to 10 s of each flight).
pub const MAX_FLUSH_TICK: Duration = Duration::from_secs(8);

/// The flush tick with `flights` recorded at once: `base` for up to [`FLIGHTS_PER_TICK_S`]
/// flights, one `base` more per [`FLIGHTS_PER_TICK_S`] more, at most [`MAX_FLUSH_TICK`]
/// (or `base` when that is longer).
pub fn flush_tick(base: Duration, flights: usize) -> Duration {
    let scale = u32::try_from(flights.div_ceil(FLIGHTS_PER_TICK_S).max(1)).unwrap_or(u32::MAX);
    base.saturating_mul(scale).min(MAX_FLUSH_TICK.max(base))
}

/// The share of the tick the `k`-th flight opened waits, in [0.75, 1.25): a golden-ratio
/// sequence, so that any number of flights opened together spread their flushes evenly.
pub fn phase(k: u64) -> f64 {
    // (k beyond 2^53 loses precision, not evenness worth having)
    0.75 + 0.5 * (k as f64 * 0.618_033_988_749_895).fract()
}

/// The two timelines of every sample: the vehicle's sensor time and the ground's receipt.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stamp {
    /// `flight_time`, s.
    pub flight_time_s: f64,
    /// `wall_clock`, s since the Unix epoch.
    pub wall_clock_s: f64,
}

/// One entity's buffered samples: `width` scalars per sample, or arrows (vector, origin).
#[derive(Debug)]
pub(super) struct Series {
    path: EntityPath,
    kind: Kind,
    flight_time_s: Vec<f64>,
    wall_clock_s: Vec<f64>,
    values: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// `Scalars` with this many values per sample.
    Scalars(usize),
    /// `Arrows3D`, one arrow per sample; origins too when `true`.
    Arrows { origins: bool },
}

impl Series {
    fn new(path: String, kind: Kind) -> Self {
        Self {
            path: EntityPath::from(path),
            kind,
            flight_time_s: Vec::new(),
            wall_clock_s: Vec::new(),
            values: Vec::new(),
        }
    }

    fn scalars(path: String, width: usize) -> Self {
        Self::new(path, Kind::Scalars(width))
    }

    fn len(&self) -> usize {
        self.flight_time_s.len()
    }

    fn width(&self) -> usize {
        match self.kind {
            Kind::Scalars(w) => w,
            Kind::Arrows { origins } => 3 * (1 + usize::from(origins)),
        }
    }

    /// Appends a sample (`values` of the series' width: for arrows the vector, then the
    /// origin when the series has origins).
    pub fn push(&mut self, at: Stamp, values: &[f64]) {
        debug_assert_eq!(values.len(), self.width(), "{}", self.path);
        self.flight_time_s.push(at.flight_time_s);
        self.wall_clock_s.push(at.wall_clock_s);
        self.values.extend_from_slice(values);
    }

    /// Sends the buffered samples as one chunk and empties the buffer.
    fn send(&mut self, rec: &RecordingStream) -> Result<(), String> {
        let rows = self.len();
        if rows == 0 {
            return Ok(());
        }
        let times = [
            TimeColumn::new_duration_secs("flight_time", self.flight_time_s.drain(..)),
            TimeColumn::new_timestamp_secs_since_epoch("wall_clock", self.wall_clock_s.drain(..)),
        ];
        let values = std::mem::take(&mut self.values);
        let columns: Vec<_> = match self.kind {
            Kind::Scalars(w) => rerun::Scalars::new(values)
                .columns(std::iter::repeat_n(w, rows))
                .map_err(|e| e.to_string())?
                .collect(),
            Kind::Arrows { origins } => {
                let w = self.width();
                let f = |c: &[f64]| [c[0] as f32, c[1] as f32, c[2] as f32];
                let vectors = values.chunks_exact(w).map(|c| f(&c[..3]));
                let mut arrows = rerun::Arrows3D::update_fields().with_vectors(vectors);
                if origins {
                    arrows = arrows.with_origins(values.chunks_exact(w).map(|c| f(&c[3..6])));
                }
                arrows
                    .columns_of_unit_batches()
                    .map_err(|e| e.to_string())?
                    .collect()
            }
        };
        self.values = Vec::with_capacity(rows * self.width());
        rec.send_columns(self.path.clone(), times, columns)
            .map_err(|e| format!("{}: {e}", self.path))
    }
}

/// The raw sensors' series.
#[derive(Debug)]
pub(super) struct Sensors {
    pub accel: Series,
    pub gyro: Series,
    pub attitude: Series,
    pub alt: Series,
    pub pitot: Series,
    pub gnss_vel: Series,
    pub controls: Series,
}

impl Default for Sensors {
    fn default() -> Self {
        let s = |p: &str, w| Series::scalars(format!("/sensors/{p}"), w);
        Self {
            accel: s("accel_body_mps2", 3),
            gyro: s("gyro_body_degps", 3),
            attitude: s("attitude_deg", 3),
            alt: s("alt_m", 1),
            pitot: s("pitot_mps", 1),
            gnss_vel: s("gnss_vel_ned_mps", 3),
            controls: s("controls", 4),
        }
    }
}

/// One estimator's series.
#[derive(Debug)]
pub(super) struct EstimatorSeries {
    pub alpha: Series,
    pub beta: Series,
    pub airspeed: Series,
    pub stall_margin: Series,
    pub wind_steady: Series,
    pub wind_turbulent: Series,
    pub arrow_steady: Series,
    pub arrow_turbulent: Series,
    pub crosscheck: Series,
}

impl EstimatorSeries {
    fn new(name: &str) -> Self {
        let s = |p: &str, w| Series::scalars(format!("{p}/{name}"), w);
        let arrow = |w: &str, origins| {
            Series::new(format!("/world/wind/{name}/{w}"), Kind::Arrows { origins })
        };
        Self {
            alpha: s("/airdata/alpha_deg", 3),
            beta: s("/airdata/beta_deg", 3),
            airspeed: s("/airdata/airspeed_mps", 3),
            stall_margin: s("/airdata/stall_margin_deg", 2),
            wind_steady: s("/wind/steady_ned_mps", 3),
            wind_turbulent: s("/wind/turbulent_ned_mps", 3),
            arrow_steady: arrow("steady", false),
            arrow_turbulent: arrow("turbulent", true),
            crosscheck: s("/crosscheck", crate::station::QUANTITIES.len()),
        }
    }

    fn all(&mut self) -> [&mut Series; 9] {
        [
            &mut self.alpha,
            &mut self.beta,
            &mut self.airspeed,
            &mut self.stall_margin,
            &mut self.wind_steady,
            &mut self.wind_turbulent,
            &mut self.arrow_steady,
            &mut self.arrow_turbulent,
            &mut self.crosscheck,
        ]
    }
}

/// Every series of a flight, and when the oldest unsent sample was taken.
#[derive(Debug, Default)]
pub(super) struct Columns {
    pub sensors: Sensors,
    /// Per estimator name (only the names of the wire reach here: bounded).
    estimators: BTreeMap<String, EstimatorSeries>,
    oldest: Option<Instant>,
    /// This flight's share of the flush tick ([`phase`]; 0 when made by `Default`: 1).
    phase: f64,
    /// Sends that failed (each also logged).
    pub send_errors: u64,
}

impl Columns {
    /// A flight's columns, which wait `phase` of the flush tick ([`phase`]).
    pub fn with_phase(phase: f64) -> Self {
        Self {
            phase,
            ..Self::default()
        }
    }

    /// An estimator's series, created on its first estimate (`true` when new; the name is
    /// copied only then, not at every estimate).
    pub fn estimator(&mut self, name: &str) -> Option<(&mut EstimatorSeries, bool)> {
        let new = !self.estimators.contains_key(name);
        if new {
            self.estimators
                .insert(name.to_string(), EstimatorSeries::new(name));
        }
        self.estimators.get_mut(name).map(|s| (s, new))
    }

    /// Records that a sample was buffered now.
    pub fn touched(&mut self) {
        self.oldest.get_or_insert_with(Instant::now);
    }

    /// Whether some series is due: its oldest sample waited this flight's share of `tick`,
    /// or it is full.
    pub fn due(&self, tick: Duration) -> bool {
        self.due_at(tick, Instant::now())
    }

    /// [`Self::due`] at `now`.
    fn due_at(&self, tick: Duration, now: Instant) -> bool {
        let phase = if self.phase > 0.0 { self.phase } else { 1.0 };
        let wait = Duration::try_from_secs_f64(tick.as_secs_f64() * phase).unwrap_or(Duration::MAX);
        self.oldest
            .is_some_and(|t| now.saturating_duration_since(t) >= wait)
            || self.sensors.accel.len() >= MAX_ROWS
            || self.estimators.values().any(|e| e.alpha.len() >= MAX_ROWS)
    }

    /// Sends every series that holds samples.
    pub fn send_all(&mut self, rec: &RecordingStream) {
        let s = &mut self.sensors;
        let sensors = [
            &mut s.accel,
            &mut s.gyro,
            &mut s.attitude,
            &mut s.alt,
            &mut s.pitot,
            &mut s.gnss_vel,
            &mut s.controls,
        ];
        let mut errors = Vec::new();
        for series in sensors
            .into_iter()
            .chain(self.estimators.values_mut().flat_map(|e| e.all()))
        {
            if let Err(e) = series.send(rec) {
                errors.push(e);
            }
        }
        for e in errors {
            self.send_errors += 1;
            tracing::warn!(
                count = self.send_errors,
                "a recording series was not sent: {e}"
            );
        }
        self.oldest = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flush_tick_grows_with_the_flights_recorded_and_is_bounded() {
        let s = Duration::from_secs;
        assert_eq!(flush_tick(s(1), 0), s(1));
        assert_eq!(flush_tick(s(1), 50), s(1));
        assert_eq!(flush_tick(s(1), 51), s(2));
        assert_eq!(flush_tick(s(1), 200), s(4));
        assert_eq!(flush_tick(s(1), 100_000), MAX_FLUSH_TICK);
        assert_eq!(flush_tick(s(20), 1), s(20), "a longer base is kept");
        let ms = Duration::from_millis;
        assert_eq!(flush_tick(ms(50), 120), ms(150));
    }

    #[test]
    fn flights_opened_together_spread_their_flushes_over_the_tick() {
        // 200 flights: every tenth of [0.75, 1.25) holds 20 of them, give or take 3
        let mut bins = [0usize; 10];
        for k in 0..200 {
            let p = phase(k);
            assert!((0.75..1.25).contains(&p), "{p}");
            bins[((p - 0.75) * 20.0) as usize] += 1;
        }
        assert!(bins.iter().all(|&n| (17..=23).contains(&n)), "{bins:?}");
    }

    #[test]
    fn a_flight_is_due_after_its_own_share_of_the_tick() {
        let mut early = Columns::with_phase(0.75);
        let mut late = Columns::with_phase(1.25);
        early.touched();
        late.oldest = early.oldest;
        let t0 = early.oldest.expect("touched");
        let tick = Duration::from_secs(4);
        let at = |ms| t0 + Duration::from_millis(ms);
        assert!(!early.due_at(tick, at(2999)));
        assert!(early.due_at(tick, at(3000)));
        assert!(!late.due_at(tick, at(4999)));
        assert!(late.due_at(tick, at(5000)));
        let mut plain = Columns::default();
        assert!(!plain.due(tick), "nothing buffered is never due");
        plain.touched();
        let t1 = plain.oldest.expect("touched");
        assert!(!plain.due_at(tick, t1 + Duration::from_millis(3999)));
        assert!(
            plain.due_at(tick, t1 + tick),
            "made by Default: the whole tick"
        );
    }
}
