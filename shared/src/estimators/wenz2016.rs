//! `wenz2016`: the 9-state EKF of seed 000 (Wenz, Johansen, Cristofaro 2016), and
//! `wenz2016_lateral`, its extension with the lateral accelerometer.
//!
//! State `x = [u_s, v_s, w_s, u_t, v_t, w_t, C_L0, C_La, gamma]` (steady and turbulent wind
//! NED, lift coefficients, pitot scale); the lateral variant adds `C_Yb`. Measurements:
//! `f_z = -K Vbar_a^2 (C_L0 + C_La alpha)` every frame (22), `u^b = d1^T R^T (v_s + v_t) +
//! gamma u_r^m` at every pitot sample (35), and in the lateral variant
//! `f_y = K Vbar_a^2 C_Yb beta` every frame. The Dryden turbulence state model (15)/(23) uses
//! the MIL-F-8785C lengths and intensities (16)-(19) evaluated in feet (see `sim::wind`),
//! with the frequency separation (20)-(22): `Vbar_a = |v^b - R^T v_s|` does not depend on the
//! turbulence states.
//!
//! Decisions (each tested or measured, see the README):
//! - **f_z is the accelerometer's z channel.** Our accelerometers give specific force, which
//!   is already the aerodynamic force per mass; (7) subtracts gravity from a kinematic
//!   acceleration, which would double-count it here.
//! - **Jacobian sign of (28).** The paper prints `+dT u_t/L dVbar_a/du_s`; differentiating
//!   (23) gives a minus sign. We use the derivative (checked against finite differences) of
//!   the exact transition `v_t <- exp(-dT Vbar_a / L) v_t`.
//! - **Rate independence.** (33) scales with dT^2 and the Dryden factor, so the same tuning is
//!   a different filter at 50 and 100 Hz. We keep the paper's numbers as they act at 100 Hz
//!   (the rate of its simulation) and convert them to spectral densities: random walks get
//!   `q dt`, the turbulence states the exact Dryden variance `sigma^2 (1 - e^{-2 a dt})`
//!   times a tuning factor, and measurement variances `R dt_ref / dt`.
//! - **K.** With mass and wing area known, K = rho S / (2 m) and the coefficients are the
//!   aircraft's C_L0, C_La, initialised from thin-aerofoil / lifting-line theory
//!   (Helmbold: `C_La = 2 pi AR / (2 + sqrt(AR^2 + 4))`, C_L0 = 0.1) because the paper's x0 = (0, 1) would be nine
//!   sigmas from the truth. Without them K is folded into the coefficients (K = 1) and the
//!   paper's x0 and P0 apply (K C_La is about 0.5 for these aircraft).
//! - **Initial wind.** The paper starts from zero wind with P0 = 0.01 (m/s)^2; a 6 m/s wind is
//!   then sixty sigmas away. We initialise the steady wind from the first GNSS and pitot
//!   sample (`w = v - R [gamma u_r^m, 0, 0]`) with a variance that covers the unknown AoA and
//!   sideslip ([`Wenz2016Config::init_wind_from_data`], on by default).

use super::{
    air_data_with_sigma, frame_rotation, publish, rejected, scalar_update, AircraftInfo,
    Coefficients, Estimate, Estimator, ExcitationMonitor, GroundVelocity, Health, Innovation,
    InputGuard, SensorFrame, Uncertain,
};
use crate::sim::wind::mil_f_8785c_params;
use nalgebra::{Matrix3, RowVector3, SMatrix, SVector, Vector3};

/// Number of states of the lateral variant (the base filter uses the first 9).
pub const N: usize = 10;
type Vec10 = SVector<f64, N>;
type Mat10 = SMatrix<f64, N, N>;

/// State index of C_L0.
pub const CL0: usize = 6;
/// State index of C_La.
pub const CLA: usize = 7;
const GAMMA: usize = 8;
const CYB: usize = 9;
/// Accelerometer white noise assumed in the lift-model AoA's sigma, m/s^2 (Beard & McLain
/// ch. 7: 0.0025 g, rounded up).
const ACCEL_NOISE_MPS2: f64 = 0.03;

/// Tuning and options.
#[derive(Debug, Clone, PartialEq)]
pub struct Wenz2016Config {
    /// Use f_y with an estimated side-force slope (the lateral extension).
    pub lateral: bool,
    /// K = rho S / (2 m), 1/m; `None` folds K into the coefficients.
    pub lift_k_per_m: Option<f64>,
    /// Initial state (index 9: C_Yb of the lateral variant).
    pub x0: [f64; N],
    /// Initial variances.
    pub p0: [f64; N],
    /// Random-walk spectral densities per second for the steady wind (3) and, at
    /// indices 6.., the coefficients; entries 3..6 are multipliers of the exact Dryden
    /// variance of the turbulence states.
    pub q: [f64; N],
    /// Measurement variances at the reference rate: f_z (m/s^2)^2, u^b (m/s)^2,
    /// f_y (m/s^2)^2.
    pub r: [f64; 3],
    /// The rate the variances refer to, Hz (the paper's 100 Hz).
    pub r_reference_hz: f64,
    /// Wind speed at 6 m for the Dryden intensities, m/s; `None` uses the estimated steady
    /// horizontal wind speed (at least `min_wind_for_turbulence_mps`).
    pub wind_at_6m_mps: Option<f64>,
    /// Floor of the estimated wind speed driving the turbulence model, m/s.
    pub min_wind_for_turbulence_mps: f64,
    /// Use the total airspeed (with turbulence) in the lift model's dynamic pressure
    /// instead of the frequency-separated Vbar_a of (21)-(22).
    pub lift_total_airspeed: bool,
    /// Initialise the steady wind from the first GNSS + pitot sample, and the turbulence
    /// covariance to the stationary Dryden variance.
    pub init_wind_from_data: bool,
    /// Factor on L_v and L_w in the first-order turbulence model (15). MIL-F-8785C's v and
    /// w spectra are second order with half the integral scale of a first-order process of
    /// the same L; 0.5 matches their low-frequency power, 1.0 is the paper.
    pub vw_length_factor: f64,
    /// Initial variance of the horizontal steady wind when initialised from data, (m/s)^2.
    pub init_wind_var: [f64; 2],
    /// Innovation gate, sigmas.
    pub gate_sigma: f64,
    /// Longest GNSS gap bridged with the IMU, s.
    pub max_gnss_gap_s: f64,
    /// Time constant of the GNSS/IMU velocity blend, s (0: use each GNSS fix as is).
    pub velocity_tau_s: f64,
    /// Time after which the filter may call itself converged, s.
    pub settle_s: f64,
    /// Below this airspeed the lift and side-force models are not used, m/s.
    pub min_airspeed_mps: f64,
}

impl Wenz2016Config {
    /// The paper's initial conditions and tuning (53)-(57), literally (K folded, zero wind).
    pub fn paper() -> Self {
        Self {
            lateral: false,
            lift_k_per_m: None,
            x0: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0],
            p0: [1e-2, 1e-2, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5, 1e-1, 1e-8, 0.0],
            // a_i dT^2 at dT = 0.01 s as spectral density a_i dT (per second)
            q: [1e-9, 1e-9, 1e-12, 5e2, 5e2, 2e2, 1e-8, 1e-12, 1e-17, 0.0],
            r: [1.0, 0.6, 1.0],
            r_reference_hz: 100.0,
            wind_at_6m_mps: None,
            min_wind_for_turbulence_mps: 1.0,
            lift_total_airspeed: false,
            init_wind_from_data: false,
            vw_length_factor: 1.0,
            init_wind_var: [1.0, 1.0],
            gate_sigma: 6.0,
            max_gnss_gap_s: 2.0,
            velocity_tau_s: 1.0,
            settle_s: 60.0,
            min_airspeed_mps: 5.0,
        }
    }

    /// Defaults for an aircraft: the paper's tuning, K from mass and wing area when known,
    /// wind initialised from data, optional lateral extension.
    pub fn for_aircraft(info: &AircraftInfo, lateral: bool) -> Self {
        let mut c = Self::paper();
        c.lateral = lateral;
        c.init_wind_from_data = true;
        c.vw_length_factor = 0.5;
        // f_z variance: the paper's R = 1 (m/s^2)^2 makes the filter shrink its turbulence
        // estimates towards zero and inflate C_La to explain the measured lift changes
        // (+55 % on wenz2016); 0.1 is the level of the lift model's own error.
        c.r[0] = 0.1;
        c.r[2] = 0.1; // f_y: the same shrinkage argument (measured: sideslip 1.05 -> 0.57 deg)

        // Turbulence process noise: the paper's a = (500, 500, 200) on sigma sqrt(2 dT a) dT^2
        // is close to the exact Dryden variance at 100 Hz; we use the exact one.
        c.q[3] = 1.0;
        c.q[4] = 1.0;
        c.q[5] = 1.0;
        if let Some(k) = info.lift_k_per_m() {
            c.lift_k_per_m = Some(k);
            let ar = info.aspect_ratio().unwrap_or(6.0);
            let cla = super::lift_inversion::helmbold_cla(ar);
            c.x0[CL0] = 0.1;
            c.x0[CLA] = cla;
            c.p0[CL0] = 0.1f64.powi(2);
            c.p0[CLA] = (0.3 * cla).powi(2);
            c.q[CL0] = 1e-8;
            c.q[CLA] = 1e-8;
            c.x0[CYB] = -0.3;
            c.p0[CYB] = 0.3f64.powi(2);
            c.q[CYB] = 1e-9;
        } else {
            c.x0[CYB] = -0.03;
            c.p0[CYB] = 0.03f64.powi(2);
            c.q[CYB] = 1e-11;
        }
        c
    }

    fn n_states(&self) -> usize {
        if self.lateral {
            N
        } else {
            N - 1
        }
    }
}

/// The EKF.
#[derive(Debug, Clone)]
pub struct Wenz2016 {
    cfg: Wenz2016Config,
    x: Vec10,
    p: Mat10,
    guard: InputGuard,
    vel: GroundVelocity,
    excitation: ExcitationMonitor<N>,
    epoch: u32,
    t0_s: Option<f64>,
    initialised: bool,
    since_ub_s: f64,
    consecutive_gated: u32,
    last: Option<Estimate>,
    dryden_cache: Option<(f64, f64, crate::sim::wind::DrydenParams)>,
}

/// Quantities of the measurement model at a state.
#[derive(Debug, Clone, Copy)]
struct Model {
    vr: Vector3<f64>,
    vbar: Vector3<f64>,
    vbar_a: f64,
    va: f64,
    alpha: f64,
    beta: f64,
}

fn model(x: &Vec10, rt: &Matrix3<f64>, vb: &Vector3<f64>) -> Model {
    let vs = Vector3::new(x[0], x[1], x[2]);
    let vt = Vector3::new(x[3], x[4], x[5]);
    let vbar = vb - rt * vs;
    let vr = vbar - rt * vt;
    let va = vr.norm().max(1e-6);
    Model {
        vr,
        vbar,
        vbar_a: vbar.norm().max(1e-6),
        va,
        alpha: vr.z.atan2(vr.x),
        beta: (vr.y / va).clamp(-1.0, 1.0).asin(),
    }
}

/// f_z prediction and its Jacobian row (seed 000 eqs. 35-46). With `total_airspeed` the
/// dynamic pressure uses the total airspeed |v_r| instead of the frequency-separated
/// Vbar_a of (21)-(22).
fn h_fz(
    x: &Vec10,
    rt: &Matrix3<f64>,
    vb: &Vector3<f64>,
    k: f64,
    total_airspeed: bool,
) -> (f64, Vec10) {
    let m = model(x, rt, vb);
    let cl = x[CL0] + x[CLA] * m.alpha;
    let (u, w) = (m.vr.x, m.vr.z);
    let uw2 = (u * u + w * w).max(1e-9);
    // d alpha / d v_r, then d v_r / d(v_s or v_t) = -R^T
    let dalpha_dvr = RowVector3::new(-w / uw2, 0.0, u / uw2);
    let dalpha_dw = -(dalpha_dvr * rt);
    // d V^2 / d w = 2 v^T (-R^T) for the velocity the dynamic pressure uses
    let (va2, dva2_dvs, dva2_dvt) = if total_airspeed {
        let d = -(m.vr.transpose() * rt) * 2.0;
        (m.va * m.va, d, d)
    } else {
        (
            m.vbar_a * m.vbar_a,
            -(m.vbar.transpose() * rt) * 2.0,
            RowVector3::zeros(),
        )
    };
    let h = -k * va2 * cl;
    let dvs = -(dva2_dvs * cl + dalpha_dw * (va2 * x[CLA])) * k;
    let dvt = -(dva2_dvt * cl + dalpha_dw * (va2 * x[CLA])) * k;
    let mut j = Vec10::zeros();
    for i in 0..3 {
        j[i] = dvs[i];
        j[3 + i] = dvt[i];
    }
    j[CL0] = -k * va2;
    j[CLA] = -k * va2 * m.alpha;
    (h, j)
}

/// f_y prediction and its Jacobian row (lateral extension): `K Vbar_a^2 C_Yb beta`.
fn h_fy(x: &Vec10, rt: &Matrix3<f64>, vb: &Vector3<f64>, k: f64) -> (f64, Vec10) {
    let m = model(x, rt, vb);
    let va2 = m.vbar_a * m.vbar_a;
    let h = k * va2 * x[CYB] * m.beta;
    let va = m.vr.norm().max(1e-6);
    let s = m.vr.y / va;
    let cb = (1.0 - s * s).max(1e-9).sqrt();
    // d beta / d v_r = (e_y / Va - v_r v_y / Va^3) / cos(beta)
    let dbeta_dvr =
        (RowVector3::new(0.0, 1.0 / va, 0.0) - m.vr.transpose() * (m.vr.y / (va * va * va))) / cb;
    let dbeta_dw = -(dbeta_dvr * rt);
    let dva2_dvs = -(m.vbar.transpose() * rt) * 2.0;
    let dvs = (dva2_dvs * (x[CYB] * m.beta) + dbeta_dw * (va2 * x[CYB])) * k;
    let dvt = dbeta_dw * (va2 * x[CYB] * k);
    let mut j = Vec10::zeros();
    for i in 0..3 {
        j[i] = dvs[i];
        j[3 + i] = dvt[i];
    }
    j[CYB] = k * va2 * m.beta;
    (h, j)
}

/// u^b prediction and its Jacobian row.
fn h_ub(x: &Vec10, rt: &Matrix3<f64>, um: f64) -> (f64, Vec10) {
    let row = rt.row(0);
    let mut j = Vec10::zeros();
    for i in 0..3 {
        j[i] = row[i];
        j[3 + i] = row[i];
    }
    j[GAMMA] = um;
    let w = Vector3::new(x[0] + x[3], x[1] + x[4], x[2] + x[5]);
    ((rt * w).x + x[GAMMA] * um, j)
}

/// Exact turbulence transition: returns the new state and the non-identity part of the
/// Jacobian (diagonal `phi` of dv_t/dv_t and the 3x3 block dv_t/dv_s).
fn transition(
    x: &Vec10,
    rt: &Matrix3<f64>,
    vb: &Vector3<f64>,
    lengths_m: &[f64; 3],
    dt: f64,
) -> (Vec10, [f64; 3], Matrix3<f64>) {
    let m = model(x, rt, vb);
    // d Vbar_a / d v_s = -(R vbar)^T / Vbar_a
    let dva_dvs = -(m.vbar.transpose() * rt) / m.vbar_a;
    let mut xn = *x;
    let mut phi = [0.0; 3];
    let mut g = Matrix3::zeros();
    for i in 0..3 {
        let a = m.vbar_a / lengths_m[i];
        phi[i] = (-a * dt).exp();
        xn[3 + i] = phi[i] * x[3 + i];
        // d/dv_s of exp(-dt Vbar_a / L) v_t = -dt / L exp(..) v_t dVbar_a/dv_s
        let row = dva_dvs * (-dt / lengths_m[i] * phi[i] * x[3 + i]);
        g.set_row(i, &row);
    }
    (xn, phi, g)
}

impl Wenz2016 {
    /// A filter with a configuration.
    pub fn new(cfg: Wenz2016Config) -> Self {
        let mut f = Self {
            x: Vec10::zeros(),
            p: Mat10::zeros(),
            guard: InputGuard::default(),
            vel: GroundVelocity::new(cfg.max_gnss_gap_s, cfg.velocity_tau_s),
            excitation: ExcitationMonitor::new(120.0),
            epoch: 0,
            t0_s: None,
            initialised: false,
            since_ub_s: 0.0,
            consecutive_gated: 0,
            last: None,
            dryden_cache: None,
            cfg,
        };
        f.reset_state();
        f
    }

    fn reset_state(&mut self) {
        self.x = Vec10::from(self.cfg.x0);
        let mut p0 = Vec10::from(self.cfg.p0);
        if !self.cfg.lateral {
            self.x[CYB] = 0.0;
            p0[CYB] = 0.0;
        }
        self.p = Mat10::from_diagonal(&p0);
        self.guard.reset();
        self.vel.reset();
        self.excitation.reset();
        self.t0_s = None;
        self.initialised = !self.cfg.init_wind_from_data;
        self.since_ub_s = 0.0;
        self.consecutive_gated = 0;
        self.last = None;
        self.dryden_cache = None;
    }

    /// State vector (for tests).
    pub fn state(&self) -> &Vec10 {
        &self.x
    }

    /// Covariance (for tests).
    pub fn covariance(&self) -> &Mat10 {
        &self.p
    }

    /// The configuration.
    pub fn config(&self) -> &Wenz2016Config {
        &self.cfg
    }

    fn k(&self) -> f64 {
        self.cfg.lift_k_per_m.unwrap_or(1.0)
    }

    /// MIL-F-8785C lengths (with the v/w factor) and intensities, recomputed only when the
    /// altitude moves by 0.5 m or the wind by 1 %.
    fn turbulence_params(&mut self, alt_m: f64, w6: f64) -> crate::sim::wind::DrydenParams {
        let alt = alt_m.max(3.0);
        if let Some((a, w, p)) = self.dryden_cache {
            if (a - alt).abs() < 0.5 && (w - w6).abs() < 0.01 * w6 {
                return p;
            }
        }
        let mut dp = mil_f_8785c_params(alt, w6);
        dp.length_m[1] *= self.cfg.vw_length_factor;
        dp.length_m[2] *= self.cfg.vw_length_factor;
        self.dryden_cache = Some((alt, w6, dp));
        dp
    }

    fn predict(&mut self, rt: &Matrix3<f64>, vb: &Vector3<f64>, alt_m: f64, dt: f64) {
        let ws = (self.x[0].powi(2) + self.x[1].powi(2)).sqrt();
        let w6 = self
            .cfg
            .wind_at_6m_mps
            .unwrap_or_else(|| ws.max(self.cfg.min_wind_for_turbulence_mps));
        let dp = self.turbulence_params(alt_m, w6);
        let (xn, phi, g) = transition(&self.x, rt, vb, &dp.length_m, dt);
        // P <- F P F^T with F = I except rows 3..6: [g, diag(phi)] in columns 0..6.
        let n = self.cfg.n_states();
        let p = &mut self.p;
        // A = F P (rows 3..6)
        let mut rows = [[0.0; N]; 3];
        for (i, row) in rows.iter_mut().enumerate() {
            for c in 0..n {
                row[c] = phi[i] * p[(3 + i, c)]
                    + g[(i, 0)] * p[(0, c)]
                    + g[(i, 1)] * p[(1, c)]
                    + g[(i, 2)] * p[(2, c)];
            }
        }
        for (i, row) in rows.iter().enumerate() {
            for c in 0..n {
                p[(3 + i, c)] = row[c];
            }
        }
        // (A) F^T (columns 3..6)
        let mut cols = [[0.0; N]; 3];
        for (i, col) in cols.iter_mut().enumerate() {
            for r in 0..n {
                col[r] = phi[i] * p[(r, 3 + i)]
                    + g[(i, 0)] * p[(r, 0)]
                    + g[(i, 1)] * p[(r, 1)]
                    + g[(i, 2)] * p[(r, 2)];
            }
        }
        for (i, col) in cols.iter().enumerate() {
            for r in 0..n {
                p[(r, 3 + i)] = col[r];
            }
        }
        // Q
        let q = &self.cfg.q;
        for i in 0..n {
            let qi = if (3..6).contains(&i) {
                // exact Dryden variance sigma^2 (1 - e^{-2 a dt}) = sigma^2 (1 - phi^2)
                let ph = phi[i - 3];
                q[i] * dp.sigma_mps[i - 3].powi(2) * (1.0 - ph * ph)
            } else {
                q[i] * dt
            };
            p[(i, i)] += qi;
        }
        self.x = xn;
        self.excitation.decay(dt);
    }

    fn update(&mut self, h: &Vec10, y: f64, r: f64, name: &'static str) -> Innovation {
        let (sigma, accepted) =
            scalar_update(&mut self.x, &mut self.p, h, y, r, self.cfg.gate_sigma);
        if accepted {
            self.excitation.add(h, r);
            self.consecutive_gated = 0;
        } else {
            self.guard.counts.gated += 1;
            self.consecutive_gated += 1;
        }
        Innovation {
            name,
            value: y,
            sigma,
            gate_sigma: self.cfg.gate_sigma,
            accepted,
        }
    }

    fn output(&self, r: &Matrix3<f64>, v: Option<Vector3<f64>>, fz: f64, t_s: f64) -> Estimate {
        let mut e = Estimate::empty(t_s, self.epoch);
        let p = &self.p;
        let s = |i: usize| p[(i, i)].max(0.0).sqrt();
        for i in 0..3 {
            e.wind_steady_ned_mps[i] = Uncertain {
                value: self.x[i],
                sigma: s(i),
            };
            e.wind_turb_ned_mps[i] = Uncertain {
                value: self.x[3 + i],
                sigma: s(3 + i),
            };
        }
        e.coefficients = Coefficients {
            c_l0: Some(Uncertain {
                value: self.x[CL0],
                sigma: s(CL0),
            }),
            c_lalpha: Some(Uncertain {
                value: self.x[CLA],
                sigma: s(CLA),
            }),
            gamma: Some(Uncertain {
                value: self.x[GAMMA],
                sigma: s(GAMMA),
            }),
            c_ybeta: self.cfg.lateral.then(|| Uncertain {
                value: self.x[CYB],
                sigma: s(CYB),
            }),
        };
        let Some(v) = v else { return e };
        let w = Vector3::new(
            self.x[0] + self.x[3],
            self.x[1] + self.x[4],
            self.x[2] + self.x[5],
        );
        // covariance of the total wind: blocks (s,s) + (t,t) + 2 (s,t)
        let mut cov = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                cov[(i, j)] = p[(i, j)] + p[(3 + i, 3 + j)] + p[(i, 3 + j)] + p[(3 + i, j)];
            }
        }
        let ([va, alpha_kin, beta], _) = air_data_with_sigma(r, &v, &w, &cov);
        e.airspeed_mps = va;
        e.beta_rad = beta;
        e.alpha_kinematic_rad = alpha_kin.value;
        // AoA from the lift model (12): alpha = (-f_z / (K Va^2) - C_L0) / C_La
        let k = self.k();
        let cla = self.x[CLA];
        let va2 = va.value * va.value;
        if va.value > self.cfg.min_airspeed_mps && cla.abs() > 1e-3 {
            let cl = -fz / (k * va2);
            let alpha = (cl - self.x[CL0]) / cla;
            // first-order sigma: coefficients (with correlation), airspeed, f_z noise
            let d_cl0 = -1.0 / cla;
            let d_cla = -alpha / cla;
            let d_va = 2.0 * fz / (k * va2 * va.value) / cla;
            let var = d_cl0 * d_cl0 * p[(CL0, CL0)]
                + d_cla * d_cla * p[(CLA, CLA)]
                + 2.0 * d_cl0 * d_cla * p[(CL0, CLA)]
                + d_va * d_va * va.sigma * va.sigma
                + ACCEL_NOISE_MPS2.powi(2) / (k * va2 * cla).powi(2);
            e.alpha_rad = Uncertain {
                value: alpha,
                sigma: var.max(0.0).sqrt(),
            };
        } else {
            e.alpha_rad = alpha_kin;
        }
        e
    }
}

impl Estimator for Wenz2016 {
    fn name(&self) -> &'static str {
        if self.cfg.lateral {
            "wenz2016_lateral"
        } else {
            "wenz2016"
        }
    }

    fn step(&mut self, frame: &SensorFrame) -> Estimate {
        let Ok(c) = self.guard.check(frame) else {
            return rejected(self.last.as_ref(), frame, self.epoch, self.guard.counts);
        };
        let t0 = *self.t0_s.get_or_insert(frame.t_s);
        let r = frame_rotation(frame);
        let rt = r.transpose();
        let v = self
            .vel
            .update(c.dt_s, &r, &frame.acc_body_mps2, c.gnss_vel_ned_mps);
        self.since_ub_s += c.dt_s;
        let mut innovations = [None; 4];
        let fz = frame.acc_body_mps2.z;
        if let Some(v) = v {
            let vb = rt * v;
            if !self.initialised {
                if let Some(um) = c.pitot_mps {
                    // horizontal wind from the triangle with alpha = beta = 0; the vertical
                    // steady wind keeps its prior (zero): the unknown AoA would put
                    // V_a sin(alpha) into it
                    let w0 = v - r * Vector3::new(self.x[GAMMA] * um, 0.0, 0.0);
                    for i in 0..2 {
                        self.x[i] = w0[i];
                        self.p[(i, i)] = self.cfg.init_wind_var[i];
                    }
                    // the gust now is a draw from the stationary Dryden distribution
                    let w6 = self.cfg.wind_at_6m_mps.unwrap_or_else(|| {
                        w0.xy().norm().max(self.cfg.min_wind_for_turbulence_mps)
                    });
                    let dp = mil_f_8785c_params(frame.alt_m.max(3.0), w6);
                    for i in 0..3 {
                        self.p[(3 + i, 3 + i)] = dp.sigma_mps[i].powi(2);
                    }
                    self.initialised = true;
                }
            }
            if self.initialised {
                if c.dt_s > 0.0 {
                    self.predict(&rt, &vb, frame.alt_m, c.dt_s);
                }
                let dt_ref = 1.0 / self.cfg.r_reference_hz;
                let dt = if c.dt_s > 0.0 { c.dt_s } else { dt_ref };
                let k = self.k();
                let vbar_a = model(&self.x, &rt, &vb).vbar_a;
                if vbar_a > self.cfg.min_airspeed_mps {
                    let (hz, jz) = h_fz(&self.x, &rt, &vb, k, self.cfg.lift_total_airspeed);
                    innovations[0] =
                        Some(self.update(&jz, fz - hz, self.cfg.r[0] * dt_ref / dt, "fz"));
                    if self.cfg.lateral {
                        let (hy, jy) = h_fy(&self.x, &rt, &vb, k);
                        let fy = frame.acc_body_mps2.y;
                        innovations[2] =
                            Some(self.update(&jy, fy - hy, self.cfg.r[2] * dt_ref / dt, "fy"));
                    }
                }
                if let Some(um) = c.pitot_mps {
                    let (hu, ju) = h_ub(&self.x, &rt, um);
                    let dt_u = self.since_ub_s.max(dt);
                    innovations[1] =
                        Some(self.update(&ju, vb.x - hu, self.cfg.r[1] * dt_ref / dt_u, "ub"));
                    self.since_ub_s = 0.0;
                }
            }
        }
        let mut e = self.output(&r, v, fz, frame.t_s);
        e.epoch_start_t_s = t0;
        e.innovations = innovations;
        e.rejected = self.guard.counts;
        let age = frame.t_s - t0;
        e.health = if !self.x.iter().all(|v| v.is_finite()) || self.consecutive_gated > 100 {
            Health::Diverged
        } else if !self.initialised || age < self.cfg.settle_s {
            Health::Initializing
        } else if v.is_none() || self.since_ub_s > 2.0 {
            Health::Coasting
        } else {
            let mut prior = Vec10::repeat(1e-9);
            prior[CYB] = 1.0;
            let var = self.excitation.variances(&prior);
            let coef_ok = var[CLA] < (0.1 * self.x[CLA].abs()).powi(2)
                && var[CL0] < (0.1 * self.x[CLA].abs()).powi(2);
            let wind_ok = var[0] < 0.5 && var[1] < 0.5;
            if coef_ok && wind_ok {
                Health::Converged
            } else {
                Health::LowExcitation
            }
        };
        publish(&mut self.last, e, frame, self.epoch, self.guard.counts)
    }

    fn reset(&mut self) {
        self.reset_state();
        self.epoch += 1;
    }

    fn epoch(&self) -> u32 {
        self.epoch
    }

    fn config_summary(&self) -> String {
        format!("{:?}", self.cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::r_ned_from_body;

    fn fd<F: Fn(&Vec10) -> f64>(f: F, x: &Vec10) -> Vec10 {
        let mut j = Vec10::zeros();
        for i in 0..N {
            let h = 1e-6 * (1.0 + x[i].abs());
            let (mut xp, mut xm) = (*x, *x);
            xp[i] += h;
            xm[i] -= h;
            j[i] = (f(&xp) - f(&xm)) / (2.0 * h);
        }
        j
    }

    fn setup() -> (Vec10, Matrix3<f64>, Vector3<f64>) {
        let x = Vec10::from([1.5, -5.0, 0.3, 0.4, -0.3, 0.2, 0.09, 4.1, 1.03, -0.25]);
        let r = r_ned_from_body(0.3, 0.08, 1.1);
        let v_ned = Vector3::new(8.0, 12.0, -0.5);
        (x, r.transpose(), r.transpose() * v_ned)
    }

    #[test]
    fn fz_jacobian_matches_finite_differences() {
        let (x, rt, vb) = setup();
        for total in [false, true] {
            let (_, j) = h_fz(&x, &rt, &vb, 0.137, total);
            let jn = fd(|x| h_fz(x, &rt, &vb, 0.137, total).0, &x);
            assert!((j - jn).norm() < 1e-5 * (1.0 + j.norm()), "{j}\n{jn}");
        }
    }

    #[test]
    fn fy_jacobian_matches_finite_differences() {
        let (x, rt, vb) = setup();
        let (_, j) = h_fy(&x, &rt, &vb, 0.137);
        let jn = fd(|x| h_fy(x, &rt, &vb, 0.137).0, &x);
        assert!((j - jn).norm() < 1e-5 * (1.0 + j.norm()), "{j}\n{jn}");
    }

    #[test]
    fn ub_jacobian_matches_finite_differences() {
        let (x, rt, _) = setup();
        let (_, j) = h_ub(&x, &rt, 17.5);
        let jn = fd(|x| h_ub(x, &rt, 17.5).0, &x);
        assert!((j - jn).norm() < 1e-6, "{j}\n{jn}");
    }

    #[test]
    fn transition_jacobian_matches_finite_differences() {
        let (x, rt, vb) = setup();
        let lengths = [287.0, 287.0, 150.0];
        let dt = 0.05;
        let (_, phi, g) = transition(&x, &rt, &vb, &lengths, dt);
        for i in 0..3 {
            let jn = fd(|x| transition(x, &rt, &vb, &lengths, dt).0[3 + i], &x);
            for k in 0..3 {
                assert!(
                    (jn[k] - g[(i, k)]).abs() < 1e-8,
                    "d vt{i}/d vs{k}: {} vs {}",
                    g[(i, k)],
                    jn[k]
                );
            }
            assert!((jn[3 + i] - phi[i]).abs() < 1e-8);
            // the paper's printed sign (+) would be the opposite of the derivative
            if x[3 + i].abs() > 0.0 {
                assert!(g[(i, 0)] != 0.0);
            }
        }
    }

    #[test]
    fn structured_covariance_prediction_equals_dense() {
        let info = AircraftInfo {
            mass_kg: Some(3.364),
            wing_area_m2: Some(0.75),
            wing_span_m: Some(2.1),
            rho_kgm3: 1.225,
            model: None,
        };
        let mut f = Wenz2016::new(Wenz2016Config::for_aircraft(&info, true));
        let (x, rt, vb) = setup();
        f.x = x;
        // a full SPD covariance
        let a = Mat10::from_fn(|i, j| {
            ((i * 7 + j * 3) % 5) as f64 * 0.01 + if i == j { 1.0 } else { 0.0 }
        });
        f.p = a * a.transpose();
        let p0 = f.p;
        let dt = 0.01;
        let mut dp = mil_f_8785c_params(150.0, (x[0].powi(2) + x[1].powi(2)).sqrt());
        dp.length_m[1] *= f.cfg.vw_length_factor;
        dp.length_m[2] *= f.cfg.vw_length_factor;
        let (_, phi, g) = transition(&x, &rt, &vb, &dp.length_m, dt);
        let mut fm = Mat10::identity();
        for i in 0..3 {
            for k in 0..3 {
                fm[(3 + i, k)] = g[(i, k)];
            }
            fm[(3 + i, 3 + i)] = phi[i];
        }
        let dense = fm * p0 * fm.transpose();
        f.predict(&rt, &vb, 150.0, dt);
        let diff = f.p - dense;
        // off-diagonal terms must agree exactly; the diagonal differs by Q only
        for i in 0..N {
            for j in 0..N {
                if i != j {
                    assert!(diff[(i, j)].abs() < 1e-12, "({i},{j}) {}", diff[(i, j)]);
                } else {
                    assert!(diff[(i, i)] >= 0.0);
                }
            }
        }
    }
}
