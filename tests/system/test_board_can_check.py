#!/usr/bin/python3
"""The emulated board's CAN comparison (board/qemu/check_can_log.py
wire_vs_emitted) on made-up recordings: it must pass the expected losses
(frames hullcapd logged while vcan0 was down, as many cycles as its
heartbeats count, or one fewer per cycle the outage cut) and catch real mismatches (a frame missing outside the
outage, an extra or altered frame on the wire, a dropped-cycle count that
disagrees). Runs in well under a second; no VM needed."""
import os
import sys
import tempfile

src = os.environ.get("HULLCAP_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(src, "board", "qemu"))
try:
    import check_can_log as c  # needs python3-can and python3-canmatrix (Debian's /usr/bin/python3)
except ImportError as e:
    print(f"SKIPPED: {e}")
    sys.exit(77)

DBC = os.path.join(src, "data", "can", "hullcap.dbc")


def heartbeat(dropped):
    # HullcapHeartbeat 0x10A: node_state, tracking_state, tx_dropped_cycles (16 bit LE), uptime ...
    return f"10A#0403{dropped & 0xff:02X}{dropped >> 8:02X}10000000"


def cycles(t0, n):
    """n send cycles, 0.5 s apart: a pose group (status + 8 pose frames, one timestamp) then a heartbeat."""
    out = []
    for i in range(n):
        t = t0 + i * 0.5
        out.append([(t, f"100#{i:02X}AA000000030000")] + [(t, f"{0x101 + k:03X}#00800080008000{i:02X}") for k in range(8)])
    return out


def write(path, frames):
    with open(path, "w") as f:
        for t, fr in sorted(frames, key=lambda x: x[0]):
            f.write(f"({t:.6f}) vcan0 {fr}\n")


def run(wire, emitted):
    with tempfile.TemporaryDirectory() as d:
        write(f"{d}/wire.log", wire)
        write(f"{d}/emitted.log", emitted)
        markers = []
        w = c.read_log(f"{d}/wire.log", markers)
        e = c.read_log(f"{d}/emitted.log")
        db = c.load_dbc(DBC)
        hb = db.frame_by_name("HullcapHeartbeat")
        beats = [(m.timestamp, int(hb.decode(bytes(m.data))["tx_dropped_cycles"].raw_value))
                 for m in w if m.arbitration_id == hb.arbitration_id.id]
        return c.wire_vs_emitted(w, e, markers, beats)


def main():
    base = 1000.0
    groups = cycles(base, 20)  # 20 pose groups, base .. base + 9.5 s
    down_groups = set(range(8, 12))  # logged at base + 4.0 .. 5.5 s: vcan0 down

    def build(missing_groups, dropped_after, extra=None, alter=None, with_markers=True, cut=None):
        emitted, wire = [], []
        for i, g in enumerate(groups):
            emitted += g
            if i not in missing_groups:
                wire += g
            elif i == cut:
                wire += g[:1]  # the cycle's first frame went out, the rest was lost
        # heartbeats: one before the outage (0 dropped), one after (dropped_after)
        emitted += [(base + 3.9, heartbeat(0)), (base + 6.2, heartbeat(dropped_after))]
        wire += [(base + 3.9, heartbeat(0)), (base + 6.2, heartbeat(dropped_after))]
        if with_markers:
            wire += [(base + 3.95, "7F0#00"), (base + 5.9, "7F0#01")]
        if extra:
            wire.append(extra)
        if alter is not None:
            t, fr = wire[alter]
            wire[alter] = (t, fr[:-2] + "FF")
        return wire, emitted

    failures = 0

    def expect(name, want, wire_emitted):
        nonlocal failures
        ok, detail = run(*wire_emitted)
        good = ok == want
        failures += 0 if good else 1
        print(f"{'ok  ' if good else 'BAD '} {name}: check says {'PASS' if ok else 'FAIL'} ({detail})")

    expect("identical", True, build(set(), 0))
    expect("lost while down, counted", True, build(down_groups, len(down_groups)))
    expect("lost while down, miscounted", False, build(down_groups, len(down_groups) - 1))
    expect("a cycle cut by the outage, not counted by hullcapd", True, build(down_groups, len(down_groups) - 1, cut=8))
    expect("a cycle cut by the outage, counted", True, build(down_groups, len(down_groups), cut=8))
    expect("a cut cycle, and one more cycle not counted", False, build(down_groups, len(down_groups) - 2, cut=8))
    expect("lost while down, no markers", False, build(down_groups, len(down_groups), with_markers=False))
    expect("lost after the outage", False, build(down_groups | {15}, len(down_groups) + 1))
    expect("extra frame on the wire", False, build(set(), 0, extra=(base + 7.01, "123#00")))
    expect("altered frame on the wire", False, build(set(), 0, alter=30))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
