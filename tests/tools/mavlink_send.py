#!/usr/bin/env python3
"""Sends a CSV v1 flight log as a MAVLink 2 autopilot would, with pymavlink (an encoder
independent of the Rust `mavlink` crate), for tests/tests/mavlink.rs.

    python3 tests/tools/mavlink_send.py LOG.csv --port 14550 [--speed 10] \
        [--gap-at-s 60 --gap-s 5]

Per row, in MAVLink's units: ATTITUDE (rad), GLOBAL_POSITION_INT (relative altitude mm,
the latest GNSS velocity cm/s), GPS_RAW_INT when the row has a GNSS sample (3-D fix, ground
speed cm/s, course cdeg), SCALED_PRESSURE when it has a pitot sample (the differential
pressure 0.5 rho V^2 at 1000 hPa and 15 degC), then HIGHRES_IMU (time_usec = 1 s + t).
A heartbeat every second; rows at their own time divided by --speed. --gap-at-s/--gap-s: the
sender goes silent for that many seconds of wall time at that flight time, and the rows of
the flight time that passes meanwhile are never sent (a link loss). Prints one JSON line at
the end: rows sent, rows lost, SET_MESSAGE_INTERVAL requests received.
"""
import argparse
import csv
import json
import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink import mavutil

P_PA = 100000.0
T_K = 288.15


def rows(path):
    with open(path, newline="") as f:
        lines = (l for l in f if not l.startswith("#"))
        for r in csv.DictReader(lines):
            yield {k: (float(v) if v != "" else None) for k, v in r.items()}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("log")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--speed", type=float, default=10.0)
    p.add_argument("--gap-at-s", type=float, default=None)
    p.add_argument("--gap-s", type=float, default=5.0)
    a = p.parse_args()
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{a.port}", source_system=1,
                                      source_component=1, dialect="ardupilotmega")
    m = conn.mav
    requests = []

    def poll():
        while True:
            msg = conn.recv_match(type="COMMAND_LONG", blocking=False)
            if msg is None:
                return
            if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                requests.append([int(msg.param1), msg.param2])

    def heartbeat():
        m.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)

    heartbeat()
    time.sleep(0.3)
    start = time.monotonic()
    t_first = None
    sent = lost = 0
    vel = [0.0, 0.0, 0.0]
    last_hb = 0.0
    gap_done = a.gap_at_s is None
    skip_until = None
    rho = P_PA / (287.053 * T_K)
    for r in rows(a.log):
        t = r["t_s"]
        t_first = t if t_first is None else t_first
        if not gap_done and t >= a.gap_at_s:
            gap_done = True
            time.sleep(a.gap_s)
            skip_until = t + a.gap_s * a.speed
        if skip_until is not None and t < skip_until:
            lost += 1
            continue
        # (the flight time of the silence passed meanwhile: its rows are lost, not late)
        due = start + (t - t_first) / a.speed
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic()
        if now - last_hb >= 1.0:
            heartbeat()
            last_hb = now
        poll()
        us = 1_000_000 + round(t * 1e6)
        m.attitude_send(int(t * 1000) & 0xFFFFFFFF, r["roll_rad"], r["pitch_rad"], r["yaw_rad"], 0, 0, 0)
        if r.get("gnss_vn_mps") is not None:
            vel = [r["gnss_vn_mps"], r["gnss_ve_mps"], r["gnss_vd_mps"]]
        m.global_position_int_send(int(t * 1000), 0, 0, 0, round(r["alt_m"] * 1000),
                                   round(vel[0] * 100), round(vel[1] * 100), round(vel[2] * 100), 65535)
        if r.get("gnss_vn_mps") is not None:
            speed = math.hypot(vel[0], vel[1])
            cog = math.degrees(math.atan2(vel[1], vel[0])) % 360.0
            m.gps_raw_int_send(us, mav.GPS_FIX_TYPE_3D_FIX, 0, 0, 0, 65535, 65535,
                               round(speed * 100), round(cog * 100) % 36000, 12)
        if r.get("pitot_mps") is not None:
            v = r["pitot_mps"]
            m.scaled_pressure_send(int(t * 1000), P_PA / 100.0, 0.5 * rho * v * v / 100.0,
                                   round((T_K - 273.15) * 100))
        m.highres_imu_send(us, r["acc_x_mps2"], r["acc_y_mps2"], r["acc_z_mps2"],
                           r["gyro_x_radps"], r["gyro_y_radps"], r["gyro_z_radps"],
                           0, 0, 0, 0, 0, 0, 0, 0x3F)
        sent += 1
    time.sleep(0.5)
    poll()
    print(json.dumps({"sent": sent, "lost": lost, "requests": requests}), flush=True)


if __name__ == "__main__":
    main()
