#!/usr/bin/env python3
"""Checks the test-bed flights as a reader would, and prints the numbers of README.md.

    python3 tests/testbed/validate.py tests/testbed/flights

Round trip (format line, no `aircraft` key, every header name known to
shared/src/flightlog/mod.rs COLUMN_NAMES, t strictly increasing, required and truth cells filled
and finite on every row, GNSS at 5 Hz and pitot at its rate with empty cells in between,
groups filled all or none), wind-triangle consistency of the truth columns, specific force
against finite differences of the true ground velocity, and a flight summary.
"""
import gzip
import math
import os
import re
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REQUIRED = ["t_s", "acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "gyro_x_radps", "gyro_y_radps",
            "gyro_z_radps", "roll_rad", "pitch_rad", "yaw_rad", "alt_m"]
SPARSE = ["gnss_vn_mps", "gnss_ve_mps", "gnss_vd_mps", "pitot_mps"]
DEG = math.pi / 180


def known_columns():
    src = open(os.path.join(HERE, "..", "..", "shared", "src", "flightlog", "mod.rs")).read()
    block = src[src.index("pub const COLUMN_NAMES"):]
    block = block[:block.index("];")]
    return set(re.findall(r'"([a-z0-9_]+)"', block))


def read(path):
    """Returns metadata dict, header list, float array (NaN for empty cells)."""
    with gzip.open(path, "rt") as f:
        lines = f.read().splitlines()
    assert lines[0] == "# format = airdata-flightlog-csv/1", "first line"
    meta, i = {}, 1
    while lines[i].startswith("#"):
        key, _, value = lines[i][1:].partition("=")
        meta[key.strip()] = value.strip()
        i += 1
    header = lines[i].split(",")
    rows = [[float(c) if c else math.nan for c in line.split(",")] for line in lines[i + 1:]]
    assert all(len(r) == len(header) for r in rows), "cell count"
    return meta, header, np.array(rows)


def rot(phi, theta, psi):
    cf, sf, ct, st, cp, sp = (np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                              np.cos(psi), np.sin(psi))
    return np.array([[ct * cp, ct * sp, -st],
                     [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
                     [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct]]).transpose(2, 0, 1)


def round_trip(meta, header, d, known):
    col = {h: d[:, j] for j, h in enumerate(header)}
    assert "aircraft" not in meta, "aircraft key"
    unknown = set(header) - known
    assert not unknown, f"unknown columns {unknown}"
    assert len(set(header)) == len(header), "duplicate column"
    assert np.all(np.diff(col["t_s"]) > 0), "t not increasing"
    every_row = [h for h in header if h not in SPARSE]
    assert np.all(np.isfinite(d[:, [header.index(h) for h in every_row]])), "empty/non-finite"
    imu_hz = round(1 / np.median(np.diff(col["t_s"])))
    gnss = np.isfinite(col["gnss_vn_mps"])
    for h in ("gnss_ve_mps", "gnss_vd_mps"):
        assert np.array_equal(gnss, np.isfinite(col[h])), "partial GNSS group"
    pitot = np.isfinite(col["pitot_mps"])
    gnss_hz = imu_hz / np.median(np.diff(np.flatnonzero(gnss)))
    pitot_hz = imu_hz / np.median(np.diff(np.flatnonzero(pitot)))
    assert len(set(np.diff(np.flatnonzero(gnss)))) == 1, "GNSS not periodic"
    return col, imu_hz, gnss_hz, pitot_hz


def triangle(col):
    """alpha, beta, Va rebuilt from true ground velocity, total wind and attitude."""
    r = rot(col["true_roll_rad"], col["true_pitch_rad"], col["true_yaw_rad"])
    v = np.stack([col["true_vn_mps"] - col["true_wind_n_mps"],
                  col["true_ve_mps"] - col["true_wind_e_mps"],
                  col["true_vd_mps"] - col["true_wind_d_mps"]], axis=1)
    uvw = np.einsum("kij,kj->ki", r, v)
    va = np.linalg.norm(uvw, axis=1)
    alpha = np.arctan2(uvw[:, 2], uvw[:, 0])
    beta = np.arcsin(uvw[:, 1] / va)
    return (np.abs(alpha - col["true_alpha_rad"]).max(), np.abs(beta - col["true_beta_rad"]).max(),
            np.abs(va - col["true_airspeed_mps"]).max(), uvw)


def specific_force(col, meta):
    """acc minus R_b<-n (dv/dt - g), central differences of the true ground velocity: its
    mean should be the accelerometer bias written in the metadata, its spread the noise."""
    t = col["t_s"]
    v = np.stack([col["true_vn_mps"], col["true_ve_mps"], col["true_vd_mps"]], axis=1)
    a = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
    r = rot(col["true_roll_rad"][1:-1], col["true_pitch_rad"][1:-1], col["true_yaw_rad"][1:-1])
    sf = np.einsum("kij,kj->ki", r, a - np.array([0, 0, 9.80665]))
    acc = np.stack([col["acc_x_mps2"], col["acc_y_mps2"], col["acc_z_mps2"]], axis=1)[1:-1]
    res = acc - sf
    bias = np.array([float(x) for x in meta["truth_acc_bias_mps2"].split()])
    return res.mean(axis=0) - bias, res.std(axis=0), acc.mean(axis=0)


def doublet_signs(col, uvw):
    """Sign of the initial rate response to the first elevator and aileron doublet steps
    (B&M: +elevator -> nose down, q < 0; +aileron -> right wing down, p > 0)."""
    out = {}
    t = col["t_s"]
    for surf, rate, t0 in (("elevator_rad", "gyro_y_radps", 245.0), ("aileron_rad", "gyro_x_radps", 267.0)):
        before = (t > t0 - 0.5) & (t < t0)
        after = (t > t0 + 0.1) & (t < t0 + 0.6)
        d_surf = col[surf][after].mean() - col[surf][before].mean()
        d_rate = col[rate][after].mean() - col[rate][before].mean()
        out[surf] = (d_surf, d_rate)
    return out


def main():
    folder = sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "flights")
    known = known_columns()
    total = 0
    print("| flight | s | rows | IMU/GNSS/pitot Hz | alpha deg (min/p1/p99/max) | Va m/s | max abs bank deg "
          "| h m | steady wind | turb rms m/s | pitot/u_r | triangle max err (alpha, beta rad; Va m/s) | acc res mean-bias, std |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".csv.gz"):
            continue
        path = os.path.join(folder, name)
        total += os.path.getsize(path)
        meta, header, d = read(path)
        col, imu_hz, gnss_hz, pitot_hz = round_trip(meta, header, d, known)
        ea, eb, ev, uvw = triangle(col)
        sf_mean, sf_std, acc_mean = specific_force(col, meta)
        al = col["true_alpha_rad"] / DEG
        turb = np.sqrt(np.mean([np.var(col[f"true_wind_{a}_mps"] - col[f"true_wind_steady_{a}_mps"])
                                for a in "ned"]))
        p = np.isfinite(col["pitot_mps"])
        ratio = np.median(col["pitot_mps"][p] / uvw[p, 0])
        ws = np.array([col[f"true_wind_steady_{a}_mps"].mean() for a in "ned"])
        speed, from_deg = meta["truth_wind_steady"].split(" m/s from ")
        want = float(speed) * np.array([-math.cos(math.radians(float(from_deg.split()[0]))),
                                        -math.sin(math.radians(float(from_deg.split()[0]))), 0])
        assert np.abs(ws - want).max() < 1e-3, f"steady wind {ws} != metadata {want}"
        dur = col["t_s"][-1] - col["t_s"][0] + 1 / imu_hz
        print(f"| {name[:-7]} | {dur:.0f} | {len(d)} | {imu_hz:.0f}/{gnss_hz:.0f}/{pitot_hz:.0f} "
              f"| {al.min():.1f}/{np.percentile(al, 1):.1f}/{np.percentile(al, 99):.1f}/{al.max():.1f} "
              f"| {col['true_airspeed_mps'].min():.1f}..{col['true_airspeed_mps'].max():.1f} "
              f"| {np.abs(col['true_roll_rad']).max() / DEG:.1f} "
              f"| {col['true_alt_m'].min():.0f}..{col['true_alt_m'].max():.0f} "
              f"| {meta['truth_wind_steady'].replace(' m/s from ', ' m/s from ')} | {turb:.2f} "
              f"| {ratio:.4f} | {ea:.1e}, {eb:.1e}; {ev:.1e} "
              f"| {' '.join(f'{x:+.3f}' for x in sf_mean)}, {' '.join(f'{x:.3f}' for x in sf_std)} |")
        if "manoeuvres" in name or "pitot_high6" in name:
            for surf, (ds, dr) in doublet_signs(col, uvw).items():
                print(f"|   doublet {surf}: step {ds:+.3f} rad -> rate change {dr:+.3f} rad/s |")
        if "calm" in name:
            print(f"|   calm: mean acc (body) {' '.join(f'{x:+.3f}' for x in acc_mean)} m/s^2 |")
    print(f"total size {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
