#!/usr/bin/python3
"""hullcapd as a user runs it, on the simulated board: --help, bad options,
a bad calibration (fault state, exit 1, not a crash), and a run with a
camera unplugged and plugged back; the candump log is read with python-can
(not the project's decoder) and checked for the pose stream, heartbeats and
the camera-fault / camera-restored events."""
import json
import os
import subprocess
import sys

try:
    import can
except ImportError:
    print("SKIPPED: python3-can not installed")
    sys.exit(77)

BIN = os.environ.get("HULLCAP_BIN_DIR", "build/bin")
TMP = os.environ.get("HULLCAP_TEST_TMP", "/tmp")
HULLCAPD = os.path.join(BIN, "hullcapd")
BASE = 0x100
STATUS, EVENT, HEARTBEAT = BASE + 0x00, BASE + 0x09, BASE + 0x0A
DEGRADED, CAMERA_FAULT, CAMERA_RESTORED = 4, 3, 4

failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


if not os.path.exists(HULLCAPD):
    print("SKIPPED: %s not built" % HULLCAPD)
    sys.exit(77)

# --help documents every option the issue names.
r = subprocess.run([HULLCAPD, "--help"], capture_output=True, text=True, timeout=30)
check(r.returncode == 0, "--help exits 0")
for opt in ["--sim", "--seconds", "--can-log", "--console", "--can-iface", "--cameras", "--config", "--help", "--bench"]:
    check(opt in r.stdout, "--help documents " + opt)

# A bad option: one line, exit 2.
r = subprocess.run([HULLCAPD, "--frobnicate"], capture_output=True, text=True, timeout=30)
check(r.returncode == 2 and "frobnicate" in r.stderr and r.stderr.count("\n") == 1, "unknown option: exit 2, one line")

# A config file with a bad value names the file and the line.
conf = os.path.join(TMP, "hullcapd_bad.conf")
with open(conf, "w") as f:
    f.write("# box\nvoxel_mm = 40\ncan.bitrate = lots\n")
r = subprocess.run([HULLCAPD, "--config", conf, "--seconds", "1"], capture_output=True, text=True, timeout=30)
check(r.returncode == 2 and "hullcapd_bad.conf" in r.stderr and "line 3" in r.stderr, "bad config: file and line named")

# A corrupt calibration: the box comes up in its fault state and says why.
rig = os.path.join(TMP, "hullcapd_corrupt.rig")
with open(rig, "w") as f:
    f.write("hullcap-rig 1\nthis is not a rig\n")
log_fault = os.path.join(TMP, "hullcapd_fault.log")
r = subprocess.run([HULLCAPD, "--cameras", "virtual:0,virtual:1", "--calibration", rig, "--seconds", "2",
                    "--can-log", log_fault, "--quiet"], capture_output=True, text=True, timeout=60)
check(r.returncode == 1, "corrupt calibration: exit status 1 (fault), not a crash (got %d)" % r.returncode)
check("fault" in r.stderr and "hullcapd_corrupt.rig" in r.stderr, "corrupt calibration: the fault names the file")
msgs = list(can.LogReader(log_fault)) if os.path.exists(log_fault) else []
check(any(m.arbitration_id == HEARTBEAT for m in msgs), "fault state: heartbeats still sent")
check(any(m.arbitration_id == EVENT and m.data[0] == 9 and m.data[1] == 6 for m in msgs),
      "fault state: state-change event to FAULT on CAN")

# The sim board with camera 2 unplugged from 5 s to 7 s.
log = os.path.join(TMP, "hullcapd_sim.log")
out_json = os.path.join(TMP, "hullcapd_sim.json")
r = subprocess.run([HULLCAPD, "--sim", "--sim-frames", "12", "--learn-frames", "15", "--seconds", "10",
                    "--sim-fault", "2:5:7", "--can-log", log, "--json", out_json],
                   capture_output=True, text=True, timeout=600)
print(r.stdout[-2000:])
print(r.stderr[-3000:])
check(r.returncode == 0, "sim run exits 0 after --seconds")
check(r.stdout.count("fps") >= 5, "one summary line per second")
msgs = list(can.LogReader(log))
status = [m for m in msgs if m.arbitration_id == STATUS]
events = [m for m in msgs if m.arbitration_id == EVENT]
beats = [m for m in msgs if m.arbitration_id == HEARTBEAT]
check(len(status) >= 25, "pose groups on CAN (%d status frames)" % len(status))
check(all(len(m.data) == 8 for m in status), "status frames have the full DLC")
poses = [m for m in msgs if BASE + 1 <= m.arbitration_id <= BASE + 8]
check(len(poses) == 8 * len(status), "8 pose frames per status frame")
check(len(beats) >= 7, "1 Hz heartbeat (%d)" % len(beats))
codes = [(m.data[0], m.data[1]) for m in events]
check((CAMERA_FAULT, 2) in codes, "camera-fault event for camera 2")
check((CAMERA_RESTORED, 2) in codes, "camera-restored event for camera 2")
degraded = [m for m in status if m.data[5] == DEGRADED]
check(len(degraded) > 0 and all(not (m.data[7] & 0b100) for m in degraded)
      and any(m.data[7] == 0b11011 for m in degraded),
      "degraded groups with camera 2 missing from the cameras-OK mask")
check(status[-1].data[5] != DEGRADED, "tracking again after the camera came back")
with open(out_json) as f:
    figures = json.load(f)
check(figures["sets_processed"] > 0 and figures["latency_ms"]["samples"] > 0, "final figures written as JSON")

# SIGTERM while tracking (no --seconds): a clean shutdown, exit 0, the
# threads stopped, a last heartbeat with the CANopen node state "stopped".
import signal
import time
log_term = os.path.join(TMP, "hullcapd_sigterm.log")
p = subprocess.Popen([HULLCAPD, "--sim", "--sim-frames", "6", "--learn-frames", "15", "--quiet",
                      "--can-log", log_term], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
seen_tracking = False
deadline = time.time() + 300
while time.time() < deadline:
    line = p.stderr.readline()
    if not line:
        break
    if "learn-background -> tracking" in line:
        seen_tracking = True
        break
time.sleep(1.0)
p.send_signal(signal.SIGTERM)
try:
    out, err = p.communicate(timeout=60)
except subprocess.TimeoutExpired:
    p.kill()
    out, err = p.communicate()
check(seen_tracking, "SIGTERM run: tracking before the signal")
check(p.returncode == 0, "SIGTERM: exit status 0 (got %r)" % p.returncode)
check("state tracking -> stopped (shutdown)" in err and "stopped after" in err, "SIGTERM: shutdown logged")
msgs = list(can.LogReader(log_term)) if os.path.exists(log_term) else []
beats = [m for m in msgs if m.arbitration_id == HEARTBEAT]
check(len(beats) >= 1 and beats[-1].data[0] == 0x04, "SIGTERM: the last heartbeat says node state stopped (0x04)")
state_events = [m for m in msgs if m.arbitration_id == EVENT and m.data[0] == 9]
check(len(state_events) >= 4 and state_events[-1].data[4] == 3,
      "SIGTERM: the last state-change event leaves tracking (detail 3)")
# A clean stop is not a fault: tracking state BOOT (0) in the last state
# change and the last heartbeat (the DBC has no "stopped" tracking state;
# node state STOPPED says it), FAULT (6) nowhere.
check(len(state_events) >= 1 and state_events[-1].data[1] == 0,
      "SIGTERM: the last state-change event says tracking state boot (0), not fault (got %r)"
      % (state_events[-1].data[1] if state_events else None))
check(len(beats) >= 1 and beats[-1].data[1] == 0,
      "SIGTERM: the last heartbeat's tracking state is boot (0), not fault (got %r)" % (beats[-1].data[1] if beats else None))
check(not any(m.data[1] == 6 for m in state_events), "SIGTERM: no state change to fault")

if failures:
    print("%d check(s) failed" % len(failures))
    sys.exit(1)
print("all checks passed")
