#!/usr/bin/env python3
"""Reference values of the PX4 logs in ../shared/data/logs, decoded by pyulog (PX4's own
reference decoder), for tests/tests/autopilot_logs.rs, which runs it (JSON on stdout).

    python3 -m pip install pyulog==1.3.0 numpy
    python3 tests/reference/autopilot_logs.py

Per log and topic (instance 0): the number of samples, the sum of each field over all
samples and the first 200 samples; and for the CubeOrange log, an independent mapping
(numpy) of every 25th row: IMU time, specific force, rates, Euler angles from the latest
attitude quaternion at or before it, baro height relative to the first sample, and the
fixed-wing control demands (roll, pitch, yaw, throttle; group 1 on a VTOL) at or before it.
"""
import json
import os
import sys

import numpy as np
from pyulog import ULog

HERE = os.path.dirname(os.path.abspath(__file__))
LOGS = os.path.join(HERE, "..", "..", "..", "shared", "data", "logs")
TOPICS = {
    "sensor_combined": ["accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]",
                        "gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"],
    "vehicle_attitude": ["q[0]", "q[1]", "q[2]", "q[3]"],
    "vehicle_gps_position": ["vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "fix_type", "vel_ned_valid"],
    "airspeed": ["true_airspeed_m_s", "air_temperature_celsius"],
    "vehicle_air_data": ["baro_alt_meter", "baro_pressure_pa", "rho"],
    "wind_estimate": ["windspeed_north", "windspeed_east"],
    "actuator_controls_0": ["control[0]", "control[1]", "control[2]", "control[3]"],
    "actuator_controls_1": ["control[0]", "control[1]", "control[2]", "control[3]"],
}
# MAV_TYPE of a VTOL: its fixed-wing control demands are group 1
VTOL_TYPES = range(19, 26)
FIRST = 200


def topic(ulog, name):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d
    return None


def euler(q):
    w, x, y, z = q / np.linalg.norm(q)
    return [float(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))),
            float(np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))),
            float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))]


def mapped_rows(ulog):
    sc, att, air = (topic(ulog, n) for n in ("sensor_combined", "vehicle_attitude", "vehicle_air_data"))
    ta, tb = att.data["timestamp"], air.data["timestamp"]
    q = np.stack([att.data[f"q[{i}]"] for i in range(4)], axis=1).astype(float)
    h = air.data["baro_alt_meter"].astype(float)
    start = max(ta[0], tb[0])
    t = sc.data["timestamp"]
    group = 1 if int(ulog.initial_parameters.get("MAV_TYPE", 1)) in VTOL_TYPES else 0
    ctl = topic(ulog, f"actuator_controls_{group}")
    tc = ctl.data["timestamp"]
    keep = np.nonzero(t >= start)[0]
    t0 = int(t[keep[0]])
    rows = []
    for n, i in enumerate(keep):
        if n % 25:
            continue
        ia = np.searchsorted(ta, t[i], side="right") - 1
        ib = np.searchsorted(tb, t[i], side="right") - 1
        ic = np.searchsorted(tc, t[i], side="right") - 1
        controls = [float(ctl.data[f"control[{k}]"][ic]) for k in range(4)] if ic >= 0 else None
        rows.append({
            "controls": controls,
            "index": int(n),
            "t_s": (int(t[i]) - t0) * 1e-6,
            "acc": [float(sc.data[f"accelerometer_m_s2[{k}]"][i]) for k in range(3)],
            "gyro": [float(sc.data[f"gyro_rad[{k}]"][i]) for k in range(3)],
            "euler": euler(q[ia]),
            "alt_m": float(h[ib] - h[0]),
        })
    return {"rows": int(len(keep)), "t0_us": t0, "every_25th": rows}


def main():
    from importlib.metadata import version
    out = {"pyulog": version("pyulog")}
    for name in ("px4_cubeorange_vtol_ground.ulg", "px4_sample_quad.ulg"):
        ulog = ULog(os.path.join(LOGS, name))
        topics = {}
        for tname, fields in TOPICS.items():
            d = topic(ulog, tname)
            if d is None:
                continue
            present = [f for f in fields if f in d.data]
            topics[tname] = {
                "count": int(len(d.data["timestamp"])),
                "t_us": [int(x) for x in d.data["timestamp"][:FIRST]],
                "sum": {f: float(np.sum(d.data[f].astype(float))) for f in present},
                "first": {f: [float(x) for x in d.data[f][:FIRST]] for f in present},
            }
        entry = {"topics": topics, "dropouts": len(ulog.dropouts)}
        if topic(ulog, "vehicle_air_data") is not None:
            entry["mapped"] = mapped_rows(ulog)
        out[name] = entry
    json.dump(out, sys.stdout, indent=None, separators=(",", ":"))
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
