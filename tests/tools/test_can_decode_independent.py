#!/usr/bin/python3
"""The DBC is the contract: a CAN log written by hullcap's encoder and log
writer (`hullcap can-demo`) is decoded by someone else's code -- Debian's
python3-can (can.LogReader) and python3-canmatrix with data/can/hullcap.dbc
-- and every physical value must equal the value given to the encoder within
half a quantization step. Classic CAN and the CAN FD layout. Also checks
`hullcap decode` on the same log (CSV), and that malformed logs are refused
with a one-line error naming the line."""
import csv
import math
import os
import shutil
import subprocess
import sys
import warnings

warnings.filterwarnings("ignore")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "support"))
from hullcap_test import BIN, HULLCAP, SRC, TMP, require_modules  # noqa: E402

can, _ = require_modules("can", "canmatrix", package="python3-can / python3-canmatrix")
import canmatrix.formats  # noqa: E402
DBC = os.path.join(SRC, "data", "can", "hullcap.dbc")

failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        if len(failures) < 20:
            print("FAIL:", what)


def load_db():
    dbs = canmatrix.formats.loadp(DBC)
    return dbs[list(dbs.keys())[0]]


def decode_log(db, path):
    """Groups (status dict, {signal: phys}) using only python-can + canmatrix."""
    frames_by_id = {f.arbitration_id.id: f for f in db.frames}
    groups, current, heartbeats, events = [], None, [], []
    for msg in can.LogReader(path):
        if msg.is_error_frame:
            continue
        frame = frames_by_id.get(msg.arbitration_id)
        check(frame is not None, "unknown id 0x%x in log" % msg.arbitration_id)
        if frame is None:
            continue
        check(len(msg.data) == frame.size, "%s: DLC %d, DBC says %d" % (frame.name, len(msg.data), frame.size))
        decoded = frame.decode(bytes(msg.data))
        values = {name: sig.phys_value for name, sig in decoded.items()}
        named = {name: sig.named_value for name, sig in decoded.items()}
        if frame.name == "HullcapStatus":
            current = ({"values": values, "named": named}, {})
            groups.append(current)
        elif frame.name.startswith("HullcapPose"):
            check(current is not None, "pose frame before any status frame")
            if current is not None:
                current[1].update(values)
        elif frame.name == "HullcapHeartbeat":
            heartbeats.append(named)
        elif frame.name == "HullcapEvent":
            events.append(named)
    return groups, heartbeats, events


def run_case(db, fd):
    tag = "fd" if fd else "classic"
    log = os.path.join(TMP, "can_independent_%s.log" % tag)
    truth_path = os.path.join(TMP, "can_independent_%s_truth.csv" % tag)
    cmd = [HULLCAP, "can-demo", "--out", log, "--truth", truth_path, "--frames", "300", "--rate", "25"]
    if fd:
        cmd.append("--fd")
    r = subprocess.run(cmd, capture_output=True, text=True)
    check(r.returncode == 0, "%s: can-demo failed: %s" % (tag, r.stderr.strip()))
    if r.returncode != 0:
        return
    with open(truth_path) as f:
        truth = list(csv.DictReader(f))
    groups, heartbeats, events = decode_log(db, log)
    check(len(groups) == len(truth) == 300, "%s: %d groups decoded, %d in truth" % (tag, len(groups), len(truth)))
    signals = {}
    for fr in db.frames:
        if fr.name.startswith("HullcapPose"):
            for s in fr.signals:
                signals[s.name] = s
    dof_names = [k for k in truth[0].keys() if k not in ("frame_counter", "timestamp_s", "tracking_state")]
    check(len(dof_names) == 32, "%s: truth has %d DOF columns" % (tag, len(dof_names)))
    worst = {}
    compared = 0
    for i, (g, row) in enumerate(zip(groups, truth)):
        status, pose = g
        check(int(status["values"]["frame_counter"]) == int(row["frame_counter"]), "%s group %d: counter" % (tag, i))
        check(abs(float(status["values"]["timestamp"]) - float(row["timestamp_s"])) < 1e-6, "%s group %d: timestamp" % (tag, i))
        check(status["named"]["tracking_state"] == "tracking", "%s group %d: state %r" % (tag, i, status["named"]["tracking_state"]))
        check(int(status["values"]["cameras_ok"]) == 0x1F, "%s group %d: cameras_ok" % (tag, i))
        check(set(pose.keys()) >= set(dof_names), "%s group %d: missing DOF" % (tag, i))
        for name in dof_names:
            if name not in pose:
                continue
            step = float(signals[name].factor)
            err = abs(float(pose[name]) - float(row[name]))
            worst[name] = max(worst.get(name, 0.0), err / step)
            check(err <= step / 2 + 1e-9, "%s group %d %s: decoded %s, given %s (step %s)" % (tag, i, name, pose[name], row[name], step))
            compared += 1
    for name in dof_names:
        unit = signals[name].unit
        check(unit in ("deg", "mm"), "%s: unit %r" % (name, unit))
        check(float(signals[name].factor) == (1.0 if unit == "mm" else 0.01), "%s: factor" % name)
    check(len(heartbeats) >= 12, "%s: %d heartbeats" % (tag, len(heartbeats)))
    check(all(h["node_state"] == "operational" for h in heartbeats), "%s: heartbeat state" % tag)
    check(any(e["event_code"] == "camera_fault" for e in events), "%s: event frame" % tag)
    print("%s: %d groups, %d values compared, worst error %.3f steps (limit 0.5), %d heartbeats, %d events"
          % (tag, len(groups), compared, max(worst.values()) if worst else float("nan"), len(heartbeats), len(events)))

    # hullcap's own decoder agrees with the same truth
    out_csv = os.path.join(TMP, "can_independent_%s_decoded.csv" % tag)
    r = subprocess.run([HULLCAP, "decode", log, "--csv", out_csv, "--quiet"], capture_output=True, text=True)
    check(r.returncode == 0, "%s: hullcap decode failed: %s" % (tag, r.stderr.strip()))
    if r.returncode == 0:
        with open(out_csv) as f:
            ours = list(csv.DictReader(f))
        check(len(ours) == len(truth), "%s: hullcap decode gave %d rows" % (tag, len(ours)))
        for row_o, row_t in zip(ours, truth):
            for name in dof_names:
                col = [c for c in row_o.keys() if c.startswith(name + "_")][0]
                step = 1.0 if col.endswith("_mm") else 0.01
                check(abs(float(row_o[col]) - float(row_t[name])) <= step / 2 + 1e-6, "%s: hullcap decode %s" % (tag, name))


def bvh_export():
    """hullcap decode --bvh: a BVH that an independent reader (assimp) opens."""
    log = os.path.join(TMP, "can_independent_classic.log")
    bvh = os.path.join(TMP, "can_independent_classic.bvh")
    r = subprocess.run([HULLCAP, "decode", log, "--bvh", bvh, "--quiet"], capture_output=True, text=True)
    check(r.returncode == 0, "decode --bvh failed: %s" % r.stderr.strip())
    if r.returncode != 0:
        return
    text = open(bvh).read()
    check(text.startswith("HIERARCHY"), "BVH header")
    check("Frames: 300" in text, "BVH frame count")
    check("Frame Time: 0.04" in text, "BVH frame time from the timestamps")
    assimp = shutil.which("assimp")
    if assimp:
        a = subprocess.run([assimp, "info", bvh], capture_output=True, text=True)
        check(a.returncode == 0 and "Animations:         1" in a.stdout, "assimp cannot read the BVH: %s" % a.stdout[-300:])
        print("decode --bvh: assimp reads it (%s)" % " ".join(l.strip() for l in a.stdout.splitlines() if l.startswith("Nodes")))
    else:
        print("decode --bvh: assimp not installed, structure checked only")


def malformed_logs():
    cases = {
        "bad_id.log": ("(1670000000.000001) can0 1G3#00\n", "line 1"),
        "bad_data.log": ("(1670000000.000001) can0 100#0011223344556677\n(1670000000.000002) can0 101#001\n", "line 2"),
        "binary.log": ("\x00\x01\xff\xfe garbage\n", "line 1"),
        "no_ts.log": ("can0 100#00\n", "line 1"),
    }
    for name, (text, where) in cases.items():
        path = os.path.join(TMP, name)
        with open(path, "w", encoding="latin-1") as f:
            f.write(text)
        r = subprocess.run([HULLCAP, "decode", path], capture_output=True, text=True, errors="replace")
        check(r.returncode == 2, "%s: exit %d (want 2)" % (name, r.returncode))
        lines = [l for l in r.stderr.strip().splitlines() if not l.startswith("decode:")]
        check(len(lines) == 1 and (path + ":" + where) in lines[0], "%s: error %r" % (name, r.stderr.strip()))


def main():
    if not os.path.exists(HULLCAP):
        print("SKIPPED: %s not built" % HULLCAP)
        return 77
    db = load_db()
    names = {f.name for f in db.frames}
    for n in ["HullcapStatus", "HullcapHeartbeat", "HullcapEvent", "HullcapPoseFD"] + ["HullcapPose%d" % i for i in range(1, 9)]:
        check(n in names, "DBC lacks %s" % n)
    fdf = [f for f in db.frames if f.name == "HullcapPoseFD"]
    check(fdf and fdf[0].is_fd, "HullcapPoseFD is not marked as a CAN FD frame in the DBC")
    run_case(db, fd=False)
    run_case(db, fd=True)
    bvh_export()
    malformed_logs()
    if failures:
        print("%d failures" % len(failures))
        return 1
    print("independent decode: all values within half a step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
