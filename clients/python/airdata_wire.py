"""Decoder of airdata's wire encoding, versions 1 to 3 (the Rust side: shared/src/wire.rs).

Standard library only. Every message starts with `version u8, kind u8`; all numbers are
little-endian; sensor values are float32, estimates float64. A message of another version
or kind, a short message or trailing bytes raise WireError.

Raw sensor frame (kind 1), key `airdata/<vehicle>/sensors`, encoding
`application/x-airdata-frame;v=3` (the same layout in versions 1 to 3):

    version u8, kind u8, flags u8 (1 GNSS, 2 pitot, 4 controls), t_s f64,
    acc_body_mps2 f32 x3 (FRD), gyro_body_radps f32 x3, euler_rad f32 x3 (roll, pitch, yaw),
    alt_m f32, [gnss_vel_ned_mps f32 x3], [pitot_mps f32],
    [aileron_rad, elevator_rad, rudder_rad, throttle f32 x4]

Estimate (kind 2), key `airdata/<vehicle>/estimate/<estimator>`, encoding
`application/x-airdata-estimate;v=3`:

    version u8, kind u8, estimator id u8, health u8, flags u8 (1 c_l0, 2 c_lalpha, 4 gamma,
    8 c_ybeta, 16 sources: version 2 on, 32 pitot health: version 3), epoch u32, epoch_start_t_s f64, t_s f64,
    wind_steady_ned_mps (value, sigma) f64 x3, wind_turb_ned_mps (value, sigma) f64 x3,
    airspeed_mps (value, sigma), alpha_rad (value, sigma), alpha_kinematic_rad f64,
    beta_rad (value, sigma), [each coefficient flagged: (value, sigma)],
    rejected counts u32 x4 (non_finite, out_of_range, time_backwards, gated),
    [sources u8 x4 (alpha, beta, airspeed, wind), codes in SOURCES: the recommended
    estimate's source per quantity],
    [pitot health: state u8 (code in PITOT_STATES), reason u8 (0 none, else code - 1 in
    PITOT_REASONS), failed_at_s f64 (NaN: never failed)]

Run as a script on a file of messages, each prefixed by its length (u32 little-endian), it
prints one JSON object per message (this is how the tests compare it with the Rust decoder).
"""
import json
import struct
import sys

WIRE_VERSION = 3
OLDEST_WIRE_VERSION = 1
KIND_FRAME = 1
KIND_ESTIMATE = 2
# position = wire id (shared/src/estimators/mod.rs, ESTIMATOR_NAMES)
ESTIMATOR_NAMES = ["johansen2015", "wenz2016", "wenz2016_lateral", "borup2016",
                   "borup2016_accel", "px4_wind", "recommended"]
HEALTH = ["initializing", "converged", "low_excitation", "coasting", "diverged",
          "input_rejected", "stability_unproven"]
COEFFICIENTS = ["c_l0", "c_lalpha", "gamma", "c_ybeta"]
# position = wire code (shared/src/estimators/recommended/mod.rs, Source::ALL)
SOURCES = ["none", "kinematic", "lift_model", "side_force_model", "pitot_calibrated",
           "pitot", "turbulence_filter", "pitot_gnss_filter", "frozen_wind"]
F_SOURCES = 16
# shared/src/health/monitor.rs, HealthState::ALL and FailReason::ALL
PITOT_STATES = ["learning", "healthy", "suspect", "failed"]
PITOT_REASONS = ["missing", "stuck", "spikes", "collapsed", "gross", "drift", "blocked"]
F_PITOT_HEALTH = 32
KNOWN_FLAGS = {1: 0x0F, 2: 0x1F, 3: 0x3F}


class WireError(ValueError):
    """A message that is not a valid airdata message of a version this decoder reads."""


class _Reader:
    def __init__(self, buf):
        self.buf = memoryview(bytes(buf))
        self.pos = 0

    def take(self, fmt):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.buf):
            raise WireError(f"short message: {len(self.buf)} bytes")
        values = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return values

    def one(self, fmt):
        return self.take(fmt)[0]

    def unc(self):
        value, sigma = self.take("dd")
        return {"value": value, "sigma": sigma}

    def header(self, kind):
        version, found = self.take("BB")
        if not OLDEST_WIRE_VERSION <= version <= WIRE_VERSION:
            raise WireError(f"unknown wire version {version}")
        if found != kind:
            raise WireError(f"message kind {found}, expected {kind}")
        return version

    def finish(self):
        if self.pos != len(self.buf):
            raise WireError(f"{len(self.buf) - self.pos} trailing bytes")


def decode_frame(buf):
    """A raw sensor frame as a dict (SI units, radians; absent samples are None)."""
    r = _Reader(buf)
    r.header(KIND_FRAME)
    flags = r.one("B")
    if flags & ~0x07:
        raise WireError(f"invalid flags {flags}")
    f = {"t_s": r.one("d"), "acc_body_mps2": list(r.take("fff")),
         "gyro_body_radps": list(r.take("fff")), "euler_rad": list(r.take("fff")),
         "alt_m": r.one("f")}
    f["gnss_vel_ned_mps"] = list(r.take("fff")) if flags & 1 else None
    f["pitot_mps"] = r.one("f") if flags & 2 else None
    f["controls"] = None
    if flags & 4:
        a, e, ru, th = r.take("ffff")
        f["controls"] = {"aileron_rad": a, "elevator_rad": e, "rudder_rad": ru, "throttle": th}
    r.finish()
    return f


def decode_estimate(buf):
    """An estimate as a dict, with the estimator's name."""
    r = _Reader(buf)
    version = r.header(KIND_ESTIMATE)
    ident, health, flags = r.take("BBB")
    if ident >= len(ESTIMATOR_NAMES):
        raise WireError(f"unknown estimator id {ident}")
    if health >= len(HEALTH):
        raise WireError(f"invalid health {health}")
    if flags & ~KNOWN_FLAGS[version]:
        raise WireError(f"invalid flags {flags}")
    e = {"estimator": ESTIMATOR_NAMES[ident], "health": HEALTH[health]}
    e["epoch"] = r.one("I")
    e["epoch_start_t_s"], e["t_s"] = r.take("dd")
    e["wind_steady_ned_mps"] = [r.unc() for _ in range(3)]
    e["wind_turb_ned_mps"] = [r.unc() for _ in range(3)]
    e["airspeed_mps"] = r.unc()
    e["alpha_rad"] = r.unc()
    e["alpha_kinematic_rad"] = r.one("d")
    e["beta_rad"] = r.unc()
    e["coefficients"] = {n: (r.unc() if flags & (1 << i) else None)
                         for i, n in enumerate(COEFFICIENTS)}
    e["rejected"] = dict(zip(["non_finite", "out_of_range", "time_backwards", "gated"],
                             r.take("IIII")))
    e["sources"] = None
    if flags & F_SOURCES:
        codes = r.take("BBBB")
        if any(c >= len(SOURCES) for c in codes):
            raise WireError(f"invalid source codes {codes}")
        e["sources"] = dict(zip(["alpha", "beta", "airspeed", "wind"],
                                (SOURCES[c] for c in codes)))
    e["pitot"] = _pitot(r) if flags & F_PITOT_HEALTH else None
    r.finish()
    return e


def _pitot(r):
    state, reason = r.take("BB")
    if state >= len(PITOT_STATES):
        raise WireError(f"invalid pitot state {state}")
    if reason > len(PITOT_REASONS):
        raise WireError(f"invalid pitot reason {reason}")
    (t,) = r.take("d")
    if t != t:
        t = None
    elif t in (float("inf"), float("-inf")):
        raise WireError(f"invalid pitot failed_at_s {t}")
    return {"state": PITOT_STATES[state],
            "reason": PITOT_REASONS[reason - 1] if reason else None, "failed_at_s": t}


def decode(buf):
    """Either kind, told apart by the second byte: ("frame" | "estimate", dict)."""
    if len(buf) >= 2 and buf[1] == KIND_FRAME:
        return "frame", decode_frame(buf)
    return "estimate", decode_estimate(buf)


def jsonable(x):
    """A decoded message for json.dumps: non-finite floats as the strings "nan", "inf",
    "-inf" (JSON has no NaN)."""
    if isinstance(x, float) and x != x:
        return "nan"
    if isinstance(x, float) and x in (float("inf"), float("-inf")):
        return "inf" if x > 0 else "-inf"
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [jsonable(v) for v in x]
    return x


def _main(path):
    data = open(path, "rb").read()
    pos = 0
    while pos + 4 <= len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        msg = data[pos + 4:pos + 4 + n]
        pos += 4 + n
        try:
            kind, value = decode(msg)
            print(json.dumps({"kind": kind, "value": jsonable(value)}))
        except WireError as e:
            print(json.dumps({"kind": "error", "value": str(e)}))


if __name__ == "__main__":
    _main(sys.argv[1])
