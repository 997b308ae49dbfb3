//! The simulation loop: aircraft, wind, autopilot and sensors stepped together, producing
//! flight-log rows with truth.
//!
//! Timing: one row per IMU sample at `t_k = k / imu_rate`. At each row the autopilot
//! computes the controls from the true state, the sensors sample the state and those
//! controls (so a row's specific force belongs to its control columns), then the physics
//! advances to the next row in equal RK4 steps no longer than `max_physics_dt_s`, controls
//! held. Turbulence advances once per physics step and is held within it.

use crate::aircraft::{Aircraft, AircraftError};
use crate::flightlog::{ColumnSet, Metadata, Row, Truth};
use crate::frames::{air_data, wrap_pi, AirData};
use crate::sim::aero::{forces_moments, AeroOutput, Controls};
use crate::sim::autopilot::{Autopilot, Commands, FlightState};
use crate::sim::dynamics::{rk4_step, trim_level, BodyParams, RigidState, TrimError};
use crate::sim::effects::{EffectError, EffectSchedule, EffectSetting, Effects};
use crate::sim::pitot_failure::{PitotFailures, PitotSample, PitotState};
use crate::sim::scenario::{CommandStep, Scenario};
use crate::sim::sensors::{noise, stream_rng, Stream};
use crate::sim::wind::Gusts;
use nalgebra::{UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

/// Why a simulation could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario's aircraft.
    #[error(transparent)]
    Aircraft(#[from] AircraftError),
    /// Trim at the initial airspeed failed.
    #[error(transparent)]
    Trim(#[from] TrimError),
    /// An effect setting.
    #[error(transparent)]
    Effect(#[from] EffectError),
    /// Something else in the scenario.
    #[error("scenario '{0}': {1}")]
    Scenario(String, String),
}

/// Overrides from the command line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimOptions {
    /// Replaces the scenario's seed.
    pub seed: Option<u64>,
    /// Replaces the scenario's duration, s.
    pub duration_s: Option<f64>,
    /// Effects from t = 0 replacing the scenario's settings of the same ID.
    pub effects: Vec<EffectSetting>,
    /// Replaces the scenario's aircraft (name or path).
    pub aircraft: Option<String>,
}

/// The commands in force, following the schedule.
#[derive(Debug, Clone)]
struct CommandState {
    steps: Vec<CommandStep>,
    next: usize,
    cmd: Commands,
    /// The 3-2-1-1 elevator input in progress: start, amplitude (rad), pulse length (s).
    input: Option<(f64, f64, f64)>,
}

/// The 3-2-1-1 input's sign `x` pulses after its start (0 outside its 7 pulses).
fn input_3211(x: f64) -> f64 {
    match x {
        x if !(0.0..7.0).contains(&x) => 0.0,
        x if x < 3.0 => 1.0,
        x if x < 5.0 => -1.0,
        x if x < 6.0 => 1.0,
        _ => -1.0,
    }
}

impl CommandState {
    fn advance(&mut self, t_s: f64, dt_s: f64) {
        self.cmd.course_rad = wrap_pi(self.cmd.course_rad + self.cmd.course_rate_radps * dt_s);
        while self.next < self.steps.len() && self.steps[self.next].t_s <= t_s {
            let s = &self.steps[self.next];
            if let Some(h) = s.altitude_m {
                self.cmd.altitude_m = h;
            }
            if let Some(v) = s.airspeed_mps {
                self.cmd.airspeed_mps = v;
            }
            if let Some(c) = s.course_deg {
                self.cmd.course_rad = wrap_pi(c.to_radians());
                self.cmd.course_rate_radps = 0.0;
            }
            if let Some(r) = s.course_rate_dps {
                self.cmd.course_rate_radps = r.to_radians();
            }
            if let Some(a) = s.elevator_3211_deg {
                self.input = Some((s.t_s, a.to_radians(), s.input_pulse_s.unwrap_or(0.4)));
            }
            self.next += 1;
        }
        self.cmd.elevator_input_rad = self
            .input
            .map_or(0.0, |(t0, a, pulse)| a * input_3211((t_s - t0) / pulse));
    }
}

/// Noise generators, one stream each.
#[derive(Debug, Clone)]
struct Rngs {
    accel: ChaCha8Rng,
    gyro: ChaCha8Rng,
    attitude: ChaCha8Rng,
    gnss: ChaCha8Rng,
    pitot: ChaCha8Rng,
    baro: ChaCha8Rng,
    alt: ChaCha8Rng,
    turbulence: ChaCha8Rng,
}

impl Rngs {
    fn new(seed: u64) -> Self {
        Self {
            accel: stream_rng(seed, Stream::Accel),
            gyro: stream_rng(seed, Stream::Gyro),
            attitude: stream_rng(seed, Stream::Attitude),
            gnss: stream_rng(seed, Stream::Gnss),
            pitot: stream_rng(seed, Stream::Pitot),
            baro: stream_rng(seed, Stream::Baro),
            alt: stream_rng(seed, Stream::Altitude),
            turbulence: stream_rng(seed, Stream::Turbulence),
        }
    }
}

/// The full truth at one instant, for tests and evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Time, s.
    pub t_s: f64,
    /// Rigid-body state.
    pub state: RigidState,
    /// Total wind, NED, m/s.
    pub wind_ned_mps: Vector3<f64>,
    /// Steady wind, NED, m/s.
    pub wind_steady_ned_mps: Vector3<f64>,
    /// Air data.
    pub air: AirData,
    /// Forces and moments at the controls of this instant.
    pub aero: AeroOutput,
    /// Controls of this instant.
    pub controls: Controls,
    /// Commands in force.
    pub commands: Commands,
    /// Effects in force.
    pub effects: Effects,
}

/// A running simulation; an iterator of flight-log rows.
#[derive(Debug)]
pub struct Simulation {
    aircraft: Aircraft,
    scenario: Scenario,
    schedule: EffectSchedule,
    seed: u64,
    rho: f64,
    state: RigidState,
    k: u64,
    n_rows: u64,
    imu_dt_s: f64,
    n_sub: u32,
    autopilot: Autopilot,
    commands: CommandState,
    gusts: Gusts,
    wind_steady_ned: Vector3<f64>,
    gust_ned: Vector3<f64>,
    rngs: Rngs,
    pitot_failures: PitotFailures,
    vel_history: VecDeque<(f64, Vector3<f64>)>,
    history_keep_s: f64,
    last_truth: Option<TruthSample>,
}

fn fires(k: u64, imu_rate_hz: f64, rate_hz: f64) -> bool {
    if k == 0 {
        return true;
    }
    let n = |k: u64| (k as f64 * rate_hz / imu_rate_hz + 1e-9).floor();
    n(k) > n(k - 1)
}

impl Simulation {
    /// Prepares a simulation: loads the aircraft, trims at the initial airspeed, designs the
    /// autopilot and places the aircraft at the initial condition.
    pub fn new(scenario: &Scenario, options: &SimOptions) -> Result<Self, SimError> {
        let mut scenario = scenario.clone();
        if let Some(d) = options.duration_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(SimError::Scenario(
                    scenario.name.clone(),
                    format!("duration must be > 0 s, got {d}"),
                ));
            }
            scenario.duration_s = d;
        }
        if let Some(a) = &options.aircraft {
            scenario.aircraft = a.clone();
        }
        scenario
            .validate()
            .map_err(|m| SimError::Scenario(scenario.name.clone(), m))?;
        let aircraft = Aircraft::load(&scenario.aircraft)?;
        let mut schedule = EffectSchedule::new(scenario.effects.clone())?;
        schedule.override_with(&options.effects);
        let seed = options.seed.unwrap_or(scenario.seed);
        let init = &scenario.initial;
        let trim = trim_level(&aircraft, init.airspeed_mps)?;
        let steady = scenario
            .wind
            .steady_ned()
            .map_err(|m| SimError::Scenario(scenario.name.clone(), m))?;
        let wind_steady_ned = Vector3::from(steady);
        let q =
            UnitQuaternion::from_euler_angles(0.0, trim.alpha_rad, init.course_deg.to_radians());
        let v_rel = Vector3::new(
            init.airspeed_mps * trim.alpha_rad.cos(),
            0.0,
            init.airspeed_mps * trim.alpha_rad.sin(),
        );
        let state = RigidState {
            pos_ned_m: Vector3::new(init.north_m, init.east_m, -init.altitude_m),
            vel_body_mps: v_rel + q.inverse() * wind_steady_ned,
            q_ned_from_body: q,
            omega_body_radps: Vector3::zeros(),
        };
        let imu_dt_s = 1.0 / scenario.sensors.imu_rate_hz;
        let n_sub = (imu_dt_s / scenario.max_physics_dt_s).ceil().max(1.0) as u32;
        let n_rows = (scenario.duration_s * scenario.sensors.imu_rate_hz).floor() as u64 + 1;
        let mut commands = CommandState {
            steps: scenario.commands.clone(),
            next: 0,
            cmd: Commands {
                course_rad: wrap_pi(init.course_deg.to_radians()),
                course_rate_radps: 0.0,
                altitude_m: init.altitude_m,
                airspeed_mps: init.airspeed_mps,
                elevator_input_rad: 0.0,
            },
            input: None,
        };
        commands.advance(0.0, 0.0);
        let mut rngs = Rngs::new(seed);
        let mut gusts = Gusts::new(scenario.wind.turbulence.clone());
        gusts.step(
            &mut rngs.turbulence,
            1e-6,
            init.altitude_m,
            init.airspeed_mps,
        );
        let mut sim = Self {
            autopilot: Autopilot::new(&aircraft, trim),
            rho: aircraft.environment.rho_kgm3,
            aircraft,
            scenario,
            schedule,
            seed,
            state,
            k: 0,
            n_rows,
            imu_dt_s,
            n_sub,
            commands,
            gusts,
            wind_steady_ned,
            gust_ned: Vector3::zeros(),
            rngs,
            pitot_failures: PitotFailures::new(stream_rng(seed, Stream::PitotFailure)),
            vel_history: VecDeque::new(),
            history_keep_s: 0.0,
            last_truth: None,
        };
        sim.gust_ned = sim.gust_to_ned();
        sim.history_keep_s = sim
            .schedule
            .settings()
            .iter()
            .filter(|s| s.id == "gnss_latency_s")
            .map(|s| s.value)
            .fold(0.0, f64::max)
            + 2.0 * sim.imu_dt_s;
        let v0 = sim.state.vel_ned_mps();
        sim.vel_history.push_back((0.0, v0));
        Ok(sim)
    }

    /// The aircraft flown.
    pub fn aircraft(&self) -> &Aircraft {
        &self.aircraft
    }

    /// The scenario (with overrides applied).
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The seed in use.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Number of rows the flight will produce.
    pub fn total_rows(&self) -> u64 {
        self.n_rows
    }

    /// Rows produced so far.
    pub fn rows_done(&self) -> u64 {
        self.k
    }

    /// The truth of the latest row.
    pub fn last_truth(&self) -> Option<&TruthSample> {
        self.last_truth.as_ref()
    }

    /// The autopilot (for its gains).
    pub fn autopilot(&self) -> &Autopilot {
        &self.autopilot
    }

    /// Metadata for the log: aircraft name, mass, geometry, density, stall angle. Effects are
    /// deliberately not written: a log with a hidden effect carries no hint of it.
    pub fn metadata(&self) -> Metadata {
        let ac = &self.aircraft;
        Metadata {
            vehicle: Some(self.scenario.vehicle.clone()),
            aircraft: Some(ac.name.clone()),
            mass_kg: Some(ac.mass.mass_kg),
            wing_area_m2: Some(ac.geometry.wing_area_m2),
            wing_span_m: Some(ac.geometry.wing_span_m),
            mean_chord_m: Some(ac.geometry.mean_chord_m),
            rho_kgm3: Some(self.rho),
            alpha_stall_rad: Some(ac.alpha_stall_rad),
            source: Some(format!(
                "airdata simulator {}, scenario {}, seed {}",
                env!("CARGO_PKG_VERSION"),
                self.scenario.name,
                self.seed
            )),
            other: vec![
                ("scenario".into(), self.scenario.name.clone()),
                ("seed".into(), self.seed.to_string()),
            ],
        }
    }

    /// The columns this simulation fills.
    pub fn columns(&self) -> ColumnSet {
        ColumnSet {
            temp: false,
            rho: false,
            rpm: matches!(
                self.aircraft.propulsion,
                crate::aircraft::Propulsion::MotorPropeller { .. }
            ),
            ..ColumnSet::all()
        }
    }

    fn gust_to_ned(&self) -> Vector3<f64> {
        let r = self.state.r_ned_from_body();
        self.gusts.r_ned_from_gust_axes(&r, &self.wind_steady_ned) * self.gusts.gust_axes_mps
    }

    fn wind_ned(&self) -> Vector3<f64> {
        self.wind_steady_ned + self.gust_ned
    }

    fn flight_state(&self, air: &AirData) -> FlightState {
        let v = self.state.vel_ned_mps();
        FlightState {
            euler_rad: self.state.euler_rad(),
            omega_body_radps: self.state.omega_body_radps,
            course_rad: v.y.atan2(v.x),
            ground_speed_mps: v.xy().norm(),
            altitude_m: self.state.altitude_m(),
            airspeed_mps: air.airspeed_mps,
        }
    }

    fn delayed_velocity(&self, t_s: f64) -> Vector3<f64> {
        // linear interpolation in the physics-step history
        let mut prev = self
            .vel_history
            .front()
            .copied()
            .unwrap_or((0.0, Vector3::zeros()));
        if t_s <= prev.0 {
            return prev.1;
        }
        for &(t, v) in &self.vel_history {
            if t >= t_s {
                let f = (t_s - prev.0) / (t - prev.0).max(1e-12);
                return prev.1 + (v - prev.1) * f;
            }
            prev = (t, v);
        }
        prev.1
    }

    /// The scenario's effects at `t_s` on top of the aircraft file's corrections.
    fn effects_at(&self, t_s: f64) -> Effects {
        let mut e = self.schedule.at(t_s);
        for (id, v) in &self.aircraft.corrections {
            // checked when the aircraft was loaded
            let _ = e.compose(id, *v);
        }
        e
    }

    fn step_row(&mut self) -> Row {
        let t = self.k as f64 * self.imu_dt_s;
        let eff = self.effects_at(t);
        let wind = self.wind_ned();
        let r = self.state.r_ned_from_body();
        let v_ned = self.state.vel_ned_mps();
        let v_rel = r.transpose() * (v_ned - wind);
        let air = air_data(&v_rel);
        let fs = self.flight_state(&air);
        let ctrl = self
            .autopilot
            .update(self.imu_dt_s, &self.commands.cmd, &fs);
        let aero = forces_moments(
            &self.aircraft,
            &eff,
            self.rho,
            &v_rel,
            &self.state.omega_body_radps,
            &ctrl,
        );
        let cfg = &self.scenario.sensors;
        let rngs = &mut self.rngs;
        let mass = self.aircraft.mass.mass_kg * eff.mass_scale;
        let sf = aero.force_body_n / mass;
        let acc = [0, 1, 2].map(|i| {
            sf[i]
                + cfg.accel_bias_mps2[i]
                + eff.accel_bias_mps2[i]
                + noise(&mut rngs.accel, cfg.accel_sigma_mps2)
        });
        let gyro_effect = [0.0, 0.0, eff.gyro_bias_z_radps];
        let gyro = [0, 1, 2].map(|i| {
            self.state.omega_body_radps[i]
                + cfg.gyro_bias_radps[i]
                + gyro_effect[i]
                + noise(&mut rngs.gyro, cfg.gyro_sigma_radps)
        });
        let euler_true = self.state.euler_rad();
        let att_bias = [eff.roll_bias_rad, eff.pitch_bias_rad, 0.0];
        let mut euler = [0, 1, 2].map(|i| {
            euler_true[i] + att_bias[i] + noise(&mut rngs.attitude, cfg.attitude_sigma_rad[i])
        });
        euler[2] = wrap_pi(euler[2]);
        let alt_true = self.state.altitude_m();
        let alt = alt_true + noise(&mut rngs.alt, cfg.alt_sigma_m);
        let g = self.aircraft.environment.gravity_mps2;
        let static_pa = cfg.ground_pressure_pa - self.rho * g * alt_true;
        let baro = static_pa + noise(&mut rngs.baro, cfg.baro_sigma_pa);
        let v_gnss = if eff.gnss_latency_s > 0.0 {
            self.delayed_velocity(t - eff.gnss_latency_s)
        } else {
            v_ned
        };
        let cfg = &self.scenario.sensors;
        let rngs = &mut self.rngs;
        let gnss = fires(self.k, cfg.imu_rate_hz, cfg.gnss_rate_hz).then(|| {
            [0, 1, 2].map(|i| v_gnss[i] + noise(&mut rngs.gnss, cfg.gnss_vel_sigma_mps[i]))
        });
        let failures = &mut self.pitot_failures;
        let pitot = fires(self.k, cfg.imu_rate_hz, cfg.pitot_rate_hz).then(|| {
            let dp_noise_pa = noise(&mut rngs.pitot, cfg.diff_pressure_sigma_pa);
            let extra_mps = noise(&mut rngs.pitot, cfg.pitot_sigma_mps);
            let sample = PitotSample {
                t_s: t,
                u_r_mps: v_rel.x,
                rho_kgm3: self.rho,
                static_pa,
                scale: eff.pitot_scale,
                bias_pa: eff.pitot_bias_pa,
                dp_noise_pa,
                extra_mps,
            };
            failures.reading(&eff, &sample)
        });
        let rpm = aero
            .prop_speed_radps
            .map(|w| w * 60.0 / (2.0 * std::f64::consts::PI));
        let row = Row {
            t_s: t,
            acc_body_mps2: acc,
            gyro_body_radps: gyro,
            euler_rad: euler,
            alt_m: alt,
            gnss_vel_ned_mps: gnss,
            pitot_mps: pitot,
            baro_pa: Some(baro),
            temp_k: None,
            rho_kgm3: None,
            aileron_rad: Some(ctrl.aileron_rad),
            elevator_rad: Some(ctrl.elevator_rad),
            rudder_rad: Some(ctrl.rudder_rad),
            throttle: Some(ctrl.throttle),
            rpm,
            truth: Truth {
                alpha_rad: Some(air.alpha_rad),
                beta_rad: Some(air.beta_rad),
                airspeed_mps: Some(air.airspeed_mps),
                wind_ned_mps: Some(wind.into()),
                wind_steady_ned_mps: Some(self.wind_steady_ned.into()),
                vel_ned_mps: Some(v_ned.into()),
                euler_rad: Some(euler_true),
                alt_m: Some(alt_true),
                rpm,
                pitot_state: Some(PitotState::of(&eff).code()),
            },
            extra: Vec::new(),
        };
        self.last_truth = Some(TruthSample {
            t_s: t,
            state: self.state,
            wind_ned_mps: wind,
            wind_steady_ned_mps: self.wind_steady_ned,
            air,
            aero,
            controls: ctrl,
            commands: self.commands.cmd,
            effects: eff,
        });

        // advance the physics to the next row
        let dt = self.imu_dt_s / self.n_sub as f64;
        for j in 0..self.n_sub {
            let ts = t + j as f64 * dt;
            let eff = self.effects_at(ts);
            let body = BodyParams::new(&self.aircraft, eff.mass_scale);
            let wind = self.wind_ned();
            let (ac, rho) = (&self.aircraft, self.rho);
            self.state = rk4_step(&body, &self.state, dt, |s| {
                let v_rel = s.r_ned_from_body().transpose() * (s.vel_ned_mps() - wind);
                let out = forces_moments(ac, &eff, rho, &v_rel, &s.omega_body_radps, &ctrl);
                (out.force_body_n, out.moment_body_nm)
            });
            let va = (self.state.r_ned_from_body().transpose() * (self.state.vel_ned_mps() - wind))
                .norm();
            self.gusts
                .step(&mut self.rngs.turbulence, dt, self.state.altitude_m(), va);
            self.gust_ned = self.gust_to_ned();
            self.vel_history
                .push_back((ts + dt, self.state.vel_ned_mps()));
        }
        // keep just enough velocity history for the largest GNSS latency
        let oldest_needed = t + self.imu_dt_s - self.history_keep_s;
        while self.vel_history.len() > 2
            && self
                .vel_history
                .get(1)
                .is_some_and(|(tv, _)| *tv <= oldest_needed)
        {
            self.vel_history.pop_front();
        }
        self.commands.advance(t + self.imu_dt_s, self.imu_dt_s);
        self.k += 1;
        row
    }
}

impl Iterator for Simulation {
    type Item = Row;

    fn next(&mut self) -> Option<Row> {
        (self.k < self.n_rows).then(|| self.step_row())
    }
}

/// A one-line summary of a flight's truth, accumulated row by row.
#[derive(Debug, Clone, Default)]
pub struct FlightSummary {
    /// Rows seen.
    pub samples: u64,
    /// Last time, s.
    pub duration_s: f64,
    /// (min, max) true AoA, rad.
    pub alpha_range_rad: Option<(f64, f64)>,
    /// (min, max) true airspeed, m/s.
    pub airspeed_range_mps: Option<(f64, f64)>,
}

impl FlightSummary {
    /// Adds a row.
    pub fn add(&mut self, row: &Row) {
        self.samples += 1;
        self.duration_s = row.t_s;
        let widen = |r: &mut Option<(f64, f64)>, v: Option<f64>| {
            if let Some(v) = v {
                *r = Some(r.map_or((v, v), |(a, b)| (a.min(v), b.max(v))));
            }
        };
        widen(&mut self.alpha_range_rad, row.truth.alpha_rad);
        widen(&mut self.airspeed_range_mps, row.truth.airspeed_mps);
    }
}

impl std::fmt::Display for FlightSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.1} s, {} samples", self.duration_s, self.samples)?;
        if let Some((a, b)) = self.alpha_range_rad {
            write!(
                f,
                ", alpha {:.2} to {:.2} deg",
                a.to_degrees(),
                b.to_degrees()
            )?;
        }
        if let Some((a, b)) = self.airspeed_range_mps {
            write!(f, ", airspeed {a:.1} to {b:.1} m/s")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_3211_input_has_its_pulses() {
        let signs: Vec<f64> = (0..8).map(|k| input_3211(k as f64 + 0.5)).collect();
        assert_eq!(signs, [1.0, 1.0, 1.0, -1.0, -1.0, 1.0, -1.0, 0.0]);
        assert_eq!(input_3211(-0.1), 0.0);
    }

    /// The sysid card's first 3-2-1-1 (8 deg from 30 s) excites the pitch rate: its largest
    /// value during the input is several times the largest in the seconds before.
    #[test]
    fn the_sysid_card_excites_the_pitch_rate() {
        let sc = Scenario::load("sysid").expect("sysid");
        let o = SimOptions {
            duration_s: Some(34.0),
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &o).expect("sim").collect();
        let max_q = |a: f64, b: f64| {
            rows.iter()
                .filter(|r| r.t_s >= a && r.t_s < b)
                .map(|r| r.gyro_body_radps[1].abs())
                .fold(0.0, f64::max)
        };
        let (quiet, excited) = (max_q(25.0, 29.9), max_q(30.0, 33.0));
        assert!(excited > 3.0 * quiet && excited > 0.1, "{quiet} {excited}");
    }
}
