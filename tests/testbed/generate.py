#!/usr/bin/env python3
"""Cross-simulator test bed: flights of third-party JSBSim airframes in the airdata flight-log
CSV v1 format, with truth columns.

    python3 tests/testbed/generate.py --aircraft-dir /tmp/testbed_aircraft --out tests/testbed/flights

--aircraft-dir holds the unpacked airframe files (see README.md: Rascal/ and Talon/). Every
flight is deterministic: JSBSim's turbulence generator and the sensor noise are seeded from the
flight's seed.
"""
import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sensors import SENSORS, measure, write_csv_gz  # noqa: E402
from sim import G0, Autopilot, Plane, rot_body_from_ned, wrap  # noqa: E402

DEG = math.pi / 180
SIM_HZ = 200  # JSBSim step rate; the autopilot runs and the log samples at the IMU rate
SETTLE_S = 40.0  # flown before logging starts (engine spin-up, autopilot integrators)
DUR = 361  # s logged per flight (>= 360 s)

GAINS = dict(roll_kp=1.5, roll_ki=0.05, roll_kd=0.15, psi_kp=1.0,
             pitch_kp=2.0, pitch_ki=0.5, pitch_kd=0.3,
             alt_kp=0.012, alt_ki=0.001, alt_kd=0.05, turn_ff=0.1,
             speed_kp=0.1, speed_ki=0.05)


def talon_surfaces(g):
    """Talon (OpenFlightSim): equivalent elevator = mean ruddervator, rudder = half their
    difference (left - right), aileron = half the aileron difference (left - right). In its
    VSPAERO tables dCm/dRudevL = dCm/dRudevR < 0, dCn/dRudevL = -dCn/dRudevR < 0 and
    dCl/dAilL = -dCl/dAilR > 0: Beard & McLain signs, like the Rascal's columns."""
    el, er = g("fcs/posRudevL_rad"), g("fcs/posRudevR_rad")
    return dict(aileron=0.5 * (g("fcs/posAilL_rad") - g("fcs/posAilR_rad")),
                elevator=0.5 * (el + er), rudder=0.5 * (el - er))


AIRFRAMES = {
    "rascal": dict(
        dir="Rascal", model="Rascal110-JSBSim", vehicle="rascal110-jsbsim",
        source="jsbsim 1.3.3 Rascal110-JSBSim.xml of github.com/Auterion/FlightGear-Rascal"
               " @d0d1db1961549e557885002cf9c3cff40cc27be2 (GPL-3.0), conventional tail",
        imu_hz=50, cruise=16.0, alpha0=2.2 * DEG, seed=1100, wind_offset=0.0,
        alpha_stall=0.23),
    "talon": dict(
        dir="Talon", model="Talon", vehicle="talon-openflightsim-jsbsim",
        source="jsbsim 1.3.3 Simulation/aircraft/Talon of github.com/UASLab/OpenFlightSim"
               " @b020511223946b8642c73a35eacd17c4d5c09ddf (MIT, University of Minnesota UAV Lab),"
               " X-UAV Talon V-tail pusher, OpenVSP/VSPAERO aerodynamic tables",
        imu_hz=50, cruise=15.0, alpha0=0.5 * DEG, seed=3100, wind_offset=35.0,
        alpha_stall=0.18,
        # Ruddervators and ailerons: see talon_surfaces; the pitch command goes to the model's
        # external ruddervator inputs in rad (its elevator-cmd-norm path stops at 15 deg, less
        # than trim needs at 12 m/s), +-30 deg for a command of +-1 (the actuator limit).
        elevator_ext=(("fcs/cmdRudevL_ext_rad", "fcs/cmdRudevR_ext_rad"), 30 * DEG),
        surfaces=talon_surfaces,
        # Its roll and pitch control power per unit command is far above the Rascal's (about
        # 36 and 8 times, per unit inertia): lower roll gains and smaller doublets.
        trim_elevator=-0.27, trim_throttle=0.15, doublet_scale=dict(de=1.0, da=0.4),
        gains=dict(GAINS, roll_kp=0.8, roll_ki=0.05, roll_kd=0.08)),
}


def manoeuvre_events():
    """(t_s, change) list: 30 deg turns both ways, altitude and airspeed steps, doublets."""
    ev = [(15, dict(dpsi=180, phi_max=30)), (40, dict(dpsi=0)),
          (65, dict(dh=30)), (90, dict(dh=0)), (115, dict(dh=-30)), (140, dict(dh=0)),
          (165, dict(va_scale=1.2)), (195, dict(va_scale=0.8)), (225, dict(va_scale=1.0)),
          (300, dict(dpsi=-90)), (325, dict(dpsi=0))]
    doublets = [(245, "de", 0.25), (256, "de", -0.25), (267, "da", 0.3), (278, "da", -0.3),
                (289, "de", 0.2)]
    return ev, doublets


FLIGHTS = {
    # name: kind, duration, steady wind (speed m/s, from-direction deg), turbulence kt at 20 ft,
    # pitot scale, seed offset, loiter bank (deg, + = right)
    "loiter_turb": dict(kind="loiter", dur=DUR, wind=(5.0, 270), turb=20, scale=1.0, k=0, bank=28),
    "manoeuvres": dict(kind="manoeuvres", dur=DUR, wind=(4.5, 200), turb=8, scale=1.0, k=1),
    "calm": dict(kind="sturns", dur=DUR, wind=(4.0, 330), turb=0, scale=1.0, k=2),
    "straight": dict(kind="straight", dur=DUR, wind=(6.0, 45), turb=8, scale=1.0, k=3),
    "pitot_low8": dict(kind="loiter", dur=DUR, wind=(5.5, 120), turb=20, scale=0.92, k=4,
                       bank=-27),
    "pitot_high6": dict(kind="manoeuvres", dur=DUR, wind=(5.0, 160), turb=8, scale=1.06, k=5),
    "heldout_loiter": dict(kind="loiter", dur=DUR, wind=(7.0, 10), turb=18, scale=1.0, k=6,
                           bank=-29),
    "heldout_manoeuvres": dict(kind="manoeuvres", dur=DUR, wind=(6.5, 300), turb=10, scale=1.0,
                               k=7),
    # an identification flight: the manoeuvres in calm air (where a flight-test engineer flies
    # one), the reference of `ground identify` and `ground diagnose --reference-log`
    # (`--set sysid`, written to flights_sysid/: the 16 flights above are issue 13's set)
    "sysid_calm": dict(kind="manoeuvres", dur=DUR, wind=(4.0, 250), turb=0, scale=1.0, k=8,
                       set="sysid"),
    # a hidden mass change: the Rascal's 1.5 lb tank emptied (-10.3 % of the mass), the log's
    # metadata still giving the mass with it full (`truth_mass_kg` has the flown one)
    "light": dict(kind="manoeuvres", dur=DUR, wind=(5.5, 60), turb=8, scale=1.0, k=9,
                  tank_lbs=0.0, airframes=("rascal",), set="sysid"),
}


def wind_ned(speed, from_deg):
    """Velocity of the air mass (NED) for a wind blowing FROM from_deg (meteorological)."""
    to = math.radians(from_deg + 180)
    return np.array([speed * math.cos(to), speed * math.sin(to), 0.0])


class Reference:
    """Targets as a function of time; altitude and airspeed targets are slewed (like a real
    autopilot's reference shaping), heading and bank are not."""

    def __init__(self, flight, psi0, h0, va0, doublet_scale=None):
        self.f, self.psi0, self.h0, self.va0 = flight, psi0, h0, va0
        self.doublet_scale = doublet_scale
        self.h, self.va = h0, va0
        self.events, self.doublets = manoeuvre_events() if flight["kind"] == "manoeuvres" else ([], [])
        self.state = dict(dpsi=0, phi_max=30, dh=0, va_scale=1.0)

    def __call__(self, t, dt):
        f, st = self.f, self.state
        for te, change in self.events:
            if te <= t < te + dt / 2:
                st.update(change)
        h_target = self.h0 + st["dh"]
        self.h += float(np.clip(h_target - self.h, -1.5 * dt, 1.5 * dt))
        va_target = self.va0 * st["va_scale"]
        self.va += float(np.clip(va_target - self.va, -0.4 * dt, 0.4 * dt))
        ref = dict(h=self.h, va=self.va, phi_max=st["phi_max"] * DEG, phi=None,
                   psi=wrap(self.psi0 + st["dpsi"] * DEG))
        if f["kind"] == "loiter" and t > -SETTLE_S / 2:
            ref["phi"] = f["bank"] * DEG
        elif f["kind"] == "sturns":
            ref["psi"] = wrap(self.psi0 + 60 * DEG * math.sin(2 * math.pi * t / 60))
            ref["phi_max"] = 20 * DEG
        for t0, surf, amp in self.doublets:
            if t0 <= t < t0 + 2.0:
                # Per-airframe scale of the doublet amplitudes (dict by surface), if any.
                a = amp if self.doublet_scale is None else amp * self.doublet_scale[surf]
                ref[f"{surf}_extra"] = a if t < t0 + 1.0 else -a
        return ref


def fly(aircraft_dir, af, flight, seed):
    """Flies one flight; returns truth arrays at the IMU rate and sim-rate check numbers."""
    imu_hz = af["imu_hz"]
    sub = SIM_HZ // imu_hz
    dt = 1.0 / imu_hz
    plane = Plane(aircraft_dir, af, SIM_HZ)
    speed, from_deg = flight["wind"]
    steady = wind_ned(speed, from_deg + af["wind_offset"])
    plane.set_wind(steady, flight["turb"], severity=3)
    psi0 = wrap(math.radians(from_deg + af["wind_offset"] + 90))  # start crosswind
    h0 = 120.0
    plane.start(seed, h0, af["cruise"], psi0, af["alpha0"])
    nominal_mass_kg = plane.geometry()["mass_kg"]
    if "tank_lbs" in flight:
        plane.set("propulsion/tank/contents-lbs", flight["tank_lbs"])
    ap = Autopilot(af.get("gains", GAINS), dict(elevator=af.get("trim_elevator", -0.27),
                                                theta=af["alpha0"],
                                                throttle=af.get("trim_throttle", 0.2)))
    ref = Reference(flight, psi0, h0, af["cruise"], af.get("doublet_scale"))
    n_settle, n_log = int(SETTLE_S * imu_hz), int(flight["dur"] * imu_hz)
    rows, check = [], SimRateCheck()
    for k in range(-n_settle, n_log):
        s = plane.truth()
        if k >= 0:
            rows.append(s)
        plane.command(*ap(s, ref(k * dt, dt), dt))
        for _ in range(sub):
            plane.step()
            if k >= 0:
                check.add(plane.truth(), 1.0 / SIM_HZ)
    truth = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    truth["t"] = np.arange(n_log) * dt
    truth["alt"] = truth.pop("alt_agl")
    geom = plane.geometry()
    truth["mass_kg"] = geom["mass_kg"]
    geom["mass_kg"] = nominal_mass_kg  # what the log's metadata says
    return truth, geom, check.result()


class SimRateCheck:
    """At the JSBSim rate: specific force vs. R_b<-n (dv/dt - g) (forward differences; the
    translational rates are integrated with rectangular Euler, so they should agree)."""

    def __init__(self):
        self.prev, self.res = None, []

    def add(self, s, dt):
        if self.prev is not None:
            a_ned = (s["v_ned"] - self.prev["v_ned"]) / dt
            r = rot_body_from_ned(*self.prev["euler"])
            self.res.append(r @ (a_ned - np.array([0, 0, G0])) - self.prev["spec_force"])
        self.prev = s

    def result(self):
        res = np.array(self.res)
        return dict(sf_rms=np.sqrt((res ** 2).mean(axis=0)), sf_mean=res.mean(axis=0))


def metadata(af, name, flight, seed, geom, truth, biases):
    m = dict(vehicle=af["vehicle"])
    m.update({k: f"{v:.6g}" for k, v in geom.items()})
    m["rho_kgm3"] = f"{truth['rho'].mean():.5g}"
    m["alpha_stall_rad"] = f"{af['alpha_stall']}"
    m["source"] = af["source"] + "; autopilot, sensors: tests/testbed/generate.py"
    m["flight"] = name
    m["seed"] = str(seed)
    m["imu_hz"] = str(af["imu_hz"])
    m["sensor_model"] = ("acc %.2g m/s^2, gyro %.2g rad/s white; AHRS Gauss-Markov; GNSS %d Hz;"
                         " pitot %d Hz, dp noise %.2g Pa (tests/testbed/README.md)") % (
        SENSORS["acc_white"], SENSORS["gyro_white"], SENSORS["gnss_hz"], SENSORS["pitot_hz"],
        SENSORS["pitot_dp_white"])
    m["truth_pitot_scale"] = f"{flight['scale']}"
    if "tank_lbs" in flight:
        m["truth_mass_kg"] = f"{truth['mass_kg']:.6g}"
    speed, from_deg = flight["wind"]
    m["truth_wind_steady"] = f"{speed} m/s from {(from_deg + af['wind_offset']) % 360:.0f} deg"
    m["truth_acc_bias_mps2"] = " ".join(f"{b:.4f}" for b in biases["acc_bias"])
    m["truth_gyro_bias_radps"] = " ".join(f"{b:.5f}" for b in biases["gyro_bias"])
    m["turbulence"] = (f"JSBSim MIL-SPEC Dryden (turb-type 3), windspeed_at_20ft_AGL"
                       f" {flight['turb']} kt" if flight["turb"] else "none")
    return m


def triangle_error(truth):
    """Max |JSBSim alpha, beta, Va - rebuilt from v_ground - total wind and attitude|."""
    err = np.zeros(3)
    for v, w, e, al, be, vt in zip(truth["v_ned"], truth["wind"], truth["euler"],
                                   truth["alpha"], truth["beta"], truth["vt"]):
        u = rot_body_from_ned(*e) @ (v - w)
        va = np.linalg.norm(u)
        d = (math.atan2(u[2], u[0]) - al, math.asin(u[1] / va) - be, va - vt)
        err = np.maximum(err, np.abs(d))
    return err


def summary(name, truth, check):
    al, va, phi = truth["alpha"] / DEG, truth["vt"], np.abs(truth["euler"][:, 0]) / DEG
    return (f"{name:28s} {truth['t'][-1] + truth['t'][1]:5.0f} s {len(truth['t']):6d} rows"
            f"  alpha {al.min():5.1f}..{al.max():5.1f} deg  Va {va.min():5.1f}..{va.max():5.1f}"
            f"  |bank|max {phi.max():4.1f} deg  h {truth['alt'].min():5.1f}..{truth['alt'].max():5.1f}"
            f"  sf-check rms " + " ".join(f"{x:.1e}" for x in check["sf_rms"])
            + "  triangle max err " + " ".join(f"{x:.1e}" for x in triangle_error(truth)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--aircraft-dir", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", help="comma-separated flight names (e.g. rascal_calm)")
    ap.add_argument("--set", default="testbed", choices=("testbed", "sysid"),
                    help="testbed: the 16 flights of flights/; sysid: those of flights_sysid/")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    only = set(args.only.split(",")) if args.only else None
    for ac, af in AIRFRAMES.items():
        for fname, flight in FLIGHTS.items():
            name = f"{ac}_{fname}"
            if (only and name not in only) or ac not in flight.get("airframes", (ac,)) \
                    or flight.get("set", "testbed") != args.set:
                continue
            seed = af["seed"] + 17 * flight["k"]
            truth, geom, check = fly(args.aircraft_dir, af, flight, seed)
            cols, biases = measure(truth, af["imu_hz"], flight["scale"], seed + 1)
            meta = metadata(af, name, flight, seed, geom, truth, biases)
            write_csv_gz(os.path.join(args.out, name + ".csv.gz"), meta, cols)
            print(summary(name, truth, check), flush=True)


if __name__ == "__main__":
    main()
