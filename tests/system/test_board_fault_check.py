#!/usr/bin/python3
"""The emulated board's fault checks (board/qemu/check_faults.py) on
made-up recordings: status frames as candump writes them, the fault times,
a hullcapd log. The states a camera fault may show on CAN while a camera is
missing (DEGRADED, or INITIALIZING on the set where a person search ended
with a pose) must pass; TRACKING or a search without a pose must fail; a
removal whose window shows camera 2 in every frame (the node back before
the next processed set), or lacks it only after hullcapd logged it back
(incomplete sets), is NOT-CHECKED. Runs in well under a second; no VM
needed."""
import os
import subprocess
import sys
import tempfile

src = os.environ.get("HULLCAP_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
checker = os.path.join(src, "board", "qemu", "check_faults.py")
DBC = os.path.join(src, "data", "can", "hullcap.dbc")
try:
    import can  # noqa: F401  (python3-can, python3-canmatrix: Debian's /usr/bin/python3)
    import canmatrix  # noqa: F401
except ImportError as e:
    print(f"SKIPPED: {e}")
    sys.exit(77)

TRACKING, INITIALIZING, DEGRADED = 3, 2, 4
ALL = 0b11111
EVENTS = {"start": 8.0, "vcan0 down": 10.0, "vcan0 up": 13.0, "video1 stream stopped": 20.0,
          "video1 stream resumed": 25.0, "video2 disconnected": 30.0, "end": 40.0}


def status_frame(i, t, state, quality_pct, cameras):
    """HullcapStatus 0x100: counter, timestamp (0.1 ms, 32 bit LE), state, quality (0.5 %), cameras_ok."""
    stamp = int(round(t * 10000))
    data = bytes([i & 0xFF]) + stamp.to_bytes(4, "little") + bytes([state, int(quality_pct * 2), cameras])
    return f"100#{data.hex().upper()}"


def base_status():
    """Every 0.6 s, tracking with all cameras; camera 1 missing (DEGRADED)
    during its stop; camera 2 missing (DEGRADED) 0.9-1.2 s after its removal."""
    rows, t = [], 5.0
    while t < 40.0:
        cams, state = ALL, TRACKING
        if 21.0 <= t < 25.0:
            cams, state = ALL & ~0b10, DEGRADED
        rows.append((t, state, 100.0, cams))
        t = round(t + 0.6, 3)
    return rows


def replace(rows, lo, hi, new):
    return sorted([r for r in rows if not lo <= r[0] < hi] + new)


def run(rows):
    with tempfile.TemporaryDirectory() as d:
        with open(f"{d}/box.events", "w") as f:
            f.write("box: hullcapd start at 10.00\n")  # the log's times below count from here
            for k, v in EVENTS.items():
                f.write(f"fault: {k} at {v:.2f}\n")
        with open(f"{d}/box.candump.log", "w") as f:
            for i, (t, state, q, cams) in enumerate(rows):
                f.write(f"({1000.0 + t:.6f}) vcan0 {status_frame(i, t, state, q, cams)}\n")
        with open(f"{d}/box.hullcapd.log", "w") as f:
            f.write("[  10.000000] Camera W: v4l2:/dev/video1: streaming but no frames for 1002 ms (stalled); carving with the others\n"
                    "[  15.000000] Camera I: v4l2:/dev/video1: frames again after a stall\n"
                    "[  20.050000] Camera W: v4l2:/dev/video2: lost (device lost: No such device); carving with the others\n"
                    "[  21.300000] Camera I: v4l2:/dev/video2: streaming again\n")
        out = subprocess.run([sys.executable, checker, "--out", d, "--dbc", DBC, "--name", "box"],
                             capture_output=True, text=True)
        verdicts = {}
        for line in out.stdout.splitlines():
            parts = line.split(" ", 3)
            if len(parts) >= 3 and parts[0] == "FAULT-CHECK":
                verdicts[parts[1]] = (parts[2], parts[3] if len(parts) > 3 else "")
        if not verdicts:
            print(out.stdout, out.stderr)
        return verdicts


def main():
    failures = 0

    def expect(name, check, want, rows):
        nonlocal failures
        got, detail = run(rows).get(check, ("missing", ""))
        good = got == want
        failures += 0 if good else 1
        print(f"{'ok  ' if good else 'BAD '} {name}: {check} {got} (want {want}; {detail})")

    rows = base_status()
    removal = [(30.3, TRACKING, 100.0, ALL), (30.9, DEGRADED, 100.0, ALL & ~0b100)]
    with_removal = replace(rows, 30.1, 31.5, removal)
    expect("degraded through the stop", "stream-degraded", "PASS", with_removal)
    one = lambda state, q: replace(with_removal, 21.5, 25.0, [(23.0, state, q, ALL & ~0b10)])
    expect("the stop's only frame: a search ended there (initializing with a pose)", "stream-degraded", "PASS",
           one(INITIALIZING, 64.0))
    expect("the stop's only frame: searching, no pose", "stream-degraded", "FAIL", one(INITIALIZING, 0.0))
    expect("the stop's only frame: tracking without camera 1", "stream-degraded", "FAIL", one(TRACKING, 100.0))
    expect("camera 2 in the first frame after the removal, missing and degraded in the next", "device-degraded",
           "PASS", with_removal)
    expect("camera 2 back before the next processed set", "device-degraded", "NOT-CHECKED",
           replace(rows, 30.1, 31.5, [(31.4, INITIALIZING, 0.0, ALL)]))
    expect("camera 2 missing, state tracking", "device-degraded", "FAIL",
           replace(rows, 30.1, 31.5, [(30.9, TRACKING, 100.0, ALL & ~0b100)]))
    expect("no frame after the removal", "device-degraded", "NOT-CHECKED", replace(rows, 30.1, 31.5, []))
    expect("camera 2 missing, state tracking, after hullcapd logged it back (an incomplete set)", "device-degraded",
           "NOT-CHECKED", replace(rows, 30.1, 31.5, [(31.4, TRACKING, 100.0, ALL & ~0b100 & ~0b10000)]))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
