#!/usr/bin/env python3
"""Reference implementation of the `wenz2016` EKF in Python/NumPy.

A second, independent implementation of the same filter with the same defaults as
`Wenz2016Config::for_aircraft(info, lateral=False)` (K known from the log's metadata), for
two uses:

- the benchmark compares its speed with the Rust filter on the same log (BENCHMARKS.md);
- a test compares its AoA series with the Rust one (they must agree to 1e-6 rad).

Usage: wenz2016_reference.py FLIGHT.csv [--out SERIES.csv] [--max-rows N]
Prints one JSON line: {"rows": N, "seconds": T, "us_per_step": U}.
"""
import csv
import json
import math
import sys
import time

import numpy as np

G = 9.81
FT_PER_M = 1.0 / 0.3048


def r_ned_from_body(roll, pitch, yaw):
    sp, cp = math.sin(roll), math.cos(roll)
    st, ct = math.sin(pitch), math.cos(pitch)
    ss, cs = math.sin(yaw), math.cos(yaw)
    return np.array([
        [ct * cs, sp * st * cs - cp * ss, cp * st * cs + sp * ss],
        [ct * ss, sp * st * ss + cp * cs, cp * st * ss - sp * cs],
        [-st, sp * ct, cp * ct],
    ])


def mil_f_8785c(alt_m, w6):
    h_ft = min(max(alt_m * FT_PER_M, 10.0), 1000.0)
    f = 0.177 + 0.000823 * h_ft
    l_uv = h_ft / f ** 1.2 / FT_PER_M
    l_w = h_ft / FT_PER_M
    sw = 0.1 * w6
    suv = sw / f ** 0.4
    return np.array([suv, suv, sw]), np.array([l_uv, l_uv, l_w])


class Wenz2016:
    def __init__(self, k, aspect_ratio):
        cla = 2.0 * math.pi * aspect_ratio / (2.0 + math.sqrt(aspect_ratio ** 2 + 4.0))
        self.k = k
        self.x = np.array([0, 0, 0, 0, 0, 0, 0.1, cla, 1.0], dtype=float)
        self.p = np.diag([1e-2, 1e-2, 1e-4, 1e-5, 1e-5, 1e-5, 0.1 ** 2, (0.3 * cla) ** 2, 1e-8])
        self.q = np.array([1e-9, 1e-9, 1e-12, 1.0, 1.0, 1.0, 1e-8, 1e-8, 1e-17])
        self.r = (0.1, 0.6)
        self.dt_ref = 0.01
        self.gate = 6.0
        self.v = None
        self.age = math.inf
        self.initialised = False
        self.since_ub = 0.0
        self.last_t = None
        self.cache = None

    def turbulence(self, alt, w6):
        # same rule as the Rust filter: recompute when altitude moves 0.5 m or wind 1 %
        alt = max(alt, 3.0)
        if self.cache is not None:
            a, w, sig, length = self.cache
            if abs(a - alt) < 0.5 and abs(w - w6) < 0.01 * w6:
                return sig, length
        sig, length = mil_f_8785c(alt, w6)
        length = length * np.array([1.0, 0.5, 0.5])
        self.cache = (alt, w6, sig, length)
        return sig, length

    def velocity(self, dt, r, acc, gnss):
        if self.v is not None:
            self.v = self.v + (r @ acc + np.array([0.0, 0.0, G])) * dt
            self.age += dt
        if gnss is not None:
            since = self.age
            if self.v is not None and since <= 2.0:
                self.v = self.v + (gnss - self.v) * (1.0 - math.exp(-since / 1.0))
            else:
                self.v = gnss.copy()
            self.age = 0.0
        return self.v if self.age <= 2.0 else None

    def model(self, rt, vb):
        vbar = vb - rt @ self.x[0:3]
        vr = vbar - rt @ self.x[3:6]
        return vr, vbar, max(np.linalg.norm(vbar), 1e-6)

    def predict(self, rt, vb, alt, dt):
        w6 = max(math.hypot(self.x[0], self.x[1]), 1.0)
        sigma, length = self.turbulence(alt, w6)
        vr, vbar, vbar_a = self.model(rt, vb)
        dva_dvs = -(vbar @ rt) / vbar_a
        f = np.eye(9)
        xn = self.x.copy()
        a = vbar_a / length
        phi = np.exp(-a * dt)
        for i in range(3):
            xn[3 + i] = phi[i] * self.x[3 + i]
            f[3 + i, 0:3] = dva_dvs * (-dt / length[i] * phi[i] * self.x[3 + i])
            f[3 + i, 3 + i] = phi[i]
        self.p = f @ self.p @ f.T
        qd = self.q * dt
        qd[3:6] = self.q[3:6] * sigma ** 2 * (1.0 - phi * phi)
        self.p[np.diag_indices(9)] += qd
        self.x = xn

    def update(self, h, y, r):
        ph = self.p @ h
        s = h @ ph + r
        if not s > 0:
            return
        if not abs(y) <= self.gate * math.sqrt(s):
            return
        k = ph / s
        self.x = self.x + k * y
        kph = np.outer(k, ph)
        self.p = self.p - kph - kph.T + np.outer(k, k) * s
        self.p = 0.5 * (self.p + self.p.T)

    def h_fz(self, rt, vb):
        vr, vbar, vbar_a = self.model(rt, vb)
        alpha = math.atan2(vr[2], vr[0])
        cl = self.x[6] + self.x[7] * alpha
        va2 = vbar_a * vbar_a
        u, w = vr[0], vr[2]
        uw2 = max(u * u + w * w, 1e-9)
        dalpha_dw = -(np.array([-w / uw2, 0.0, u / uw2]) @ rt)
        dva2_dvs = -2.0 * (vbar @ rt)
        j = np.zeros(9)
        j[0:3] = -(dva2_dvs * cl + dalpha_dw * va2 * self.x[7]) * self.k
        j[3:6] = -(dalpha_dw * va2 * self.x[7]) * self.k
        j[6] = -self.k * va2
        j[7] = -self.k * va2 * alpha
        return -self.k * va2 * cl, j, vbar_a

    def step(self, t, acc, euler, alt, gnss, pitot):
        dt = 0.0 if self.last_t is None else t - self.last_t
        self.last_t = t
        r = r_ned_from_body(*euler)
        rt = r.T
        v = self.velocity(dt, r, acc, gnss)
        self.since_ub += dt
        fz = acc[2]
        if v is not None:
            vb = rt @ v
            if not self.initialised and pitot is not None:
                w0 = v - r @ np.array([self.x[8] * pitot, 0.0, 0.0])
                self.x[0:2] = w0[0:2]
                self.p[0, 0] = 1.0
                self.p[1, 1] = 1.0
                sigma, _ = mil_f_8785c(max(alt, 3.0), max(math.hypot(w0[0], w0[1]), 1.0))
                for i in range(3):
                    self.p[3 + i, 3 + i] = sigma[i] ** 2
                self.initialised = True
            if self.initialised:
                if dt > 0:
                    self.predict(rt, vb, alt, dt)
                dtm = dt if dt > 0 else self.dt_ref
                hz, jz, vbar_a = self.h_fz(rt, vb)
                if vbar_a > 5.0:
                    self.update(jz, fz - hz, self.r[0] * self.dt_ref / dtm)
                if pitot is not None:
                    row = rt[0, :]
                    j = np.zeros(9)
                    j[0:3] = row
                    j[3:6] = row
                    j[8] = pitot
                    hu = (rt @ (self.x[0:3] + self.x[3:6]))[0] + self.x[8] * pitot
                    self.update(j, vb[0] - hu, self.r[1] * self.dt_ref / max(self.since_ub, dtm))
                    self.since_ub = 0.0
        return self.alpha(r, v, fz)

    def alpha(self, r, v, fz):
        if v is None or not self.initialised:
            return float("nan")
        vr = r.T @ (v - self.x[0:3] - self.x[3:6])
        va = max(np.linalg.norm(vr), 1e-3)
        if va > 5.0 and abs(self.x[7]) > 1e-3:
            return (-fz / (self.k * va * va) - self.x[6]) / self.x[7]
        return math.atan2(vr[2], vr[0])


def read(path, max_rows):
    meta = {}
    rows = []
    with open(path) as fh:
        lines = (l for l in fh)
        header = None
        for line in lines:
            if line.startswith("#"):
                k, _, v = line[1:].partition("=")
                meta[k.strip()] = v.strip()
            else:
                header = line.strip().split(",")
                break
        for rec in csv.reader(lines):
            d = dict(zip(header, rec))
            f = lambda k: float(d[k]) if d.get(k, "") != "" else None
            gn = None
            if d.get("gnss_vn_mps", "") != "":
                gn = np.array([f("gnss_vn_mps"), f("gnss_ve_mps"), f("gnss_vd_mps")])
            rows.append((f("t_s"), np.array([f("acc_x_mps2"), f("acc_y_mps2"), f("acc_z_mps2")]),
                         (f("roll_rad"), f("pitch_rad"), f("yaw_rad")), f("alt_m"), gn, f("pitot_mps")))
            if max_rows and len(rows) >= max_rows:
                break
    return meta, rows


def main():
    args = sys.argv[1:]
    path = args[0]
    out = args[args.index("--out") + 1] if "--out" in args else None
    max_rows = int(args[args.index("--max-rows") + 1]) if "--max-rows" in args else 0
    meta, rows = read(path, max_rows)
    rho = float(meta["rho_kgm3"])
    k = rho * float(meta["wing_area_m2"]) / (2.0 * float(meta["mass_kg"]))
    ar = float(meta["wing_span_m"]) ** 2 / float(meta["wing_area_m2"])
    ekf = Wenz2016(k, ar)
    alphas = []
    t0 = time.perf_counter()
    for row in rows:
        alphas.append(ekf.step(*row))
    seconds = time.perf_counter() - t0
    if out:
        with open(out, "w") as fh:
            fh.write("t_s,alpha_rad\n")
            for row, a in zip(rows, alphas):
                fh.write(f"{float(row[0])!r},{float(a)!r}\n")
    print(json.dumps({"rows": len(rows), "seconds": seconds, "us_per_step": seconds / len(rows) * 1e6}))


if __name__ == "__main__":
    main()
