#!/usr/bin/python3
"""Host side of the emulated board's CAN tests (issue 7).

Inside the VM, can-utils' `candump -L vcan0` (not the project's code)
recorded what the project's SocketCAN backend sent. Here, on the host, with
code independent of the project's C++ decoder:
  - python3-can's LogReader reads the recording (and, with --emitted, the
    sender's own candump-format log, written by hullcapd just before each
    cycle goes to the socket: see wire_vs_emitted());
  - python3-canmatrix decodes every frame with the project's DBC
    (data/can/hullcap.dbc) into pose groups (status frame + pose frames);
  - with --truth CSV (frame_counter,timestamp_s,tracking_state,<DOF>...: the
    values the sender gave its encoder), every decoded group must match its
    truth row within half a bus quantum (0.005 deg, 0.5 mm);
  - --csv OUT writes the decoded groups (the DOF in DBC physical units).
Prints "CAN-CHECK <name> PASS|FAIL|SKIP <detail>" lines; exit 0 when all
checks passed, 1 otherwise.
"""
import argparse
import csv
import math
import sys

import logging

logging.basicConfig(level=logging.ERROR)  # canmatrix lists the formats it lacks at import
import can
import canmatrix
import canmatrix.formats

NOT_AVAILABLE = -32768
# Marker frames the guest script puts on the wire with cansend around an
# outage (not in the DBC): data 00 just before vcan0 goes down, 01 half a
# second after it is up again.
MARKER_ID = 0x7F0
# A frame logged this close to a marker may have gone either way (the log
# line is written just before the socket send; cansend and `ip link` are
# separate processes, preempted under software emulation).
MARKER_SLACK_S = 0.2


def wire_vs_emitted(wire, emitted, markers, heartbeats_tx_dropped):
    """Compares what was on the wire with what hullcapd says it emitted.

    Returns (ok, detail). The wire must be the emitted log, in order and
    unchanged, minus only frames hullcapd logged while vcan0 was down (between
    an outage's two markers): a frame on the wire that is not in the log, out
    of order or altered, or a frame missing outside an outage, fails. The
    missing send cycles must also be what hullcapd itself counted as dropped
    (tx_dropped_cycles in its heartbeats on the wire, before vs after), less
    at most the cycles the outage cut (partly on the wire: the kernel may
    have accepted the lost rest without an error)."""
    windows, down = [], None
    for t, code in markers:
        if code == 0:
            down = t
        elif code == 1 and down is not None:
            windows.append((down, t))
            down = None
    # In order: the longest common subsequence of the two frame lists
    # (difflib, no junk heuristics); logged frames outside it are missing
    # from the wire, wire frames outside it are unmatched (extra, altered or
    # out of order); a matched pair more than 2 s apart counts as both.
    import difflib
    key = lambda m: (m.arbitration_id, bytes(m.data))
    sm = difflib.SequenceMatcher(None, [key(m) for m in emitted], [key(m) for m in wire], autojunk=False)
    missing, unmatched = [], []
    for op, a1, a2, b1, b2 in sm.get_opcodes():
        if op == "equal":
            for e, w in zip(emitted[a1:a2], wire[b1:b2]):
                if abs(w.timestamp - e.timestamp) >= 2.0:
                    missing.append(e)
                    unmatched.append(w)
        else:
            missing += emitted[a1:a2]
            unmatched += wire[b1:b2]
    extra = len(unmatched)
    t0 = emitted[0].timestamp if emitted else 0.0

    def inside(t):
        return any(a - MARKER_SLACK_S <= t <= b + MARKER_SLACK_S for a, b in windows)
    outside = [m for m in missing if not inside(m.timestamp)]
    # Send cycles: every frame of one cycle carries the same log timestamp.
    missing_stamps = {m.timestamp for m in missing}
    cycles = len(missing_stamps)
    # A cycle cut by the outage: some of its frames on the wire, the rest
    # lost. The kernel can accept the rest without an error while vcan0 goes
    # down (seen once: 0x100 on the wire, 0x101-0x108 written without an
    # error and lost), so hullcapd may count such a cycle as sent.
    missing_ids = {id(m) for m in missing}
    cut = len({m.timestamp for m in emitted if m.timestamp in missing_stamps and id(m) not in missing_ids})
    detail = (f"wire {len(wire)} frames, hullcapd's log {len(emitted)}; {len(missing)} logged frames "
              f"({cycles} send cycles) not on the wire, {len(missing) - len(outside)} of them logged while vcan0 "
              f"was down (" + (", ".join(f"{a - t0:.2f}-{b - t0:.2f} s" for a, b in windows) or "no outage") +
              f" after the first frame), {len(outside)} outside; {extra} wire frames unmatched")
    ok = not outside and extra == 0 and len(emitted) > 0
    if outside:
        detail += "; first missing outside an outage: " + ", ".join(
            f"{m.arbitration_id:03X} at {m.timestamp - t0:.2f} s" for m in outside[:5])
    if extra:
        w = unmatched[0]
        detail += f"; first unmatched wire frame: {w.arbitration_id:03X}#{bytes(w.data).hex().upper()} at {w.timestamp - t0:.2f} s"
    # hullcapd's own count of dropped cycles, as its heartbeats on the wire say.
    if windows and heartbeats_tx_dropped:
        a, b = windows[0][0], windows[-1][1]
        before = [v for t, v in heartbeats_tx_dropped if t < a]
        after = [v for t, v in heartbeats_tx_dropped if t > b]
        if before and after:
            counted = after[0] - before[-1]
            detail += (f"; hullcapd's heartbeats: tx_dropped_cycles {before[-1]} before the outage, {after[0]} after "
                       f"(+{counted}, {cycles} cycles missing" +
                       (f", {cut} of them cut by the outage: partly on the wire" if cut else "") + ")")
            ok = ok and cycles - cut <= counted <= cycles
        else:
            detail += "; no heartbeat on the wire on both sides of the outage: dropped-cycle count NOT-CHECKED"
    return ok, detail


def read_log(path, markers=None):
    """The data frames of a candump log; marker frames (MARKER_ID) go to
    `markers` as (timestamp, first data byte) when a list is given, and are
    left out either way."""
    frames = []
    with can.LogReader(path) as reader:
        for m in reader:
            if m.is_error_frame:
                continue
            if m.arbitration_id == MARKER_ID and not m.is_extended_id:
                if markers is not None:
                    markers.append((m.timestamp, m.data[0] if len(m.data) else -1))
                continue
            frames.append(m)
    return frames


def load_dbc(path):
    return next(iter(canmatrix.formats.loadp(path).values()))


def decode_groups(db, frames, base):
    """[{'t', 'status': {...}, 'dof': {name: value or nan}}], unknown ids, others by name."""
    groups, unknown, others = [], 0, {}
    current = None
    for msg in frames:
        frame = db.frame_by_id(canmatrix.ArbitrationId(msg.arbitration_id, extended=msg.is_extended_id))
        if frame is None:
            unknown += 1
            continue
        decoded = frame.decode(bytes(msg.data))
        if msg.arbitration_id == base:
            current = {"t": msg.timestamp, "status": {n: s.phys_value for n, s in decoded.items()}, "dof": {},
                       "pose_frames": 0}
            groups.append(current)
        elif frame.name.startswith("HullcapPose") and current is not None:
            current["pose_frames"] += 1
            for n, s in decoded.items():
                current["dof"][n] = math.nan if int(s.raw_value) == NOT_AVAILABLE else float(s.phys_value)
        else:
            others.setdefault(frame.name, []).append({n: s.phys_value for n, s in decoded.items()})
    return groups, unknown, others


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", required=True, help="candump -L recording")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--emitted", help="the sender's own candump-format log")
    ap.add_argument("--truth", help="CSV of the values given to the encoder")
    ap.add_argument("--csv", help="write the decoded groups here")
    ap.add_argument("--base", type=lambda s: int(s, 0), default=0x100)
    ap.add_argument("--name", default="can")
    a = ap.parse_args()
    failures = 0

    def report(check, ok, detail):
        nonlocal failures
        print(f"CAN-CHECK {a.name}-{check} {'PASS' if ok else 'FAIL'} {detail}")
        failures += 0 if ok else 1

    markers = []
    wire = read_log(a.log, markers)
    report("read", len(wire) > 0, f"{len(wire)} frames read by python-can" +
           (f" (and {len(markers)} outage markers)" if markers else ""))
    db = load_dbc(a.dbc)
    if a.emitted:
        emitted = read_log(a.emitted)
        hb_frame = db.frame_by_name("HullcapHeartbeat")
        heartbeats = [(m.timestamp, int(hb_frame.decode(bytes(m.data))["tx_dropped_cycles"].raw_value))
                      for m in wire if m.arbitration_id == hb_frame.arbitration_id.id]
        ok, detail = wire_vs_emitted(wire, emitted, markers, heartbeats)
        report("wire-equals-emitted", ok, detail)
    groups, unknown, others = decode_groups(db, wire, a.base)
    complete = sum(1 for g in groups if g["pose_frames"] == 8)
    report("dbc-decode", len(groups) > 0 and unknown == 0,
           f"{len(groups)} pose groups ({complete} with all 8 pose frames) decoded by canmatrix, "
           f"{unknown} frames not in the DBC, other messages: " +
           (", ".join(f"{k} x{len(v)}" for k, v in sorted(others.items())) or "none"))
    dof_names = [s.name for f in db.frames if f.name.startswith("HullcapPose") and not f.name.endswith("FD")
                 for s in sorted(f.signals, key=lambda s: s.start_bit)]
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t", "frame_counter", "timestamp_s", "tracking_state", "fit_quality", "cameras_ok"] + dof_names)
            for g in groups:
                st = g["status"]
                w.writerow([f"{g['t']:.6f}", st.get("frame_counter"), st.get("timestamp"), st.get("tracking_state"),
                            st.get("fit_quality"), st.get("cameras_ok")] + [g["dof"].get(n, "") for n in dof_names])

    if a.truth:
        with open(a.truth) as f:
            rows = list(csv.DictReader(f))
        worst, worst_where, mismatched = 0.0, "", 0
        for i, (g, row) in enumerate(zip(groups, rows)):
            if int(float(g["status"]["frame_counter"])) != int(row["frame_counter"]):
                mismatched += 1
                continue
            for name in dof_names:
                want = float(row[name])
                got = g["dof"].get(name, math.nan)
                unit_mm = name.startswith("root_") and name[-1] in "xyz"
                tol = (0.5 if unit_mm else 0.005) + 1e-6
                if math.isnan(want) or math.isnan(got):
                    ok = math.isnan(want) and math.isnan(got)
                    err = 0.0 if ok else math.inf
                else:
                    err = abs(got - want)
                    ok = err <= tol
                if not ok:
                    mismatched += 1
                if err / tol > worst:
                    worst, worst_where = err / tol, f"group {i} {name}: decoded {got} truth {want}"
        report("truth", len(groups) == len(rows) and mismatched == 0,
               f"{len(groups)} decoded groups vs {len(rows)} truth rows, {mismatched} values off by more "
               f"than half a quantum; worst {worst:.2f} of the tolerance ({worst_where})")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
