#!/usr/bin/env python3
"""pymavlink's decoding of a DataFlash log, for tests/tests/autopilot_logs.rs: one JSON
object per message of the types given (all numeric fields, pymavlink's scaling applied;
a parameter's name as `name`).

    python3 -m pip install pymavlink==2.4.50
    python3 tests/reference/dataflash_dump.py LOG.bin IMU ATT GPS ...
"""
import json
import sys

from pymavlink import DFReader


def main(path, types):
    r = DFReader.DFReader_binary(path, zero_time_base=False)
    while True:
        m = r.recv_msg()
        if m is None:
            break
        t = m.get_type()
        if t in types:
            d = {k: v for k, v in m.to_dict().items() if isinstance(v, (int, float))}
            out = {"type": t, "fields": d}
            if t == "PARM":
                out["name"] = m.Name
            print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], set(sys.argv[2:]))
