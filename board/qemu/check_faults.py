#!/usr/bin/python3
"""Host side of the emulated board's fault test (issue 7, test 4).

While hullcapd ran on vivid's loop inside the VM, the guest script took
vcan0 down and up, stopped camera 1's stream (vivid drops every buffer) and
resumed it, and removed camera 2's device (vivid's disconnect control); the
times are in faults.events (guest CLOCK_MONOTONIC seconds, the clock of the
capture timestamps in hullcapd's status frames). can-utils' candump (-D:
it keeps recording across the interface going down) recorded the bus; the
recording is decoded here with the DBC by python-can + canmatrix.

Checks (each a "FAULT-CHECK" line):
  can-recovered     status frames again after vcan0 came back up
  stream-degraded   camera 1 missing from cameras_ok (and the state
                    degraded) while its stream was stopped
  stream-recovered  camera 1 back in cameras_ok after its stream resumed
  device-degraded   camera 2 missing after its device was removed
  device-recovered  camera 2 back once vivid re-registered the node
  log               hullcapd's log names the faults
Exit 0 when all passed.
"""
import argparse
import logging
import re
import sys

logging.basicConfig(level=logging.ERROR)
sys.path.insert(0, __file__.rsplit("/", 1)[0])
import check_can_log  # noqa: E402

DEGRADED = 4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, help="the VM's share/out folder")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--name", default="faults")
    a = ap.parse_args()
    ev = {}
    with open(f"{a.out}/{a.name}.events") as f:
        for line in f:
            m = re.match(r"fault: (.*) at ([0-9.]+)", line.strip())
            if m:
                ev[m.group(1)] = float(m.group(2))
    db = check_can_log.load_dbc(a.dbc)
    frames = check_can_log.read_log(f"{a.out}/{a.name}.candump.log")
    groups, _, others = check_can_log.decode_groups(db, frames, 0x100)
    status = [(float(g["status"]["timestamp"]), int(float(g["status"]["tracking_state"])),
               int(float(g["status"]["cameras_ok"]))) for g in groups]
    events = others.get("HullcapEvent", [])
    failures = 0

    def report(name, ok, detail):
        nonlocal failures
        print(f"FAULT-CHECK {name} {'PASS' if ok else 'FAIL'} {detail}")
        failures += 0 if ok else 1

    def window(t0, t1):
        return [s for s in status if t0 <= s[0] < t1]

    needed = ["vcan0 down", "vcan0 up", "video1 stream stopped", "video1 stream resumed", "video2 disconnected"]
    missing = [k for k in needed if k not in ev]
    if missing:
        report("timeline", False, f"fault times missing from {a.name}.events: {missing}")
        return 1
    print(f"FAULT-CHECK timeline INFO {len(status)} status frames; faults at " +
          ", ".join(f"{k} {v:.1f} s" for k, v in ev.items() if k in needed) +
          f"; event frames: {len(events)} (" +
          ", ".join(sorted({str(e.get('event_code')) for e in events})) + ")")
    during_down = window(ev["vcan0 down"] + 0.2, ev["vcan0 up"])
    after_up = window(ev["vcan0 up"], ev["video1 stream stopped"])
    report("can-recovered", len(after_up) > 0,
           f"{len(during_down)} status frames on the wire while vcan0 was down, {len(after_up)} after it came back")

    def missing_cam(rows, cam):
        return [s for s in rows if not (s[2] >> cam) & 1]

    stop = window(ev["video1 stream stopped"], ev["video1 stream resumed"] + 0.5)
    stop_missing = missing_cam(stop, 1)
    report("stream-degraded", len(stop_missing) > 0 and any(s[1] == DEGRADED for s in stop_missing),
           f"{len(stop_missing)} of {len(stop)} status frames during the stop without camera 1, states "
           f"{sorted({s[1] for s in stop})}")
    resumed = window(ev["video1 stream resumed"] + 0.5, ev["video2 disconnected"])
    back = [s for s in resumed if (s[2] >> 1) & 1]
    report("stream-recovered", len(back) > 0,
           f"{len(back)} of {len(resumed)} status frames after the resume with camera 1 back")
    disc = window(ev["video2 disconnected"], 1e9)
    disc_missing = missing_cam(disc, 2)
    report("device-degraded", len(disc_missing) > 0,
           f"{len(disc_missing)} of {len(disc)} status frames after the removal without camera 2")
    later = [s for s in disc if s[0] > (disc_missing[0][0] if disc_missing else 1e9) and (s[2] >> 2) & 1]
    report("device-recovered", len(later) > 0,
           f"{len(later)} status frames with camera 2 back after its removal")
    log = open(f"{a.out}/{a.name}.hullcapd.log", errors="replace").read()
    words = {w: len(re.findall(w, log, re.I)) for w in ("degraded", "lost", "reconnect", "down", "restored|recovered")}
    report("log", words["degraded"] > 0 and (words["lost"] + words["reconnect"]) > 0,
           "hullcapd log lines: " + ", ".join(f"{k} x{v}" for k, v in words.items()))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
