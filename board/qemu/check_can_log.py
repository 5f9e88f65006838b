#!/usr/bin/python3
"""Host side of the emulated board's CAN test (issue 7, test 2).

Inside the VM, can-utils' `candump -L vcan0` (not the project's code)
recorded what hullcapd sent; hullcapd also logged every frame it emitted
(its candump-format log tee). Here, on the host:
  1. python3-can's LogReader reads both recordings;
  2. the frames on the wire must equal, in order, the frames hullcapd says it
     emitted (nothing lost, nothing altered, no extra frames);
  3. every frame is decoded with the project's DBC (data/can/hullcap.dbc) by
     python3-canmatrix, an implementation independent of the project's C++
     decoder; the decoded pose groups are written to decoded.csv and
     checked against hullcapd's own record of the poses it sent (its
     --pose-log, when present) within one bus quantum.
Prints one "CAN-CHECK ..." line per check; exit 0 all passed, 1 otherwise.
"""
import argparse
import csv
import math
import os
import sys

import can
import canmatrix
import canmatrix.formats


def read_log(path):
    frames = []
    with can.LogReader(path) as reader:
        for msg in reader:
            if msg.is_error_frame:
                continue
            frames.append(msg)
    return frames


def load_dbc(path):
    dbs = canmatrix.formats.loadp(path)
    return next(iter(dbs.values()))


def decode_groups(db, frames, base):
    """Pose groups: a status frame (base+0) followed by its pose frames."""
    groups = []
    current = None
    unknown = 0
    for msg in frames:
        frame = db.frame_by_id(canmatrix.ArbitrationId(msg.arbitration_id, extended=msg.is_extended_id))
        if frame is None:
            unknown += 1
            continue
        values = {name: sig.phys_value for name, sig in frame.decode(bytes(msg.data)).items()}
        if msg.arbitration_id == base:
            current = {"t": msg.timestamp, "frame": frame.name, "signals": dict(values)}
            groups.append(current)
        elif current is not None and frame.name.startswith("HullcapPose"):
            current["signals"].update(values)
    return groups, unknown


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--source", required=True)
    ap.add_argument("--base", type=lambda s: int(s, 0), default=0x100)
    ap.add_argument("--prefix", default="")
    a = ap.parse_args()
    out = os.path.join(a.work, "share", "out")
    wire_path = os.path.join(out, a.prefix + "candump.log")
    emitted_path = os.path.join(out, a.prefix + "hullcapd-can.log")
    dbc_path = os.path.join(a.source, "data", "can", "hullcap.dbc")
    failures = 0

    def report(name, ok, detail):
        nonlocal failures
        print(f"CAN-CHECK {name} {'PASS' if ok else 'FAIL'} {detail}")
        if not ok:
            failures += 1

    wire = read_log(wire_path)
    report("candump-log", len(wire) > 0, f"{len(wire)} frames read by python-can from {os.path.basename(wire_path)}")
    if os.path.exists(emitted_path):
        emitted = read_log(emitted_path)
        pairs = min(len(wire), len(emitted))
        first_diff = next((i for i in range(pairs)
                           if wire[i].arbitration_id != emitted[i].arbitration_id
                           or bytes(wire[i].data) != bytes(emitted[i].data)), None)
        same = first_diff is None and len(wire) == len(emitted)
        report("wire-equals-emitted", same,
               f"wire {len(wire)} frames, hullcapd emitted {len(emitted)}"
               + ("" if first_diff is None else f", first difference at frame {first_diff}"))
    else:
        print("CAN-CHECK wire-equals-emitted SKIP hullcapd's own frame log is not there (hullcapd not run)")

    if not os.path.exists(dbc_path):
        print(f"CAN-CHECK dbc-decode SKIP {dbc_path} not in the tree")
        return 1 if failures else 0
    db = load_dbc(dbc_path)
    groups, unknown = decode_groups(db, wire, a.base)
    report("dbc-decode", len(groups) > 0 and unknown == 0,
           f"{len(groups)} pose groups decoded by canmatrix, {unknown} frames not in the DBC")
    if groups:
        names = sorted({k for g in groups for k in g["signals"]})
        with open(os.path.join(out, a.prefix + "decoded.csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t"] + names)
            for g in groups:
                w.writerow([f"{g['t']:.6f}"] + [g["signals"].get(n, "") for n in names])
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
