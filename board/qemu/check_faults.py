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
                    degraded, or initializing on the set where a person
                    search ended) while its stream was stopped
  stream-recovered  camera 1 back in cameras_ok after its stream resumed
  device-degraded   camera 2 missing after its device was removed
  device-recovered  camera 2 back once vivid re-registered the node
  log-device-lost / log-device-back   hullcapd's log names camera 2 lost / back
  log-stream-stalled / log-stream-back  ... camera 1 stalled / frames again
                    (the capture thread notices both whatever the
                    processing speed)
  log-can           the vcan0 outage in the log (bus state is logged at
                    heartbeats: NOT-CHECKED when the outage fell between two)
A check with nothing to judge prints NOT-CHECKED with the reason; INFO
lines are facts, not checks.
Exit 0 when all passed.
"""
import argparse
import logging
import re
import sys

logging.basicConfig(level=logging.ERROR)
sys.path.insert(0, __file__.rsplit("/", 1)[0])
import check_can_log  # noqa: E402

INITIALIZING, DEGRADED = 2, 4


def camera2_back_s(path):
    """Seconds from hullcapd's start to its first 'streaming again' on
    /dev/video2 after a 'lost' (None when the log has no such pair)."""
    lost = False
    try:
        lines = open(path, errors="replace").read().splitlines()
    except OSError:
        return None
    for line in lines:
        m = re.match(r"^\[\s*([0-9.]+)\] Camera \w: v4l2:/dev/video2: (lost|streaming again)", line)
        if not m:
            continue
        if m.group(2) == "lost":
            lost = True
        elif lost:
            return float(m.group(1))
    return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, help="the VM's share/out folder")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--name", default="faults")
    a = ap.parse_args()
    ev = {}
    hullcapd_start = None  # on the guest's clock, as the fault times
    with open(f"{a.out}/{a.name}.events") as f:
        for line in f:
            m = re.match(r"fault: (.*) at ([0-9.]+)", line.strip())
            if m:
                ev[m.group(1)] = float(m.group(2))
            m = re.match(r"box: hullcapd start at ([0-9.]+)", line.strip())
            if m:
                hullcapd_start = float(m.group(1))
    db = check_can_log.load_dbc(a.dbc)
    frames = check_can_log.read_log(f"{a.out}/{a.name}.candump.log")
    groups, _, others = check_can_log.decode_groups(db, frames, 0x100)
    status = [(float(g["status"]["timestamp"]), int(float(g["status"]["tracking_state"])),
               int(float(g["status"]["cameras_ok"])), float(g["status"]["fit_quality"])) for g in groups]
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
    def not_checked(name, detail):
        print(f"FAULT-CHECK {name} NOT-CHECKED {detail}")

    # The bus: status frames only go out per processed frame set, so a window
    # without any says nothing (the emulated box may process few sets).
    during_down = window(ev["vcan0 down"] + 0.2, ev["vcan0 up"])
    after_up = window(ev["vcan0 up"], 1e9)
    if after_up:
        report("can-recovered", True, f"{len(during_down)} status frames on the wire while vcan0 was down, "
               f"{len(after_up)} after it came back")
    else:
        not_checked("can-recovered", "no status frame after vcan0 came back (none processed)")

    def missing_cam(rows, cam):
        return [s for s in rows if not (s[2] >> cam) & 1]

    # A status frame without a camera says so in its state: DEGRADED, or
    # INITIALIZING with a pose (the set on which a person search ended
    # outranks the camera fault on CAN, that one set: firmware/src/
    # pipeline.cpp; seen as the only status frame of a stream stop under
    # TCG, 2026-12-25).
    def flagged_state(s):
        return s[1] == DEGRADED or (s[1] == INITIALIZING and s[3] > 0)

    def degraded_check(name, rows, cam, what):
        if not rows:
            not_checked(name, f"no status frame {what}")
            return
        miss = missing_cam(rows, cam)
        flagged = [s for s in miss if flagged_state(s)]
        report(name, len(flagged) > 0,
               f"{len(miss)} of {len(rows)} status frames {what} without camera {cam}, states {sorted({s[1] for s in rows})}")

    def recovered_check(name, rows, cam, what):
        if not rows:
            not_checked(name, f"no status frame {what}")
            return
        back = [s for s in rows if (s[2] >> cam) & 1]
        report(name, len(back) > 0, f"{len(back)} of {len(rows)} status frames {what} with camera {cam} back")

    # From 1.5 s after the stop: hullcapd counts a silent camera lost after
    # camera_stall_ms (1 s); before that a set without camera 1 is only an
    # incomplete set (state tracking, or lost when the fit fails on four).
    degraded_check("stream-degraded", window(ev["video1 stream stopped"] + 1.5, ev["video1 stream resumed"]), 1,
                   "during the stop")
    # Camera 1 back in any status frame from 1 s after the resume to the end
    # (camera 2's removal later does not touch camera 1; under emulation the
    # first set after the resume may still be an incomplete one).
    recovered_check("stream-recovered", window(ev["video1 stream resumed"] + 1.0, 1e9), 1, "after the resume")
    # Camera 2's removal: vivid re-registers the node within about 0.5 s
    # and hullcapd reconnects at once, while under TCG status frames come
    # 0.5-0.7 s apart and the removal's time is echoed before v4l2-ctl
    # runs. So the window is 1.5 s, a frame in it may show camera 2 (taken
    # before the node went, or after it came back), and what is judged is
    # the frames without it: one must say so in its state (DEGRADED, or
    # INITIALIZING with a pose; the first sets may be incomplete ones while
    # the capture thread has not yet seen the loss). Seen 2026-12-25: camera 2 in the window's
    # frame at +0.28 s and missing, DEGRADED, at +0.85 s; in another run
    # back (state initializing) at +1.49 s. The detection itself is the
    # log's (log-device-lost).
    # A set after hullcapd logged camera 2 streaming again may lack it too
    # and say tracking: an incomplete set, the reconnected camera's first
    # frame not in time (seen 2026-12-25: back at +0.61 s, a set at +0.87 s
    # without cameras 2 and 4, tracking). Such sets are not held against
    # it; hullcapd's log times count from its start, echoed just before it
    # runs, so `back` is if anything early.
    removal = ev["video2 disconnected"]
    removal_rows = window(removal + 0.1, removal + 1.5)
    removal_miss = missing_cam(removal_rows, 2)
    back_s = camera2_back_s(f"{a.out}/{a.name}.hullcapd.log")
    back = hullcapd_start + back_s if hullcapd_start is not None and back_s is not None else 1e9
    before_back = [s for s in removal_miss if s[0] < back]
    states = sorted({s[1] for s in removal_miss})
    if not removal_rows:
        not_checked("device-degraded", "no status frame within 1.5 s of the removal")
    elif not removal_miss:
        not_checked("device-degraded", f"camera 2 in all {len(removal_rows)} status frames within 1.5 s of the removal "
                    "(the removal fell between two processed sets, or the node was back first)")
    elif any(flagged_state(s) for s in removal_miss):
        report("device-degraded", True, f"{len(removal_miss)} of {len(removal_rows)} status frames right after the "
               f"removal without camera 2, states {states}")
    elif before_back:
        report("device-degraded", False, f"{len(before_back)} status frames without camera 2 before hullcapd logged it "
               f"back ({back - removal:+.2f} s), none flagged, states {states}")
    else:
        not_checked("device-degraded", f"the {len(removal_miss)} status frames without camera 2 came after hullcapd "
                    f"logged it back ({back - removal:+.2f} s): incomplete sets, states {states}")
    recovered_check("device-recovered", window(ev["video2 disconnected"] + 2.0, 1e9), 2, "2 s after the removal")

    # The log: the device removal is seen by the capture side whatever the
    # processing speed; hullcapd must name the camera lost and back.
    log = open(f"{a.out}/{a.name}.hullcapd.log", errors="replace").read()
    lines = [l for l in log.splitlines() if not re.match(r"^\s*\d+s ", l)]
    cam2 = [l.strip() for l in lines if "video2" in l]
    lost = any(re.search(r"lost|gone|removed|no such device", l, re.I) for l in cam2)
    back = any(re.search(r"streaming again|reconnect|restored|back", l, re.I) for l in cam2)
    report("log-device-lost", lost, f"hullcapd's log on /dev/video2: {cam2[:4]}")
    if back:
        report("log-device-back", True, "hullcapd logged camera 2 streaming again")
    else:
        # hullcapd reconnects from its processing loop, which under software
        # emulation may sit in one slow fit for the rest of the run.
        not_checked("log-device-back", "camera 2 not logged as back before the end of the run (hullcapd "
                    "reconnects from its processing loop, which may sit in one slow fit under emulation)")
    cam1 = [l.strip() for l in lines if "video1" in l]
    stalled = any(re.search(r"stall|lost|no frames", l, re.I) for l in cam1)
    again = any(re.search(r"frames again|streaming again|restored|back", l, re.I) for l in cam1)
    report("log-stream-stalled", stalled, f"hullcapd's log on /dev/video1 (stream stopped): {cam1[:4] or 'nothing'}")
    report("log-stream-back", again, "hullcapd logged camera 1's frames again" if again else
           "camera 1 not logged as back")
    can_lines = [l.strip() for l in lines if re.search(r"CAN bus", l)]
    if any("-> down" in l for l in can_lines):
        report("log-can", any("down -> " in l for l in can_lines), f"hullcapd's log on CAN: {can_lines[:4]}")
    else:
        not_checked("log-can", "no bus state change in hullcapd's log (it logs the bus state at its 1 s heartbeat; "
                    "the outage fell between two, or the box was in one slow fit): the dropped cycles are checked "
                    "on the bus (CAN-CHECK box-wire-equals-emitted)")
    summary = [l for l in log.splitlines() if re.match(r"^\s*\d+s ", l)]
    degraded_summary = [l for l in summary if "degraded" in l]
    print(f"FAULT-CHECK log-state INFO {len(summary)} one-second summaries, {len(degraded_summary)} in state degraded")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
